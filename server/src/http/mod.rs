//! The HTTP edge: the REST routes, downloads, the replay's tracks, WebSockets, who may call
//! what, JSON bodies, middleware, the OpenAPI document and the dashboard's files.

pub mod access;
pub mod api;
pub mod body_pipe;
pub mod export;
pub mod extract;
pub mod layers;
pub mod metrics;
pub mod openapi;
pub mod playback;
pub mod routes;
pub mod web;
pub mod ws;
