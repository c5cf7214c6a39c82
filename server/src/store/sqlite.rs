//! The SQLite store: one file (WAL, synchronous FULL) with a thread of its own for writes and one for reads ([`Handle`] is the async handle to them), so no async task ever waits on SQLite. Writes are committed in groups: the thread takes every call queued, runs each in a savepoint of one transaction (record writes as they queue, every 100 ms, without one) and answers them all after its commit (one disk sync for the group), so a call answered Ok is on disk, and the sync cost is shared by as many calls as wait for it; reads, on their own connection, see what is committed and never end a group early.

use std::path::Path;

use convoy_proto::wire::{EventKind, RecordBody, Role, SeqRecord, StreamEnd, StreamKind};
use convoy_proto::{FollowerParams, Preset};
use rusqlite::{Connection, OptionalExtension, params};
use tokio::sync::{mpsc, oneshot};

use super::migrations;
use super::types::{
    EventRow, Held, Page, ParamVersion, RecordsAnswer, RecordsPage, RobotRow, SessionRow,
    StoreError, StreamTally, TokenRow, state_time_column,
};
use super::watermark::{StreamKey, Watermarks, upto_of};
use crate::model::{RunRow, RunState};

/// Calls waiting for the store's thread; past this, callers wait their turn (backpressure).
/// Also the most calls one commit takes. A thousand agents send ten record batches a second
/// each: a [`RECORD_WINDOW`] of them fits.
const QUEUE: usize = 16384;

/// How long record writes gather before their commit (any other call commits at once, with
/// the records gathered so far). At 10 Hz a robot's stream gets about ten records per commit,
/// so each page of the records table is written once for a page's worth of records rather
/// than once per record (with a thousand streams, a page per stream per commit is most of
/// the store's work); a record is acknowledged at most this much later (the agent's spool
/// keeps it meanwhile, and its window holds several seconds of records).
const RECORD_WINDOW: std::time::Duration = std::time::Duration::from_millis(1000);

/// A call run on the store's thread: whether it succeeded (else its savepoint is rolled
/// back), and its answer, given the group's commit outcome.
struct Done {
    /// Its failure (a copy), if it failed.
    failure: Option<StoreError>,
    reply: Reply,
}

/// A call's answer, given the outcome of its group's commit.
type Reply = Box<dyn FnOnce(Option<&StoreError>) + Send>;

/// A call as the store's thread runs it.
type Work = Box<dyn FnOnce(&mut Db) -> Done + Send>;

/// The transaction a group's writes are in.
#[derive(Default)]
struct Open {
    /// A transaction was asked for.
    began: bool,
    /// It began (else each write runs on its own).
    grouped: bool,
    /// The calls in it, answered at its commit.
    replies: Vec<Reply>,
}

/// What a call does, for how the store's thread groups it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    /// Reads only: run on the reading thread, on what is committed.
    Read,
    /// Writes, committed at once (with what is gathered).
    Write,
    /// Writes whose commit may wait up to [`RECORD_WINDOW`] for company.
    Gathered,
}

/// A call for the store's thread.
struct Job {
    run: Work,
    kind: Kind,
}

/// What the store's thread takes calls from: writes that commit at once, and record writes
/// that gather (queued without waking the thread: ten thousand batches a second would be ten
/// thousand wake-ups), with a nudge for when those are crowding their queue.
struct Queues {
    urgent: mpsc::Receiver<Job>,
    gathered: mpsc::Receiver<Job>,
    crowded: std::sync::Arc<tokio::sync::Notify>,
}

/// How often a gathering group takes in the record writes queued: their inserts are spread
/// over the window in slices rather than run in one burst at its end (at 1000 agents a
/// second's 12 000 inserts took the store's thread 150-250 ms in one go, logged beside the
/// live frames that waited meanwhile).
const RECORD_SLICE: std::time::Duration = std::time::Duration::from_millis(100);

/// Takes the calls queued, urgent ones first, until `group` holds `room`.
fn take_queued(q: &mut Queues, group: &mut Vec<Job>, room: usize) {
    while group.len() < room {
        let Ok(job) = q.urgent.try_recv().or_else(|_| q.gathered.try_recv()) else {
            break;
        };
        group.push(job);
    }
}

/// Every handle is gone and nothing is left queued.
fn finished(q: &Queues) -> bool {
    q.urgent.is_closed() && q.gathered.is_closed() && q.urgent.is_empty() && q.gathered.is_empty()
}

/// The store's thread: runs groups of calls until every handle is dropped and the queues are
/// empty. A group that begins with a record write stays open up to [`RECORD_WINDOW`] for
/// company (sleeping, not woken by each), taking in what has queued every [`RECORD_SLICE`];
/// any other call, a commit's worth of calls, or the record queue a quarter from full, ends it
/// at once. Every call of a group is answered after its commit.
async fn serve(q: &mut Queues, db: &mut Db) {
    let mut group = Vec::with_capacity(QUEUE);
    loop {
        let first = tokio::select! {
            biased;
            job = q.urgent.recv() => job,
            job = q.gathered.recv() => job,
        };
        let gathering = first.as_ref().is_some_and(|j| j.kind == Kind::Gathered);
        group.extend(first);
        let mut open = Open::default();
        take_queued(q, &mut group, QUEUE);
        db.run_jobs(&mut open, group.drain(..));
        if gathering {
            let deadline = tokio::time::Instant::now() + RECORD_WINDOW;
            loop {
                let slice = (tokio::time::Instant::now() + RECORD_SLICE).min(deadline);
                let ended = tokio::select! {
                    job = q.urgent.recv() => {
                        group.extend(job);
                        true
                    }
                    () = q.crowded.notified() => true,
                    () = tokio::time::sleep_until(slice) => slice >= deadline,
                };
                let room = QUEUE.saturating_sub(open.replies.len()).max(1);
                take_queued(q, &mut group, room);
                db.run_jobs(&mut open, group.drain(..));
                if ended || open.replies.len() >= QUEUE || finished(q) {
                    break;
                }
            }
        }
        db.commit(&mut open);
        if finished(q) {
            return;
        }
    }
}

/// The handle to the store's thread. Cloning it is cheap; the thread ends when the last
/// handle is dropped, after the calls already queued.
#[derive(Debug, Clone)]
pub(super) struct Handle {
    jobs: mpsc::Sender<Job>,
    /// Record writes (and clock offsets): they wait for the group's window.
    gathered: mpsc::Sender<Job>,
    /// Told when `gathered` is a quarter from full: the group commits without waiting.
    crowded: std::sync::Arc<tokio::sync::Notify>,
    /// Reads, for the reading thread: they never end a group of writes early (a thousand
    /// agents' records wait [`RECORD_WINDOW`] for company; a read every half second would
    /// halve their groups) and never wait for its commit.
    reads: mpsc::Sender<Work>,
}

impl Handle {
    /// Opens (or creates) the database and starts its thread.
    pub(super) fn open(path: &Path) -> Result<Self, StoreError> {
        let mut db = Db::open(path)?;
        let (jobs, urgent) = mpsc::channel::<Job>(QUEUE);
        let (gathered, gathered_rx) = mpsc::channel::<Job>(QUEUE);
        let crowded = std::sync::Arc::new(tokio::sync::Notify::new());
        let mut queues = Queues {
            urgent,
            gathered: gathered_rx,
            crowded: crowded.clone(),
        };
        std::thread::Builder::new()
            .name("convoy-store".into())
            .spawn(move || {
                // The thread's own clock, for the window; no other task runs here.
                let Ok(rt) = tokio::runtime::Builder::new_current_thread()
                    .enable_time()
                    .build()
                else {
                    tracing::error!("the store's thread cannot start its timer");
                    return;
                };
                rt.block_on(serve(&mut queues, &mut db));
            })
            .map_err(StoreError::Thread)?;
        let mut reader = Db::open_reader(path)?;
        let (reads, mut read_rx) = mpsc::channel::<Work>(QUEUE);
        std::thread::Builder::new()
            .name("convoy-store-read".into())
            .spawn(move || {
                while let Some(work) = read_rx.blocking_recv() {
                    let done = work(&mut reader);
                    (done.reply)(None);
                }
            })
            .map_err(StoreError::Thread)?;
        Ok(Self {
            jobs,
            gathered,
            crowded,
            reads,
        })
    }

    /// Runs `f`, a write, on the store's thread and waits until it is committed.
    pub(super) async fn write<R: Send + 'static>(
        &self,
        f: impl FnOnce(&mut Db) -> Result<R, StoreError> + Send + 'static,
    ) -> Result<R, StoreError> {
        let answer = self.enqueue(f, Kind::Write).await?;
        answer.await.map_err(|_| StoreError::Closed)?
    }

    /// Runs `f`, which only reads, on the reading thread (its own connection: it sees what is
    /// committed) and waits for its result.
    pub(super) async fn read<R: Send + 'static>(
        &self,
        f: impl FnOnce(&mut Db) -> Result<R, StoreError> + Send + 'static,
    ) -> Result<R, StoreError> {
        let answer = self.enqueue(f, Kind::Read).await?;
        answer.await.map_err(|_| StoreError::Closed)?
    }

    /// Queues `f` (waiting only for room in the queue); its result comes on the receiver.
    async fn enqueue<R: Send + 'static>(
        &self,
        f: impl FnOnce(&mut Db) -> Result<R, StoreError> + Send + 'static,
        kind: Kind,
    ) -> Result<oneshot::Receiver<Result<R, StoreError>>, StoreError> {
        let (tx, rx) = oneshot::channel();
        let run: Work = Box::new(move |db| {
            let result = f(db);
            Done {
                failure: result.as_ref().err().map(StoreError::again),
                reply: Box::new(move |commit| {
                    let _ = tx.send(match (commit, result) {
                        (Some(e), Ok(_)) => Err(e.again()),
                        (_, r) => r,
                    });
                }),
            }
        });
        let sent = match kind {
            Kind::Read => self.reads.send(run).await.is_ok(),
            Kind::Write => self.jobs.send(Job { run, kind }).await.is_ok(),
            Kind::Gathered => {
                let sent = self.gathered.send(Job { run, kind }).await.is_ok();
                if self.gathered.capacity() < QUEUE / 4 {
                    self.crowded.notify_one();
                }
                sent
            }
        };
        if !sent {
            return Err(StoreError::Closed);
        }
        Ok(rx)
    }

    /// See `Store::note_clock_offset`.
    pub(super) fn note_clock_offset(&self, id: String, offset_s: f64) {
        let run: Work = Box::new(move |db| {
            let result = db.set_clock_offset(&id, offset_s);
            Done {
                failure: result.err(),
                reply: Box::new(|_| {}),
            }
        });
        let job = Job {
            run,
            kind: Kind::Gathered,
        };
        if self.gathered.try_send(job).is_err() {
            tracing::debug!("the store's queue is full; a clock offset skipped");
        }
    }

    /// See `Store::queue_records`.
    pub(super) async fn queue_records(
        &self,
        run: String,
        robot: String,
        stream: StreamKind,
        records: Vec<SeqRecord>,
    ) -> Result<RecordsAnswer, StoreError> {
        self.enqueue(
            move |db| db.insert_records(&run, &robot, stream, &records),
            Kind::Gathered,
        )
        .await
    }
}

/// The database itself, owned by the store's thread.
#[derive(Debug)]
pub(super) struct Db {
    conn: Connection,
    /// What each stream has stored, so a batch that continues it is acknowledged without
    /// counting the table.
    watermarks: Watermarks,
}

/// How the connection is set up (not part of the schema, so not a migration).
const PRAGMAS: &str = "
PRAGMA journal_mode = WAL;
PRAGMA synchronous = FULL;
PRAGMA cache_size = -32768;
PRAGMA wal_autocheckpoint = 8192;
";

/// Applies the migrations not yet applied, each in its own transaction. A database made
/// before migrations were numbered has the tables of migration 1 (which creates them only if
/// absent) and may lack a column added later: that is added after.
fn migrate(conn: &mut Connection) -> Result<(), StoreError> {
    conn.execute_batch(migrations::HISTORY_TABLE)?;
    let applied: Option<i64> =
        conn.query_row("SELECT MAX(version) FROM schema_migrations", [], |r| {
            r.get(0)
        })?;
    for m in migrations::pending(applied)? {
        let tx = conn.transaction()?;
        tx.execute_batch(m.sqlite)?;
        tx.execute(
            "INSERT INTO schema_migrations (version, name, applied_at) VALUES (?1, ?2, ?3)",
            params![m.version, m.name, convoy_proto::clock::unix_now_s()],
        )?;
        tx.commit()?;
        tracing::info!(
            version = m.version,
            name = m.name,
            "store: migration applied"
        );
    }
    let has_by: bool = conn
        .prepare("SELECT 1 FROM pragma_table_info('events') WHERE name = 'by_name'")?
        .exists([])?;
    if !has_by {
        conn.execute_batch("ALTER TABLE events ADD COLUMN by_name TEXT")?;
    }
    Ok(())
}

impl Db {
    /// One statement without parameters, prepared once (a thousand agents' batches make tens
    /// of thousands of savepoints a second).
    fn exec_cached(&self, sql: &str) -> Result<(), StoreError> {
        self.conn.prepare_cached(sql)?.execute([])?;
        Ok(())
    }

    /// Runs writes in the group's transaction (begun by the first), each but the record
    /// writes in a savepoint (a failing call undoes only its own writes), to be answered at
    /// [`Self::commit`]. If a transaction cannot begin, each write runs on its own and is
    /// answered at once.
    fn run_jobs(&mut self, open: &mut Open, jobs: impl Iterator<Item = Job>) {
        for job in jobs {
            if !open.began {
                open.began = true;
                open.grouped = self.conn.execute_batch("BEGIN IMMEDIATE").is_ok();
            }
            // Record writes go without a savepoint of their own (a savepoint per batch made
            // SQLite copy each page it touched again, ten thousand times a commit): one that
            // fails part way keeps the records it stored, and its agent's resend skips them.
            let own = job.kind != Kind::Gathered || !open.grouped;
            if own {
                let _ = self.exec_cached("SAVEPOINT call");
            }
            let done = (job.run)(self);
            let ended = match (own, &done.failure) {
                (false, _) => Ok(()),
                (true, None) => self.exec_cached("RELEASE call"),
                (true, Some(_)) => self
                    .exec_cached("ROLLBACK TO call")
                    .and_then(|()| self.exec_cached("RELEASE call")),
            };
            if !open.grouped {
                // Outside a transaction the savepoint was the call's own transaction.
                self.forget_if_failed(ended.as_ref().err());
                (done.reply)(ended.as_ref().err());
                continue;
            }
            open.replies.push(done.reply);
            if self.conn.is_autocommit() {
                // SQLite rolled the whole transaction back (a full disk, an I/O error): the
                // calls before lost their writes too, and are told so; a new group begins.
                let lost = done
                    .failure
                    .unwrap_or_else(|| StoreError::Commit("transaction rolled back".into()));
                self.forget_if_failed(Some(&lost));
                for reply in open.replies.drain(..) {
                    reply(Some(&lost));
                }
                open.began = false;
            }
        }
    }

    /// Commits the open transaction, if any, and answers its calls.
    fn commit(&mut self, open: &mut Open) {
        let was = std::mem::take(open);
        if !was.grouped || self.conn.is_autocommit() {
            return;
        }
        let committed = self.conn.execute_batch("COMMIT").map_err(StoreError::from);
        if committed.is_err() {
            let _ = self.conn.execute_batch("ROLLBACK");
        }
        self.forget_if_failed(committed.as_ref().err());
        for reply in was.replies {
            reply(committed.as_ref().err());
        }
    }

    /// After a failed commit, what is known of stored streams may be wrong: worked out from
    /// the table again.
    fn forget_if_failed(&mut self, failed: Option<&StoreError>) {
        if failed.is_some() {
            self.watermarks.clear();
        }
    }

    /// A second connection, for reads only (after [`Db::open`] has migrated the file).
    fn open_reader(path: &Path) -> Result<Self, StoreError> {
        let conn = Connection::open(path)?;
        conn.execute_batch("PRAGMA query_only = 1; PRAGMA cache_size = -16384;")?;
        conn.set_prepared_statement_cache_capacity(64);
        Ok(Self {
            conn,
            watermarks: Watermarks::default(),
        })
    }

    fn open(path: &Path) -> Result<Self, StoreError> {
        let mut conn = Connection::open(path)?;
        conn.execute_batch(PRAGMAS)?;
        conn.set_prepared_statement_cache_capacity(64);
        migrate(&mut conn)?;
        Ok(Self {
            conn,
            watermarks: Watermarks::default(),
        })
    }

    pub(super) fn upsert_robot(
        &self,
        id: &str,
        role: Role,
        version: &str,
        lidar: &str,
        now: f64,
    ) -> Result<(), StoreError> {
        self.conn.execute(
            "INSERT INTO robots (id, role, version, lidar, last_seen) VALUES (?1, ?2, ?3, ?4, ?5)
             ON CONFLICT(id) DO UPDATE SET role = ?2, version = ?3, lidar = ?4, last_seen = ?5",
            params![id, role.as_str(), version, lidar, now],
        )?;
        Ok(())
    }

    /// A write that changes nothing visible (see `Store::probe`).
    pub(super) fn probe(&self, now: f64) -> Result<(), StoreError> {
        self.conn.execute(
            "INSERT INTO meta (key, value) VALUES ('probe', ?1)
             ON CONFLICT(key) DO UPDATE SET value = ?1",
            params![now],
        )?;
        Ok(())
    }

    pub(super) fn set_clock_offset(&self, id: &str, offset_s: f64) -> Result<(), StoreError> {
        self.conn.execute(
            "UPDATE robots SET clock_offset_s = ?2 WHERE id = ?1",
            params![id, offset_s],
        )?;
        Ok(())
    }

    /// (id, role, clock offset) of every robot ever registered.
    pub(super) fn robots(&self) -> Result<Vec<RobotRow>, StoreError> {
        let c = &self.conn;
        let mut st = c.prepare("SELECT id, role, clock_offset_s FROM robots ORDER BY id")?;
        let rows = st.query_map([], |r| {
            Ok(RobotRow {
                id: r.get(0)?,
                role: r
                    .get::<_, Option<String>>(1)?
                    .as_deref()
                    .and_then(Role::from_name),
                clock_offset_s: r.get(2)?,
            })
        })?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    pub(super) fn insert_run(&self, run: &RunRow) -> Result<(), StoreError> {
        self.conn.execute(
            "INSERT INTO runs (id, state, order_json, route, preset, created_at) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
            params![run.id, run.state.as_str(), serde_json::to_string(&run.order).unwrap_or_default(), run.route, run.preset.name(), run.created_at],
        )?;
        Ok(())
    }

    pub(super) fn set_run_state(
        &self,
        id: &str,
        state: RunState,
        now: f64,
    ) -> Result<(), StoreError> {
        let column = state_time_column(state);
        self.conn.execute(
            &format!("UPDATE runs SET state = ?2, {column} = ?3 WHERE id = ?1"),
            params![id, state.as_str(), now],
        )?;
        if state.is_over() {
            self.release_robots(id)?;
        }
        Ok(())
    }

    /// As `Store::start_run` says; the store's one thread makes the look and the taking
    /// one step.
    pub(super) fn start_run(
        &self,
        id: &str,
        robots: &[String],
        now: f64,
    ) -> Result<Option<Held>, StoreError> {
        let mut holder = self
            .conn
            .prepare_cached("SELECT run_id FROM robot_holds WHERE robot = ?1 AND run_id <> ?2")?;
        for robot in robots {
            if let Some(run) = holder
                .query_row(params![robot, id], |r| r.get(0))
                .optional()?
            {
                return Ok(Some(Held {
                    robot: robot.clone(),
                    run,
                }));
            }
        }
        let mut take = self
            .conn
            .prepare_cached("INSERT OR REPLACE INTO robot_holds (robot, run_id) VALUES (?1, ?2)")?;
        for robot in robots {
            take.execute(params![robot, id])?;
        }
        self.set_run_state(id, RunState::Running, now)?;
        Ok(None)
    }

    pub(super) fn tokens(&self) -> Result<Vec<TokenRow>, StoreError> {
        let mut st = self
            .conn
            .prepare_cached("SELECT name, scope, token_sha256 FROM tokens ORDER BY name")?;
        let rows = st.query_map([], |r| {
            Ok(TokenRow {
                name: r.get(0)?,
                scope: r.get(1)?,
                token_sha256: r.get(2)?,
            })
        })?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    pub(super) fn put_token(&self, t: &TokenRow, now: f64) -> Result<(), StoreError> {
        self.conn.execute(
            "INSERT INTO tokens (name, scope, token_sha256, created_at) VALUES (?1, ?2, ?3, ?4)
             ON CONFLICT (name) DO UPDATE SET scope = excluded.scope,
                 token_sha256 = excluded.token_sha256, created_at = excluded.created_at",
            params![t.name, t.scope, t.token_sha256, now],
        )?;
        Ok(())
    }

    pub(super) fn remove_token(&self, name: &str) -> Result<bool, StoreError> {
        Ok(self
            .conn
            .execute("DELETE FROM tokens WHERE name = ?1", params![name])?
            > 0)
    }

    pub(super) fn add_session(
        &self,
        id_sha256: &str,
        name: &str,
        expires_at: f64,
        now: f64,
        keep: usize,
    ) -> Result<Vec<String>, StoreError> {
        self.conn
            .execute("DELETE FROM sessions WHERE expires_at <= ?1", params![now])?;
        self.conn.execute(
            "INSERT OR REPLACE INTO sessions (id_sha256, name, expires_at) VALUES (?1, ?2, ?3)",
            params![id_sha256, name, expires_at],
        )?;
        let evicted: Vec<String> = self
            .conn
            .prepare_cached(
                "SELECT id_sha256 FROM sessions WHERE name = ?1
                 ORDER BY expires_at DESC, id_sha256 LIMIT -1 OFFSET ?2",
            )?
            .query_map(params![name, keep as i64], |r| r.get(0))?
            .collect::<Result<_, _>>()?;
        for d in &evicted {
            self.conn
                .execute("DELETE FROM sessions WHERE id_sha256 = ?1", params![d])?;
        }
        Ok(evicted)
    }

    pub(super) fn sessions(&self, now: f64) -> Result<Vec<SessionRow>, StoreError> {
        let mut st = self.conn.prepare_cached(
            "SELECT id_sha256, name, expires_at FROM sessions WHERE expires_at > ?1
             ORDER BY name, expires_at",
        )?;
        let rows = st.query_map(params![now], |r| {
            Ok(SessionRow {
                id_sha256: r.get(0)?,
                name: r.get(1)?,
                expires_at: r.get(2)?,
            })
        })?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    pub(super) fn session(
        &self,
        id_sha256: &str,
        now: f64,
    ) -> Result<Option<(String, f64)>, StoreError> {
        Ok(self
            .conn
            .prepare_cached(
                "SELECT name, expires_at FROM sessions WHERE id_sha256 = ?1 AND expires_at > ?2",
            )?
            .query_row(params![id_sha256, now], |r| Ok((r.get(0)?, r.get(1)?)))
            .optional()?)
    }

    pub(super) fn remove_session(&self, id_sha256: &str) -> Result<(), StoreError> {
        self.conn.execute(
            "DELETE FROM sessions WHERE id_sha256 = ?1",
            params![id_sha256],
        )?;
        Ok(())
    }

    /// Gives back the robots run `id` held.
    pub(super) fn release_robots(&self, id: &str) -> Result<(), StoreError> {
        self.conn
            .prepare_cached("DELETE FROM robot_holds WHERE run_id = ?1")?
            .execute(params![id])?;
        Ok(())
    }

    fn run_from_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<RunRow> {
        let order: String = r.get(2)?;
        Ok(RunRow {
            id: r.get(0)?,
            state: named(r, 1, RunState::from_name)?,
            order: serde_json::from_str(&order).unwrap_or_default(),
            route: r.get(3)?,
            preset: named(r, 4, |n| Preset::from_name(n).ok())?,
            created_at: r.get(5)?,
            started_at: r.get(6)?,
            finished_at: r.get(7)?,
        })
    }

    pub(super) fn runs(&self) -> Result<Vec<RunRow>, StoreError> {
        let c = &self.conn;
        let mut st = c.prepare("SELECT id, state, order_json, route, preset, created_at, started_at, finished_at FROM runs ORDER BY created_at DESC")?;
        let rows = st.query_map([], Self::run_from_row)?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    pub(super) fn run(&self, id: &str) -> Result<Option<RunRow>, StoreError> {
        let c = &self.conn;
        Ok(c.query_row(
            "SELECT id, state, order_json, route, preset, created_at, started_at, finished_at FROM runs WHERE id = ?1",
            params![id],
            Self::run_from_row,
        )
        .optional()?)
    }

    /// Adds the next parameter version of a run; returns its number.
    pub(super) fn add_params(
        &mut self,
        run: &str,
        robot: Option<&str>,
        params: &FollowerParams,
        now: f64,
    ) -> Result<u32, StoreError> {
        let tx = &self.conn;
        let next: u32 = tx.query_row(
            "SELECT COALESCE(MAX(version), 0) + 1 FROM param_versions WHERE run_id = ?1",
            params![run],
            |r| r.get(0),
        )?;
        tx.execute(
            "INSERT INTO param_versions (run_id, version, robot, params, created_at) VALUES (?1, ?2, ?3, ?4, ?5)",
            params![run, next, robot, serde_json::to_string(params).unwrap_or_default(), now],
        )?;
        Ok(next)
    }

    pub(super) fn params_history(&self, run: &str) -> Result<Vec<ParamVersion>, StoreError> {
        let c = &self.conn;
        let mut st = c.prepare("SELECT version, robot, params, created_at FROM param_versions WHERE run_id = ?1 ORDER BY version")?;
        let rows = st.query_map(params![run], |r| {
            let p: String = r.get(2)?;
            Ok(ParamVersion {
                version: r.get(0)?,
                robot: r.get(1)?,
                params: serde_json::from_str(&p).map_err(|e| {
                    rusqlite::Error::FromSqlConversionFailure(
                        2,
                        rusqlite::types::Type::Text,
                        e.into(),
                    )
                })?,
                created_at: r.get(3)?,
            })
        })?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    pub(super) fn ack_params(
        &self,
        run: &str,
        version: u32,
        robot: &str,
        now: f64,
    ) -> Result<(), StoreError> {
        self.conn.execute(
            "INSERT OR IGNORE INTO param_acks (run_id, version, robot, acked_at) VALUES (?1, ?2, ?3, ?4)",
            params![run, version, robot, now],
        )?;
        Ok(())
    }

    /// (version, robot) pairs acknowledged in a run.
    pub(super) fn param_acks(&self, run: &str) -> Result<Vec<(u32, String)>, StoreError> {
        let c = &self.conn;
        let mut st = c.prepare("SELECT version, robot FROM param_acks WHERE run_id = ?1")?;
        let rows = st.query_map(params![run], |r| Ok((r.get(0)?, r.get(1)?)))?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    pub(super) fn add_event(&self, e: &EventRow) -> Result<(), StoreError> {
        self.conn.execute(
            "INSERT INTO events (run_id, robot, t, kind, detail, by_name) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
            params![e.run, e.robot, e.t, e.kind.as_str(), e.detail, e.by],
        )?;
        Ok(())
    }

    /// Events of a run (or, with None, all of them), in order.
    pub(super) fn events(&self, run: Option<&str>) -> Result<Vec<EventRow>, StoreError> {
        let c = &self.conn;
        let mut st = c.prepare(
            "SELECT t, run_id, robot, kind, detail, by_name FROM events WHERE ?1 IS NULL OR run_id = ?1 ORDER BY id",
        )?;
        let rows = st.query_map(params![run], |r| {
            Ok(EventRow {
                t: r.get(0)?,
                run: r.get(1)?,
                robot: r.get(2)?,
                kind: EventKind::from_name(&r.get::<_, String>(3)?),
                detail: r.get(4)?,
                by: r.get(5)?,
            })
        })?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    pub(super) fn meta(&self, key: &str) -> Result<Option<String>, StoreError> {
        Ok(self
            .conn
            .query_row("SELECT value FROM meta WHERE key = ?1", params![key], |r| {
                r.get(0)
            })
            .optional()?)
    }

    pub(super) fn set_meta(&self, key: &str, value: Option<&str>) -> Result<(), StoreError> {
        match value {
            Some(v) => self.conn.execute(
                "INSERT INTO meta (key, value) VALUES (?1, ?2) ON CONFLICT(key) DO UPDATE SET value = ?2",
                params![key, v],
            )?,
            None => self
                .conn
                .execute("DELETE FROM meta WHERE key = ?1", params![key])?,
        };
        Ok(())
    }

    /// Stores a batch (duplicates ignored) and returns the highest seq up to which the stream is
    /// stored without a gap, if any.
    pub(super) fn insert_records(
        &mut self,
        run: &str,
        robot: &str,
        stream: StreamKind,
        records: &[SeqRecord],
    ) -> Result<Option<u64>, StoreError> {
        let tx = &self.conn;
        {
            let mut st = tx.prepare_cached(
                "INSERT OR IGNORE INTO records (run_id, robot, stream, seq, param_version, body) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
            )?;
            let mut ev = tx.prepare_cached(
                "INSERT INTO events (run_id, robot, t, kind, detail) VALUES (?1, ?2, ?3, ?4, ?5)",
            )?;
            for r in records {
                let body = serde_json::to_string(&r.body).unwrap_or_default();
                let inserted = st.execute(params![
                    run,
                    robot,
                    stream.as_str(),
                    r.seq as i64,
                    r.param_version,
                    body
                ])?;
                // An agent's event enters the run's events once, however often it is resent.
                if let (1, RecordBody::Event { event }) = (inserted, &r.body) {
                    ev.execute(params![
                        run,
                        robot,
                        event.time_s,
                        event.kind.as_str(),
                        event.detail
                    ])?;
                }
            }
        }
        let key: StreamKey = (run.to_string(), robot.to_string(), stream);
        let upto = match self.watermarks.extended(&key, records) {
            Some(upto) => upto,
            None => contiguous_upto(tx, run, robot, stream)?,
        };
        self.watermarks.note(key, upto, records);
        Ok(upto)
    }

    pub(super) fn put_record_ends(
        &self,
        run: &str,
        robot: &str,
        ends: &[StreamEnd],
    ) -> Result<(), StoreError> {
        let mut st = self.conn.prepare_cached(
            "INSERT INTO record_ends (run_id, robot, stream, produced) VALUES (?1, ?2, ?3, ?4)
             ON CONFLICT (run_id, robot, stream) DO UPDATE SET produced = MAX(produced, excluded.produced)",
        )?;
        for e in ends {
            st.execute(params![run, robot, e.stream.as_str(), e.produced() as i64])?;
        }
        Ok(())
    }

    pub(super) fn record_tally(&self, run: &str) -> Result<Vec<StreamTally>, StoreError> {
        let c = &self.conn;
        let rows = |sql: &str| -> Result<Vec<(String, StreamKind, u64)>, StoreError> {
            let mut st = c.prepare(sql)?;
            let rows = st.query_map(params![run], |r| {
                Ok((
                    r.get::<_, String>(0)?,
                    named(r, 1, StreamKind::from_name)?,
                    r.get::<_, i64>(2)? as u64,
                ))
            })?;
            Ok(rows.collect::<Result<_, _>>()?)
        };
        let ends = rows("SELECT robot, stream, produced FROM record_ends WHERE run_id = ?1")?;
        let counts = rows(
            "SELECT robot, stream, COUNT(*) FROM records WHERE run_id = ?1 GROUP BY robot, stream",
        )?;
        Ok(super::types::tally(ends, counts))
    }

    /// Every stored record of one robot's stream, in seq order.
    pub(super) fn records_page(
        &self,
        run: &str,
        robot: &str,
        stream: StreamKind,
        page: Page,
    ) -> Result<RecordsPage, StoreError> {
        let c = &self.conn;
        let mut st = c.prepare_cached(
            "SELECT seq, param_version, body FROM records
             WHERE run_id = ?1 AND robot = ?2 AND stream = ?3 AND seq >= ?4 ORDER BY seq LIMIT ?5",
        )?;
        let rows = st
            .query_map(
                params![
                    run,
                    robot,
                    stream.as_str(),
                    page.first_seq_i64(),
                    page.limit
                ],
                |r| {
                    Ok((
                        r.get::<_, i64>(0)?,
                        r.get::<_, u32>(1)?,
                        r.get::<_, String>(2)?,
                    ))
                },
            )?
            .collect::<Result<Vec<_>, _>>()?;
        Ok(RecordsPage::of_rows(page, rows))
    }
}

/// A text column read as one of our enums.
fn named<T>(
    r: &rusqlite::Row<'_>,
    idx: usize,
    parse: fn(&str) -> Option<T>,
) -> rusqlite::Result<T> {
    let text: String = r.get(idx)?;
    parse(&text).ok_or_else(|| {
        rusqlite::Error::FromSqlConversionFailure(
            idx,
            rusqlite::types::Type::Text,
            format!("unknown value {text:?}").into(),
        )
    })
}

fn contiguous_upto(
    c: &Connection,
    run: &str,
    robot: &str,
    stream: StreamKind,
) -> Result<Option<u64>, StoreError> {
    let (count, max): (i64, Option<i64>) = c.query_row(
        "SELECT COUNT(*), MAX(seq) FROM records WHERE run_id = ?1 AND robot = ?2 AND stream = ?3",
        params![run, robot, stream.as_str()],
        |r| Ok((r.get(0)?, r.get(1)?)),
    )?;
    // Seqs start at 0: with no gap the count is max + 1; otherwise walk to the first gap.
    match max {
        None => Ok(None),
        Some(m) if m + 1 == count => Ok(Some(m as u64)),
        Some(_) => {
            let mut st = c.prepare("SELECT seq FROM records WHERE run_id = ?1 AND robot = ?2 AND stream = ?3 ORDER BY seq")?;
            let seqs = st
                .query_map(params![run, robot, stream.as_str()], |r| r.get::<_, i64>(0))?
                .collect::<Result<Vec<_>, _>>()?;
            Ok(upto_of(seqs.into_iter().map(|s| s as u64)))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use convoy_proto::wire::EventRecord;

    #[test]
    fn a_resent_event_enters_the_runs_events_once() {
        let dir = std::env::temp_dir().join(format!("convoy-store-events-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
        let mut db = Db::open(&dir.join("convoy.sqlite")).unwrap_or_else(|e| panic!("{e}"));
        let rec = |seq| SeqRecord {
            seq,
            param_version: 1,
            body: RecordBody::Event {
                event: EventRecord {
                    time_s: 1_797_000_000.5 + seq as f64,
                    kind: EventKind::Estop,
                    detail: format!("e-stop {seq}"),
                },
            },
        };
        for batch in [vec![rec(0)], vec![rec(0), rec(1)], vec![rec(1)]] {
            db.insert_records("run-1", "smr8", StreamKind::Event, &batch)
                .unwrap_or_else(|e| panic!("{e}"));
        }
        let events = db.events(Some("run-1")).unwrap_or_else(|e| panic!("{e}"));
        let details: Vec<&str> = events.iter().map(|e| e.detail.as_str()).collect();
        assert_eq!(details, ["e-stop 0", "e-stop 1"]);
        assert_eq!(events[0].robot.as_deref(), Some("smr8"));
        assert_eq!(events[0].kind, EventKind::Estop);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
