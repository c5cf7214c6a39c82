//! The server's integration tests, one binary (a module a concern): over its real router, real
//! WebSockets, a real SQLite file and a real PostgreSQL. `cargo test -p convoy-server --test it
//! MODULE::` runs one module.

mod common;

mod access;
mod api;
mod convoys;
mod faults;
mod http_layers;
mod openapi;
mod replicas;
mod store;
