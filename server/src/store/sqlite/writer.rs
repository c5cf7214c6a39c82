//! The store's threads: the writer that commits calls in groups (record writes gathered for
//! a window) and answers them after the commit, the reader, and the async [`Handle`] to them.

use std::path::Path;

use convoy_proto::wire::{SeqRecord, StreamKind};
use tokio::sync::{mpsc, oneshot};

use super::db::Db;
use crate::store::types::{RecordsAnswer, StoreError};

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
pub(crate) struct Handle {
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
    pub(crate) fn open(path: &Path) -> Result<Self, StoreError> {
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
    pub(crate) async fn write<R: Send + 'static>(
        &self,
        f: impl FnOnce(&mut Db) -> Result<R, StoreError> + Send + 'static,
    ) -> Result<R, StoreError> {
        let answer = self.enqueue(f, Kind::Write).await?;
        answer.await.map_err(|_| StoreError::Closed)?
    }

    /// Runs `f`, which only reads, on the reading thread (its own connection: it sees what is
    /// committed) and waits for its result.
    pub(crate) async fn read<R: Send + 'static>(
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
    pub(crate) fn note_clock_offset(&self, id: String, offset_s: f64) {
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
    pub(crate) async fn queue_records(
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

impl Db {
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
}
