//! The wiring the `convoy` commands share: the process's tracing subscriber (`logging`) and a
//! parameter set from a preset and a file (`params_file`); the experiments are `convoy-lab`'s.

pub mod logging;
pub mod params_file;
