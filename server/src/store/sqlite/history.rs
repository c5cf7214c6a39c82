//! Parameter versions and their acknowledgements, events and the store's own notes in SQLite.

use convoy_proto::FollowerParams;
use convoy_proto::wire::EventKind;
use rusqlite::{OptionalExtension, params};

use super::db::Db;
use crate::store::types::{EventRow, ParamVersion, StoreError};

impl Db {
    /// Adds the next parameter version of a run; returns its number.
    pub(crate) fn add_params(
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

    pub(crate) fn params_history(&self, run: &str) -> Result<Vec<ParamVersion>, StoreError> {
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

    pub(crate) fn ack_params(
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
    pub(crate) fn param_acks(&self, run: &str) -> Result<Vec<(u32, String)>, StoreError> {
        let c = &self.conn;
        let mut st = c.prepare("SELECT version, robot FROM param_acks WHERE run_id = ?1")?;
        let rows = st.query_map(params![run], |r| Ok((r.get(0)?, r.get(1)?)))?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    pub(crate) fn add_event(&self, e: &EventRow) -> Result<(), StoreError> {
        self.conn.execute(
            "INSERT INTO events (run_id, robot, t, kind, detail, by_name) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
            params![e.run, e.robot, e.t, e.kind.as_str(), e.detail, e.by],
        )?;
        Ok(())
    }

    /// Events of a run (or, with None, all of them), in order.
    pub(crate) fn events(&self, run: Option<&str>) -> Result<Vec<EventRow>, StoreError> {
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

    pub(crate) fn meta(&self, key: &str) -> Result<Option<String>, StoreError> {
        Ok(self
            .conn
            .query_row("SELECT value FROM meta WHERE key = ?1", params![key], |r| {
                r.get(0)
            })
            .optional()?)
    }

    pub(crate) fn set_meta(&self, key: &str, value: Option<&str>) -> Result<(), StoreError> {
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
}
