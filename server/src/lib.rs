//! The coordinator: starts runs, pushes parameters, records every run losslessly and serves
//! the API. It never steers: each robot's loop runs on the robot.
//!
//! # Layout
//! - [`store`]: the SQLite run store.
//! - [`auth`]: operator and agent tokens.
//! - [`hub`]: connected agents and the live feed.
//! - [`api`]: the REST routes.
//! - [`ws`]: the agent uplink and the live WebSocket.
//! - [`export`]: CSV, mrc log, zip and analysis downloads.
//! - [`layers`]: the HTTP middleware (request ids, tracing, body limit, timeout, panics).
//! - [`openapi`]: the OpenAPI document.
//! - [`web`]: the embedded dashboard files.
//! - [`error`]: the API error type.

pub mod api;
pub mod auth;
pub mod error;
pub mod export;
pub mod hub;
pub mod layers;
pub mod openapi;
pub mod store;
pub mod web;
pub mod ws;

use std::path::{Path, PathBuf};
use std::sync::{Arc, RwLock};

use axum::Router;
use axum::extract::{Request, State};
use axum::http::header::AUTHORIZATION;
use axum::middleware::{self, Next};
use axum::response::Response;
use axum::routing::{get, post, put};
use tower_http::compression::CompressionLayer;

use crate::auth::Tokens;
use crate::error::ApiError;
use crate::hub::Hub;
use crate::store::Store;

/// Shared by every handler.
#[derive(Debug)]
pub struct AppState {
    pub store: Store,
    pub tokens: RwLock<Tokens>,
    pub hub: Hub,
    pub data_dir: PathBuf,
    /// Runs whose leader reported its route done.
    pub route_done: std::sync::Mutex<std::collections::HashSet<String>>,
    /// Set when this server drives a simulation (`convoy demo`): asks it to put the robots
    /// back on the start line.
    pub sim_reset: std::sync::OnceLock<tokio::sync::mpsc::UnboundedSender<()>>,
}

pub type Shared = Arc<AppState>;

impl AppState {
    /// Opens (or creates) the data directory: database and tokens. Returns the state and, when
    /// the operator token was generated just now, that token (to print once).
    pub fn open(
        data_dir: &Path,
        env_token: Option<String>,
    ) -> Result<(Shared, Option<String>), String> {
        std::fs::create_dir_all(data_dir).map_err(|e| format!("{}: {e}", data_dir.display()))?;
        let store = Store::open(&data_dir.join("convoy.sqlite")).map_err(|e| e.to_string())?;
        let (tokens, generated) =
            Tokens::load(data_dir, env_token).map_err(|e| format!("tokens: {e}"))?;
        let fresh = generated.then(|| tokens.operator.clone());
        Ok((
            Arc::new(Self {
                store,
                tokens: RwLock::new(tokens),
                hub: Hub::default(),
                data_dir: data_dir.to_path_buf(),
                route_done: Default::default(),
                sim_reset: std::sync::OnceLock::new(),
            }),
            fresh,
        ))
    }

    pub fn tokens(&self) -> std::sync::RwLockReadGuard<'_, Tokens> {
        self.tokens.read().unwrap_or_else(|e| e.into_inner())
    }
}

/// The bearer token of a request, from `Authorization: Bearer T` or, for WebSocket upgrades
/// from browsers, `?token=T`.
pub fn request_token(req: &Request) -> Option<String> {
    let header = req
        .headers()
        .get(AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "))
        .map(|t| t.trim().to_string());
    header.or_else(|| {
        req.uri()
            .query()?
            .split('&')
            .find_map(|kv| kv.strip_prefix("token="))
            .map(String::from)
    })
}

async fn require_operator(
    State(state): State<Shared>,
    req: Request,
    next: Next,
) -> Result<Response, ApiError> {
    match request_token(&req) {
        Some(t) if state.tokens().is_operator(&t) => Ok(next.run(req).await),
        _ => Err(ApiError::Unauthorized),
    }
}

/// The whole HTTP application.
pub fn app(state: Shared) -> Router {
    let operator = Router::new()
        .route("/api/robots", get(api::robots))
        .route("/api/runs", get(api::list_runs).post(api::create_run))
        .route("/api/runs/{id}", get(api::get_run))
        .route("/api/runs/{id}/start", post(api::start_run))
        .route("/api/runs/{id}/stop", post(api::stop_run))
        .route("/api/estop", post(api::estop))
        .route("/api/presets", get(api::presets))
        .route("/api/robot", get(api::robot_geometry))
        .route("/api/sim/reset", post(api::sim_reset))
        .route(
            "/api/runs/{id}/params",
            put(api::put_params).get(api::get_params),
        )
        .route("/api/runs/{id}/logs.zip", get(export::logs_zip))
        .route(
            "/api/runs/{id}/events.jsonl",
            get(export::events_jsonl).layer(CompressionLayer::new()),
        )
        .route(
            "/api/runs/{id}/analysis",
            get(export::analysis).layer(CompressionLayer::new()),
        )
        .route(
            "/api/runs/{id}/robots/{robot}/{file}",
            get(export::robot_file).layer(CompressionLayer::new()),
        )
        .route("/api/openapi.json", get(api::openapi))
        .route("/api/live/ws", get(ws::live_ws))
        .route_layer(middleware::from_fn_with_state(
            state.clone(),
            require_operator,
        ));
    let router = Router::new()
        .route("/api/health", get(api::health))
        // The page itself is public; everything it fetches needs the token.
        .route("/", get(web::index).layer(CompressionLayer::new()))
        .route("/{file}", get(web::file).layer(CompressionLayer::new()))
        .route("/api/agents/ws", get(ws::agent_ws))
        .merge(operator)
        .with_state(state);
    layers::with_layers(router)
}

/// Serves until `shutdown` resolves; also runs the run supervisor.
pub async fn serve(
    listener: tokio::net::TcpListener,
    state: Shared,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let supervisor = tokio::spawn(api::supervise_runs(state.clone()));
    let result = axum::serve(listener, app(state))
        .with_graceful_shutdown(shutdown)
        .await;
    supervisor.abort();
    result
}
