//! Keeps every running run true to its robots. A run finishes by itself once the leader
//! reported its route done and every robot is still. A robot that connects (after a restart of
//! either side) is reconciled with its running runs: a follower resumes; a leader that is not
//! driving the route any more ends the run as aborted, with the reason. A run whose robot has
//! been offline for [`OFFLINE_ABORT`] (by default) is aborted too: a run is never left `running` with
//! nobody driving. Driven by events (a route done, telemetry while one waits, a connection)
//! and by the deadlines of offline robots, not by polling the store.

use std::sync::Arc;
use std::time::Duration;

use convoy_proto::wire::ServerMsg;
use tokio::sync::mpsc;

use crate::model::{RunRow, RunState};
use crate::services::runs::{current_params, find_run, role_in, set_state_because};
use crate::state::Shared;

/// A robot slower than this counts as still.
const STILL_MPS: f64 = 0.01;

pub use crate::state::OFFLINE_ABORT;

pub use crate::state::Wake;

/// Runs until the server stops.
pub async fn run(s: Shared, wake: Arc<Wake>) {
    loop {
        let next = next_deadline(&s);
        tokio::select! {
            () = wake.0.notified() => {}
            () = tokio::time::sleep(next) => {}
        }
        let waiting: Vec<String> = s
            .route_done
            .lock()
            .map(|d| d.iter().cloned().collect())
            .unwrap_or_default();
        for id in waiting {
            if let Err(e) = finish_if_still(&s, &id).await {
                tracing::error!(run = %id, error = %e, "cannot finish run");
            }
        }
        abort_abandoned(&s).await;
    }
}

/// Until the first robot of a running run reaches the server's `offline_abort` (an hour when none is
/// offline: a connection or disconnection wakes the supervisor anyway).
fn next_deadline(s: &Shared) -> Duration {
    let running = s.running.lock().unwrap_or_else(|e| e.into_inner());
    running
        .values()
        .flatten()
        .filter_map(|r| s.hub.offline_for(r))
        .map(|off| s.offline_abort.saturating_sub(off))
        .min()
        .unwrap_or(Duration::from_secs(3600))
        .max(Duration::from_millis(100))
}

/// Aborts running runs with a robot offline for the server's `offline_abort`.
async fn abort_abandoned(s: &Shared) {
    let gone: Vec<(String, String)> = {
        let running = s.running.lock().unwrap_or_else(|e| e.into_inner());
        running
            .iter()
            .filter_map(|(id, order)| {
                let r = order
                    .iter()
                    .find(|r| s.hub.offline_for(r).is_some_and(|d| d >= s.offline_abort))?;
                Some((id.clone(), r.clone()))
            })
            .collect()
    };
    for (id, robot) in gone {
        let reason = format!(
            "{robot} has been offline for {:.0} s",
            s.offline_abort.as_secs_f64()
        );
        if let Ok(run) = find_run(s.store(), &id).await {
            abort(s, &run, &reason).await;
        }
    }
}

/// Ends a running run as aborted, with the reason in its events and the log, and tells its
/// robots to stop.
pub async fn abort(s: &Shared, run: &RunRow, reason: &str) {
    tracing::warn!(run = %run.id, reason, "run aborted");
    for robot in &run.order {
        s.hub.send(
            robot,
            ServerMsg::StopRun {
                run: run.id.clone(),
            },
        );
    }
    if let Err(e) = set_state_because(s, run, RunState::Aborted, reason).await {
        tracing::error!(run = %run.id, error = %e, "cannot mark the run aborted");
    }
    forget(s, &run.id);
}

/// A robot carrying out a run this server does not run (another replica started it, and
/// the robot came here, say because that replica went away): if the store has the run
/// running with the robot in it, this server runs it from now on.
async fn adopt(s: &Shared, robot: &str, id: &str) {
    let known = s.running.lock().map(|r| r.contains_key(id)).unwrap_or(true);
    if known {
        return;
    }
    match find_run(s.store(), id).await {
        Ok(run) if run.state == RunState::Running && run.order.iter().any(|r| r == robot) => {
            tracing::info!(run = %run.id, robot, "run taken over from another replica");
            if let Ok(mut r) = s.running.lock() {
                r.entry(run.id.clone()).or_insert(run.order);
            }
        }
        _ => {}
    }
}

/// A robot connected, saying which run it is carrying out: each running run it is in resumes
/// (it gets the run's current parameters), unless it is the leader and not driving that run's
/// route, which ends the run.
pub async fn reconcile(
    s: &Shared,
    robot: &str,
    carrying: Option<&str>,
    tx: &mpsc::Sender<ServerMsg>,
) {
    if let Some(id) = carrying {
        adopt(s, robot, id).await;
    }
    let ids: Vec<String> = {
        let running = s.running.lock().unwrap_or_else(|e| e.into_inner());
        running
            .iter()
            .filter(|(_, order)| order.iter().any(|r| r == robot))
            .map(|(id, _)| id.clone())
            .collect()
    };
    for id in ids {
        let Ok(run) = find_run(s.store(), &id).await else {
            continue;
        };
        let leader = run.order.first().is_some_and(|l| l == robot);
        if leader && carrying != Some(run.id.as_str()) {
            let reason = format!(
                "the leader {robot} reconnected without driving the route (a leader stops its route after 2 s without the server)"
            );
            abort(s, &run, &reason).await;
            continue;
        }
        match current_params(s.store(), &run.id, Some(robot)).await {
            Ok((version, params)) => {
                tracing::info!(robot, run = %run.id, "run resumed");
                let _ = tx.try_send(ServerMsg::StartRun {
                    run: run.id.clone(),
                    role: role_in(&run, robot),
                    route: None,
                    params,
                    version,
                    resume: true,
                });
                // Into a held run: it stands with the others until an operator resumes it.
                if s.holds.get(&run.id).is_some() {
                    let _ = tx.try_send(ServerMsg::Hold {
                        run: run.id.clone(),
                        on: true,
                    });
                }
            }
            Err(e) => tracing::error!(run = %run.id, error = %e, "cannot resume run"),
        }
    }
    s.wake.poke();
}

async fn finish_if_still(s: &Shared, id: &str) -> Result<(), crate::services::runs::RunError> {
    let run = find_run(s.store(), id).await?;
    if run.state != RunState::Running {
        forget(s, id);
        return Ok(());
    }
    let all_still = run.order.iter().all(|r| {
        s.hub
            .state(r)
            .and_then(|(_, t)| t)
            .is_none_or(|t| t.speed_mps.abs() < STILL_MPS)
    });
    if !all_still {
        return Ok(());
    }
    // Disarm everyone: no more records belong to this run.
    for robot in &run.order {
        s.hub.send(
            robot,
            ServerMsg::StopRun {
                run: run.id.clone(),
            },
        );
    }
    set_state_because(s, &run, RunState::Finished, "").await?;
    forget(s, id);
    Ok(())
}

fn forget(s: &Shared, id: &str) {
    if let Ok(mut d) = s.route_done.lock() {
        d.remove(id);
    }
}
