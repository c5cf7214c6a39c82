//! The run store: robots, runs, parameter versions, events, every log record, named tokens and browser sessions, in one SQLite file (the default, [`sqlite`]) or a PostgreSQL database shared by replicas ([`postgres`]), behind one typed async API ([`Store`]).

mod log;
pub mod migrations;
mod postgres;
mod postgres_errors;
mod routes;
mod rows;
mod sqlite;
mod types;
mod watermark;

use std::sync::{Arc, Mutex};

pub use types::{
    Degraded, EventRow, Held, Page, ParamVersion, RecordsPage, RobotRow, RouteRow, SessionRow,
    StoreError, StreamTally, TokenRow, unwritable,
};

/// Where the store keeps its data.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StoreUrl {
    /// A SQLite file (the default: `convoy.sqlite` in the data directory).
    Sqlite(std::path::PathBuf),
    /// A PostgreSQL database, `postgres://user@host:port/db` (or `postgresql://`).
    Postgres(String),
}

impl StoreUrl {
    /// `postgres://…` or `postgresql://…`; anything else is refused with what is accepted.
    pub fn parse(s: &str) -> Result<Self, String> {
        if s.starts_with("postgres://") || s.starts_with("postgresql://") {
            s.parse::<tokio_postgres::Config>()
                .map_err(|e| format!("{}: {e}", postgres_errors::redacted(s)))?;
            return Ok(Self::Postgres(s.to_string()));
        }
        Err(format!(
            "{s:?} is not a store URL: give postgres://USER@HOST:PORT/DATABASE \
             (without --store the server keeps its SQLite file in its data directory)"
        ))
    }

    /// The URL without its password, for logs.
    pub fn shown(&self) -> String {
        match self {
            Self::Sqlite(p) => p.display().to_string(),
            Self::Postgres(u) => postgres_errors::redacted(u),
        }
    }
}

/// The handle to the store. Cloning it is cheap.
#[derive(Debug, Clone)]
pub struct Store {
    backend: Backend,
    health: Arc<Mutex<Option<Degraded>>>,
}

#[derive(Debug, Clone)]
enum Backend {
    Sqlite(sqlite::Handle),
    Postgres(Arc<postgres::Pg>),
}

impl Store {
    /// Opens (or creates) a SQLite database and starts its thread.
    pub fn open(path: &std::path::Path) -> Result<Self, StoreError> {
        Ok(Self::with(Backend::Sqlite(sqlite::Handle::open(path)?)))
    }

    /// Opens the store at `url`: a SQLite file, or a PostgreSQL database (connected, its
    /// migrations applied; its tasks run on the current runtime).
    pub async fn connect(url: &StoreUrl) -> Result<Self, StoreError> {
        match url {
            StoreUrl::Sqlite(path) => Self::open(path),
            StoreUrl::Postgres(u) => Ok(Self::with(Backend::Postgres(Arc::new(
                postgres::Pg::connect(u).await?,
            )))),
        }
    }

    fn with(backend: Backend) -> Self {
        Self {
            backend,
            health: Arc::default(),
        }
    }

    /// Which kind of store this is, for logs and the bench.
    pub fn kind(&self) -> &'static str {
        match self.backend {
            Backend::Sqlite(_) => "sqlite",
            Backend::Postgres(_) => "postgres",
        }
    }

    /// Queues news for every replica on this store (PostgreSQL's NOTIFY; itself included),
    /// sent in the order queued, without waiting. A SQLite store has no replicas: nothing
    /// is sent.
    pub fn notify_peers(&self, payload: String) -> Result<(), StoreError> {
        match &self.backend {
            Backend::Sqlite(_) => Ok(()),
            Backend::Postgres(pg) => pg.notify(payload),
        }
    }

    /// What replicas on this store notify; None for a SQLite store (no replicas).
    pub fn listen_peers(&self) -> Option<tokio::sync::mpsc::Receiver<String>> {
        match &self.backend {
            Backend::Sqlite(_) => None,
            Backend::Postgres(pg) => Some(pg.listen()),
        }
    }

    /// Whether this store can have replicas (PostgreSQL).
    pub fn listen_peers_possible(&self) -> bool {
        matches!(self.backend, Backend::Postgres(_))
    }

    /// Whether this server hears the other replicas now (false for SQLite: no replicas).
    pub fn peers_listening(&self) -> bool {
        match &self.backend {
            Backend::Sqlite(_) => false,
            Backend::Postgres(pg) => pg.listening(),
        }
    }

    /// None while the store writes; else why it cannot.
    pub fn degraded(&self) -> Option<Degraded> {
        self.health.lock().ok().and_then(|h| h.clone())
    }

    /// Notes the outcome of a write: the first failure of the storage is logged (once, not
    /// per record), and so is the first success after it.
    fn note_write<R>(&self, result: &Result<R, StoreError>) {
        note_write(&self.health, result);
    }

    /// A small write that changes nothing visible, to see whether the store takes writes
    /// again.
    pub async fn probe(&self) -> Result<(), StoreError> {
        let now = convoy_proto::clock::unix_now_s();
        let r = match &self.backend {
            Backend::Sqlite(h) => h.write(move |db| db.probe(now)).await,
            Backend::Postgres(pg) => pg.probe(now).await,
        };
        self.note_write(&r);
        r
    }
}

/// See [`Store::note_write`].
fn note_write<R>(health: &Mutex<Option<Degraded>>, result: &Result<R, StoreError>) {
    let Ok(mut h) = health.lock() else {
        return;
    };
    match result {
        Ok(_) => {
            if let Some(d) = h.take() {
                let down_s = convoy_proto::clock::unix_now_s() - d.since_s;
                tracing::warn!(down_s, "the store writes again");
            }
        }
        Err(e) => {
            if let Some(reason) = unwritable(e)
                && h.is_none()
            {
                tracing::error!(reason, error = %e,
                    "the store cannot write; records are not acknowledged until it can");
                *h = Some(Degraded {
                    reason: reason.to_string(),
                    since_s: convoy_proto::clock::unix_now_s(),
                });
            }
        }
    }
}
