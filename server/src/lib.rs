//! The coordinator: starts runs, pushes parameters, records every run losslessly and serves
//! the API. It never steers: each robot's loop runs on the robot.
//!
//! # Layout
//! Every module and its job: docs/architecture.md, "Codemap" (a test keeps the two in step).
//! The store is SQLite, or PostgreSQL shared by replicas ([`store`]).

pub mod error;
pub mod http;
pub mod model;
pub mod rules;
pub mod services;
pub mod state;
pub mod store;

use axum::Router;
use axum::routing::get;
use axum::serve::ListenerExt;

pub use crate::http::routes::{NO_ROUTE, api_routes, app, openapi_document};
use crate::services::token_book::{self, TOKEN_WATCH};
use crate::services::{estop, monitor, replicas, runs, supervisor};
pub use crate::state::{AppState, ServerOptions, Shared};

/// Serves until `shutdown` resolves; also runs the run supervisor.
pub async fn serve(
    listener: tokio::net::TcpListener,
    state: Shared,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    if let Err(e) = token_book::import_files(&state.store, &state.data_dir).await {
        tracing::error!(error = %e, "the token files of an older convoy were not moved into the store");
    }
    if let Err(e) = state.reload_tokens().await {
        tracing::error!(error = %e, "cannot read the named tokens; only the server's own is in force");
    }
    runs::load_running(&state).await;
    estop::load(&state).await;
    let peers = tokio::spawn(replicas::follow(state.clone()));
    let supervisor = tokio::spawn(supervisor::run(state.clone(), state.wake.clone()));
    let watch = tokio::spawn(watch_tokens(state.clone()));
    let probe = tokio::spawn(watch_store(state.clone()));
    let monitor = tokio::spawn(monitor::run(state.clone()));
    // Live frames and commands are small writes: sent at once, not held for the peer's
    // delayed acknowledgement (Nagle's algorithm cost a viewer 40 ms a frame).
    let listener = listener.tap_io(|tcp| {
        if let Err(e) = tcp.set_nodelay(true) {
            tracing::debug!(error = %e, "TCP_NODELAY not set on a connection");
        }
    });
    let app = app(state).into_make_service_with_connect_info::<std::net::SocketAddr>();
    let result = axum::serve(listener, app)
        .with_graceful_shutdown(shutdown)
        .await;
    supervisor.abort();
    peers.abort();
    watch.abort();
    probe.abort();
    monitor.abort();
    result
}

/// How often a store that cannot write is tried again.
pub const STORE_PROBE: std::time::Duration = std::time::Duration::from_millis(500);

/// While the store cannot write, tries a small write every [`STORE_PROBE`]; the first that
/// succeeds makes it healthy again (and the sessions ask their agents for what is missing).
async fn watch_store(state: Shared) {
    let mut every = tokio::time::interval(STORE_PROBE);
    loop {
        every.tick().await;
        if state.store.degraded().is_some() {
            let _ = state.store.probe().await;
        }
    }
}

async fn watch_tokens(state: Shared) {
    let mut every = tokio::time::interval(TOKEN_WATCH);
    let mut failing = false;
    loop {
        every.tick().await;
        match state.reload_tokens().await {
            Ok(()) if failing => {
                failing = false;
                tracing::info!("the named tokens are read from the store again");
            }
            Ok(()) => {}
            Err(e) if !failing => {
                failing = true;
                tracing::warn!(error = %e, "cannot read the named tokens; those in force stay");
            }
            Err(_) => {}
        }
    }
}

/// `/metrics` alone, without a token, on a listener of its own (`--metrics-bind`): for a
/// Prometheus on the lab network that should not hold a token.
pub async fn serve_metrics(
    listener: tokio::net::TcpListener,
    state: Shared,
) -> std::io::Result<()> {
    let router = Router::new()
        .route("/metrics", get(http::metrics::metrics))
        .with_state(state);
    axum::serve(listener, router).await
}
