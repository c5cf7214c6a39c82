//! The run store: one SQLite file (WAL) holding robots, runs, parameter versions, events and
//! every log record. Each call is one short transaction; acknowledged data is on disk.

use std::path::Path;
use std::sync::{Mutex, MutexGuard};

use convoy_proto::wire::{SeqRecord, StreamKind};
use rusqlite::{Connection, OptionalExtension, params};
use serde::{Deserialize, Serialize};

#[derive(Debug, thiserror::Error)]
#[error("store: {0}")]
pub struct StoreError(#[from] rusqlite::Error);

/// A run as stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunRow {
    pub id: String,
    pub state: String,
    pub order: Vec<String>,
    pub route: String,
    pub preset: String,
    pub created_at: f64,
    pub started_at: Option<f64>,
    pub finished_at: Option<f64>,
}

/// One event of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EventRow {
    pub t: f64,
    pub robot: Option<String>,
    pub kind: String,
    pub detail: String,
}

/// One parameter version of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParamVersion {
    pub version: u32,
    /// The robot it was pushed to, or None for all.
    pub robot: Option<String>,
    pub params: serde_json::Value,
    pub created_at: f64,
}

#[derive(Debug)]
pub struct Store {
    conn: Mutex<Connection>,
    /// Per (run, robot, stream): highest seq stored without a gap, so a batch that continues
    /// it is acknowledged without counting the table.
    watermarks: Mutex<std::collections::HashMap<(String, String, StreamKind), Option<u64>>>,
}

const SCHEMA: &str = "
PRAGMA journal_mode = WAL;
PRAGMA synchronous = FULL;
CREATE TABLE IF NOT EXISTS robots (
    id TEXT PRIMARY KEY, role TEXT, version TEXT, lidar TEXT, last_seen REAL, clock_offset_s REAL
);
CREATE TABLE IF NOT EXISTS runs (
    id TEXT PRIMARY KEY, state TEXT NOT NULL, order_json TEXT NOT NULL, route TEXT NOT NULL,
    preset TEXT NOT NULL, created_at REAL NOT NULL, started_at REAL, finished_at REAL
);
CREATE TABLE IF NOT EXISTS param_versions (
    run_id TEXT NOT NULL, version INTEGER NOT NULL, robot TEXT, params TEXT NOT NULL, created_at REAL NOT NULL,
    PRIMARY KEY (run_id, version)
);
CREATE TABLE IF NOT EXISTS param_acks (
    run_id TEXT NOT NULL, version INTEGER NOT NULL, robot TEXT NOT NULL, acked_at REAL NOT NULL,
    PRIMARY KEY (run_id, version, robot)
);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY AUTOINCREMENT, run_id TEXT, robot TEXT, t REAL NOT NULL, kind TEXT NOT NULL, detail TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS records (
    run_id TEXT NOT NULL, robot TEXT NOT NULL, stream TEXT NOT NULL, seq INTEGER NOT NULL,
    param_version INTEGER NOT NULL, body TEXT NOT NULL,
    PRIMARY KEY (run_id, robot, stream, seq)
) WITHOUT ROWID;
";

impl Store {
    pub fn open(path: &Path) -> Result<Self, StoreError> {
        let conn = Connection::open(path)?;
        conn.execute_batch(SCHEMA)?;
        Ok(Self {
            conn: Mutex::new(conn),
            watermarks: Mutex::new(Default::default()),
        })
    }

    fn conn(&self) -> MutexGuard<'_, Connection> {
        self.conn.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub fn upsert_robot(
        &self,
        id: &str,
        role: &str,
        version: &str,
        lidar: &str,
        now: f64,
    ) -> Result<(), StoreError> {
        self.conn().execute(
            "INSERT INTO robots (id, role, version, lidar, last_seen) VALUES (?1, ?2, ?3, ?4, ?5)
             ON CONFLICT(id) DO UPDATE SET role = ?2, version = ?3, lidar = ?4, last_seen = ?5",
            params![id, role, version, lidar, now],
        )?;
        Ok(())
    }

    pub fn set_clock_offset(&self, id: &str, offset_s: f64) -> Result<(), StoreError> {
        self.conn().execute(
            "UPDATE robots SET clock_offset_s = ?2 WHERE id = ?1",
            params![id, offset_s],
        )?;
        Ok(())
    }

    /// (id, role, clock offset) of every robot ever registered.
    pub fn robots(&self) -> Result<Vec<(String, String, Option<f64>)>, StoreError> {
        let c = self.conn();
        let mut st = c.prepare("SELECT id, role, clock_offset_s FROM robots ORDER BY id")?;
        let rows = st.query_map([], |r| {
            Ok((
                r.get(0)?,
                r.get::<_, Option<String>>(1)?.unwrap_or_default(),
                r.get(2)?,
            ))
        })?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    pub fn insert_run(&self, run: &RunRow) -> Result<(), StoreError> {
        self.conn().execute(
            "INSERT INTO runs (id, state, order_json, route, preset, created_at) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
            params![run.id, run.state, serde_json::to_string(&run.order).unwrap_or_default(), run.route, run.preset, run.created_at],
        )?;
        Ok(())
    }

    pub fn set_run_state(&self, id: &str, state: &str, now: f64) -> Result<(), StoreError> {
        let column = match state {
            "running" => "started_at",
            _ => "finished_at",
        };
        self.conn().execute(
            &format!("UPDATE runs SET state = ?2, {column} = ?3 WHERE id = ?1"),
            params![id, state, now],
        )?;
        Ok(())
    }

    fn run_from_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<RunRow> {
        let order: String = r.get(2)?;
        Ok(RunRow {
            id: r.get(0)?,
            state: r.get(1)?,
            order: serde_json::from_str(&order).unwrap_or_default(),
            route: r.get(3)?,
            preset: r.get(4)?,
            created_at: r.get(5)?,
            started_at: r.get(6)?,
            finished_at: r.get(7)?,
        })
    }

    pub fn runs(&self) -> Result<Vec<RunRow>, StoreError> {
        let c = self.conn();
        let mut st = c.prepare("SELECT id, state, order_json, route, preset, created_at, started_at, finished_at FROM runs ORDER BY created_at DESC")?;
        let rows = st.query_map([], Self::run_from_row)?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    pub fn run(&self, id: &str) -> Result<Option<RunRow>, StoreError> {
        let c = self.conn();
        Ok(c.query_row(
            "SELECT id, state, order_json, route, preset, created_at, started_at, finished_at FROM runs WHERE id = ?1",
            params![id],
            Self::run_from_row,
        )
        .optional()?)
    }

    /// Adds the next parameter version of a run; returns its number.
    pub fn add_params(
        &self,
        run: &str,
        robot: Option<&str>,
        params: &serde_json::Value,
        now: f64,
    ) -> Result<u32, StoreError> {
        let mut c = self.conn();
        let tx = c.transaction()?;
        let next: u32 = tx.query_row(
            "SELECT COALESCE(MAX(version), 0) + 1 FROM param_versions WHERE run_id = ?1",
            params![run],
            |r| r.get(0),
        )?;
        tx.execute(
            "INSERT INTO param_versions (run_id, version, robot, params, created_at) VALUES (?1, ?2, ?3, ?4, ?5)",
            params![run, next, robot, params.to_string(), now],
        )?;
        tx.commit()?;
        Ok(next)
    }

    pub fn params_history(&self, run: &str) -> Result<Vec<ParamVersion>, StoreError> {
        let c = self.conn();
        let mut st = c.prepare("SELECT version, robot, params, created_at FROM param_versions WHERE run_id = ?1 ORDER BY version")?;
        let rows = st.query_map(params![run], |r| {
            let p: String = r.get(2)?;
            Ok(ParamVersion {
                version: r.get(0)?,
                robot: r.get(1)?,
                params: serde_json::from_str(&p).unwrap_or_default(),
                created_at: r.get(3)?,
            })
        })?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    pub fn ack_params(
        &self,
        run: &str,
        version: u32,
        robot: &str,
        now: f64,
    ) -> Result<(), StoreError> {
        self.conn().execute(
            "INSERT OR IGNORE INTO param_acks (run_id, version, robot, acked_at) VALUES (?1, ?2, ?3, ?4)",
            params![run, version, robot, now],
        )?;
        Ok(())
    }

    /// (version, robot) pairs acknowledged in a run.
    pub fn param_acks(&self, run: &str) -> Result<Vec<(u32, String)>, StoreError> {
        let c = self.conn();
        let mut st = c.prepare("SELECT version, robot FROM param_acks WHERE run_id = ?1")?;
        let rows = st.query_map(params![run], |r| Ok((r.get(0)?, r.get(1)?)))?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    pub fn add_event(
        &self,
        run: Option<&str>,
        robot: Option<&str>,
        t: f64,
        kind: &str,
        detail: &str,
    ) -> Result<(), StoreError> {
        self.conn().execute(
            "INSERT INTO events (run_id, robot, t, kind, detail) VALUES (?1, ?2, ?3, ?4, ?5)",
            params![run, robot, t, kind, detail],
        )?;
        Ok(())
    }

    /// Events of a run, in order.
    pub fn events(&self, run: &str) -> Result<Vec<EventRow>, StoreError> {
        let c = self.conn();
        let mut st =
            c.prepare("SELECT t, robot, kind, detail FROM events WHERE run_id = ?1 ORDER BY id")?;
        let rows = st.query_map(params![run], |r| {
            Ok(EventRow {
                t: r.get(0)?,
                robot: r.get(1)?,
                kind: r.get(2)?,
                detail: r.get(3)?,
            })
        })?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    /// Stores a batch (duplicates ignored) and returns the highest seq up to which the stream is
    /// stored without a gap, if any.
    pub fn insert_records(
        &self,
        run: &str,
        robot: &str,
        stream: StreamKind,
        records: &[SeqRecord],
    ) -> Result<Option<u64>, StoreError> {
        let mut c = self.conn();
        let tx = c.transaction()?;
        {
            let mut st = tx.prepare_cached(
                "INSERT OR IGNORE INTO records (run_id, robot, stream, seq, param_version, body) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
            )?;
            for r in records {
                let body = serde_json::to_string(&r.body).unwrap_or_default();
                st.execute(params![
                    run,
                    robot,
                    stream.as_str(),
                    r.seq as i64,
                    r.param_version,
                    body
                ])?;
            }
        }
        let key = (run.to_string(), robot.to_string(), stream);
        let mut marks = self.watermarks.lock().unwrap_or_else(|e| e.into_inner());
        let known = marks.get(&key).copied();
        // Records arrive in seq order: a batch that starts at or before the watermark's next
        // seq and has no hole extends it; anything else is worked out from the table.
        let contiguous = records.windows(2).all(|w| w[1].seq == w[0].seq + 1);
        let upto = match (known, records.first(), records.last()) {
            (Some(mark), Some(first), Some(last))
                if contiguous && first.seq <= mark.map_or(0, |m| m + 1) =>
            {
                Some(mark.map_or(last.seq, |m| m.max(last.seq)))
            }
            _ => contiguous_upto(&tx, run, robot, stream)?,
        };
        tx.commit()?;
        marks.insert(key, upto);
        Ok(upto)
    }

    /// The highest seq up to which a stream is stored without a gap.
    pub fn stored_upto(
        &self,
        run: &str,
        robot: &str,
        stream: StreamKind,
    ) -> Result<Option<u64>, StoreError> {
        contiguous_upto(&self.conn(), run, robot, stream)
    }

    /// Every stored record of one robot's stream, in seq order.
    pub fn records(
        &self,
        run: &str,
        robot: &str,
        stream: StreamKind,
    ) -> Result<Vec<SeqRecord>, StoreError> {
        let c = self.conn();
        let mut st = c.prepare("SELECT seq, param_version, body FROM records WHERE run_id = ?1 AND robot = ?2 AND stream = ?3 ORDER BY seq")?;
        let rows = st.query_map(params![run, robot, stream.as_str()], |r| {
            let body: String = r.get(2)?;
            Ok((r.get::<_, i64>(0)?, r.get::<_, u32>(1)?, body))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (seq, param_version, body) = row?;
            if let Ok(body) = serde_json::from_str(&body) {
                out.push(SeqRecord {
                    seq: seq as u64,
                    param_version,
                    body,
                });
            }
        }
        Ok(out)
    }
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
            let mut upto: Option<u64> = None;
            for seq in st.query_map(params![run, robot, stream.as_str()], |r| r.get::<_, i64>(0))? {
                let seq = seq? as u64;
                if seq != upto.map_or(0, |u| u + 1) {
                    break;
                }
                upto = Some(seq);
            }
            Ok(upto)
        }
    }
}
