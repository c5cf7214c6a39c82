//! The wiring the `convoy` commands and the end-to-end tests share: crates put together, no
//! logic of their own.
//!
//! # Layout
//! - [`virtual_convoy`]: one real agent per robot against the simulator's virtual devices.
//! - [`http`]: a minimal HTTP client for loopback.
//! - [`logging`]: the process's tracing subscriber (`--log-format text|json`, `RUST_LOG`).
//! - [`process`]: child processes killed when dropped; a process's memory from /proc.

pub mod http;
pub mod logging;
#[cfg(feature = "lab")]
pub mod process;
#[cfg(feature = "lab")]
pub mod virtual_convoy;
