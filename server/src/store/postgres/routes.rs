//! Named routes in PostgreSQL.

use super::pg::Pg;
use crate::store::types::{RouteRow, StoreError};

impl Pg {
    pub(crate) async fn add_route(&self, r: &RouteRow) -> Result<bool, StoreError> {
        Ok(self
            .execute(
                "INSERT INTO routes (name, program, saved_at, saved_by) VALUES ($1, $2, $3, $4)
                 ON CONFLICT (name) DO NOTHING",
                &[&r.name, &r.program, &r.saved_s, &r.saved_by],
            )
            .await?
            > 0)
    }

    /// Every route by name, or the one named `name`.
    pub(crate) async fn routes(&self, name: Option<&str>) -> Result<Vec<RouteRow>, StoreError> {
        let rows = self
            .query(
                "SELECT name, program, saved_at, saved_by FROM routes
                 WHERE $1::TEXT IS NULL OR name = $1 ORDER BY name",
                &[&name],
            )
            .await?;
        rows.iter()
            .map(|r| {
                Ok(RouteRow {
                    name: r.try_get(0)?,
                    program: r.try_get(1)?,
                    saved_s: r.try_get(2)?,
                    saved_by: r.try_get(3)?,
                })
            })
            .collect()
    }

    pub(crate) async fn remove_route(&self, name: &str) -> Result<bool, StoreError> {
        Ok(self
            .execute("DELETE FROM routes WHERE name = $1", &[&name])
            .await?
            > 0)
    }
}
