//! The schema's migrations, one numbered list for both stores: each step in SQLite's and in PostgreSQL's SQL, applied once and recorded in `schema_migrations`.

use super::types::StoreError;

/// One step of the schema, in each store's SQL.
#[derive(Debug, Clone, Copy)]
pub struct Migration {
    pub version: i64,
    pub name: &'static str,
    pub sqlite: &'static str,
    pub postgres: &'static str,
}

/// Every step, in order (docs/scale.md, "Migrations").
pub const MIGRATIONS: &[Migration] = &[
    Migration {
        version: 1,
        name: "init",
        sqlite: include_str!("../../migrations/0001_init.sqlite.sql"),
        postgres: include_str!("../../migrations/0001_init.postgres.sql"),
    },
    Migration {
        version: 2,
        name: "robot_holds",
        sqlite: include_str!("../../migrations/0002_robot_holds.sqlite.sql"),
        postgres: include_str!("../../migrations/0002_robot_holds.postgres.sql"),
    },
    Migration {
        version: 3,
        name: "tokens_sessions",
        sqlite: include_str!("../../migrations/0003_tokens_sessions.sqlite.sql"),
        postgres: include_str!("../../migrations/0003_tokens_sessions.postgres.sql"),
    },
    Migration {
        version: 4,
        name: "record_ends",
        sqlite: include_str!("../../migrations/0004_record_ends.sqlite.sql"),
        postgres: include_str!("../../migrations/0004_record_ends.postgres.sql"),
    },
    Migration {
        version: 5,
        name: "routes",
        sqlite: include_str!("../../migrations/0005_routes.sqlite.sql"),
        postgres: include_str!("../../migrations/0005_routes.postgres.sql"),
    },
];

/// The table that records the steps applied; the same SQL in both stores.
pub const HISTORY_TABLE: &str = "CREATE TABLE IF NOT EXISTS schema_migrations (
    version BIGINT PRIMARY KEY, name TEXT NOT NULL, applied_at DOUBLE PRECISION NOT NULL
)";

/// The steps still to apply to a database whose highest applied step is `applied`; an error
/// if the database is newer than this convoy (made by a later version: nothing is changed).
pub fn pending(applied: Option<i64>) -> Result<&'static [Migration], StoreError> {
    let known = MIGRATIONS.last().map_or(0, |m| m.version);
    match applied {
        None => Ok(MIGRATIONS),
        Some(v) if v > known => Err(StoreError::Schema(format!(
            "the database's schema is at migration {v}, newer than this convoy's {known}: \
             run the convoy that made it, or a newer one"
        ))),
        Some(v) => Ok(&MIGRATIONS[MIGRATIONS.partition_point(|m| m.version <= v)..]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn versions_count_up_from_one_and_each_has_both_dialects() {
        for (i, m) in MIGRATIONS.iter().enumerate() {
            assert_eq!(m.version, i as i64 + 1, "{}", m.name);
            assert!(m.sqlite.contains("CREATE") || m.sqlite.contains("ALTER"));
            assert!(m.postgres.contains("CREATE") || m.postgres.contains("ALTER"));
        }
    }

    #[test]
    fn pending_is_what_follows_the_applied_step() {
        let n = MIGRATIONS.len();
        assert_eq!(pending(None).map(<[_]>::len).ok(), Some(n));
        assert_eq!(pending(Some(0)).map(<[_]>::len).ok(), Some(n));
        assert_eq!(pending(Some(n as i64)).map(<[_]>::len).ok(), Some(0));
        let newer = pending(Some(n as i64 + 1));
        assert!(matches!(newer, Err(StoreError::Schema(ref m)) if m.contains("newer")));
    }
}
