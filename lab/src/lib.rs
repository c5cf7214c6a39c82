//! The experiments the `convoy` commands and the end-to-end tests run: real agents over the
//! simulator's virtual devices (`virtual_convoy`), child processes killed when dropped
//! (`process`), and a loopback HTTP client (`http`).

pub mod http;
pub mod process;
pub mod virtual_convoy;
