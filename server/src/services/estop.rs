//! The latched e-stop at work: pressing it (button, key, API, or a robot stopping itself),
//! robots' confirmations as their telemetry comes in, keeping it in the store so a restart
//! does not clear it, and an operator's clearing. The latch itself is [`crate::rules::latch`].

use std::collections::{BTreeMap, HashSet};
use std::sync::atomic::Ordering;

use convoy_proto::clock::unix_now_s;
use convoy_proto::wire::EventKind;

use crate::error::ApiError;
use crate::model::{LiveMsg, RunState};
pub use crate::rules::latch::{Confirmation, EstopSource, Latch, STILL_MPS};
use crate::rules::tokens::Principal;
use crate::services::peers::PeerNews;
use crate::state::Shared;
pub use crate::state::estop::EstopState;
use crate::store::EventRow;

/// The store's key for the latch.
const META_KEY: &str = "estop";

/// Reads the latch from the store at start: an e-stop survives a restart.
pub async fn load(s: &Shared) {
    match s.store.meta(META_KEY).await {
        Ok(Some(text)) => match serde_json::from_str::<Latch>(&text) {
            Ok(latch) => {
                tracing::warn!(since_s = latch.since_s, by = %latch.by, "the hall is e-stopped (from before the restart); an operator clears it");
                s.estop.set(Some(latch));
            }
            Err(e) => {
                // Unreadable: stay stopped rather than forget it.
                tracing::error!(error = %e, "e-stop latch unreadable; kept as an e-stop");
                s.estop
                    .set(Some(Latch::new(unix_now_s(), EstopSource::Api, "unknown")));
            }
        },
        Ok(None) => {}
        Err(e) => tracing::error!(error = %e, "cannot read the e-stop latch"),
    }
}

/// How long a changed latch waits before it is shown and stored, gathering the changes behind
/// it: a hall of a thousand robots confirming their stops is a few writes of the latch, not a
/// thousand.
const SETTLE: std::time::Duration = std::time::Duration::from_millis(100);

/// The latch changed (a robot confirmed, one connected while latched): shown to the viewers
/// and stored within [`SETTLE`], with whatever else changed meanwhile.
fn changed(s: &Shared) {
    if s.estop.change_pending.swap(true, Ordering::AcqRel) {
        return;
    }
    let s = s.clone();
    tokio::spawn(async move {
        tokio::time::sleep(SETTLE).await;
        s.estop.change_pending.store(false, Ordering::Release);
        if let Some(latch) = s.estop.get() {
            s.hub.publish(&LiveMsg::Estop {
                robots: Vec::new(),
                latch: Some(latch),
            });
        }
        tell_peers(&s);
        save(&s).await;
    });
}

/// Tells the other replicas what changed in the latch here (robots sent the stop, their
/// confirmations), in as many notices as it takes to keep each under NOTIFY's limit.
fn tell_peers(s: &Shared) {
    if !s.store.listen_peers_possible() {
        return;
    }
    let Some((since_s, news)) = s.estop.untold() else {
        return;
    };
    for robots in notices(news) {
        crate::services::peers::tell(
            &s.store,
            s.replica,
            PeerNews::EstopRobots { since_s, robots },
        );
    }
}

/// The latch's news split into parts that each fit in one notice to the other replicas.
fn notices(news: BTreeMap<String, Confirmation>) -> Vec<BTreeMap<String, Confirmation>> {
    // A robot's entry is its name and two times: well under this many bytes in JSON.
    const ENTRY_BYTES: usize = 80;
    let mut parts = vec![BTreeMap::new()];
    let mut bytes = 0;
    for (robot, c) in news {
        bytes += robot.len() + ENTRY_BYTES;
        if bytes > crate::services::peers::MAX_PAYLOAD - 500 {
            parts.push(BTreeMap::new());
            bytes = robot.len() + ENTRY_BYTES;
        }
        if let Some(part) = parts.last_mut() {
            part.insert(robot, c);
        }
    }
    parts.retain(|p| !p.is_empty());
    parts
}

/// Stores the latch as it is now (none once cleared).
async fn save(s: &Shared) {
    let _turn = s.estop.saving.lock().await;
    let latch = s.estop.get();
    let text = latch.map(|l| serde_json::to_string(&l).unwrap_or_default());
    if let Err(e) = s.store.set_meta(META_KEY, text).await {
        // The latch in memory holds the hall stopped; only a restart before the store
        // writes again could lose it.
        tracing::error!(error = %e, "e-stop latch not stored");
    }
}

/// Robots named in a log line: the first few and how many more (a hall has a thousand).
pub fn few(robots: &[String]) -> String {
    const NAMED: usize = 8;
    let mut s = robots
        .iter()
        .take(NAMED)
        .map(String::as_str)
        .collect::<Vec<_>>()
        .join(", ");
    if robots.len() > NAMED {
        s.push_str(&format!(" and {} more", robots.len() - NAMED));
    }
    s
}

/// E-stops the hall: every connected robot is sent the stop ahead of anything queued, every
/// running run aborts, and the latch is set (or, if set, keeps its first press and adds the
/// robots). Works while the store cannot write: the robots stop first.
pub async fn trigger(s: &Shared, source: EstopSource, by: &str) -> Latch {
    let news = PeerNews::HallEstop {
        source,
        by: by.to_string(),
    };
    crate::services::peers::tell(&s.store, s.replica, news);
    let detail = format!("{} by {by}", source.as_str());
    let said = |robots: &[String]| {
        s.metrics.estop();
        tracing::warn!(target: "convoy::audit", robots = robots.len(), names = %few(robots),
            source = source.as_str(), by, "e-stop");
    };
    let (robots, latch) = stop_here(s, (source, by), &detail, true, said).await;
    tell_peers(s);
    save(s).await;
    s.hub.publish(&LiveMsg::Estop {
        robots,
        latch: Some(latch.clone()),
    });
    latch
}

/// Stops every robot connected here (those driving a run first) and says so (`said`, before
/// anything waits), latches (a new latch, or the one held with these robots added; `again`
/// counts the press) and aborts the runs this replica runs. The robots sent it, and the latch.
async fn stop_here(
    s: &Shared,
    (source, by): (EstopSource, &str),
    detail: &str,
    again: bool,
    said: impl FnOnce(&[String]),
) -> (Vec<String>, Latch) {
    let driving: HashSet<String> = s
        .running
        .lock()
        .map(|r| r.values().flatten().cloned().collect())
        .unwrap_or_default();
    let robots = s.hub.estop_all(&driving);
    said(&robots);
    let now = unix_now_s();
    let mut latch = s.estop.get().map_or_else(
        || Latch::new(now, source, by),
        |mut l| {
            l.again += u32::from(again);
            l
        },
    );
    for r in &robots {
        latch.sent(r, now);
    }
    s.estop.set(Some(latch.clone()));
    for id in abort_running(s, detail, by, now).await {
        if !latch.runs.contains(&id) {
            latch.runs.push(id);
        }
    }
    s.estop.set(Some(latch.clone()));
    (robots, latch)
}

/// Aborts every run this server runs, each with an e-stop event; gives their ids.
async fn abort_running(s: &Shared, detail: &str, by: &str, now: f64) -> Vec<String> {
    let running: Vec<_> = s
        .running
        .lock()
        .map(|r| r.keys().cloned().collect())
        .unwrap_or_default();
    for id in &running {
        let event = EventRow::new(Some(id.clone()), EventKind::Estop, detail)
            .at(now)
            .by(by);
        if let Err(e) = s.store.add_event(event).await {
            tracing::error!(run = %id, error = %e, "e-stop event not stored");
        }
        match crate::services::runs::find_run(s.store(), id).await {
            Ok(run) => {
                if let Err(e) = crate::services::runs::set_state(s, &run, RunState::Aborted).await {
                    tracing::error!(run = %id, error = %e, "run not marked aborted");
                }
            }
            Err(e) => tracing::error!(run = %id, error = %e, "e-stopped run not found"),
        }
        // Whatever the store said, the run is over for the supervisor.
        if let Ok(mut r) = s.running.lock() {
            r.remove(id);
        }
    }
    running
}

/// A robot's telemetry: confirms its stop once its wheels are at zero; a follower that
/// stopped itself (its emergency zone) e-stops the hall. Cheap when not latched.
pub fn observe(s: &Shared, robot: &str, t: &convoy_proto::wire::Telemetry) {
    if t.state == convoy_proto::FollowerState::Estop
        && !s.estop.is_latched()
        && s.running
            .lock()
            .is_ok_and(|r| r.values().any(|order| order.iter().any(|x| x == robot)))
    {
        // One latch for a burst of reports (several robots, several scans).
        if !s.estop.robot_pending.swap(true, Ordering::AcqRel) {
            let (s, robot) = (s.clone(), robot.to_string());
            tokio::spawn(async move {
                trigger(&s, EstopSource::Robot, &robot).await;
                s.estop.robot_pending.store(false, Ordering::Release);
            });
        }
        return;
    }
    if !s.estop.is_latched() {
        return;
    }
    if s.estop
        .update(|l| l.observe(robot, t.speed_mps, unix_now_s()))
    {
        tracing::info!(robot, "e-stop confirmed: wheels at zero");
        changed(s);
    }
}

/// E-stops one run: its connected robots are sent the stop ahead of anything queued, then
/// the run is aborted (if it was not over). Works while the store cannot write: the robots
/// stop first. The robots sent it.
pub async fn trigger_run(s: &Shared, run: &crate::model::RunRow, by: &str) -> Vec<String> {
    let robots = s.hub.estop_these(&run.order);
    let news = PeerNews::RunEstop {
        run: run.id.clone(),
        robots: run.order.clone(),
        by: by.to_string(),
    };
    crate::services::peers::tell(&s.store, s.replica, news);
    s.metrics.estop();
    tracing::warn!(target: "convoy::audit", run = %run.id, robots = %few(&robots), by, "run e-stop");
    if !run.state.is_over() {
        let event = EventRow::new(
            Some(run.id.clone()),
            EventKind::Estop,
            format!("run e-stop by {by}"),
        )
        .at(unix_now_s())
        .by(by);
        if let Err(e) = s.store.add_event(event).await {
            tracing::error!(run = %run.id, error = %e, "e-stop event not stored");
        }
        if let Err(e) = crate::services::runs::set_state(s, run, RunState::Aborted).await {
            tracing::error!(run = %run.id, error = %e, "run not marked aborted");
        }
        if let Ok(mut r) = s.running.lock() {
            r.remove(&run.id);
        }
    }
    robots
}

/// An agent connected: while latched it is sent the stop too, and must confirm.
pub fn on_connect(s: &Shared, robot: &str) {
    if !s.estop.is_latched() {
        return;
    }
    s.hub.estop_these(&[robot.to_string()]);
    if s.estop.update(|l| {
        let known = l.robots.contains_key(robot);
        l.sent(robot, unix_now_s());
        !known
    }) {
        changed(s);
    }
}

/// Why the latch could not be cleared, or why something may not start.
#[derive(Debug, thiserror::Error)]
pub enum EstopError {
    #[error("the hall is not e-stopped")]
    NotLatched,
    /// The latch in force, described.
    #[error("{0}; an operator clears the e-stop first")]
    Latched(String),
    #[error(transparent)]
    Store(#[from] crate::store::StoreError),
}

impl From<EstopError> for ApiError {
    fn from(e: EstopError) -> Self {
        match e {
            EstopError::Store(e) => ApiError::from(e),
            e => ApiError::Conflict(e.to_string()),
        }
    }
}

/// Clears the latch (an operator's action, audited with what the latch was): runs may start
/// again; nothing moves until one does.
pub async fn clear(s: &Shared, who: &Principal) -> Result<Latch, EstopError> {
    let Some(latch) = s.estop.get() else {
        return Err(EstopError::NotLatched);
    };
    {
        // Not between a pending store of the latch and its clearing.
        let _turn = s.estop.saving.lock().await;
        s.store.set_meta(META_KEY, None).await?;
        s.estop.set(None);
    }
    let news = PeerNews::EstopCleared {
        by: who.name.clone(),
    };
    crate::services::peers::tell(&s.store, s.replica, news);
    let unconfirmed: Vec<&str> = latch
        .robots
        .iter()
        .filter(|(_, c)| c.stopped_s.is_none())
        .map(|(r, _)| r.as_str())
        .collect();
    let detail = format!(
        "{}; unconfirmed: {}",
        latch.describe(),
        if unconfirmed.is_empty() {
            "none".to_string()
        } else {
            unconfirmed.join(", ")
        }
    );
    crate::services::audit::record(s.store(), who, None, "clear e-stop", detail).await;
    s.hub.publish(&LiveMsg::Estop {
        robots: Vec::new(),
        latch: None,
    });
    Ok(latch)
}

/// Refused while the hall is e-stopped: nothing starts before an operator clears it.
pub fn refuse_while_latched(s: &Shared) -> Result<(), EstopError> {
    match s.estop.get() {
        Some(latch) => Err(EstopError::Latched(latch.describe())),
        None => Ok(()),
    }
}

/// Another replica's hall e-stop: the robots connected here are stopped, the runs this
/// replica runs aborted, and the latch held in memory and shown to this replica's viewers
/// (the replica where it was pressed stores the latch).
pub async fn on_peer_hall(s: &Shared, source: EstopSource, by: &str) {
    let detail = format!("{} by {by} on another replica", source.as_str());
    let said = |robots: &[String]| {
        tracing::warn!(robots = robots.len(), names = %few(robots), by,
            "e-stop from another replica");
    };
    let (robots, latch) = stop_here(s, (source, by), &detail, false, said).await;
    tell_peers(s);
    s.hub.publish(&LiveMsg::Estop {
        robots,
        latch: Some(latch),
    });
}

/// Another replica's latch, in part: merged into this one's (shown and stored if it
/// changed anything), so each replica's latch has every robot's confirmation.
pub fn on_peer_latch(s: &Shared, since_s: f64, robots: &BTreeMap<String, Confirmation>) {
    if !s.estop.is_latched() {
        tracing::debug!(
            robots = robots.len(),
            "latch news from another replica while not latched; ignored"
        );
        return;
    }
    s.estop
        .told
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .extend(robots.iter().map(|(r, c)| (r.clone(), *c)));
    if s.estop.update(|l| l.merge(since_s, robots)) {
        changed(s);
    }
}

/// Another replica's e-stop of a run: its robots connected here are stopped.
pub fn on_peer_run(s: &Shared, run: &str, robots: Vec<String>, by: &str) {
    let sent = s.hub.estop_these(&robots);
    tracing::warn!(run, robots = %few(&sent), by, "run e-stop from another replica");
    if let Ok(mut r) = s.running.lock() {
        r.remove(run);
    }
}

/// Another replica's operator cleared the hall's e-stop.
pub fn on_peer_cleared(s: &Shared, by: &str) {
    tracing::info!(by, "e-stop cleared on another replica");
    s.estop.set(None);
    s.hub.publish(&LiveMsg::Estop {
        robots: Vec::new(),
        latch: None,
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_thousand_robots_news_goes_in_notices_that_each_fit_and_together_hold_it_all() {
        // Long names and times at full precision: the largest entries a hall sends.
        let news: BTreeMap<String, Confirmation> = (0..1000)
            .map(|i| {
                let sent_s = 1_798_055_242.871_512_3 + f64::from(i) * 1e-7;
                let stopped_s = (i % 3 != 0).then_some(sent_s + 0.123_456_789);
                (
                    format!("hall-7-robot-{i:04}"),
                    Confirmation { sent_s, stopped_s },
                )
            })
            .collect();
        let parts = notices(news.clone());
        assert!(parts.len() > 1, "a thousand robots fit in one notice?");
        let mut together = BTreeMap::new();
        for robots in parts {
            let news = PeerNews::EstopRobots {
                since_s: 1_798_055_242.5,
                robots: robots.clone(),
            };
            assert!(
                crate::services::peers::payload(u64::MAX, news).is_some(),
                "a notice of {} robots is over NOTIFY's limit",
                robots.len()
            );
            together.extend(robots);
        }
        assert_eq!(together, news);
        assert!(notices(BTreeMap::new()).is_empty());
    }
}
