//! Parameter versions and their acknowledgements, events and the store's own notes in
//! PostgreSQL.

use convoy_proto::FollowerParams;
use convoy_proto::wire::EventKind;
use tokio_postgres::error::SqlState;

use super::pg::Pg;
use super::rows::*;
use super::writer::*;
use crate::store::types::{EventRow, ParamVersion, StoreError};

impl Pg {
    /// Adds the next parameter version of a run. Two replicas adding one at once may pick the
    /// same number: the loser tries again with the next.
    pub(crate) async fn add_params(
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

    pub(crate) async fn params_history(&self, run: &str) -> Result<Vec<ParamVersion>, StoreError> {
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

    pub(crate) async fn ack_params(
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

    pub(crate) async fn param_acks(&self, run: &str) -> Result<Vec<(u32, String)>, StoreError> {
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

    pub(crate) async fn add_event(&self, e: &EventRow) -> Result<(), StoreError> {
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
    pub(crate) fn hold_event(&self, e: EventRow) -> bool {
        self.writer.try_send(Gathered::Held(e)).is_ok()
    }

    pub(crate) async fn events(&self, run: Option<&str>) -> Result<Vec<EventRow>, StoreError> {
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

    pub(crate) async fn meta(&self, key: &str) -> Result<Option<String>, StoreError> {
        let rows = self
            .query("SELECT value FROM meta WHERE key = $1", &[&key])
            .await?;
        Ok(match rows.first() {
            Some(r) => r.try_get(0)?,
            None => None,
        })
    }

    pub(crate) async fn set_meta(&self, key: &str, value: Option<&str>) -> Result<(), StoreError> {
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
}
