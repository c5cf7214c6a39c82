//! The PostgreSQL store: one connection for the API's reads and writes (queries pipelined), and a writer task of its own that gathers record batches and clock offsets and commits them in one transaction, many records per statement; both reconnect when the database comes back.

use std::collections::{HashMap, HashSet};
use std::sync::Arc;
use std::time::Duration;

use convoy_proto::wire::{EventKind, RecordBody, Role, SeqRecord, StreamEnd, StreamKind};
use convoy_proto::{FollowerParams, Preset};
use tokio::sync::{Mutex, mpsc, oneshot};
use tokio_postgres::error::SqlState;
use tokio_postgres::{Client, Config, NoTls, Row};

use super::migrations;
use super::postgres_errors::redacted;
use super::types::{
    EventRow, Held, Page, ParamVersion, RecordsAnswer, RecordsPage, RobotRow, SessionRow,
    StoreError, StreamTally, TokenRow, state_time_column, unwritable,
};
use super::watermark::{StreamKey, Watermarks, upto_of};
use crate::model::{RunRow, RunState};

/// How long a connection attempt may take before the database counts as unreachable.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);

/// Record batches and clock offsets waiting for the writer; past this, callers wait their
/// turn (backpressure). Also the most one commit takes.
const QUEUE: usize = 8192;

/// How long record writes gather before their commit (as the SQLite store's).
const RECORD_WINDOW: Duration = Duration::from_millis(100);

/// The lock that serialises replicas migrating one database at once.
const MIGRATION_LOCK: i64 = 0x636f_6e76_6f79; // "convoy"

/// Connects, with the connection's task on the current runtime.
async fn open_client(config: &Config) -> Result<Client, StoreError> {
    let (client, connection) = tokio::time::timeout(CONNECT_TIMEOUT, config.connect(NoTls))
        .await
        .map_err(|_| StoreError::PgUnavailable {
            reason: "database unreachable",
            detail: format!("no answer in {} s", CONNECT_TIMEOUT.as_secs()),
        })??;
    tokio::spawn(async move {
        if let Err(e) = connection.await {
            tracing::warn!(error = %e, "store: the PostgreSQL connection ended");
        }
    });
    Ok(client)
}

/// Applies the migrations not yet applied, in one transaction, holding a lock so replicas
/// starting together take turns.
async fn migrate(client: &mut Client) -> Result<(), StoreError> {
    let tx = client.transaction().await?;
    tx.query("SELECT pg_advisory_xact_lock($1)", &[&MIGRATION_LOCK])
        .await?;
    tx.batch_execute(migrations::HISTORY_TABLE).await?;
    let applied: Option<i64> = tx
        .query_one("SELECT MAX(version) FROM schema_migrations", &[])
        .await?
        .get(0);
    let now = convoy_proto::clock::unix_now_s();
    for m in migrations::pending(applied)? {
        tx.batch_execute(m.postgres).await?;
        tx.execute(
            "INSERT INTO schema_migrations (version, name, applied_at) VALUES ($1, $2, $3)",
            &[&m.version, &m.name, &now],
        )
        .await?;
        tracing::info!(
            version = m.version,
            name = m.name,
            "store: migration applied"
        );
    }
    tx.commit().await?;
    Ok(())
}

/// A write for the writer task.
enum Gathered {
    Records {
        key: StreamKey,
        records: Vec<SeqRecord>,
        reply: oneshot::Sender<Result<Option<u64>, StoreError>>,
    },
    ClockOffset {
        id: String,
        offset_s: f64,
    },
    /// An event the database could not take when it came: kept until it can.
    Held(EventRow),
}

/// How often the writer tries again to store held events while nothing else comes.
const HELD_RETRY: Duration = Duration::from_secs(1);

/// The PostgreSQL store's handle.
pub(super) struct Pg {
    config: Config,
    /// The API's connection; replaced when it closes.
    client: Mutex<Option<Arc<Client>>>,
    writer: mpsc::Sender<Gathered>,
    /// News for the other replicas, sent in order from a connection of its own.
    notices: mpsc::Sender<String>,
    /// A connection listens for the other replicas' news now.
    listening: Arc<std::sync::atomic::AtomicBool>,
}

impl std::fmt::Debug for Pg {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pg")
            .field("hosts", &self.config.get_hosts())
            .field("dbname", &self.config.get_dbname())
            .finish_non_exhaustive()
    }
}

impl Pg {
    /// Connects to `url`, applies the migrations and starts the writer.
    pub(super) async fn connect(url: &str) -> Result<Self, StoreError> {
        let config: Config = url.parse().map_err(StoreError::from)?;
        let mut client = open_client(&config).await?;
        migrate(&mut client).await?;
        let writer_client = open_client(&config).await?;
        let (writer, rx) = mpsc::channel(QUEUE);
        tokio::spawn(write_loop(config.clone(), Some(writer_client), rx));
        let (notices, notices_rx) = mpsc::channel(NOTICES);
        tokio::spawn(notify_loop(config.clone(), notices_rx));
        tracing::info!(url = %redacted(url), "store: PostgreSQL");
        Ok(Self {
            config,
            client: Mutex::new(Some(Arc::new(client))),
            writer,
            notices,
            listening: Arc::default(),
        })
    }

    /// The API's connection, connected again if it closed.
    async fn client(&self) -> Result<Arc<Client>, StoreError> {
        let mut slot = self.client.lock().await;
        if let Some(c) = slot.as_ref()
            && !c.is_closed()
        {
            return Ok(c.clone());
        }
        *slot = None;
        let c = Arc::new(open_client(&self.config).await?);
        *slot = Some(c.clone());
        Ok(c)
    }

    async fn execute(
        &self,
        sql: &str,
        params: &[&(dyn tokio_postgres::types::ToSql + Sync)],
    ) -> Result<u64, StoreError> {
        Ok(self.client().await?.execute(sql, params).await?)
    }

    async fn query(
        &self,
        sql: &str,
        params: &[&(dyn tokio_postgres::types::ToSql + Sync)],
    ) -> Result<Vec<Row>, StoreError> {
        Ok(self.client().await?.query(sql, params).await?)
    }

    pub(super) async fn probe(&self, now: f64) -> Result<(), StoreError> {
        self.execute(
            "INSERT INTO meta (key, value) VALUES ('probe', $1)
             ON CONFLICT (key) DO UPDATE SET value = EXCLUDED.value",
            &[&now.to_string()],
        )
        .await?;
        Ok(())
    }

    pub(super) async fn upsert_robot(
        &self,
        id: &str,
        role: Role,
        version: &str,
        lidar: &str,
        now: f64,
    ) -> Result<(), StoreError> {
        self.execute(
            "INSERT INTO robots (id, role, version, lidar, last_seen) VALUES ($1, $2, $3, $4, $5)
             ON CONFLICT (id) DO UPDATE SET role = EXCLUDED.role, version = EXCLUDED.version,
             lidar = EXCLUDED.lidar, last_seen = EXCLUDED.last_seen",
            &[&id, &role.as_str(), &version, &lidar, &now],
        )
        .await?;
        Ok(())
    }

    pub(super) fn note_clock_offset(&self, id: String, offset_s: f64) {
        if self
            .writer
            .try_send(Gathered::ClockOffset { id, offset_s })
            .is_err()
        {
            tracing::debug!("the store's queue is full; a clock offset skipped");
        }
    }

    pub(super) async fn robots(&self) -> Result<Vec<RobotRow>, StoreError> {
        let rows = self
            .query(
                "SELECT id, role, clock_offset_s FROM robots ORDER BY id",
                &[],
            )
            .await?;
        rows.iter()
            .map(|r| {
                Ok(RobotRow {
                    id: r.try_get(0)?,
                    role: r.try_get::<_, Option<&str>>(1)?.and_then(Role::from_name),
                    clock_offset_s: r.try_get(2)?,
                })
            })
            .collect()
    }

    pub(super) async fn insert_run(&self, run: &RunRow) -> Result<(), StoreError> {
        let order = serde_json::to_string(&run.order).unwrap_or_default();
        self.execute(
            "INSERT INTO runs (id, state, order_json, route, preset, created_at)
             VALUES ($1, $2, $3, $4, $5, $6)",
            &[
                &run.id,
                &run.state.as_str(),
                &order,
                &run.route,
                &run.preset.name(),
                &run.created_at,
            ],
        )
        .await?;
        Ok(())
    }

    pub(super) async fn set_run_state(
        &self,
        id: &str,
        state: RunState,
        now: f64,
    ) -> Result<(), StoreError> {
        let column = state_time_column(state);
        // Over, the run gives its robots back in the same statement.
        self.execute(
            &format!(
                "WITH released AS (DELETE FROM robot_holds WHERE run_id = $1 AND $4)
                 UPDATE runs SET state = $2, {column} = $3 WHERE id = $1"
            ),
            &[&id, &state.as_str(), &now, &state.is_over()],
        )
        .await?;
        Ok(())
    }

    /// As `Store::start_run` says. The robot is the holds' primary key: of two replicas
    /// taking one robot at once, the second's insert waits for the first's and then finds it
    /// taken; a start that got only some of its robots gives them back.
    pub(super) async fn start_run(
        &self,
        id: &str,
        robots: &[String],
        now: f64,
    ) -> Result<Option<Held>, StoreError> {
        for _ in 0..3 {
            let taken = self
                .query(
                    "INSERT INTO robot_holds (robot, run_id) SELECT unnest($2::text[]), $1
                     ON CONFLICT (robot) DO UPDATE SET run_id = EXCLUDED.run_id
                         WHERE robot_holds.run_id = EXCLUDED.run_id
                     RETURNING robot",
                    &[&id, &robots],
                )
                .await?;
            if taken.len() == robots.len() {
                self.set_run_state(id, RunState::Running, now).await?;
                return Ok(None);
            }
            self.release_robots(id).await?;
            let rows = self
                .query(
                    "SELECT robot, run_id FROM robot_holds
                     WHERE robot = ANY($2::text[]) AND run_id <> $1 LIMIT 1",
                    &[&id, &robots],
                )
                .await?;
            if let Some(r) = rows.first() {
                return Ok(Some(Held {
                    robot: r.try_get(0)?,
                    run: r.try_get(1)?,
                }));
            }
            // The holder ended in between: try again.
        }
        Err(StoreError::Commit(format!(
            "run {id}: its robots kept changing hands; try again"
        )))
    }

    pub(super) async fn tokens(&self) -> Result<Vec<TokenRow>, StoreError> {
        let rows = self
            .query(
                "SELECT name, scope, token_sha256 FROM tokens ORDER BY name",
                &[],
            )
            .await?;
        rows.iter()
            .map(|r| {
                Ok(TokenRow {
                    name: r.try_get(0)?,
                    scope: r.try_get(1)?,
                    token_sha256: r.try_get(2)?,
                })
            })
            .collect()
    }

    pub(super) async fn put_token(&self, t: &TokenRow, now: f64) -> Result<(), StoreError> {
        self.execute(
            "INSERT INTO tokens (name, scope, token_sha256, created_at) VALUES ($1, $2, $3, $4)
             ON CONFLICT (name) DO UPDATE SET scope = EXCLUDED.scope,
                 token_sha256 = EXCLUDED.token_sha256, created_at = EXCLUDED.created_at",
            &[&t.name, &t.scope, &t.token_sha256, &now],
        )
        .await?;
        Ok(())
    }

    pub(super) async fn remove_token(&self, name: &str) -> Result<bool, StoreError> {
        Ok(self
            .execute("DELETE FROM tokens WHERE name = $1", &[&name])
            .await?
            > 0)
    }

    pub(super) async fn add_session(
        &self,
        id_sha256: &str,
        name: &str,
        expires_at: f64,
        now: f64,
        keep: usize,
    ) -> Result<Vec<String>, StoreError> {
        self.execute(
            "WITH expired AS (DELETE FROM sessions WHERE expires_at <= $4)
             INSERT INTO sessions (id_sha256, name, expires_at) VALUES ($1, $2, $3)
             ON CONFLICT (id_sha256) DO UPDATE SET name = EXCLUDED.name,
                 expires_at = EXCLUDED.expires_at",
            &[&id_sha256, &name, &expires_at, &now],
        )
        .await?;
        let keep = keep as i64;
        let rows = self
            .query(
                "DELETE FROM sessions WHERE id_sha256 IN (SELECT id_sha256 FROM sessions
                 WHERE name = $1 ORDER BY expires_at DESC, id_sha256 OFFSET $2)
                 RETURNING id_sha256",
                &[&name, &keep],
            )
            .await?;
        rows.iter().map(|r| Ok(r.try_get(0)?)).collect()
    }

    pub(super) async fn sessions(&self, now: f64) -> Result<Vec<SessionRow>, StoreError> {
        let rows = self
            .query(
                "SELECT id_sha256, name, expires_at FROM sessions WHERE expires_at > $1
                 ORDER BY name, expires_at",
                &[&now],
            )
            .await?;
        rows.iter()
            .map(|r| {
                Ok(SessionRow {
                    id_sha256: r.try_get(0)?,
                    name: r.try_get(1)?,
                    expires_at: r.try_get(2)?,
                })
            })
            .collect()
    }

    pub(super) async fn session(
        &self,
        id_sha256: &str,
        now: f64,
    ) -> Result<Option<(String, f64)>, StoreError> {
        let rows = self
            .query(
                "SELECT name, expires_at FROM sessions WHERE id_sha256 = $1 AND expires_at > $2",
                &[&id_sha256, &now],
            )
            .await?;
        rows.first()
            .map(|r| Ok((r.try_get(0)?, r.try_get(1)?)))
            .transpose()
    }

    pub(super) async fn remove_session(&self, id_sha256: &str) -> Result<(), StoreError> {
        self.execute("DELETE FROM sessions WHERE id_sha256 = $1", &[&id_sha256])
            .await?;
        Ok(())
    }

    /// Gives back the robots run `id` held.
    pub(super) async fn release_robots(&self, id: &str) -> Result<(), StoreError> {
        self.execute("DELETE FROM robot_holds WHERE run_id = $1", &[&id])
            .await?;
        Ok(())
    }

    pub(super) async fn runs(&self) -> Result<Vec<RunRow>, StoreError> {
        let rows = self
            .query(
                "SELECT id, state, order_json, route, preset, created_at, started_at, finished_at
                 FROM runs ORDER BY created_at DESC",
                &[],
            )
            .await?;
        rows.iter().map(run_from_row).collect()
    }

    pub(super) async fn run(&self, id: &str) -> Result<Option<RunRow>, StoreError> {
        let rows = self
            .query(
                "SELECT id, state, order_json, route, preset, created_at, started_at, finished_at
                 FROM runs WHERE id = $1",
                &[&id],
            )
            .await?;
        rows.first().map(run_from_row).transpose()
    }

    /// Adds the next parameter version of a run. Two replicas adding one at once may pick the
    /// same number: the loser tries again with the next.
    pub(super) async fn add_params(
        &self,
        run: &str,
        robot: Option<&str>,
        params: &FollowerParams,
        now: f64,
    ) -> Result<u32, StoreError> {
        let json = serde_json::to_string(params).unwrap_or_default();
        let mut tries = 0;
        loop {
            let result = self
                .query(
                    "INSERT INTO param_versions (run_id, version, robot, params, created_at)
                     SELECT $1, COALESCE(MAX(version), 0) + 1, $2, $3, $4
                     FROM param_versions WHERE run_id = $1
                     RETURNING version",
                    &[&run, &robot, &json, &now],
                )
                .await;
            match result {
                Ok(rows) => {
                    let v: i64 = rows
                        .first()
                        .ok_or_else(|| StoreError::Corrupt("no parameter version made".into()))?
                        .try_get(0)?;
                    return u32::try_from(v)
                        .map_err(|_| StoreError::Corrupt(format!("parameter version {v}")));
                }
                Err(StoreError::Pg(e))
                    if tries < 5 && e.code() == Some(&SqlState::UNIQUE_VIOLATION) =>
                {
                    tries += 1;
                }
                Err(e) => return Err(e),
            }
        }
    }

    pub(super) async fn params_history(&self, run: &str) -> Result<Vec<ParamVersion>, StoreError> {
        let rows = self
            .query(
                "SELECT version, robot, params, created_at FROM param_versions
                 WHERE run_id = $1 ORDER BY version",
                &[&run],
            )
            .await?;
        rows.iter()
            .map(|r| {
                let params: &str = r.try_get(2)?;
                Ok(ParamVersion {
                    version: version(r, 0)?,
                    robot: r.try_get(1)?,
                    params: serde_json::from_str(params)
                        .map_err(|e| StoreError::Corrupt(format!("parameters of {run}: {e}")))?,
                    created_at: r.try_get(3)?,
                })
            })
            .collect()
    }

    pub(super) async fn ack_params(
        &self,
        run: &str,
        version: u32,
        robot: &str,
        now: f64,
    ) -> Result<(), StoreError> {
        self.execute(
            "INSERT INTO param_acks (run_id, version, robot, acked_at) VALUES ($1, $2, $3, $4)
             ON CONFLICT DO NOTHING",
            &[&run, &i64::from(version), &robot, &now],
        )
        .await?;
        Ok(())
    }

    pub(super) async fn param_acks(&self, run: &str) -> Result<Vec<(u32, String)>, StoreError> {
        let rows = self
            .query(
                "SELECT version, robot FROM param_acks WHERE run_id = $1",
                &[&run],
            )
            .await?;
        rows.iter()
            .map(|r| Ok((version(r, 0)?, r.try_get(1)?)))
            .collect()
    }

    pub(super) async fn add_event(&self, e: &EventRow) -> Result<(), StoreError> {
        self.execute(
            "INSERT INTO events (run_id, robot, t, kind, detail, by_name)
             VALUES ($1, $2, $3, $4, $5, $6)",
            &[&e.run, &e.robot, &e.t, &e.kind.as_str(), &e.detail, &e.by],
        )
        .await?;
        Ok(())
    }

    /// Keeps an event the database could not take for the writer, which stores it (its time
    /// kept) after its first commit of records that succeeds, or within [`HELD_RETRY`] when
    /// no records come. False if the writer's queue is full.
    pub(super) fn hold_event(&self, e: EventRow) -> bool {
        self.writer.try_send(Gathered::Held(e)).is_ok()
    }

    pub(super) async fn events(&self, run: Option<&str>) -> Result<Vec<EventRow>, StoreError> {
        let rows = self
            .query(
                "SELECT t, run_id, robot, kind, detail, by_name FROM events
                 WHERE $1::text IS NULL OR run_id = $1::text ORDER BY id",
                &[&run],
            )
            .await?;
        rows.iter()
            .map(|r| {
                Ok(EventRow {
                    t: r.try_get(0)?,
                    run: r.try_get(1)?,
                    robot: r.try_get(2)?,
                    kind: EventKind::from_name(r.try_get(3)?),
                    detail: r.try_get(4)?,
                    by: r.try_get(5)?,
                })
            })
            .collect()
    }

    pub(super) async fn meta(&self, key: &str) -> Result<Option<String>, StoreError> {
        let rows = self
            .query("SELECT value FROM meta WHERE key = $1", &[&key])
            .await?;
        Ok(match rows.first() {
            Some(r) => r.try_get(0)?,
            None => None,
        })
    }

    pub(super) async fn set_meta(&self, key: &str, value: Option<&str>) -> Result<(), StoreError> {
        match value {
            Some(v) => {
                self.execute(
                    "INSERT INTO meta (key, value) VALUES ($1, $2)
                     ON CONFLICT (key) DO UPDATE SET value = EXCLUDED.value",
                    &[&key, &v],
                )
                .await?
            }
            None => {
                self.execute("DELETE FROM meta WHERE key = $1", &[&key])
                    .await?
            }
        };
        Ok(())
    }

    pub(super) async fn queue_records(
        &self,
        run: String,
        robot: String,
        stream: StreamKind,
        records: Vec<SeqRecord>,
    ) -> Result<RecordsAnswer, StoreError> {
        let (reply, answer) = oneshot::channel();
        self.writer
            .send(Gathered::Records {
                key: (run, robot, stream),
                records,
                reply,
            })
            .await
            .map_err(|_| StoreError::Closed)?;
        Ok(answer)
    }

    pub(super) async fn put_record_ends(
        &self,
        run: &str,
        robot: &str,
        ends: &[StreamEnd],
    ) -> Result<(), StoreError> {
        for e in ends {
            self.execute(
                "INSERT INTO record_ends (run_id, robot, stream, produced) VALUES ($1, $2, $3, $4)
                 ON CONFLICT (run_id, robot, stream)
                 DO UPDATE SET produced = GREATEST(record_ends.produced, EXCLUDED.produced)",
                &[&run, &robot, &e.stream.as_str(), &(e.produced() as i64)],
            )
            .await?;
        }
        Ok(())
    }

    pub(super) async fn record_tally(&self, run: &str) -> Result<Vec<StreamTally>, StoreError> {
        let mut sets = Vec::new();
        for sql in [
            "SELECT robot, stream, produced FROM record_ends WHERE run_id = $1",
            "SELECT robot, stream, COUNT(*) FROM records WHERE run_id = $1 GROUP BY robot, stream",
        ] {
            let rows = self.query(sql, &[&run]).await?;
            let mut set = Vec::with_capacity(rows.len());
            for r in &rows {
                let stream: &str = r.try_get(1)?;
                if let Some(stream) = StreamKind::from_name(stream) {
                    set.push((
                        r.try_get::<_, String>(0)?,
                        stream,
                        r.try_get::<_, i64>(2)? as u64,
                    ));
                }
            }
            sets.push(set);
        }
        let counts = sets.pop().unwrap_or_default();
        let ends = sets.pop().unwrap_or_default();
        Ok(super::types::tally(ends, counts))
    }

    pub(super) async fn records_page(
        &self,
        run: &str,
        robot: &str,
        stream: StreamKind,
        page: Page,
    ) -> Result<RecordsPage, StoreError> {
        let limit = i64::from(page.limit);
        let rows = self
            .query(
                "SELECT seq, param_version, body FROM records
                 WHERE run_id = $1 AND robot = $2 AND stream = $3 AND seq >= $4
                 ORDER BY seq LIMIT $5",
                &[
                    &run,
                    &robot,
                    &stream.as_str(),
                    &page.first_seq_i64(),
                    &limit,
                ],
            )
            .await?;
        let rows = rows
            .iter()
            .map(|r| Ok((r.try_get::<_, i64>(0)?, version(r, 1)?, r.try_get(2)?)))
            .collect::<Result<Vec<_>, StoreError>>()?;
        Ok(RecordsPage::of_rows(page, rows))
    }
}

/// A version column (BIGINT) as the u32 it was written from.
fn version(r: &Row, idx: usize) -> Result<u32, StoreError> {
    let v: i64 = r.try_get(idx)?;
    u32::try_from(v).map_err(|_| StoreError::Corrupt(format!("version {v}")))
}

fn run_from_row(r: &Row) -> Result<RunRow, StoreError> {
    let state: &str = r.try_get(1)?;
    let preset: &str = r.try_get(4)?;
    let order: &str = r.try_get(2)?;
    Ok(RunRow {
        id: r.try_get(0)?,
        state: RunState::from_name(state)
            .ok_or_else(|| StoreError::Corrupt(format!("unknown run state {state:?}")))?,
        order: serde_json::from_str(order).unwrap_or_default(),
        route: r.try_get(3)?,
        preset: Preset::from_name(preset)
            .map_err(|_| StoreError::Corrupt(format!("unknown preset {preset:?}")))?,
        created_at: r.try_get(5)?,
        started_at: r.try_get(6)?,
        finished_at: r.try_get(7)?,
    })
}

/// Waits for the next group of writes: false once every handle is dropped and the queue is
/// empty. The group gathers for up to [`RECORD_WINDOW`].
async fn gather(
    rx: &mut mpsc::Receiver<Gathered>,
    group: &mut Vec<Gathered>,
    holding: bool,
) -> bool {
    let first = if holding {
        match tokio::time::timeout(HELD_RETRY, rx.recv()).await {
            Ok(Some(job)) => Some(job),
            Ok(None) => return false,
            Err(_) => None,
        }
    } else {
        match rx.recv().await {
            Some(job) => Some(job),
            None => return false,
        }
    };
    let Some(first) = first else {
        return true;
    };
    group.push(first);
    let deadline = tokio::time::Instant::now() + RECORD_WINDOW;
    while group.len() < QUEUE {
        tokio::select! {
            job = rx.recv() => match job {
                Some(job) => group.push(job),
                None => break,
            },
            () = tokio::time::sleep_until(deadline) => break,
        }
    }
    true
}

/// The writer: each group in one transaction; on a failure every batch of the group is told
/// (the agents keep them and send them again), and the connection is made again if it closed.
async fn write_loop(config: Config, mut client: Option<Client>, mut rx: mpsc::Receiver<Gathered>) {
    let mut marks = Watermarks::default();
    let mut group = Vec::with_capacity(QUEUE);
    let mut held: Vec<EventRow> = Vec::new();
    // The last failure logged, so one that repeats is said once.
    let mut said: Option<String> = None;
    while gather(&mut rx, &mut group, !held.is_empty()).await {
        take_held(&mut group, &mut held);
        if client.as_ref().is_none_or(Client::is_closed) {
            client = open_client(&config).await.ok();
        }
        let t0 = std::time::Instant::now();
        let result = match client.as_mut() {
            Some(c) => write_group(c, &mut marks, &group).await,
            None => Err(StoreError::PgUnavailable {
                reason: "database unreachable",
                detail: "cannot connect".into(),
            }),
        };
        let took_ms = t0.elapsed().as_secs_f64() * 1e3;
        if took_ms > 100.0 {
            tracing::info!(took_ms, batches = group.len(), "store: a slow commit");
        }
        if result.is_ok()
            && !held.is_empty()
            && let Some(c) = client.as_ref()
        {
            store_held(c, &mut held).await;
        }
        let uptos = match result {
            Ok(uptos) => {
                said = None;
                uptos.into_iter().map(Ok).collect::<Vec<_>>()
            }
            Err(e) => {
                marks.clear();
                let message = e.to_string();
                if unwritable(&e).is_none() && said.as_deref() != Some(message.as_str()) {
                    tracing::error!(error = %e, batches = group.len(),
                        "store: records not stored; their agents send them again");
                    said = Some(message);
                }
                group.iter().map(|_| Err(e.again())).collect()
            }
        };
        let mut uptos = uptos.into_iter();
        for job in group.drain(..) {
            if let Gathered::Records { reply, .. } = job {
                let _ = reply.send(uptos.next().unwrap_or(Err(StoreError::Closed)));
            }
        }
    }
}

/// Moves the group's held events to `held`, kept across failed commits (past [`QUEUE`] the
/// oldest are dropped, said in the log).
fn take_held(group: &mut Vec<Gathered>, held: &mut Vec<EventRow>) {
    let jobs = std::mem::take(group);
    for job in jobs {
        match job {
            Gathered::Held(e) => held.push(e),
            other => group.push(other),
        }
    }
    if held.len() > QUEUE {
        let dropped = held.len() - QUEUE;
        held.drain(..dropped);
        tracing::error!(
            dropped,
            "store: away too long; the oldest held events are lost"
        );
    }
}

/// The columns of a group's records, one array per column (one statement for them all).
#[derive(Default)]
struct Columns {
    run: Vec<String>,
    robot: Vec<String>,
    stream: Vec<&'static str>,
    seq: Vec<i64>,
    version: Vec<i64>,
    body: Vec<String>,
}

/// Writes one group; gives each batch's highest seq stored without a gap, in order.
async fn write_group(
    client: &mut Client,
    marks: &mut Watermarks,
    group: &[Gathered],
) -> Result<Vec<Option<u64>>, StoreError> {
    let mut cols = Columns::default();
    let mut offsets: HashMap<&str, f64> = HashMap::new();
    for job in group {
        match job {
            Gathered::Records { key, records, .. } => {
                for r in records {
                    cols.run.push(key.0.clone());
                    cols.robot.push(key.1.clone());
                    cols.stream.push(key.2.as_str());
                    cols.seq.push(r.seq as i64);
                    cols.version.push(i64::from(r.param_version));
                    cols.body
                        .push(serde_json::to_string(&r.body).unwrap_or_default());
                }
            }
            Gathered::ClockOffset { id, offset_s } => {
                offsets.insert(id, *offset_s);
            }
            Gathered::Held(_) => {}
        }
    }
    let tx = client.transaction().await?;
    let inserted: HashSet<(String, String, String, i64)> = tx
        .query(
            "INSERT INTO records (run_id, robot, stream, seq, param_version, body)
             SELECT * FROM UNNEST($1::text[], $2::text[], $3::text[], $4::int8[], $5::int8[], $6::text[])
             ON CONFLICT DO NOTHING
             RETURNING run_id, robot, stream, seq",
            &[&cols.run, &cols.robot, &cols.stream, &cols.seq, &cols.version, &cols.body],
        )
        .await?
        .iter()
        .map(|r| Ok((r.try_get(0)?, r.try_get(1)?, r.try_get(2)?, r.try_get(3)?)))
        .collect::<Result<_, StoreError>>()?;
    insert_new_events(&tx, group, &inserted).await?;
    if !offsets.is_empty() {
        let (ids, values): (Vec<&str>, Vec<f64>) = offsets.into_iter().unzip();
        tx.execute(
            "UPDATE robots SET clock_offset_s = u.o
             FROM UNNEST($1::text[], $2::float8[]) AS u(id, o) WHERE robots.id = u.id",
            &[&ids, &values],
        )
        .await?;
    }
    let mut uptos = Vec::new();
    for job in group {
        let Gathered::Records { key, records, .. } = job else {
            continue;
        };
        let upto = match marks.extended(key, records) {
            Some(upto) => upto,
            None => contiguous_upto(&tx, key).await?,
        };
        marks.note(key.clone(), upto, records);
        uptos.push(upto);
    }
    tx.commit().await?;
    Ok(uptos)
}

/// Stores the events held while the database was away, with their own times, apart from
/// the records (a failure of theirs never holds records back): kept for the next try while
/// the database is away, dropped (and said) on any other failure.
async fn store_held(client: &Client, held: &mut Vec<EventRow>) {
    let run: Vec<Option<&str>> = held.iter().map(|e| e.run.as_deref()).collect();
    let robot: Vec<Option<&str>> = held.iter().map(|e| e.robot.as_deref()).collect();
    let t: Vec<f64> = held.iter().map(|e| e.t).collect();
    let kind: Vec<&str> = held.iter().map(|e| e.kind.as_str()).collect();
    let detail: Vec<&str> = held.iter().map(|e| e.detail.as_str()).collect();
    let by: Vec<Option<&str>> = held.iter().map(|e| e.by.as_deref()).collect();
    let stored = client
        .execute(
            "INSERT INTO events (run_id, robot, t, kind, detail, by_name)
             SELECT * FROM UNNEST($1::text[], $2::text[], $3::float8[], $4::text[], $5::text[], $6::text[])",
            &[&run, &robot, &t, &kind, &detail, &by],
        )
        .await
        .map_err(StoreError::from);
    match stored {
        Ok(_) => {
            tracing::warn!(
                events = held.len(),
                "store: events held while it was away stored"
            );
            held.clear();
        }
        Err(e) if unwritable(&e).is_some() => {}
        Err(e) => {
            tracing::error!(error = %e, lost = held.len(), "store: events held while it was away cannot be stored");
            held.clear();
        }
    }
}

/// An agent's event enters the run's events once, however often it is resent: those of the
/// records just inserted.
async fn insert_new_events(
    tx: &tokio_postgres::Transaction<'_>,
    group: &[Gathered],
    inserted: &HashSet<(String, String, String, i64)>,
) -> Result<(), StoreError> {
    let (mut run, mut robot, mut t, mut kind, mut detail) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for job in group {
        let Gathered::Records { key, records, .. } = job else {
            continue;
        };
        for r in records {
            let RecordBody::Event { event } = &r.body else {
                continue;
            };
            let id = (
                key.0.clone(),
                key.1.clone(),
                key.2.as_str().to_string(),
                r.seq as i64,
            );
            if inserted.contains(&id) {
                run.push(key.0.as_str());
                robot.push(key.1.as_str());
                t.push(event.time_s);
                kind.push(event.kind.as_str());
                detail.push(event.detail.as_str());
            }
        }
    }
    if !run.is_empty() {
        tx.execute(
            "INSERT INTO events (run_id, robot, t, kind, detail)
             SELECT * FROM UNNEST($1::text[], $2::text[], $3::float8[], $4::text[], $5::text[])",
            &[&run, &robot, &t, &kind, &detail],
        )
        .await?;
    }
    Ok(())
}

/// A stream's highest seq without a gap, counted from the table.
async fn contiguous_upto(
    tx: &tokio_postgres::Transaction<'_>,
    key: &StreamKey,
) -> Result<Option<u64>, StoreError> {
    let (run, robot, stream) = (key.0.as_str(), key.1.as_str(), key.2.as_str());
    let row = tx
        .query_one(
            "SELECT COUNT(*), MAX(seq) FROM records WHERE run_id = $1 AND robot = $2 AND stream = $3",
            &[&run, &robot, &stream],
        )
        .await?;
    let (count, max): (i64, Option<i64>) = (row.try_get(0)?, row.try_get(1)?);
    match max {
        None => Ok(None),
        Some(m) if m + 1 == count => Ok(Some(m as u64)),
        Some(_) => {
            let rows = tx
                .query(
                    "SELECT seq FROM records WHERE run_id = $1 AND robot = $2 AND stream = $3
                     ORDER BY seq",
                    &[&run, &robot, &stream],
                )
                .await?;
            let seqs = rows
                .iter()
                .map(|r| r.try_get::<_, i64>(0).map(|s| s as u64))
                .collect::<Result<Vec<_>, _>>()?;
            Ok(upto_of(seqs))
        }
    }
}

/// The channel replicas speak on (`NOTIFY convoy_peers`).
pub(super) const PEER_CHANNEL: &str = "convoy_peers";

impl Pg {
    /// Queues news for every server listening on this database (to this server too): sent
    /// in the order queued (`pg_notify`, from the notices' own connection). Refused when
    /// [`NOTICES`] wait already (the database is away or slow).
    pub(super) fn notify(&self, payload: String) -> Result<(), StoreError> {
        self.notices
            .try_send(payload)
            .map_err(|_| StoreError::PgUnavailable {
                reason: "database unreachable",
                detail: format!("{NOTICES} notices for the other replicas wait already"),
            })
    }

    /// What servers on this database notify, from a connection of its own that listens
    /// (made again, and listening again, when it closes; what was notified meanwhile is
    /// lost, as PostgreSQL keeps no notification for a listener that is away).
    pub(super) fn listen(&self) -> mpsc::Receiver<String> {
        let (tx, rx) = mpsc::channel(1024);
        tokio::spawn(listen_loop(self.config.clone(), tx, self.listening.clone()));
        rx
    }

    /// Whether a connection listens for the other replicas' news now.
    pub(super) fn listening(&self) -> bool {
        self.listening.load(std::sync::atomic::Ordering::Acquire)
    }
}

/// News for the other replicas waiting to be sent; past this, news is refused.
const NOTICES: usize = 4096;

/// Sends the queued notices in order: what waits goes in one statement (PostgreSQL
/// delivers a transaction's notifications in the order they were made). Notices that cannot
/// be sent (the database away) are dropped, as a listener that is away loses them too.
async fn notify_loop(config: Config, mut rx: mpsc::Receiver<String>) {
    let mut client: Option<Client> = None;
    let mut said_away = false;
    let mut batch = Vec::new();
    while rx.recv_many(&mut batch, 256).await > 0 {
        if client.as_ref().is_none_or(Client::is_closed) {
            client = open_client(&config).await.ok();
        }
        let sent = match &client {
            Some(c) => c
                .execute(
                    "SELECT pg_notify($1, n) FROM UNNEST($2::text[]) AS n",
                    &[&PEER_CHANNEL, &batch],
                )
                .await
                .map_err(StoreError::from),
            None => Err(StoreError::PgUnavailable {
                reason: "database unreachable",
                detail: "cannot connect".into(),
            }),
        };
        match sent {
            Ok(_) if said_away => {
                tracing::info!("replicas: news reaches the other replicas again");
                said_away = false;
            }
            Ok(_) => {}
            Err(e) if !said_away => {
                tracing::error!(error = %e, lost = batch.len(),
                    "replicas: news not sent to the other replicas");
                said_away = true;
            }
            Err(_) => {}
        }
        batch.clear();
    }
}

/// See [`Pg::listen`]: until the receiver is dropped.
async fn listen_loop(
    config: Config,
    tx: mpsc::Sender<String>,
    listening: Arc<std::sync::atomic::AtomicBool>,
) {
    let mut said_away = false;
    while !tx.is_closed() && listen_once(&config, &tx, &mut said_away, &listening).await {
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// One listening connection, until it ends: false once the receiver is dropped.
async fn listen_once(
    config: &Config,
    tx: &mpsc::Sender<String>,
    said_away: &mut bool,
    listening: &std::sync::atomic::AtomicBool,
) -> bool {
    use futures_util::StreamExt;
    use std::sync::atomic::Ordering;
    let connected = tokio::time::timeout(CONNECT_TIMEOUT, config.connect(NoTls)).await;
    let Ok(Ok((client, mut connection))) = connected else {
        if !*said_away {
            tracing::warn!("replicas: cannot listen on the store; trying again");
            *said_away = true;
        }
        tokio::time::sleep(Duration::from_secs(1)).await;
        return true;
    };
    let sql = format!("LISTEN {PEER_CHANNEL}");
    let mut messages = futures_util::stream::poll_fn(move |cx| connection.poll_message(cx));
    let answered = {
        // The connection is polled (by `messages`) for LISTEN to be answered.
        let mut listen = std::pin::pin!(client.batch_execute(&sql));
        loop {
            tokio::select! {
                r = &mut listen => break r.is_ok(),
                m = messages.next() => if m.is_none() { break false },
            }
        }
    };
    if !answered {
        return true;
    }
    if *said_away {
        tracing::info!("replicas: listening on the store again");
        *said_away = false;
    }
    listening.store(true, Ordering::Release);
    while let Some(m) = messages.next().await {
        match m {
            Ok(tokio_postgres::AsyncMessage::Notification(n)) => {
                if tx.send(n.payload().to_string()).await.is_err() {
                    listening.store(false, Ordering::Release);
                    return false;
                }
            }
            Ok(_) => {}
            Err(e) => {
                tracing::warn!(error = %e, "replicas: the listening connection ended");
                break;
            }
        }
    }
    listening.store(false, Ordering::Release);
    *said_away = true;
    drop(client);
    true
}
