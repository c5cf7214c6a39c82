//! The bench harnesses: `convoy bench server`'s load against real server processes
//! (`server`) and its load agents (`load`).

pub mod load;
pub mod server;
