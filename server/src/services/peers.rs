//! What replicas on one PostgreSQL store tell each other (NOTIFY on the store): e-stops of the hall and of a run, the hall's e-stop cleared, parameter pushes, the live feed's news of runs and of their robots, so each replica's robots and viewers hear what happened on any other.

use convoy_proto::wire::ServerMsg;
use serde::{Deserialize, Serialize};

use crate::model::LiveMsg;
use crate::rules::latch::{Confirmation, EstopSource};
use crate::state::Shared;
use crate::store::Store;

/// NOTIFY carries at most 8000 bytes; news longer than this is not sent (the other
/// replicas' viewers see it at their next look at the API).
pub const MAX_PAYLOAD: usize = 7900;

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
    /// What the sender's e-stop latch says of some robots (sent the stop, confirmed), and
    /// its first press's time: each replica merges them into its own, so every replica's
    /// latch (and the one stored) has every robot's confirmation, whichever replica it is on.
    EstopRobots {
        since_s: f64,
        robots: std::collections::BTreeMap<String, Confirmation>,
    },
    /// A command for a robot connected to another replica (a run's start, parameters, a
    /// stop): the replica it is on sends it.
    Deliver { robot: String, msg: Box<ServerMsg> },
    /// A robot connected to the sending replica (or left it).
    Presence { robot: String, online: bool },
    /// The sending replica is alive (every second), and whether it has live viewers (the
    /// others pass it frames about their robots only then).
    Alive {
        #[serde(default)]
        viewers: bool,
    },
    /// A frame of the live feed (a run created or changing state, parameters pushed or
    /// acknowledged), encoded, for the other replicas' viewers.
    Live { frame: String },
    /// Frames about the sending replica's robots (telemetry, links, events), gathered for up
    /// to 50 ms, for the others' viewers.
    Frames { frames: Vec<String> },
}

/// News as it travels: which replica it is from (a replica hears its own too).
#[derive(Debug, Serialize, Deserialize)]
struct Envelope {
    from: u64,
    news: PeerNews,
}

/// Tells the other replicas, without waiting (the caller has robots to stop); news told
/// by one replica arrives in the order told. A store that cannot take it logs why; the
/// other replicas' agents are not reached then.
pub fn tell(store: &Store, from: u64, news: PeerNews) {
    let Some(payload) = payload(from, news) else {
        return;
    };
    if let Err(e) = store.notify_peers(payload) {
        tracing::error!(error = %e, "replicas: news not sent to the other replicas");
    }
}

/// News as NOTIFY carries it, if it fits ([`MAX_PAYLOAD`]).
pub fn payload(from: u64, news: PeerNews) -> Option<String> {
    let payload = serde_json::to_string(&Envelope { from, news }).ok()?;
    if payload.len() > MAX_PAYLOAD {
        tracing::debug!(
            bytes = payload.len(),
            "replicas: news too long for NOTIFY, not sent"
        );
        return None;
    }
    Some(payload)
}

/// Shows `msg` to this replica's viewers and to every other replica's.
pub fn share(s: &Shared, msg: &LiveMsg) {
    let frame = serde_json::to_string(msg).unwrap_or_default();
    s.hub.publish_text(frame.clone());
    if s.store.listen_peers_possible() {
        tell(&s.store, s.replica, PeerNews::Live { frame });
    }
}

/// Tells the other replicas that `robot` connected here (or left).
pub fn tell_presence(s: &Shared, robot: &str, online: bool) {
    if s.store.listen_peers_possible() {
        let news = PeerNews::Presence {
            robot: robot.to_string(),
            online,
        };
        tell(&s.store, s.replica, news);
    }
}

/// The other replicas' news, decoded, as it comes, with the replica it is from; None for a
/// store without replicas.
pub fn news(store: &Store, me: u64) -> Option<tokio::sync::mpsc::Receiver<(u64, PeerNews)>> {
    let mut raw = store.listen_peers()?;
    let (tx, rx) = tokio::sync::mpsc::channel(256);
    tokio::spawn(async move {
        while let Some(payload) = raw.recv().await {
            match serde_json::from_str::<Envelope>(&payload) {
                Ok(e) if e.from == me => {}
                Ok(e) => {
                    if tx.send((e.from, e.news)).await.is_err() {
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
