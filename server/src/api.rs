//! The REST routes: robots, runs (create, start, stop), e-stop, live parameters, OpenAPI.

use std::time::Duration;

use axum::Json;
use axum::extract::{Path, Query, State};
use axum::http::StatusCode;
use convoy_proto::params::{FollowerParams, Preset};
use convoy_proto::plant::check_distance_loop;
use convoy_proto::wire::ServerMsg;
use serde::Deserialize;
use serde_json::{Value, json};

use crate::Shared;
use crate::error::ApiError;
use crate::store::RunRow;
use convoy_proto::clock::unix_now_s;

pub async fn health(State(s): State<Shared>) -> Json<Value> {
    Json(json!({"status": "ok", "simulation": s.sim_reset.get().is_some()}))
}

/// `convoy demo` only: the simulated robots back on the start line, when no run is going.
pub async fn sim_reset(State(s): State<Shared>) -> Result<Json<Value>, ApiError> {
    let Some(tx) = s.sim_reset.get() else {
        return Err(ApiError::NotFound(
            "this server drives real robots, not a simulation".into(),
        ));
    };
    if let Some(run) = s.store.runs()?.into_iter().find(|r| r.state == "running") {
        return Err(ApiError::Conflict(format!(
            "run {} is running; stop it first",
            run.id
        )));
    }
    tx.send(())
        .map_err(|_| ApiError::Internal("the simulation has stopped".into()))?;
    s.hub.publish(json!({"type": "sim_reset"}));
    Ok(Json(json!({"reset": true})))
}

pub async fn robots(State(s): State<Shared>) -> Result<Json<Value>, ApiError> {
    let known = s.store.robots()?;
    let mut out = Vec::new();
    for (id, role, offset) in known {
        let live = s.hub.state(&id);
        let t = live.as_ref().and_then(|(_, t)| *t);
        out.push(json!({
            "id": id,
            "online": live.is_some(),
            "role": live.as_ref().map_or(role, |(r, _)| r.clone()),
            "speed_mps": t.map_or(0.0, |t| t.speed_mps),
            "param_version": t.map_or(0, |t| t.param_version),
            "state": t.map(|t| t.state),
            "distance_m": t.and_then(|t| t.distance_m),
            "cluster_size": t.map(|t| t.cluster_size),
            "relayed": t.is_some_and(|t| t.relayed),
            "pose": t.map(|t| t.pose),
            "clock_offset_s": offset,
        }));
    }
    Ok(Json(Value::Array(out)))
}

fn run_json(r: &RunRow) -> Value {
    json!({
        "id": r.id, "state": r.state, "order": r.order, "route": r.route, "preset": r.preset,
        "created_at": r.created_at, "started_at": r.started_at, "finished_at": r.finished_at,
    })
}

pub async fn list_runs(State(s): State<Shared>) -> Result<Json<Value>, ApiError> {
    Ok(Json(Value::Array(
        s.store.runs()?.iter().map(run_json).collect(),
    )))
}

fn find_run(s: &Shared, id: &str) -> Result<RunRow, ApiError> {
    s.store
        .run(id)?
        .ok_or_else(|| ApiError::NotFound(format!("no run {id}")))
}

pub async fn get_run(
    State(s): State<Shared>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    Ok(Json(run_json(&find_run(&s, &id)?)))
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CreateRun {
    pub order: Vec<String>,
    #[serde(default = "default_route")]
    pub route: String,
    #[serde(default = "default_preset")]
    pub preset: String,
    #[serde(default)]
    pub params: Value,
}

fn default_route() -> String {
    "thesis".into()
}

fn default_preset() -> String {
    "thesis".into()
}

/// Parameters validated as in `proto`, plus closed-loop stability with the SMR plant.
fn checked(
    p: Result<FollowerParams, convoy_proto::ParamError>,
) -> Result<FollowerParams, ApiError> {
    let p = p.map_err(|e| ApiError::invalid(e.to_string(), Some(&e.field)))?;
    check_distance_loop(&p).map_err(|e| ApiError::invalid(e.to_string(), Some(&e.field)))?;
    Ok(p)
}

/// The SMR-CL of a route name or text.
pub fn route_text(route: &str) -> &str {
    if route == "thesis" {
        convoy_proto::smrcl::THESIS_ROUTE
    } else {
        route
    }
}

pub async fn create_run(
    State(s): State<Shared>,
    body: Result<Json<CreateRun>, axum::extract::rejection::JsonRejection>,
) -> Result<(StatusCode, Json<Value>), ApiError> {
    let Json(req) =
        body.map_err(|e| ApiError::invalid(format!("invalid run: {}", e.body_text()), None))?;
    if req.order.is_empty() {
        return Err(ApiError::invalid(
            "order is empty: name the leader first, then the followers",
            Some("order"),
        ));
    }
    let known: Vec<String> = s.store.robots()?.into_iter().map(|(id, _, _)| id).collect();
    for (i, r) in req.order.iter().enumerate() {
        if req.order[..i].contains(r) {
            return Err(ApiError::invalid(
                format!("robot {r} appears twice in the order"),
                Some("order"),
            ));
        }
        if !known.contains(r) {
            return Err(ApiError::invalid(
                format!("unknown robot {r}"),
                Some("order"),
            ));
        }
        if !s.hub.is_online(r) {
            return Err(ApiError::invalid(
                format!("robot {r} is offline"),
                Some("order"),
            ));
        }
    }
    convoy_proto::smrcl::parse_program(route_text(&req.route))
        .map_err(|e| ApiError::invalid(format!("route does not parse: {e}"), Some("route")))?;
    let preset =
        Preset::from_name(&req.preset).map_err(|e| ApiError::invalid(e.message, Some("preset")))?;
    let params = checked(FollowerParams::from_preset_and_overrides(
        preset,
        &req.params,
    ))?;
    let id = format!(
        "run-{}",
        crate::auth::generate()
            .map_err(|e| ApiError::Internal(e.to_string()))?
            .get(..12)
            .unwrap_or("0")
    );
    let now = unix_now_s();
    let run = RunRow {
        id: id.clone(),
        state: "created".into(),
        order: req.order,
        route: req.route,
        preset: req.preset,
        created_at: now,
        started_at: None,
        finished_at: None,
    };
    s.store.insert_run(&run)?;
    s.store.add_params(
        &id,
        None,
        &serde_json::to_value(&params).unwrap_or_default(),
        now,
    )?;
    s.store.add_event(Some(&id), None, now, "created", "")?;
    s.hub.publish(json!({"type": "run", "run": run_json(&run)}));
    Ok((StatusCode::CREATED, Json(json!({"id": id}))))
}

/// The parameter set a robot of a run runs with now: the newest version for it or for all.
pub fn current_params(
    s: &Shared,
    run: &str,
    robot: Option<&str>,
) -> Result<(u32, FollowerParams), ApiError> {
    let history = s.store.params_history(run)?;
    let v = history
        .iter()
        .rev()
        .find(|v| v.robot.is_none() || v.robot.as_deref() == robot)
        .ok_or_else(|| ApiError::Internal(format!("run {run} has no parameters")))?;
    let p =
        serde_json::from_value(v.params.clone()).map_err(|e| ApiError::Internal(e.to_string()))?;
    Ok((v.version, p))
}

fn set_state(s: &Shared, run: &RunRow, state: &str) -> Result<(), ApiError> {
    let now = unix_now_s();
    s.store.set_run_state(&run.id, state, now)?;
    s.store.add_event(Some(&run.id), None, now, state, "")?;
    s.hub
        .publish(json!({"type": "run_state", "run": run.id, "state": state}));
    Ok(())
}

pub async fn start_run(
    State(s): State<Shared>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let run = find_run(&s, &id)?;
    if run.state != "created" {
        return Err(ApiError::Conflict(format!(
            "run {id} is {}, only a created run can start",
            run.state
        )));
    }
    if let Some(r) = run.order.iter().find(|r| !s.hub.is_online(r)) {
        return Err(ApiError::invalid(
            format!("robot {r} is offline"),
            Some("order"),
        ));
    }
    s.hub.begin_run(&run.order);
    // Followers are armed first, then the leader starts its route.
    for (i, robot) in run.order.iter().enumerate().rev() {
        let (version, params) = current_params(&s, &id, Some(robot))?;
        let leader = i == 0;
        s.hub.send(
            robot,
            ServerMsg::StartRun {
                run: id.clone(),
                role: if leader { "leader" } else { "follower" }.into(),
                route: leader.then(|| route_text(&run.route).to_string()),
                params,
                version,
                resume: false,
            },
        );
    }
    set_state(&s, &run, "running")?;
    Ok(Json(json!({"id": id, "state": "running"})))
}

pub async fn stop_run(
    State(s): State<Shared>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let run = find_run(&s, &id)?;
    if run.state == "finished" || run.state == "aborted" {
        return Ok(Json(json!({"id": id, "state": run.state})));
    }
    for robot in &run.order {
        s.hub.send(robot, ServerMsg::StopRun { run: id.clone() });
    }
    set_state(&s, &run, "aborted")?;
    Ok(Json(json!({"id": id, "state": "aborted"})))
}

pub async fn estop(State(s): State<Shared>) -> Result<Json<Value>, ApiError> {
    let robots = s.hub.estop_all();
    let now = unix_now_s();
    for run in s.store.runs()?.into_iter().filter(|r| r.state == "running") {
        s.store.add_event(Some(&run.id), None, now, "estop", "")?;
        set_state(&s, &run, "aborted")?;
    }
    s.hub.publish(json!({"type": "estop", "robots": robots}));
    Ok(Json(json!({"estopped": robots})))
}

#[derive(Debug, Deserialize)]
pub struct RobotQuery {
    pub robot: Option<String>,
}

pub async fn put_params(
    State(s): State<Shared>,
    Path(id): Path<String>,
    Query(q): Query<RobotQuery>,
    body: Result<Json<Value>, axum::extract::rejection::JsonRejection>,
) -> Result<Json<Value>, ApiError> {
    let Json(patch) = body.map_err(|e| {
        ApiError::invalid(
            format!("invalid parameters: {}", e.body_text()),
            Some("params"),
        )
    })?;
    let run = find_run(&s, &id)?;
    if run.state == "finished" || run.state == "aborted" {
        return Err(ApiError::Conflict(format!("run {id} is {}", run.state)));
    }
    if let Some(r) = &q.robot
        && !run.order.contains(r)
    {
        return Err(ApiError::invalid(
            format!("robot {r} is not in run {id}"),
            Some("robot"),
        ));
    }
    let (_, base) = current_params(&s, &id, q.robot.as_deref())?;
    let params = checked(base.with_overrides(&patch))?;
    let version = s.store.add_params(
        &id,
        q.robot.as_deref(),
        &serde_json::to_value(&params).unwrap_or_default(),
        unix_now_s(),
    )?;
    if run.state == "running" {
        for robot in run
            .order
            .iter()
            .filter(|r| q.robot.as_ref().is_none_or(|x| x == *r))
        {
            s.hub.send(
                robot,
                ServerMsg::Params {
                    run: id.clone(),
                    version,
                    params: params.clone(),
                },
            );
        }
    }
    tracing::info!(run = %id, version, robot = q.robot.as_deref().unwrap_or("all"), pushed_by = "operator", "parameters pushed");
    s.hub
        .publish(json!({"type": "params", "run": id, "version": version, "robot": q.robot}));
    Ok(Json(json!({"version": version})))
}

pub async fn get_params(
    State(s): State<Shared>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let run = find_run(&s, &id)?;
    let acks = s.store.param_acks(&id)?;
    let history: Vec<Value> = s
        .store
        .params_history(&id)?
        .into_iter()
        .map(|v| {
            let targets: Vec<&String> = run.order.iter().filter(|r| v.robot.as_ref().is_none_or(|x| x == *r)).collect();
            let acked: serde_json::Map<String, Value> =
                targets.iter().map(|r| ((*r).clone(), json!(acks.iter().any(|(ver, who)| *ver == v.version && who == *r)))).collect();
            json!({"version": v.version, "robot": v.robot, "params": v.params, "acked": acked, "created_at": v.created_at})
        })
        .collect();
    let (_, current) = current_params(&s, &id, None)?;
    Ok(Json(
        json!({"preset": run.preset, "current": current, "history": history}),
    ))
}

/// The robots' geometry (footprint, wheel base, LiDAR mount): the dashboard draws from it.
pub async fn robot_geometry() -> Json<convoy_proto::robot::RobotGeometry> {
    Json(convoy_proto::robot::SMR)
}

/// Every preset's full parameter set, by name (the dashboard diffs against them).
pub async fn presets() -> Json<Value> {
    Json(Value::Object(
        Preset::ALL
            .iter()
            .map(|p| (p.name().to_string(), json!(p.params())))
            .collect(),
    ))
}

/// Finishes running runs once the leader's route is done and every robot has stopped.
pub async fn supervise_runs(s: Shared) {
    let mut tick = tokio::time::interval(Duration::from_millis(200));
    loop {
        tick.tick().await;
        let Ok(runs) = s.store.runs() else { continue };
        for run in runs.into_iter().filter(|r| r.state == "running") {
            let done = s
                .route_done
                .lock()
                .map(|d| d.contains(&run.id))
                .unwrap_or(false);
            let all_still = run.order.iter().all(|r| {
                s.hub
                    .state(r)
                    .and_then(|(_, t)| t)
                    .is_none_or(|t| t.speed_mps.abs() < 0.01)
            });
            if done && all_still {
                // Disarm everyone: no more records belong to this run.
                for robot in &run.order {
                    s.hub.send(
                        robot,
                        ServerMsg::StopRun {
                            run: run.id.clone(),
                        },
                    );
                }
                let _ = set_state(&s, &run, "finished");
            }
        }
    }
}

pub async fn openapi() -> Json<Value> {
    Json(crate::openapi::openapi_document())
}
