//! Robots, runs (with the robots they hold), named tokens and browser sessions in PostgreSQL.

use convoy_proto::Preset;
use convoy_proto::wire::Role;
use tokio_postgres::Row;

use super::pg::Pg;
use super::writer::*;
use crate::model::{RunRow, RunState};
use crate::store::types::{Held, RobotRow, SessionRow, StoreError, TokenRow, state_time_column};

impl Pg {
    pub(crate) async fn upsert_robot(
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

    pub(crate) fn note_clock_offset(&self, id: String, offset_s: f64) {
        if self
            .writer
            .try_send(Gathered::ClockOffset { id, offset_s })
            .is_err()
        {
            tracing::debug!("the store's queue is full; a clock offset skipped");
        }
    }

    pub(crate) async fn robots(&self) -> Result<Vec<RobotRow>, StoreError> {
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

    pub(crate) async fn insert_run(&self, run: &RunRow) -> Result<(), StoreError> {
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

    pub(crate) async fn set_run_state(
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
    pub(crate) async fn start_run(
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

    pub(crate) async fn tokens(&self) -> Result<Vec<TokenRow>, StoreError> {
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

    pub(crate) async fn put_token(&self, t: &TokenRow, now: f64) -> Result<(), StoreError> {
        self.execute(
            "INSERT INTO tokens (name, scope, token_sha256, created_at) VALUES ($1, $2, $3, $4)
             ON CONFLICT (name) DO UPDATE SET scope = EXCLUDED.scope,
                 token_sha256 = EXCLUDED.token_sha256, created_at = EXCLUDED.created_at",
            &[&t.name, &t.scope, &t.token_sha256, &now],
        )
        .await?;
        Ok(())
    }

    pub(crate) async fn remove_token(&self, name: &str) -> Result<bool, StoreError> {
        Ok(self
            .execute("DELETE FROM tokens WHERE name = $1", &[&name])
            .await?
            > 0)
    }

    pub(crate) async fn add_session(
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

    pub(crate) async fn sessions(&self, now: f64) -> Result<Vec<SessionRow>, StoreError> {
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

    pub(crate) async fn session(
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

    pub(crate) async fn remove_session(&self, id_sha256: &str) -> Result<(), StoreError> {
        self.execute("DELETE FROM sessions WHERE id_sha256 = $1", &[&id_sha256])
            .await?;
        Ok(())
    }

    /// Gives back the robots run `id` held.
    pub(crate) async fn release_robots(&self, id: &str) -> Result<(), StoreError> {
        self.execute("DELETE FROM robot_holds WHERE run_id = $1", &[&id])
            .await?;
        Ok(())
    }

    pub(crate) async fn runs(&self) -> Result<Vec<RunRow>, StoreError> {
        let rows = self
            .query(
                "SELECT id, state, order_json, route, preset, created_at, started_at, finished_at
                 FROM runs ORDER BY created_at DESC",
                &[],
            )
            .await?;
        rows.iter().map(run_from_row).collect()
    }

    pub(crate) async fn run(&self, id: &str) -> Result<Option<RunRow>, StoreError> {
        let rows = self
            .query(
                "SELECT id, state, order_json, route, preset, created_at, started_at, finished_at
                 FROM runs WHERE id = $1",
                &[&id],
            )
            .await?;
        rows.first().map(run_from_row).transpose()
    }
}

/// A version column (BIGINT) as the u32 it was written from.
pub(super) fn version(r: &Row, idx: usize) -> Result<u32, StoreError> {
    let v: i64 = r.try_get(idx)?;
    u32::try_from(v).map_err(|_| StoreError::Corrupt(format!("version {v}")))
}

pub(super) fn run_from_row(r: &Row) -> Result<RunRow, StoreError> {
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
