//! News between replicas: NOTIFY from a connection of its own, in order, and a listener
//! that connects and listens again when its connection closes.

use std::sync::Arc;
use std::time::Duration;

use tokio::sync::mpsc;
use tokio_postgres::{Client, Config, NoTls};

use super::client::*;
use crate::store::types::StoreError;

/// The channel replicas speak on (`NOTIFY convoy_peers`).
pub(crate) const PEER_CHANNEL: &str = "convoy_peers";

/// Sends the queued notices in order: what waits goes in one statement (PostgreSQL
/// delivers a transaction's notifications in the order they were made). Notices that cannot
/// be sent (the database away) are dropped, as a listener that is away loses them too.
pub(super) async fn notify_loop(config: Config, mut rx: mpsc::Receiver<String>) {
    let mut client: Option<Client> = None;
    let mut said_away = false;
    let mut batch = Vec::new();
    while rx.recv_many(&mut batch, 256).await > 0 {
        if client.as_ref().is_none_or(Client::is_closed) {
            client = open_client(&config).await.ok();
        }
        let sent = match &client {
            Some(c) => c
                .execute(
                    "SELECT pg_notify($1, n) FROM UNNEST($2::text[]) AS n",
                    &[&PEER_CHANNEL, &batch],
                )
                .await
                .map_err(StoreError::from),
            None => Err(StoreError::PgUnavailable {
                reason: "database unreachable",
                detail: "cannot connect".into(),
            }),
        };
        match sent {
            Ok(_) if said_away => {
                tracing::info!("replicas: news reaches the other replicas again");
                said_away = false;
            }
            Ok(_) => {}
            Err(e) if !said_away => {
                tracing::error!(error = %e, lost = batch.len(),
                    "replicas: news not sent to the other replicas");
                said_away = true;
            }
            Err(_) => {}
        }
        batch.clear();
    }
}

/// See [`Pg::listen`]: until the receiver is dropped.
pub(super) async fn listen_loop(
    config: Config,
    tx: mpsc::Sender<String>,
    listening: Arc<std::sync::atomic::AtomicBool>,
) {
    let mut said_away = false;
    while !tx.is_closed() && listen_once(&config, &tx, &mut said_away, &listening).await {
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// One listening connection, until it ends: false once the receiver is dropped.
pub(super) async fn listen_once(
    config: &Config,
    tx: &mpsc::Sender<String>,
    said_away: &mut bool,
    listening: &std::sync::atomic::AtomicBool,
) -> bool {
    use futures_util::StreamExt;
    use std::sync::atomic::Ordering;
    let connected = tokio::time::timeout(CONNECT_TIMEOUT, config.connect(NoTls)).await;
    let Ok(Ok((client, mut connection))) = connected else {
        if !*said_away {
            tracing::warn!("replicas: cannot listen on the store; trying again");
            *said_away = true;
        }
        tokio::time::sleep(Duration::from_secs(1)).await;
        return true;
    };
    let sql = format!("LISTEN {PEER_CHANNEL}");
    let mut messages = futures_util::stream::poll_fn(move |cx| connection.poll_message(cx));
    let answered = {
        // The connection is polled (by `messages`) for LISTEN to be answered.
        let mut listen = std::pin::pin!(client.batch_execute(&sql));
        loop {
            tokio::select! {
                r = &mut listen => break r.is_ok(),
                m = messages.next() => if m.is_none() { break false },
            }
        }
    };
    if !answered {
        return true;
    }
    if *said_away {
        tracing::info!("replicas: listening on the store again");
        *said_away = false;
    }
    listening.store(true, Ordering::Release);
    while let Some(m) = messages.next().await {
        match m {
            Ok(tokio_postgres::AsyncMessage::Notification(n)) => {
                if tx.send(n.payload().to_string()).await.is_err() {
                    listening.store(false, Ordering::Release);
                    return false;
                }
            }
            Ok(_) => {}
            Err(e) => {
                tracing::warn!(error = %e, "replicas: the listening connection ended");
                break;
            }
        }
    }
    listening.store(false, Ordering::Release);
    *said_away = true;
    drop(client);
    true
}
