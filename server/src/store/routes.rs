//! The store's calls on named routes (SMR-CL programs saved under a name), on either backend.

use super::types::{RouteRow, StoreError};
use super::{Backend, Store};

impl Store {
    /// Saves a route under its name; false (nothing changed) when that name is taken.
    pub async fn add_route(&self, route: RouteRow) -> Result<bool, StoreError> {
        let r = match &self.backend {
            Backend::Sqlite(h) => h.write(move |db| db.add_route(&route)).await,
            Backend::Postgres(pg) => pg.add_route(&route).await,
        };
        self.note_write(&r);
        r
    }

    /// Every saved route, by name.
    pub async fn routes(&self) -> Result<Vec<RouteRow>, StoreError> {
        match &self.backend {
            Backend::Sqlite(h) => h.read(|db| db.routes(None)).await,
            Backend::Postgres(pg) => pg.routes(None).await,
        }
    }

    /// The route saved as `name`.
    pub async fn route(&self, name: String) -> Result<Option<RouteRow>, StoreError> {
        let mut found = match &self.backend {
            Backend::Sqlite(h) => h.read(move |db| db.routes(Some(&name))).await?,
            Backend::Postgres(pg) => pg.routes(Some(&name)).await?,
        };
        Ok(found.pop())
    }

    /// Removes the route saved as `name`; false if there was none.
    pub async fn remove_route(&self, name: String) -> Result<bool, StoreError> {
        let r = match &self.backend {
            Backend::Sqlite(h) => h.write(move |db| db.remove_route(&name)).await,
            Backend::Postgres(pg) => pg.remove_route(&name).await,
        };
        self.note_write(&r);
        r
    }
}
