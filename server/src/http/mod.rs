//! The HTTP edge: the REST routes, downloads, the replay's tracks, WebSockets, who may call
//! what, JSON bodies, middleware, the OpenAPI document, the dashboard's files and the guarded
//! Foxglove port.

pub mod access;
pub mod api;
pub mod body_pipe;
pub mod export;
pub mod extract;
pub mod foxglove_port;
pub mod layers;
pub mod metrics;
pub mod openapi;
pub mod playback;
pub mod routes;
pub mod web;
pub mod ws;
