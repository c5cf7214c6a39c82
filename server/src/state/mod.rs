//! The server's state, shared by every handler and task: [`AppState`] and how it is set up
//! ([`ServerOptions`]), the hub of connected agents, browsers' sessions, the e-stop as held,
//! the runs held, and the metrics registry.

pub mod estop;
pub mod holds;
pub mod hub;
pub mod metrics;
pub mod sessions;

use std::path::{Path, PathBuf};
use std::sync::{Arc, RwLock};

use convoy_proto::Pose2;
use convoy_proto::wire::{SeqRecord, StreamKind, Telemetry};
use tokio::sync::Notify;

use crate::rules::intake;
use crate::rules::tokens::Tokens;
use crate::store::Store;
use hub::Hub;

/// A running run whose robot has been offline this long is aborted, by default (a leader stops
/// after 2 s without the server; agents reconnect within 2 s of the server being back).
pub const OFFLINE_ABORT: std::time::Duration = std::time::Duration::from_secs(30);

/// Wakes the run supervisor; cheap to call often.
#[derive(Debug, Default)]
pub struct Wake(pub(crate) Notify);

impl Wake {
    pub fn poke(&self) {
        self.0.notify_one();
    }
}

/// A live mirror of what the agents send (the Foxglove feed, `foxglove`), when one was started.
pub trait LiveMirror: Send + Sync + std::fmt::Debug {
    /// The robot's clock offset to the server's (its times minus the offset are the server's).
    fn set_clock_offset(&self, robot: &str, offset_s: f64);
    /// A batch of records as it arrives.
    fn records(&self, robot: &str, stream: StreamKind, records: &[SeqRecord]);
    /// A robot's telemetry (agent's clock), and its pose placed at the start line.
    fn telemetry(&self, robot: &str, t: &Telemetry, aligned: Option<Pose2>);
}

/// This process's name among the replicas, random at start.
pub fn replica_id() -> u64 {
    use std::hash::BuildHasher;
    std::collections::hash_map::RandomState::new().hash_one((
        std::process::id(),
        convoy_proto::clock::unix_now_s().to_bits(),
    ))
}

/// Shared by every handler.
#[derive(Debug)]
pub struct AppState {
    pub(crate) store: Store,
    pub(crate) tokens: RwLock<Tokens>,
    /// When the named tokens were last read from the store.
    pub(crate) tokens_read_at: std::sync::Mutex<Option<std::time::Instant>>,
    /// Token misses take turns reading the store ([`AppState::look_up_token`]).
    pub(crate) token_miss_turn: tokio::sync::Mutex<()>,
    pub(crate) hub: Hub,
    pub(crate) data_dir: PathBuf,
    /// Runs whose leader reported its route done.
    pub(crate) route_done: std::sync::Mutex<std::collections::HashSet<String>>,
    /// Set when this server drives a simulation (`convoy demo`): asks it to put the robots
    /// back on the start line.
    pub(crate) sim_reset: Option<tokio::sync::mpsc::Sender<()>>,
    /// Wakes the run supervisor (a route done, telemetry while one waits).
    pub(crate) wake: Arc<Wake>,
    /// The OpenAPI document as served, made with the router.
    pub(crate) openapi: std::sync::OnceLock<String>,
    /// Each agent's ceiling on records.
    pub(crate) intake: intake::IntakeConfig,
    /// A running run whose robot has been offline this long is aborted.
    pub(crate) offline_abort: std::time::Duration,
    /// The running runs and their orders, kept with every change of state: the supervisor
    /// watches their robots without asking the store.
    pub(crate) running: std::sync::Mutex<std::collections::HashMap<String, Vec<String>>>,
    /// The Foxglove live feed, when one was started.
    pub(crate) foxglove: std::sync::OnceLock<Arc<dyn LiveMirror>>,
    /// Browsers signed in (the session cookie's ids).
    pub(crate) sessions: sessions::Sessions,
    /// Origins besides this server's own whose pages may change things (a reverse proxy's
    /// public address, and the public origins).
    pub(crate) allowed_origins: Vec<String>,
    /// Host names besides loopback names and IP addresses that requests may be sent to (the
    /// allowed and public origins' hosts): a page whose name was rebound to this server's
    /// address sends its own name and is refused.
    pub(crate) allowed_hosts: Vec<String>,
    /// The session cookie is `Secure`: the server was told its public origin is https.
    pub(crate) secure_cookie: bool,
    /// Failed logins (and Foxglove operator tokens), throttled by source and token name.
    pub(crate) logins: std::sync::Mutex<crate::rules::throttle::Throttle>,
    /// The hall's e-stop latch.
    pub(crate) estop: estop::EstopState,
    /// Runs held because one of their robots stopped ([`halt`]).
    pub(crate) holds: holds::Holds,
    /// This server's name among replicas on one store ([`peers`]).
    pub(crate) replica: u64,
    pub(crate) metrics: metrics::Metrics,
    pub(crate) alarms: std::sync::Mutex<crate::rules::alarms::Alarms>,
    /// The hall's map, when one is known (the simulation's walls, or `--world FILE`).
    pub(crate) world: Option<crate::model::WorldView>,
    /// Runs whose record is known to be complete ([`record_state`]): not counted again.
    pub(crate) recorded: std::sync::Mutex<std::collections::HashSet<String>>,
    /// Who drives each hand-driven run's leader (the hand service keeps it).
    pub(crate) controls: std::sync::Mutex<crate::rules::controls::Controls>,
    /// The next live connection's number.
    pub(crate) next_conn: std::sync::atomic::AtomicU64,
}

/// How a server is set up beyond its data directory.
#[derive(Debug, Clone)]
pub struct ServerOptions {
    /// The operator token (else the stored or a generated one).
    pub operator_token: Option<String>,
    pub intake: intake::IntakeConfig,
    pub offline_abort: std::time::Duration,
    /// See [`AppState::allowed_origins`].
    pub allowed_origins: Vec<String>,
    /// The origins this server is reached at besides loopback (`--public-origin`, e.g.
    /// `https://convoy.lab.example`): their hosts are the names it answers to, and an https
    /// one makes the session cookie `Secure`.
    pub public_origins: Vec<String>,
    /// Sessions a token may have at once.
    pub sessions_per_token: usize,
    pub login_throttle: crate::rules::throttle::ThrottleConfig,
    /// The store, opened by the caller (a PostgreSQL database, [`Store::connect`]); None:
    /// `convoy.sqlite` in the data directory.
    pub store: Option<Store>,
    /// The hall's map (the simulation's walls, or `--world FILE`): routes are checked against
    /// it and the dashboard draws it.
    pub world: Option<crate::model::WorldView>,
    /// The simulation this server drives (`convoy demo`): each message asks it to put the
    /// robots back on the start line.
    pub sim_reset: Option<tokio::sync::mpsc::Sender<()>>,
}

impl Default for ServerOptions {
    fn default() -> Self {
        Self {
            operator_token: None,
            intake: intake::IntakeConfig::default(),
            offline_abort: OFFLINE_ABORT,
            allowed_origins: Vec::new(),
            public_origins: Vec::new(),
            sessions_per_token: sessions::SESSIONS_PER_TOKEN,
            login_throttle: crate::rules::throttle::ThrottleConfig::default(),
            store: None,
            world: None,
            sim_reset: None,
        }
    }
}

pub type Shared = Arc<AppState>;

/// A handler that needs only the store asks for `State<Store>` (axum's substates), not the
/// whole state.
impl axum::extract::FromRef<Shared> for Store {
    fn from_ref(s: &Shared) -> Self {
        s.store.clone()
    }
}

/// The request timer asks for the metrics registry alone (its handles are shared, so a copy
/// counts into the same registry).
impl axum::extract::FromRef<Shared> for metrics::Metrics {
    fn from_ref(s: &Shared) -> Self {
        s.metrics.clone()
    }
}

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
            operator_token(data_dir, env_token).map_err(|e| format!("tokens: {e}"))?;
        let fresh = generated.then(|| operator.clone());
        let tokens = Tokens::with_operator(operator);
        let mut allowed_origins = options.allowed_origins;
        allowed_origins.extend(options.public_origins.iter().cloned());
        let allowed_hosts = allowed_origins
            .iter()
            .filter_map(|o| host_of_origin(o))
            .collect();
        let secure_cookie = options
            .public_origins
            .iter()
            .any(|o| o.to_ascii_lowercase().starts_with("https://"));
        Ok((
            Arc::new(Self {
                store,
                tokens: RwLock::new(tokens),
                tokens_read_at: std::sync::Mutex::new(None),
                token_miss_turn: tokio::sync::Mutex::new(()),
                hub: Hub::default(),
                data_dir: data_dir.to_path_buf(),
                route_done: Default::default(),
                sim_reset: options.sim_reset,
                wake: Arc::default(),
                openapi: std::sync::OnceLock::new(),
                intake: options.intake,
                offline_abort: options.offline_abort,
                running: Default::default(),
                foxglove: std::sync::OnceLock::new(),
                sessions: sessions::Sessions::new(options.sessions_per_token),
                allowed_origins,
                allowed_hosts,
                secure_cookie,
                logins: std::sync::Mutex::new(crate::rules::throttle::Throttle::new(
                    options.login_throttle,
                )),
                estop: estop::EstopState::default(),
                holds: holds::Holds::default(),
                replica: replica_id(),
                metrics: metrics::Metrics::new(),
                alarms: Default::default(),
                world: options.world,
                recorded: std::sync::Mutex::default(),
                controls: std::sync::Mutex::default(),
                next_conn: std::sync::atomic::AtomicU64::new(1),
            }),
            fresh,
        ))
    }

    /// The run store.
    pub fn store(&self) -> &Store {
        &self.store
    }

    /// The robots' connections and the live feed.
    pub fn hub(&self) -> &Hub {
        &self.hub
    }

    /// The metrics registry (`/metrics`).
    pub fn metrics(&self) -> &metrics::Metrics {
        &self.metrics
    }

    /// Whether this server runs run `id` now.
    pub fn runs_here(&self, id: &str) -> bool {
        self.running.lock().is_ok_and(|r| r.contains_key(id))
    }

    /// Browsers signed in.
    pub fn sessions(&self) -> &sessions::Sessions {
        &self.sessions
    }

    /// The hall's e-stop latch.
    pub fn estop(&self) -> &estop::EstopState {
        &self.estop
    }

    /// The tokens in force (the named ones as last read from the store).
    pub fn tokens(&self) -> std::sync::RwLockReadGuard<'_, Tokens> {
        self.tokens.read().unwrap_or_else(|e| e.into_inner())
    }
}

/// The host name of an origin (`https://convoy.lab:8443` -> `convoy.lab`), lower case.
pub(crate) fn host_of_origin(origin: &str) -> Option<String> {
    let rest = origin.split_once("://").map_or(origin, |(_, r)| r);
    let authority = rest.split('/').next()?;
    let host = match authority.strip_prefix('[') {
        Some(v6) => v6.split(']').next()?,
        None => authority.rsplit_once(':').map_or(authority, |(h, _)| h),
    };
    (!host.is_empty()).then(|| host.to_ascii_lowercase())
}

/// The server's own token: `from_env` if given, else `operator.token` in `dir`, else a new
/// one written there; and whether it was made just now (so the caller prints it, once).
fn operator_token(
    dir: &Path,
    from_env: Option<String>,
) -> Result<(String, bool), crate::rules::tokens::TokenError> {
    let op_file = dir.join("operator.token");
    let io = |e| crate::rules::tokens::TokenError::Io(op_file.display().to_string(), e);
    if let Some(t) = from_env.filter(|t| !t.trim().is_empty()) {
        return Ok((t.trim().to_string(), false));
    }
    match std::fs::read_to_string(&op_file) {
        Ok(t) if !t.trim().is_empty() => Ok((t.trim().to_string(), false)),
        _ => {
            let t = crate::rules::tokens::generate().map_err(io)?;
            write_private(&op_file, &t).map_err(io)?;
            Ok((t, true))
        }
    }
}

/// Written (mode 0600) to `path`.
fn write_private(path: &Path, text: &str) -> std::io::Result<()> {
    use std::os::unix::fs::OpenOptionsExt;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o600)
        .open(path)?;
    std::io::Write::write_all(&mut f, format!("{text}\n").as_bytes())?;
    f.sync_all()
}
