//! Named routes in SQLite.

use rusqlite::params;

use super::db::Db;
use crate::store::types::{RouteRow, StoreError};

impl Db {
    pub(crate) fn add_route(&self, r: &RouteRow) -> Result<bool, StoreError> {
        Ok(self.conn.execute(
            "INSERT INTO routes (name, program, saved_at, saved_by) VALUES (?1, ?2, ?3, ?4)
             ON CONFLICT (name) DO NOTHING",
            params![r.name, r.program, r.saved_s, r.saved_by],
        )? > 0)
    }

    /// Every route by name, or the one named `name`.
    pub(crate) fn routes(&self, name: Option<&str>) -> Result<Vec<RouteRow>, StoreError> {
        let mut st = self.conn.prepare_cached(
            "SELECT name, program, saved_at, saved_by FROM routes
             WHERE ?1 IS NULL OR name = ?1 ORDER BY name",
        )?;
        let rows = st.query_map(params![name], |r| {
            Ok(RouteRow {
                name: r.get(0)?,
                program: r.get(1)?,
                saved_s: r.get(2)?,
                saved_by: r.get(3)?,
            })
        })?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    pub(crate) fn remove_route(&self, name: &str) -> Result<bool, StoreError> {
        Ok(self
            .conn
            .execute("DELETE FROM routes WHERE name = ?1", params![name])?
            > 0)
    }
}
