//! Runs as the server keeps them: looking one up, the parameters a robot of it runs with, and
//! every change of its state (stored, logged, told to the live feed, and kept in
//! [`crate::state::AppState::running`] while it runs). The API, the sessions and the supervisor all
//! go through here.

use convoy_proto::clock::unix_now_s;
use convoy_proto::params::FollowerParams;
use convoy_proto::wire::Role;

use crate::error::ApiError;
use crate::model::{LiveMsg, RunRow, RunState};
use crate::state::Shared;
use crate::store::EventRow;

/// The run `id`, or 404.
pub async fn find_run(s: &Shared, id: &str) -> Result<RunRow, ApiError> {
    s.store
        .run(id.to_string())
        .await?
        .ok_or_else(|| ApiError::NotFound(format!("no run {id}")))
}

/// Every run in `running`.
pub async fn running_runs(s: &Shared) -> Result<Vec<RunRow>, ApiError> {
    let mut runs = s.store.runs().await?;
    runs.retain(|r| r.state == RunState::Running);
    Ok(runs)
}

/// The SMR-CL of a route name or text.
pub fn route_text(route: &str) -> &str {
    if route == "thesis" {
        convoy_proto::smrcl::THESIS_ROUTE
    } else {
        route
    }
}

/// The parameter set a robot of a run runs with now: the newest version for it or for all.
pub async fn current_params(
    s: &Shared,
    run: &str,
    robot: Option<&str>,
) -> Result<(u32, FollowerParams), ApiError> {
    let history = s.store.params_history(run.to_string()).await?;
    history
        .into_iter()
        .rev()
        .find(|v| v.robot.is_none() || v.robot.as_deref() == robot)
        .map(|v| (v.version, v.params))
        .ok_or_else(|| ApiError::Internal(format!("run {run} has no parameters")))
}

/// Moves a run to `state`: stored, logged, told to the live feed.
pub async fn set_state(s: &Shared, run: &RunRow, state: RunState) -> Result<(), ApiError> {
    set_state_because(s, run, state, "").await
}

/// [`set_state`] with the reason, kept in the run's event.
pub async fn set_state_because(
    s: &Shared,
    run: &RunRow,
    state: RunState,
    reason: &str,
) -> Result<(), ApiError> {
    let now = unix_now_s();
    s.store.set_run_state(run.id.clone(), state, now).await?;
    announce(s, run, state, reason, now).await
}

/// Starts a run: its robots taken for it in the store, or refused with the run that holds
/// one (whichever replica started that); then logged and told as `running`.
pub async fn start(s: &Shared, run: &RunRow) -> Result<(), ApiError> {
    let now = unix_now_s();
    let held = s
        .store
        .start_run(run.id.clone(), run.order.clone(), now)
        .await?;
    if let Some(h) = held {
        return Err(ApiError::Held {
            message: format!("robot {} is in run {}, which is running", h.robot, h.run),
            run: h.run,
        });
    }
    announce(s, run, RunState::Running, "", now).await
}

/// A change of state already stored: kept in [`crate::state::AppState::running`], its event, the
/// log and the live feed.
async fn announce(
    s: &Shared,
    run: &RunRow,
    state: RunState,
    reason: &str,
    now: f64,
) -> Result<(), ApiError> {
    note_state(s, run, state);
    s.store
        .add_event(EventRow::new(Some(run.id.clone()), state.event(), reason).at(now))
        .await?;
    tracing::info!(run = %run.id, state = state.as_str(), reason, "run state");
    crate::services::peers::share(
        s,
        &LiveMsg::RunState {
            run: run.id.clone(),
            state,
        },
    );
    Ok(())
}

/// The role of `robot` in a run's order: the first is the leader.
pub fn role_in(run: &RunRow, robot: &str) -> Role {
    if run.order.first().is_some_and(|r| r == robot) {
        Role::Leader
    } else {
        Role::Follower
    }
}

/// Fills [`crate::state::AppState::running`] from the store (at start).
pub async fn load_running(s: &Shared) {
    match s.store.runs().await {
        Ok(runs) => {
            let mut running = s.running.lock().unwrap_or_else(|e| e.into_inner());
            for r in runs.into_iter().filter(|r| r.state == RunState::Running) {
                tracing::info!(run = %r.id, robots = ?r.order, "run was running; waiting for its robots");
                running.insert(r.id, r.order);
            }
        }
        Err(e) => tracing::error!(error = %e, "cannot read the runs"),
    }
}

/// Keeps [`crate::state::AppState::running`] in step with a change of state.
pub fn note_state(s: &Shared, run: &RunRow, state: RunState) {
    if state != RunState::Running {
        crate::services::halt::forget(s, &run.id);
    }
    let mut running = s.running.lock().unwrap_or_else(|e| e.into_inner());
    if state == RunState::Running {
        running.insert(run.id.clone(), run.order.clone());
    } else {
        running.remove(&run.id);
    }
}

/// Parameters validated as in `proto`, plus closed-loop stability with the SMR plant.
pub fn checked(
    p: Result<FollowerParams, convoy_proto::ParamError>,
) -> Result<FollowerParams, ApiError> {
    let p = p.map_err(|e| ApiError::invalid(e.to_string(), Some(&e.field)))?;
    convoy_proto::plant::check_distance_loop(&p)
        .map_err(|e| ApiError::invalid(e.to_string(), Some(&e.field)))?;
    Ok(p)
}

/// A new parameter version of run `id` (a partial FollowerParams over the one in force),
/// stored and sent to every robot of the run (or to `robot`) while it runs; its number.
pub async fn push_params(
    s: &Shared,
    id: &str,
    robot: Option<String>,
    patch: &serde_json::Value,
    who: &crate::rules::tokens::Principal,
) -> Result<u32, ApiError> {
    let run = find_run(s, id).await?;
    if run.state.is_over() {
        return Err(ApiError::Conflict(format!(
            "run {id} is {}",
            run.state.as_str()
        )));
    }
    if let Some(r) = &robot
        && !run.order.contains(r)
    {
        return Err(ApiError::invalid(
            format!("robot {r} is not in run {id}"),
            Some("robot"),
        ));
    }
    let (_, base) = current_params(s, id, robot.as_deref()).await?;
    let params = checked(base.with_overrides(patch))?;
    let version = s
        .store
        .add_params(id.to_string(), robot.clone(), params.clone(), unix_now_s())
        .await?;
    if run.state == RunState::Running {
        let robots: Vec<String> = run
            .order
            .iter()
            .filter(|r| robot.as_ref().is_none_or(|x| x == *r))
            .cloned()
            .collect();
        send_params(s, id, version, &robots, &params);
    }
    let to = robot.as_deref().unwrap_or("all robots");
    let what = format!("version {version} to {to}: {patch}");
    crate::services::audit::record(s, who, Some(id), "push parameters", what).await;
    crate::services::peers::share(
        s,
        &LiveMsg::Params {
            run: id.to_string(),
            version,
            robot,
        },
    );
    Ok(version)
}

/// Sends a parameter version to `robots` (here, or on the replica each is on).
pub fn send_params(
    s: &Shared,
    run: &str,
    version: u32,
    robots: &[String],
    params: &FollowerParams,
) {
    for r in robots {
        s.hub.send(
            r,
            convoy_proto::wire::ServerMsg::Params {
                run: run.to_string(),
                version,
                params: params.clone(),
            },
        );
    }
}
