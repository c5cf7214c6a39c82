//! Connections to PostgreSQL: opened within a timeout, and the schema migrated under an
//! advisory lock so replicas starting together migrate once.

use std::time::Duration;

use tokio_postgres::{Client, Config, NoTls};

use crate::store::migrations;
use crate::store::types::StoreError;

/// How long a connection attempt may take before the database counts as unreachable.
pub(super) const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);

/// Record batches and clock offsets waiting for the writer; past this, callers wait their
/// turn (backpressure). Also the most one commit takes.
pub(super) const QUEUE: usize = 8192;

/// How long record writes gather before their commit (as the SQLite store's).
pub(super) const RECORD_WINDOW: Duration = Duration::from_millis(100);

/// The lock that serialises replicas migrating one database at once.
pub(super) const MIGRATION_LOCK: i64 = 0x636f_6e76_6f79; // "convoy"

/// Connects, with the connection's task on the current runtime.
pub(super) async fn open_client(config: &Config) -> Result<Client, StoreError> {
    let (client, connection) = tokio::time::timeout(CONNECT_TIMEOUT, config.connect(NoTls))
        .await
        .map_err(|_| StoreError::PgUnavailable {
            reason: "database unreachable",
            detail: format!("no answer in {} s", CONNECT_TIMEOUT.as_secs()),
        })??;
    tokio::spawn(async move {
        if let Err(e) = connection.await {
            tracing::warn!(error = %e, "store: the PostgreSQL connection ended");
        }
    });
    Ok(client)
}

/// Applies the migrations not yet applied, in one transaction, holding a lock so replicas
/// starting together take turns.
pub(super) async fn migrate(client: &mut Client) -> Result<(), StoreError> {
    let tx = client.transaction().await?;
    tx.query("SELECT pg_advisory_xact_lock($1)", &[&MIGRATION_LOCK])
        .await?;
    tx.batch_execute(migrations::HISTORY_TABLE).await?;
    let applied: Option<i64> = tx
        .query_one("SELECT MAX(version) FROM schema_migrations", &[])
        .await?
        .get(0);
    let now = convoy_proto::clock::unix_now_s();
    for m in migrations::pending(applied)? {
        tx.batch_execute(m.postgres).await?;
        tx.execute(
            "INSERT INTO schema_migrations (version, name, applied_at) VALUES ($1, $2, $3)",
            &[&m.version, &m.name, &now],
        )
        .await?;
        tracing::info!(
            version = m.version,
            name = m.name,
            "store: migration applied"
        );
    }
    tx.commit().await?;
    Ok(())
}
