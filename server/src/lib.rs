//! The coordinator: starts runs, pushes parameters, records every run losslessly and serves
//! the API. It never steers: each robot's loop runs on the robot.
//!
//! # Layout
//! Every module and its job: docs/architecture.md, "Codemap" (a test keeps the two in step).
//! The store is SQLite, or PostgreSQL shared by replicas ([`store`]).

pub mod audit;
pub mod error;
pub mod estop;
pub mod foxglove;
pub mod halt;
pub mod http;
pub mod hub;
pub mod metrics;
pub mod model;
pub mod monitor;
pub mod peers;
pub mod record_state;
pub mod recording;
pub mod replicas;
pub mod robot_logs;
pub mod rules;
pub mod runs;
pub mod session;
pub mod store;
pub mod supervisor;
pub mod token_book;

use std::path::{Path, PathBuf};
use std::sync::{Arc, RwLock};

use axum::Router;
use axum::middleware;
use axum::routing::get;
use axum::serve::ListenerExt;
use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use crate::error::ApiError;
use crate::hub::Hub;
use crate::rules::tokens::{Role, Tokens};
use crate::store::Store;

/// Shared by every handler.
#[derive(Debug)]
pub struct AppState {
    pub store: Store,
    pub tokens: RwLock<Tokens>,
    /// When the named tokens were last read from the store.
    tokens_read_at: std::sync::Mutex<Option<std::time::Instant>>,
    /// Token misses take turns reading the store ([`AppState::look_up_token`]).
    token_miss_turn: tokio::sync::Mutex<()>,
    pub hub: Hub,
    pub data_dir: PathBuf,
    /// Runs whose leader reported its route done.
    pub route_done: std::sync::Mutex<std::collections::HashSet<String>>,
    /// Set when this server drives a simulation (`convoy demo`): asks it to put the robots
    /// back on the start line.
    pub sim_reset: std::sync::OnceLock<tokio::sync::mpsc::Sender<()>>,
    /// Wakes the run supervisor (a route done, telemetry while one waits).
    pub wake: Arc<supervisor::Wake>,
    /// The OpenAPI document as served, made with the router.
    pub openapi: std::sync::OnceLock<String>,
    /// Each agent's ceiling on records.
    pub intake: rules::intake::IntakeConfig,
    /// A running run whose robot has been offline this long is aborted.
    pub offline_abort: std::time::Duration,
    /// The running runs and their orders, kept with every change of state: the supervisor
    /// watches their robots without asking the store.
    pub running: std::sync::Mutex<std::collections::HashMap<String, Vec<String>>>,
    /// The Foxglove live feed, when one was started.
    pub foxglove: std::sync::OnceLock<Arc<foxglove::FoxgloveLive>>,
    /// Browsers signed in (the session cookie's ids).
    pub sessions: http::access::Sessions,
    /// Origins besides this server's own whose pages may change things (a reverse proxy's
    /// public address).
    pub allowed_origins: Vec<String>,
    /// The hall's e-stop latch.
    pub estop: estop::EstopState,
    /// Runs held because one of their robots stopped ([`halt`]).
    pub holds: halt::Holds,
    /// This server's name among replicas on one store ([`peers`]).
    pub replica: u64,
    pub metrics: metrics::Metrics,
    pub alarms: std::sync::Mutex<rules::alarms::Alarms>,
    /// The hall's map, when one is known (the simulation's walls, or `--world FILE`).
    pub world: std::sync::OnceLock<model::WorldView>,
    /// Runs whose record is known to be complete ([`record_state`]): not counted again.
    pub recorded: std::sync::Mutex<std::collections::HashSet<String>>,
}

/// How a server is set up beyond its data directory.
#[derive(Debug, Clone)]
pub struct ServerOptions {
    /// The operator token (else the stored or a generated one).
    pub operator_token: Option<String>,
    pub intake: rules::intake::IntakeConfig,
    pub offline_abort: std::time::Duration,
    /// See [`AppState::allowed_origins`].
    pub allowed_origins: Vec<String>,
    /// The store, opened by the caller (a PostgreSQL database, [`Store::connect`]); None:
    /// `convoy.sqlite` in the data directory.
    pub store: Option<Store>,
}

impl Default for ServerOptions {
    fn default() -> Self {
        Self {
            operator_token: None,
            intake: rules::intake::IntakeConfig::default(),
            offline_abort: supervisor::OFFLINE_ABORT,
            allowed_origins: Vec::new(),
            store: None,
        }
    }
}

pub type Shared = Arc<AppState>;

impl AppState {
    /// Opens (or creates) the data directory: database and tokens. Returns the state and, when
    /// the operator token was generated just now, that token (to print once).
    pub fn open(
        data_dir: &Path,
        env_token: Option<String>,
    ) -> Result<(Shared, Option<String>), String> {
        Self::open_with(
            data_dir,
            ServerOptions {
                operator_token: env_token,
                ..ServerOptions::default()
            },
        )
    }

    /// [`Self::open`] with every option.
    pub fn open_with(
        data_dir: &Path,
        options: ServerOptions,
    ) -> Result<(Shared, Option<String>), String> {
        let env_token = options.operator_token;
        std::fs::create_dir_all(data_dir).map_err(|e| format!("{}: {e}", data_dir.display()))?;
        let store = match options.store {
            Some(store) => store,
            None => Store::open(&data_dir.join("convoy.sqlite")).map_err(|e| e.to_string())?,
        };
        let (operator, generated) =
            token_book::operator_token(data_dir, env_token).map_err(|e| format!("tokens: {e}"))?;
        let fresh = generated.then(|| operator.clone());
        let tokens = Tokens::with_operator(operator);
        Ok((
            Arc::new(Self {
                store,
                tokens: RwLock::new(tokens),
                tokens_read_at: std::sync::Mutex::new(None),
                token_miss_turn: tokio::sync::Mutex::new(()),
                hub: Hub::default(),
                data_dir: data_dir.to_path_buf(),
                route_done: Default::default(),
                sim_reset: std::sync::OnceLock::new(),
                wake: Arc::default(),
                openapi: std::sync::OnceLock::new(),
                intake: options.intake,
                offline_abort: options.offline_abort,
                running: Default::default(),
                foxglove: std::sync::OnceLock::new(),
                sessions: http::access::Sessions::default(),
                allowed_origins: options.allowed_origins,
                estop: estop::EstopState::default(),
                holds: halt::Holds::default(),
                replica: peers::replica_id(),
                metrics: metrics::Metrics::new(),
                alarms: Default::default(),
                world: std::sync::OnceLock::new(),
                recorded: std::sync::Mutex::default(),
            }),
            fresh,
        ))
    }

    /// The tokens in force (the named ones as last read from the store).
    pub fn tokens(&self) -> std::sync::RwLockReadGuard<'_, Tokens> {
        self.tokens.read().unwrap_or_else(|e| e.into_inner())
    }

    /// `look` in the tokens in force; finding nothing, once more after they are next read
    /// from the store, so a token just added by another process (or replica) works on its
    /// first request. Misses share reads, at most one per [`TOKEN_MISS_RELOAD`], so a stream
    /// of wrong tokens costs the store little.
    pub async fn look_up_token<T>(&self, look: impl Fn(&Tokens) -> Option<T>) -> Option<T> {
        if let Some(found) = look(&self.tokens()) {
            return Some(found);
        }
        let missed = std::time::Instant::now();
        let _turn = self.token_miss_turn.lock().await;
        let read_at = self.tokens_read_at.lock().ok().and_then(|at| *at);
        if read_at.is_none_or(|at| at < missed) {
            let since = read_at.map_or(TOKEN_MISS_RELOAD, |at| at.elapsed());
            tokio::time::sleep(TOKEN_MISS_RELOAD.saturating_sub(since)).await;
            if self.reload_tokens().await.is_err() {
                return None;
            }
        }
        look(&self.tokens())
    }

    /// Reads the named tokens from the store into force, and disconnects agents whose token
    /// is gone.
    pub async fn reload_tokens(&self) -> Result<(), token_book::BookError> {
        if let Ok(mut at) = self.tokens_read_at.lock() {
            *at = Some(std::time::Instant::now());
        }
        let named = token_book::load(&self.store).await?;
        let mut tokens = self.tokens.write().unwrap_or_else(|e| e.into_inner());
        if tokens.set_named(named) {
            self.hub
                .kick_revoked(|name, robot| tokens.agent_token_valid(name, robot));
        }
        Ok(())
    }

    /// Adds (or replaces) a named token, in force at once; the token, to hand out once.
    pub async fn add_token(
        &self,
        name: &str,
        scope: rules::tokens::Scope,
    ) -> Result<String, token_book::BookError> {
        let token = token_book::add(&self.store, name, scope).await?;
        self.reload_tokens().await?;
        Ok(token)
    }

    /// An agent token for `robot`, named after it.
    pub async fn add_agent_token(&self, robot: &str) -> Result<String, token_book::BookError> {
        let scope = rules::tokens::Scope::Agent {
            robot: robot.to_string(),
        };
        self.add_token(robot, scope).await
    }

    /// Revokes a named token: refused at once, and an agent using it is disconnected.
    pub async fn revoke_token(&self, name: &str) -> Result<(), token_book::BookError> {
        token_book::revoke(&self.store, name).await?;
        self.reload_tokens().await
    }
}

/// Every API route, each with its OpenAPI operation: a route cannot be added here without
/// being documented. Each group needs a role (a viewer sees everything and may e-stop; an
/// operator runs the convoy; an admin manages tokens).
pub fn api_routes(state: &Shared) -> OpenApiRouter<Shared> {
    let needs = |role| middleware::from_fn_with_state((state.clone(), role), http::access::require);
    let viewer = OpenApiRouter::new()
        .routes(routes!(http::access::me))
        .routes(routes!(http::api::robots))
        .routes(routes!(http::api::robot_geometry))
        .routes(routes!(http::api::list_runs))
        .routes(routes!(http::api::get_run))
        .routes(routes!(http::api::run_hold))
        .routes(routes!(http::api::estop, http::api::estop_state))
        .routes(routes!(http::api::estop_run))
        .routes(routes!(http::api::presets))
        .routes(routes!(http::api::param_schema))
        .routes(routes!(http::api::get_params))
        .routes(routes!(http::export::logs_zip))
        .routes(routes!(http::export::run_mcap))
        .routes(routes!(http::playback::playback))
        .routes(routes!(http::ws::live_ws))
        .routes(routes!(http::export::events_jsonl))
        .routes(routes!(http::export::hall_events_jsonl))
        .routes(routes!(http::export::analysis))
        .routes(routes!(http::export::robot_file))
        .routes(routes!(metrics::metrics))
        .routes(routes!(http::api::alarms))
        .routes(routes!(http::api::world))
        .routes(routes!(http::api::plan))
        .routes(routes!(http::api::run_plan))
        .route_layer(needs(Role::Viewer));
    let operator = OpenApiRouter::new()
        .routes(routes!(http::api::create_run))
        .routes(routes!(http::api::start_run))
        .routes(routes!(http::api::stop_run))
        .routes(routes!(http::api::resume_run))
        .routes(routes!(http::api::sim_reset))
        .routes(routes!(http::api::put_params))
        .routes(routes!(http::api::estop_clear))
        .routes(routes!(http::api::ack_alarm))
        .route_layer(needs(Role::Operator));
    let admin = OpenApiRouter::new()
        .routes(routes!(http::api::list_tokens, http::api::add_token))
        .routes(routes!(http::api::revoke_token))
        .route_layer(needs(Role::Admin));
    let public = OpenApiRouter::new()
        .routes(routes!(http::api::health))
        .routes(routes!(http::access::login))
        .routes(routes!(http::access::logout))
        .routes(routes!(http::ws::agent_ws))
        .routes(routes!(http::openapi::document))
        .routes(routes!(http::openapi::docs_index))
        .routes(routes!(http::openapi::docs_file));
    OpenApiRouter::with_openapi(http::openapi::ApiDoc::openapi())
        .merge(viewer)
        .merge(operator)
        .merge(admin)
        .merge(public)
}

/// The OpenAPI document of [`api_routes`].
pub fn openapi_document(state: &Shared) -> utoipa::openapi::OpenApi {
    http::openapi::finish(api_routes(state).split_for_parts().1)
}

/// The whole HTTP application: the API, and the dashboard's page and files (public; everything
/// they fetch needs the token).
pub fn app(state: Shared) -> Router {
    let (api, doc) = api_routes(&state).split_for_parts();
    let doc = http::openapi::finish(doc);
    let _ = state.openapi.set(doc.to_pretty_json().unwrap_or_default());
    let router = Router::new()
        .route("/", get(http::web::index))
        .route("/{file}", get(http::web::file))
        .route("/vendor/{dir}/{file}", get(http::web::vendor))
        .merge(api)
        .fallback(no_route)
        .layer(middleware::from_fn_with_state(
            state.clone(),
            http::access::check_origin,
        ))
        .layer(middleware::from_fn_with_state(
            state.clone(),
            metrics::time_requests,
        ))
        .with_state(state);
    http::layers::with_layers(router)
}

/// What the router answers where no route matches.
pub const NO_ROUTE: &str = "no such route";

async fn no_route(uri: axum::http::Uri) -> ApiError {
    ApiError::NotFound(format!("{NO_ROUTE}: {}", uri.path()))
}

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
    let result = axum::serve(listener, app(state))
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

/// Token misses read the store at most this often.
pub const TOKEN_MISS_RELOAD: std::time::Duration = std::time::Duration::from_millis(100);

/// How often the named tokens are read from the store again: the longest a token added or
/// revoked elsewhere (another replica, `convoy server token`) takes to be in force here.
pub const TOKEN_WATCH: std::time::Duration = std::time::Duration::from_millis(500);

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
        .route("/metrics", get(metrics::metrics))
        .with_state(state);
    axum::serve(listener, router).await
}
