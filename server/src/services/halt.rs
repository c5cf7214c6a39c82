//! The convoy stops together: when a robot of a running run stops (its agent is lost, or its
//! e-stop zone, lost track or collision guard holds it standing for longer than a grace while
//! the robot ahead of it moves), the whole run is held, latched with the cause, like the hall's e-stop but for that run. Every
//! robot of it stands, keeping the run, until an operator resumes it (once every robot is back
//! online) or ends it. A robot offline for the server's `offline_abort` still aborts it.

pub use crate::model::Hold;
use crate::state::Shared;
pub use crate::state::holds::Holds;
use crate::store::EventRow;
use convoy_proto::FollowerState;
use convoy_proto::clock::unix_now_s;
use convoy_proto::wire::{EventKind, ServerMsg, Telemetry};

/// A robot standing this long for one of its own reasons holds its run.
pub const GRACE_S: f64 = 1.0;
/// The robot ahead moves at this speed or more (m/s).
const AHEAD_MOVING_MPS: f64 = 0.02;

/// Why a robot's telemetry says it stands of its own accord, if it does.
pub fn standing_cause(t: &Telemetry) -> Option<&'static str> {
    let standing = t.speed_mps.abs() < 0.01;
    match t.state {
        _ if t.held => None,
        FollowerState::Estop => Some("its e-stop zone holds it"),
        FollowerState::Lost => Some("it lost the robot ahead"),
        _ if t.guard_holding && standing => Some("its collision guard holds it"),
        _ => None,
    }
}

/// Holds every running run `robot` is in, for `cause`.
pub async fn hold_runs_of(s: &Shared, robot: &str, cause: &str) {
    let ids: Vec<(String, Vec<String>)> = {
        let running = s.running.lock().unwrap_or_else(|e| e.into_inner());
        running
            .iter()
            .filter(|(_, order)| order.iter().any(|r| r == robot))
            .map(|(id, order)| (id.clone(), order.clone()))
            .collect()
    };
    for (id, order) in ids {
        hold(s, &id, &order, robot, cause).await;
    }
}

/// Holds run `id` (once): every robot of it is told to stand; an event, a log line.
async fn hold(s: &Shared, id: &str, order: &[String], robot: &str, cause: &str) {
    let now = unix_now_s();
    let h = Hold {
        robot: robot.to_string(),
        cause: cause.to_string(),
        since_s: now,
    };
    if !s.holds.insert(id, h) {
        return;
    }
    for r in order {
        s.hub.send(
            r,
            ServerMsg::Hold {
                run: id.to_string(),
                on: true,
            },
        );
    }
    let detail = format!("convoy held: {robot} stopped ({cause})");
    tracing::warn!(run = %id, robot, cause, "convoy held: every robot of the run stands");
    let event = EventRow::new(Some(id.to_string()), EventKind::Held, detail).at(now);
    if let Err(e) = s.store.add_event(event).await {
        tracing::error!(run = %id, error = %e, "hold event not stored");
    }
}

/// Why a run cannot be resumed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ResumeError {
    #[error("run {0} is not held")]
    NotHeld(String),
    #[error("run {run} cannot resume: {} offline", .robots.join(", "))]
    Offline { run: String, robots: Vec<String> },
}

/// Releases a held run once every robot of it is online: the robots drive again.
pub async fn resume(s: &Shared, id: &str, order: &[String]) -> Result<Hold, ResumeError> {
    if s.holds.get(id).is_none() {
        return Err(ResumeError::NotHeld(id.to_string()));
    }
    let offline: Vec<String> = order
        .iter()
        .filter(|r| !s.hub.is_online(r))
        .cloned()
        .collect();
    if !offline.is_empty() {
        return Err(ResumeError::Offline {
            run: id.to_string(),
            robots: offline,
        });
    }
    let hold = s
        .holds
        .remove(id)
        .ok_or_else(|| ResumeError::NotHeld(id.to_string()))?;
    if let Ok(mut since) = s.holds.standing_since.lock() {
        for r in order {
            since.remove(r);
        }
    }
    for r in order {
        s.hub.send(
            r,
            ServerMsg::Hold {
                run: id.to_string(),
                on: false,
            },
        );
    }
    tracing::info!(run = %id, "convoy released: the run goes on");
    Ok(hold)
}

/// Forgets a run that ended.
pub fn forget(s: &Shared, id: &str) {
    s.holds.remove(id);
}

/// The monitor's look: a robot of a running run standing of its own accord for [`GRACE_S`]
/// holds its run. A follower counts only while the robot ahead of it moves (one waiting for
/// the robot ahead to start, or standing behind it at the end, has not stopped the convoy).
pub async fn check_standing(s: &Shared, now_s: f64) {
    let runs: Vec<Vec<String>> = {
        let running = s.running.lock().unwrap_or_else(|e| e.into_inner());
        running.values().cloned().collect()
    };
    let telemetry = |robot: &str| s.hub.state(robot).and_then(|(_, t)| t);
    let mut due = Vec::new();
    {
        let mut since = s
            .holds
            .standing_since
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        for order in &runs {
            for (k, robot) in order.iter().enumerate() {
                let ahead_moves = k == 0
                    || order
                        .get(k - 1)
                        .and_then(|a| telemetry(a))
                        .is_some_and(|t| t.speed_mps.abs() >= AHEAD_MOVING_MPS);
                let cause = telemetry(robot)
                    .and_then(|t| standing_cause(&t))
                    .filter(|_| ahead_moves);
                match cause {
                    Some(c) => {
                        let from = *since.entry(robot.clone()).or_insert(now_s);
                        if now_s - from >= GRACE_S {
                            due.push((robot.clone(), c));
                        }
                    }
                    None => {
                        since.remove(robot);
                    }
                }
            }
        }
    }
    for (robot, cause) in due {
        hold_runs_of(s, &robot, cause).await;
    }
}
