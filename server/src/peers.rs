//! What replicas on one PostgreSQL store tell each other (NOTIFY on the store): e-stops of the hall and of a run, and the hall's e-stop cleared, so a stop pressed on any replica reaches the robots connected to every one.

use serde::{Deserialize, Serialize};

use crate::latch::EstopSource;
use crate::store::Store;

/// News for the other replicas.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum PeerNews {
    /// The hall was e-stopped.
    HallEstop { source: EstopSource, by: String },
    /// A run was e-stopped: its robots (a replica that is not its own knows them from this).
    RunEstop {
        run: String,
        robots: Vec<String>,
        by: String,
    },
    /// An operator cleared the hall's e-stop.
    EstopCleared { by: String },
}

/// News as it travels: which replica it is from (a replica hears its own too).
#[derive(Debug, Serialize, Deserialize)]
struct Envelope {
    from: u64,
    news: PeerNews,
}

/// This process's name among the replicas, random at start.
pub fn replica_id() -> u64 {
    use std::hash::BuildHasher;
    std::collections::hash_map::RandomState::new().hash_one((
        std::process::id(),
        convoy_proto::clock::unix_now_s().to_bits(),
    ))
}

/// Tells the other replicas, without waiting (the caller has robots to stop). A store that
/// cannot take it logs why; the replicas' own agents are not reached then.
pub fn tell(store: &Store, from: u64, news: PeerNews) {
    let Ok(payload) = serde_json::to_string(&Envelope { from, news }) else {
        return;
    };
    let store = store.clone();
    tokio::spawn(async move {
        if let Err(e) = store.notify_peers(&payload).await {
            tracing::error!(error = %e, "replicas: news not sent to the other replicas");
        }
    });
}

/// The other replicas' news, decoded, as it comes; None for a store without replicas.
pub fn news(store: &Store, me: u64) -> Option<tokio::sync::mpsc::Receiver<PeerNews>> {
    let mut raw = store.listen_peers()?;
    let (tx, rx) = tokio::sync::mpsc::channel(256);
    tokio::spawn(async move {
        while let Some(payload) = raw.recv().await {
            match serde_json::from_str::<Envelope>(&payload) {
                Ok(e) if e.from == me => {}
                Ok(e) => {
                    if tx.send(e.news).await.is_err() {
                        return;
                    }
                }
                Err(e) => tracing::warn!(error = %e, "replicas: news not understood, ignored"),
            }
        }
    });
    Some(rx)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn news_travels_as_tagged_json() {
        let e = Envelope {
            from: 7,
            news: PeerNews::RunEstop {
                run: "run-1".into(),
                robots: vec!["smr8".into()],
                by: "ana".into(),
            },
        };
        let text = serde_json::to_string(&e).unwrap_or_default();
        assert_eq!(
            text,
            r#"{"from":7,"news":{"type":"run_estop","run":"run-1","robots":["smr8"],"by":"ana"}}"#
        );
        let back: Envelope = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(back.news, e.news);
    }
}
