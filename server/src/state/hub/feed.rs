//! The live feed for browsers (lossy: a slow browser misses messages, never blocks anyone),
//! and frames about robots here for the other replicas' viewers while they have any.

use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, Ordering};

use axum::extract::ws::Utf8Bytes;
use tokio::sync::{broadcast, mpsc};

use crate::model::LiveMsg;

/// The live feed's queues: one broadcast to this server's browsers, one to the other replicas.
#[derive(Debug)]
pub(super) struct LiveFeed {
    live: broadcast::Sender<Utf8Bytes>,
    /// Frames about robots here, for the other replicas' viewers (the replicas service).
    to_peers: OnceLock<mpsc::Sender<Utf8Bytes>>,
    /// Some other replica has viewers now: frames go to `to_peers`.
    peers_watching: AtomicBool,
}

impl LiveFeed {
    /// A feed keeping `queue` messages per browser.
    pub(super) fn new(queue: usize) -> Self {
        Self {
            live: broadcast::channel(queue).0,
            to_peers: OnceLock::new(),
            peers_watching: AtomicBool::new(false),
        }
    }

    pub(super) fn clients(&self) -> usize {
        self.live.receiver_count()
    }

    pub(super) fn set_to_peers(&self, to_peers: mpsc::Sender<Utf8Bytes>) {
        let _ = self.to_peers.set(to_peers);
    }

    pub(super) fn set_peers_watching(&self, watching: bool) {
        self.peers_watching.store(watching, Ordering::Relaxed);
    }

    /// `msg` to the browsers here, and to the other replicas while they have viewers (a full
    /// queue drops the frame). Encoded once for all.
    pub(super) fn publish(&self, msg: &LiveMsg) {
        let here = self.live.receiver_count() > 0;
        let peers = self
            .to_peers
            .get()
            .filter(|_| self.peers_watching.load(Ordering::Relaxed) && msg.is_of_a_robot_here());
        if !here && peers.is_none() {
            return;
        }
        let text = Utf8Bytes::from(serde_json::to_string(msg).unwrap_or_default());
        if let Some(p) = peers {
            let _ = p.try_send(text.clone());
        }
        if here {
            let _ = self.live.send(text);
        }
    }

    /// A frame already encoded (another replica's) to every browser here.
    pub(super) fn publish_text(&self, text: String) {
        if self.live.receiver_count() > 0 {
            let _ = self.live.send(Utf8Bytes::from(text));
        }
    }

    pub(super) fn subscribe(&self) -> broadcast::Receiver<Utf8Bytes> {
        self.live.subscribe()
    }
}
