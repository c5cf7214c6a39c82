//! The database connection: opened with its pragmas, migrated, and the helpers every table's
//! calls share.

use std::path::Path;

use convoy_proto::wire::StreamKind;
use rusqlite::{Connection, params};

use crate::store::migrations;
use crate::store::types::StoreError;
use crate::store::watermark::{Watermarks, upto_of};

/// The database itself, owned by the store's thread.
#[derive(Debug)]
pub(crate) struct Db {
    pub(super) conn: Connection,
    /// What each stream has stored, so a batch that continues it is acknowledged without
    /// counting the table.
    pub(super) watermarks: Watermarks,
}

/// How the connection is set up (not part of the schema, so not a migration).
const PRAGMAS: &str = "
PRAGMA journal_mode = WAL;
PRAGMA synchronous = FULL;
PRAGMA cache_size = -32768;
PRAGMA wal_autocheckpoint = 8192;
";

/// Applies the migrations not yet applied, each in its own transaction. A database made
/// before migrations were numbered has the tables of migration 1 (which creates them only if
/// absent) and may lack a column added later: that is added after.
fn migrate(conn: &mut Connection) -> Result<(), StoreError> {
    conn.execute_batch(migrations::HISTORY_TABLE)?;
    let applied: Option<i64> =
        conn.query_row("SELECT MAX(version) FROM schema_migrations", [], |r| {
            r.get(0)
        })?;
    for m in migrations::pending(applied)? {
        let tx = conn.transaction()?;
        tx.execute_batch(m.sqlite)?;
        tx.execute(
            "INSERT INTO schema_migrations (version, name, applied_at) VALUES (?1, ?2, ?3)",
            params![m.version, m.name, convoy_proto::clock::unix_now_s()],
        )?;
        tx.commit()?;
        tracing::info!(
            version = m.version,
            name = m.name,
            "store: migration applied"
        );
    }
    let has_by: bool = conn
        .prepare("SELECT 1 FROM pragma_table_info('events') WHERE name = 'by_name'")?
        .exists([])?;
    if !has_by {
        conn.execute_batch("ALTER TABLE events ADD COLUMN by_name TEXT")?;
    }
    Ok(())
}
impl Db {
    /// One statement without parameters, prepared once (a thousand agents' batches make tens
    /// of thousands of savepoints a second).
    pub(super) fn exec_cached(&self, sql: &str) -> Result<(), StoreError> {
        self.conn.prepare_cached(sql)?.execute([])?;
        Ok(())
    }

    /// A second connection, for reads only (after [`Db::open`] has migrated the file).
    pub(super) fn open_reader(path: &Path) -> Result<Self, StoreError> {
        let conn = Connection::open(path)?;
        conn.execute_batch("PRAGMA query_only = 1; PRAGMA cache_size = -16384;")?;
        conn.set_prepared_statement_cache_capacity(64);
        Ok(Self {
            conn,
            watermarks: Watermarks::default(),
        })
    }

    pub(super) fn open(path: &Path) -> Result<Self, StoreError> {
        let mut conn = Connection::open(path)?;
        conn.execute_batch(PRAGMAS)?;
        conn.set_prepared_statement_cache_capacity(64);
        migrate(&mut conn)?;
        Ok(Self {
            conn,
            watermarks: Watermarks::default(),
        })
    }
}

/// A text column read as one of our enums.
pub(super) fn named<T>(
    r: &rusqlite::Row<'_>,
    idx: usize,
    parse: fn(&str) -> Option<T>,
) -> rusqlite::Result<T> {
    let text: String = r.get(idx)?;
    parse(&text).ok_or_else(|| {
        rusqlite::Error::FromSqlConversionFailure(
            idx,
            rusqlite::types::Type::Text,
            format!("unknown value {text:?}").into(),
        )
    })
}

pub(super) fn contiguous_upto(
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
            let seqs = st
                .query_map(params![run, robot, stream.as_str()], |r| r.get::<_, i64>(0))?
                .collect::<Result<Vec<_>, _>>()?;
            Ok(upto_of(seqs.into_iter().map(|s| s as u64)))
        }
    }
}
