//! The store's calls on robots, runs (and the robots they hold), named tokens and browser
//! sessions, each on either backend.

use convoy_proto::wire::Role;

use super::types::{Held, RobotRow, SessionRow, StoreError, TokenRow};
use super::{Backend, Store};
use crate::model::{RunRow, RunState};

impl Store {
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
}
