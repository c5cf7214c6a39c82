//! A run's parameters pushed: a partial FollowerParams over the set in force, validated (with
//! the closed loop's stability), stored as a new version and sent to its robots.

use convoy_proto::clock::unix_now_s;
use convoy_proto::params::FollowerParams;

use super::{RunError, current_params, find_run};
use crate::model::{LiveMsg, RunState};
use crate::state::Shared;

/// Parameters validated as in `proto`, plus closed-loop stability with the SMR plant.
pub fn checked(
    p: Result<FollowerParams, convoy_proto::ParamError>,
) -> Result<FollowerParams, RunError> {
    let p = p.map_err(|e| RunError::Invalid {
        message: e.to_string(),
        field: e.field,
    })?;
    convoy_proto::plant::check_distance_loop(&p).map_err(|e| RunError::Invalid {
        message: e.to_string(),
        field: e.field,
    })?;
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
) -> Result<u32, RunError> {
    let run = find_run(s.store(), id).await?;
    if run.state.is_over() {
        return Err(RunError::Conflict(format!(
            "run {id} is {}",
            run.state.as_str()
        )));
    }
    if let Some(r) = &robot
        && !run.order.contains(r)
    {
        return Err(RunError::invalid(
            format!("robot {r} is not in run {id}"),
            "robot",
        ));
    }
    let (_, base) = current_params(s.store(), id, robot.as_deref()).await?;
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
    crate::services::audit::record(s.store(), who, Some(id), "push parameters", what).await;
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
