//! The wiring the `convoy` commands share: the process's tracing subscriber (`logging`); the
//! experiments are `convoy-lab`'s.

pub mod logging;
