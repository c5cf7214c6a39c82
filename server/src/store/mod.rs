//! The run store: robots, runs, parameter versions, events, every log record, named tokens and browser sessions, in one SQLite file (the default, [`sqlite`]) or a PostgreSQL database shared by replicas ([`postgres`]), behind one typed async API ([`Store`]).

pub mod migrations;
mod postgres;
mod postgres_errors;
mod sqlite;
mod types;
mod watermark;

use std::sync::{Arc, Mutex};

use convoy_proto::FollowerParams;
use convoy_proto::wire::{Role, SeqRecord, StreamEnd, StreamKind};

pub use types::{
    Degraded, EventRow, Held, Page, ParamVersion, RecordsPage, RobotRow, SessionRow, StoreError,
    StreamTally, TokenRow, unwritable,
};

use crate::model::{RunRow, RunState};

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

    pub async fn upsert_robot(
        &self,
        id: String,
        role: Role,
        version: String,
        lidar: String,
        now: f64,
    ) -> Result<(), StoreError> {
        let r = match &self.backend {
            Backend::Sqlite(h) => {
                h.write(move |db| db.upsert_robot(&id, role, &version, &lidar, now))
                    .await
            }
            Backend::Postgres(pg) => pg.upsert_robot(&id, role, &version, &lidar, now).await,
        };
        self.note_write(&r);
        r
    }

    /// Notes a robot's clock offset without waiting: it joins the records' next commit (a
    /// thousand agents refine theirs many times a second). With the queue full it is
    /// skipped: a better estimate follows.
    pub fn note_clock_offset(&self, id: String, offset_s: f64) {
        match &self.backend {
            Backend::Sqlite(h) => h.note_clock_offset(id, offset_s),
            Backend::Postgres(pg) => pg.note_clock_offset(id, offset_s),
        }
    }

    /// (id, role, clock offset) of every robot that ever registered.
    pub async fn robots(&self) -> Result<Vec<RobotRow>, StoreError> {
        match &self.backend {
            Backend::Sqlite(h) => h.read(|db| db.robots()).await,
            Backend::Postgres(pg) => pg.robots().await,
        }
    }

    pub async fn insert_run(&self, run: RunRow) -> Result<(), StoreError> {
        let r = match &self.backend {
            Backend::Sqlite(h) => h.write(move |db| db.insert_run(&run)).await,
            Backend::Postgres(pg) => pg.insert_run(&run).await,
        };
        self.note_write(&r);
        r
    }

    pub async fn set_run_state(
        &self,
        id: String,
        state: RunState,
        now: f64,
    ) -> Result<(), StoreError> {
        let r = match &self.backend {
            Backend::Sqlite(h) => h.write(move |db| db.set_run_state(&id, state, now)).await,
            Backend::Postgres(pg) => pg.set_run_state(&id, state, now).await,
        };
        self.note_write(&r);
        r
    }

    /// Marks run `id` running with `robots` held for it, unless another run holds one of
    /// them: then nothing changes and the answer names that robot and run. The store decides,
    /// so replicas sharing it cannot start two runs with one robot. A run that is over gives
    /// its robots back ([`Store::set_run_state`]).
    pub async fn start_run(
        &self,
        id: String,
        robots: Vec<String>,
        now: f64,
    ) -> Result<Option<Held>, StoreError> {
        let r = match &self.backend {
            Backend::Sqlite(h) => h.write(move |db| db.start_run(&id, &robots, now)).await,
            Backend::Postgres(pg) => pg.start_run(&id, &robots, now).await,
        };
        self.note_write(&r);
        r
    }

    /// Gives back the robots run `id` held (a start that could not go on).
    pub async fn release_robots(&self, id: String) -> Result<(), StoreError> {
        let r = match &self.backend {
            Backend::Sqlite(h) => h.write(move |db| db.release_robots(&id)).await,
            Backend::Postgres(pg) => pg.release_robots(&id).await,
        };
        self.note_write(&r);
        r
    }

    /// Every named token, by name.
    pub async fn tokens(&self) -> Result<Vec<TokenRow>, StoreError> {
        match &self.backend {
            Backend::Sqlite(h) => h.read(|db| db.tokens()).await,
            Backend::Postgres(pg) => pg.tokens().await,
        }
    }

    /// Adds a named token, or replaces the one of that name.
    pub async fn put_token(&self, token: TokenRow, now: f64) -> Result<(), StoreError> {
        let r = match &self.backend {
            Backend::Sqlite(h) => h.write(move |db| db.put_token(&token, now)).await,
            Backend::Postgres(pg) => pg.put_token(&token, now).await,
        };
        self.note_write(&r);
        r
    }

    /// Removes the token named `name`; false if there was none.
    pub async fn remove_token(&self, name: String) -> Result<bool, StoreError> {
        let r = match &self.backend {
            Backend::Sqlite(h) => h.write(move |db| db.remove_token(&name)).await,
            Backend::Postgres(pg) => pg.remove_token(&name).await,
        };
        self.note_write(&r);
        r
    }

    /// A browser session (by its id's digest) for the token named `name`, until
    /// `expires_at`; sessions already over are removed, and that name's oldest beyond the
    /// newest `keep` (their digests are the answer).
    pub async fn add_session(
        &self,
        id_sha256: String,
        name: String,
        expires_at: f64,
        now: f64,
        keep: usize,
    ) -> Result<Vec<String>, StoreError> {
        let r = match &self.backend {
            Backend::Sqlite(h) => {
                h.write(move |db| db.add_session(&id_sha256, &name, expires_at, now, keep))
                    .await
            }
            Backend::Postgres(pg) => {
                pg.add_session(&id_sha256, &name, expires_at, now, keep)
                    .await
            }
        };
        self.note_write(&r);
        r
    }

    /// Every session that has not ended by `now`, by token name.
    pub async fn sessions(&self, now: f64) -> Result<Vec<SessionRow>, StoreError> {
        match &self.backend {
            Backend::Sqlite(h) => h.read(move |db| db.sessions(now)).await,
            Backend::Postgres(pg) => pg.sessions(now).await,
        }
    }

    /// The token name and end of a session that has not ended by `now`.
    pub async fn session(
        &self,
        id_sha256: String,
        now: f64,
    ) -> Result<Option<(String, f64)>, StoreError> {
        match &self.backend {
            Backend::Sqlite(h) => h.read(move |db| db.session(&id_sha256, now)).await,
            Backend::Postgres(pg) => pg.session(&id_sha256, now).await,
        }
    }

    pub async fn remove_session(&self, id_sha256: String) -> Result<(), StoreError> {
        let r = match &self.backend {
            Backend::Sqlite(h) => h.write(move |db| db.remove_session(&id_sha256)).await,
            Backend::Postgres(pg) => pg.remove_session(&id_sha256).await,
        };
        self.note_write(&r);
        r
    }

    pub async fn runs(&self) -> Result<Vec<RunRow>, StoreError> {
        match &self.backend {
            Backend::Sqlite(h) => h.read(|db| db.runs()).await,
            Backend::Postgres(pg) => pg.runs().await,
        }
    }

    pub async fn run(&self, id: String) -> Result<Option<RunRow>, StoreError> {
        match &self.backend {
            Backend::Sqlite(h) => h.read(move |db| db.run(&id)).await,
            Backend::Postgres(pg) => pg.run(&id).await,
        }
    }

    /// Adds the next parameter version of a run; returns its number.
    pub async fn add_params(
        &self,
        run: String,
        robot: Option<String>,
        params: FollowerParams,
        now: f64,
    ) -> Result<u32, StoreError> {
        let r = match &self.backend {
            Backend::Sqlite(h) => {
                h.write(move |db| db.add_params(&run, robot.as_deref(), &params, now))
                    .await
            }
            Backend::Postgres(pg) => pg.add_params(&run, robot.as_deref(), &params, now).await,
        };
        self.note_write(&r);
        r
    }

    pub async fn params_history(&self, run: String) -> Result<Vec<ParamVersion>, StoreError> {
        match &self.backend {
            Backend::Sqlite(h) => h.read(move |db| db.params_history(&run)).await,
            Backend::Postgres(pg) => pg.params_history(&run).await,
        }
    }

    pub async fn ack_params(
        &self,
        run: String,
        version: u32,
        robot: String,
        now: f64,
    ) -> Result<(), StoreError> {
        let r = match &self.backend {
            Backend::Sqlite(h) => {
                h.write(move |db| db.ack_params(&run, version, &robot, now))
                    .await
            }
            Backend::Postgres(pg) => pg.ack_params(&run, version, &robot, now).await,
        };
        self.note_write(&r);
        r
    }

    /// (version, robot) pairs acknowledged in a run.
    pub async fn param_acks(&self, run: String) -> Result<Vec<(u32, String)>, StoreError> {
        match &self.backend {
            Backend::Sqlite(h) => h.read(move |db| db.param_acks(&run)).await,
            Backend::Postgres(pg) => pg.param_acks(&run).await,
        }
    }

    /// Adds an event. PostgreSQL away (unreachable, restarting, full): the event is held by
    /// the writer and stored, with its time, after its first commit of records once the
    /// database is back (or within a second when none come), and this answers Ok; the store
    /// still counts as away.
    pub async fn add_event(&self, event: EventRow) -> Result<(), StoreError> {
        let r = match &self.backend {
            Backend::Sqlite(h) => h.write(move |db| db.add_event(&event)).await,
            Backend::Postgres(pg) => {
                let r = pg.add_event(&event).await;
                self.note_write(&r);
                return match r {
                    Err(e) if unwritable(&e).is_some() && pg.hold_event(event) => Ok(()),
                    other => other,
                };
            }
        };
        self.note_write(&r);
        r
    }

    /// A run's events in order; with None, every event of the hall and of every run.
    pub async fn events(&self, run: Option<String>) -> Result<Vec<EventRow>, StoreError> {
        match &self.backend {
            Backend::Sqlite(h) => h.read(move |db| db.events(run.as_deref())).await,
            Backend::Postgres(pg) => pg.events(run.as_deref()).await,
        }
    }

    /// A value kept under `key` (JSON), e.g. the e-stop latch.
    pub async fn meta(&self, key: &'static str) -> Result<Option<String>, StoreError> {
        match &self.backend {
            Backend::Sqlite(h) => h.read(move |db| db.meta(key)).await,
            Backend::Postgres(pg) => pg.meta(key).await,
        }
    }

    /// Sets (or with None, removes) the value under `key`.
    pub async fn set_meta(
        &self,
        key: &'static str,
        value: Option<String>,
    ) -> Result<(), StoreError> {
        let r = match &self.backend {
            Backend::Sqlite(h) => h.write(move |db| db.set_meta(key, value.as_deref())).await,
            Backend::Postgres(pg) => pg.set_meta(key, value.as_deref()).await,
        };
        self.note_write(&r);
        r
    }

    /// Queues a batch of records (waiting only for room in the queue, the backpressure) and
    /// gives what resolves, once they are durable, to the highest seq of the stream stored
    /// without a gap (duplicates ignored): a caller can queue the next batch before this one
    /// is committed.
    pub async fn queue_records(
        &self,
        run: String,
        robot: String,
        stream: StreamKind,
        records: Vec<SeqRecord>,
    ) -> Result<
        impl Future<Output = Result<Option<u64>, StoreError>> + Send + Sync + 'static,
        StoreError,
    > {
        let answer = match &self.backend {
            Backend::Sqlite(h) => h.queue_records(run, robot, stream, records).await?,
            Backend::Postgres(pg) => pg.queue_records(run, robot, stream, records).await?,
        };
        let health = self.health.clone();
        Ok(async move {
            let result = answer.await.map_err(|_| StoreError::Closed)?;
            note_write(&health, &result);
            result
        })
    }

    /// Notes the last seq a robot's agent gave out in each stream of a run (a lower one than
    /// already noted changes nothing).
    pub async fn put_record_ends(
        &self,
        run: String,
        robot: String,
        ends: Vec<StreamEnd>,
    ) -> Result<(), StoreError> {
        let r = match &self.backend {
            Backend::Sqlite(h) => {
                h.write(move |db| db.put_record_ends(&run, &robot, &ends))
                    .await
            }
            Backend::Postgres(pg) => pg.put_record_ends(&run, &robot, &ends).await,
        };
        self.note_write(&r);
        r
    }

    /// Per robot and stream of a run: the last seq its agent reported (if it has) and the
    /// records stored.
    pub async fn record_tally(&self, run: String) -> Result<Vec<StreamTally>, StoreError> {
        match &self.backend {
            Backend::Sqlite(h) => h.read(move |db| db.record_tally(&run)).await,
            Backend::Postgres(pg) => pg.record_tally(&run).await,
        }
    }

    /// One page of a robot's stream, in seq order: at most `page.limit` records from seq
    /// `page.from_seq` on.
    pub async fn records_page(
        &self,
        run: String,
        robot: String,
        stream: StreamKind,
        page: Page,
    ) -> Result<RecordsPage, StoreError> {
        match &self.backend {
            Backend::Sqlite(h) => {
                h.read(move |db| db.records_page(&run, &robot, stream, page))
                    .await
            }
            Backend::Postgres(pg) => pg.records_page(&run, &robot, stream, page).await,
        }
    }

    /// Every stored record of one robot's stream, in seq order (read page by page, so a long
    /// stream does not hold the store's thread from the writers).
    pub async fn records(
        &self,
        run: String,
        robot: String,
        stream: StreamKind,
    ) -> Result<Vec<SeqRecord>, StoreError> {
        let mut out: Vec<SeqRecord> = Vec::new();
        let mut page = Some(Page::first());
        while let Some(p) = page {
            let got = self
                .records_page(run.clone(), robot.clone(), stream, p)
                .await?;
            out.extend(got.records);
            page = got.next;
        }
        Ok(out)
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
