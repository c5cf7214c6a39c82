//! The PostgreSQL store's handle: the API's connection (made again when it closes), the
//! writer's queue and the notices for the other replicas.

use std::sync::Arc;

use tokio::sync::{Mutex, mpsc};
use tokio_postgres::{Client, Config, Row};

use super::client::*;
use super::peers::*;
use super::writer::*;
use crate::store::postgres_errors::redacted;
use crate::store::types::StoreError;

/// The PostgreSQL store's handle.
pub(crate) struct Pg {
    pub(super) config: Config,
    /// The API's connection; replaced when it closes.
    pub(super) client: Mutex<Option<Arc<Client>>>,
    pub(super) writer: mpsc::Sender<Gathered>,
    /// News for the other replicas, sent in order from a connection of its own.
    pub(super) notices: mpsc::Sender<String>,
    /// A connection listens for the other replicas' news now.
    pub(super) listening: Arc<std::sync::atomic::AtomicBool>,
}

impl std::fmt::Debug for Pg {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pg")
            .field("hosts", &self.config.get_hosts())
            .field("dbname", &self.config.get_dbname())
            .finish_non_exhaustive()
    }
}

impl Pg {
    /// Connects to `url`, applies the migrations and starts the writer.
    pub(crate) async fn connect(url: &str) -> Result<Self, StoreError> {
        let config: Config = url.parse().map_err(StoreError::from)?;
        let mut client = open_client(&config).await?;
        migrate(&mut client).await?;
        let writer_client = open_client(&config).await?;
        let (writer, rx) = mpsc::channel(QUEUE);
        tokio::spawn(write_loop(config.clone(), Some(writer_client), rx));
        let (notices, notices_rx) = mpsc::channel(NOTICES);
        tokio::spawn(notify_loop(config.clone(), notices_rx));
        tracing::info!(url = %redacted(url), "store: PostgreSQL");
        Ok(Self {
            config,
            client: Mutex::new(Some(Arc::new(client))),
            writer,
            notices,
            listening: Arc::default(),
        })
    }

    /// The API's connection, connected again if it closed.
    pub(super) async fn client(&self) -> Result<Arc<Client>, StoreError> {
        let mut slot = self.client.lock().await;
        if let Some(c) = slot.as_ref()
            && !c.is_closed()
        {
            return Ok(c.clone());
        }
        *slot = None;
        let c = Arc::new(open_client(&self.config).await?);
        *slot = Some(c.clone());
        Ok(c)
    }

    pub(super) async fn execute(
        &self,
        sql: &str,
        params: &[&(dyn tokio_postgres::types::ToSql + Sync)],
    ) -> Result<u64, StoreError> {
        Ok(self.client().await?.execute(sql, params).await?)
    }

    pub(super) async fn query(
        &self,
        sql: &str,
        params: &[&(dyn tokio_postgres::types::ToSql + Sync)],
    ) -> Result<Vec<Row>, StoreError> {
        Ok(self.client().await?.query(sql, params).await?)
    }

    pub(crate) async fn probe(&self, now: f64) -> Result<(), StoreError> {
        self.execute(
            "INSERT INTO meta (key, value) VALUES ('probe', $1)
             ON CONFLICT (key) DO UPDATE SET value = EXCLUDED.value",
            &[&now.to_string()],
        )
        .await?;
        Ok(())
    }
}

impl Pg {
    /// Queues news for every server listening on this database (to this server too): sent
    /// in the order queued (`pg_notify`, from the notices' own connection). Refused when
    /// [`NOTICES`] wait already (the database is away or slow).
    pub(crate) fn notify(&self, payload: String) -> Result<(), StoreError> {
        self.notices
            .try_send(payload)
            .map_err(|_| StoreError::PgUnavailable {
                reason: "database unreachable",
                detail: format!("{NOTICES} notices for the other replicas wait already"),
            })
    }

    /// What servers on this database notify, from a connection of its own that listens
    /// (made again, and listening again, when it closes; what was notified meanwhile is
    /// lost, as PostgreSQL keeps no notification for a listener that is away).
    pub(crate) fn listen(&self) -> mpsc::Receiver<String> {
        let (tx, rx) = mpsc::channel(1024);
        tokio::spawn(listen_loop(self.config.clone(), tx, self.listening.clone()));
        rx
    }

    /// Whether a connection listens for the other replicas' news now.
    pub(crate) fn listening(&self) -> bool {
        self.listening.load(std::sync::atomic::Ordering::Acquire)
    }
}

/// News for the other replicas waiting to be sent; past this, news is refused.
pub(super) const NOTICES: usize = 4096;
