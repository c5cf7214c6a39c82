//! Robots, runs (with the robots they hold), named tokens and browser sessions in SQLite.

use convoy_proto::Preset;
use convoy_proto::wire::Role;
use rusqlite::{OptionalExtension, params};

use super::db::{Db, named};
use crate::model::{RunRow, RunState};
use crate::store::types::{Held, RobotRow, SessionRow, StoreError, TokenRow, state_time_column};

impl Db {
    pub(crate) fn upsert_robot(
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
    pub(crate) fn probe(&self, now: f64) -> Result<(), StoreError> {
        self.conn.execute(
            "INSERT INTO meta (key, value) VALUES ('probe', ?1)
             ON CONFLICT(key) DO UPDATE SET value = ?1",
            params![now],
        )?;
        Ok(())
    }

    pub(crate) fn set_clock_offset(&self, id: &str, offset_s: f64) -> Result<(), StoreError> {
        self.conn.execute(
            "UPDATE robots SET clock_offset_s = ?2 WHERE id = ?1",
            params![id, offset_s],
        )?;
        Ok(())
    }

    /// (id, role, clock offset) of every robot ever registered.
    pub(crate) fn robots(&self) -> Result<Vec<RobotRow>, StoreError> {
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

    pub(crate) fn insert_run(&self, run: &RunRow) -> Result<(), StoreError> {
        self.conn.execute(
            "INSERT INTO runs (id, state, order_json, route, preset, created_at) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
            params![run.id, run.state.as_str(), serde_json::to_string(&run.order).unwrap_or_default(), run.route, run.preset.name(), run.created_at],
        )?;
        Ok(())
    }

    pub(crate) fn set_run_state(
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
    pub(crate) fn start_run(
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

    pub(crate) fn tokens(&self) -> Result<Vec<TokenRow>, StoreError> {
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

    pub(crate) fn put_token(&self, t: &TokenRow, now: f64) -> Result<(), StoreError> {
        self.conn.execute(
            "INSERT INTO tokens (name, scope, token_sha256, created_at) VALUES (?1, ?2, ?3, ?4)
             ON CONFLICT (name) DO UPDATE SET scope = excluded.scope,
                 token_sha256 = excluded.token_sha256, created_at = excluded.created_at",
            params![t.name, t.scope, t.token_sha256, now],
        )?;
        Ok(())
    }

    pub(crate) fn remove_token(&self, name: &str) -> Result<bool, StoreError> {
        Ok(self
            .conn
            .execute("DELETE FROM tokens WHERE name = ?1", params![name])?
            > 0)
    }

    pub(crate) fn add_session(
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

    pub(crate) fn sessions(&self, now: f64) -> Result<Vec<SessionRow>, StoreError> {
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

    pub(crate) fn session(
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

    pub(crate) fn remove_session(&self, id_sha256: &str) -> Result<(), StoreError> {
        self.conn.execute(
            "DELETE FROM sessions WHERE id_sha256 = ?1",
            params![id_sha256],
        )?;
        Ok(())
    }

    /// Gives back the robots run `id` held.
    pub(crate) fn release_robots(&self, id: &str) -> Result<(), StoreError> {
        self.conn
            .prepare_cached("DELETE FROM robot_holds WHERE run_id = ?1")?
            .execute(params![id])?;
        Ok(())
    }

    pub(super) fn run_from_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<RunRow> {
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

    pub(crate) fn runs(&self) -> Result<Vec<RunRow>, StoreError> {
        let c = &self.conn;
        let mut st = c.prepare("SELECT id, state, order_json, route, preset, created_at, started_at, finished_at FROM runs ORDER BY created_at DESC")?;
        let rows = st.query_map([], Self::run_from_row)?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    pub(crate) fn run(&self, id: &str) -> Result<Option<RunRow>, StoreError> {
        let c = &self.conn;
        Ok(c.query_row(
            "SELECT id, state, order_json, route, preset, created_at, started_at, finished_at FROM runs WHERE id = ?1",
            params![id],
            Self::run_from_row,
        )
        .optional()?)
    }
}
