//! The REST routes: robots, runs (create, start, stop), e-stop, live parameters, presets. Each
//! handler takes and returns the typed bodies of [`crate::model`]; their `#[utoipa::path]`
//! attributes make the OpenAPI document.

use std::collections::BTreeMap;

use axum::extract::{Path, Query, State};
use axum::http::StatusCode;
use axum::{Extension, Json};
use convoy_proto::clock::unix_now_s;
use convoy_proto::params::{FollowerParams, Preset};
use convoy_proto::robot::RobotGeometry;
use convoy_proto::wire::{EventKind, Role, ServerMsg};

use crate::error::ApiError;
use crate::http::extract::{BodyError, JsonBody, OptionalJsonBody};
use crate::model::RunRow;
use crate::model::{
    AddToken, CreateRun, Created, ErrorBody, EstopRequest, EstopView, Estopped, Health,
    HealthStatus, LiveMsg, NewToken, ParamVersionView, ParamsPatch, ParamsView, Pushed, RobotQuery,
    RobotView, RunEstopped, RunState, RunStateView, SimReset, TokenView,
};
use crate::rules::latch::EstopSource;
use crate::rules::tokens::{Principal, Scope, TokenError};
use crate::services::audit;
use crate::services::record_state::RunView;
use crate::services::runs::{
    checked, current_params, find_run, role_in, route_text, running_runs, set_state,
};
use crate::services::token_book::BookError;
use crate::state::Shared;
use crate::store::EventRow;
use crate::store::RobotRow;

/// Is the server up (no token needed).
#[utoipa::path(get, path = "/api/health", tag = "meta", security(()),
    responses((status = 200, body = Health)))]
pub async fn health(State(s): State<Shared>) -> Json<Health> {
    let degraded = s.store.degraded();
    Json(Health {
        status: if degraded.is_some() {
            HealthStatus::Degraded
        } else {
            HealthStatus::Ok
        },
        reason: degraded
            .as_ref()
            .map(|d| format!("the run store cannot write: {}", d.reason)),
        since_s: degraded.map(|d| d.since_s),
        simulation: s.sim_reset.is_some(),
    })
}

/// `convoy demo` only: the simulated robots back on the start line, when no run is going.
#[utoipa::path(post, path = "/api/sim/reset", tag = "control",
    responses((status = 200, body = SimReset), (status = 401, body = ErrorBody),
        (status = 404, body = ErrorBody), (status = 409, body = ErrorBody)))]
pub async fn sim_reset(
    State(s): State<Shared>,
    Extension(who): Extension<Principal>,
) -> Result<Json<SimReset>, ApiError> {
    let Some(tx) = s.sim_reset.as_ref() else {
        return Err(ApiError::NotFound(
            "this server drives real robots, not a simulation".into(),
        ));
    };
    if let Some(run) = running_runs(&s).await?.first() {
        return Err(ApiError::Conflict(format!(
            "run {} is running; stop it first",
            run.id
        )));
    }
    // A full queue means a reset is already on its way.
    if let Err(tokio::sync::mpsc::error::TrySendError::Closed(())) = tx.try_send(()) {
        return Err(ApiError::Internal("the simulation has stopped".into()));
    }
    audit::record(&s, &who, None, "reset the simulation", String::new()).await;
    s.hub.publish(&LiveMsg::SimReset);
    Ok(Json(SimReset { reset: true }))
}

/// Every robot that ever registered, with its live state when online.
#[utoipa::path(get, path = "/api/robots", tag = "robots",
    responses((status = 200, body = Vec<RobotView>), (status = 401, body = ErrorBody)))]
pub async fn robots(State(s): State<Shared>) -> Result<Json<Vec<RobotView>>, ApiError> {
    let known = s.store.robots().await?;
    let out = known
        .into_iter()
        .map(
            |RobotRow {
                 id,
                 role,
                 clock_offset_s,
             }| {
                let live = s.hub.state(&id);
                let t = live.as_ref().and_then(|(_, t)| *t);
                RobotView {
                    online: live.is_some(),
                    role: live.as_ref().map_or(role, |(r, _)| Some(*r)),
                    speed_mps: t.map_or(0.0, |t| t.speed_mps),
                    param_version: t.map_or(0, |t| t.param_version),
                    state: t.map(|t| t.state),
                    distance_m: t.and_then(|t| t.distance_m),
                    cluster_size: t.map(|t| t.cluster_size),
                    relayed: t.is_some_and(|t| t.relayed),
                    pose: t.map(|t| t.pose),
                    clock_offset_s,
                    clock_rate: t.and_then(|t| t.clock_rate),
                    refused: s.hub.refused(&id),
                    id,
                }
            },
        )
        .collect();
    Ok(Json(out))
}

/// The robots' geometry (footprint, wheel base, LiDAR mount): the dashboard draws from it.
#[utoipa::path(get, path = "/api/robot", tag = "robots",
    responses((status = 200, body = RobotGeometry), (status = 401, body = ErrorBody)))]
pub async fn robot_geometry() -> Json<RobotGeometry> {
    Json(convoy_proto::robot::SMR)
}

/// Every run, newest first, each with whether its record is whole.
#[utoipa::path(get, path = "/api/runs", tag = "runs",
    responses((status = 200, body = Vec<RunView>), (status = 401, body = ErrorBody)))]
pub async fn list_runs(State(s): State<Shared>) -> Result<Json<Vec<RunView>>, ApiError> {
    let mut out = Vec::new();
    for run in s.store.runs().await? {
        out.push(RunView::of(&s, run).await?);
    }
    Ok(Json(out))
}

/// One run, with whether its record is whole.
#[utoipa::path(get, path = "/api/runs/{id}", tag = "runs", params(("id" = String, Path)),
    responses((status = 200, body = RunView), (status = 401, body = ErrorBody),
        (status = 404, body = ErrorBody)))]
pub async fn get_run(
    State(s): State<Shared>,
    Path(id): Path<String>,
) -> Result<Json<RunView>, ApiError> {
    let run = find_run(&s, &id).await?;
    Ok(Json(RunView::of(&s, run).await?))
}

/// The order names known, online robots, each once: 422 for an order that cannot be (empty,
/// a robot twice), 409 for a robot that is not registered or not online (the state of the
/// hall, which the request cannot know).
fn check_order(order: &[String], known: &[String], s: &Shared) -> Result<(), ApiError> {
    if order.is_empty() {
        return Err(ApiError::invalid(
            "order is empty: name the leader first, then the followers",
            Some("order"),
        ));
    }
    for (i, r) in order.iter().enumerate() {
        let conflict = |message: String| ApiError::ConflictField {
            message,
            field: "order".into(),
        };
        if order[..i].contains(r) {
            let problem = format!("robot {r} appears twice in the order");
            return Err(ApiError::invalid(problem, Some("order")));
        } else if !known.contains(r) {
            return Err(conflict(format!("unknown robot {r}")));
        } else if !s.hub.is_reachable(r) {
            return Err(conflict(format!("robot {r} is offline")));
        }
    }
    Ok(())
}

/// 422 when the hall's map is known and the route's plan (from the leader's start, when the
/// map knows it) brings the robot's footprint within `margin_m` of a wall: the statement and the wall
/// named, before any robot moves.
async fn route_fits(
    s: &Shared,
    route: &str,
    leader: Option<&String>,
    margin_m: f64,
) -> Result<(), ApiError> {
    let Some(world) = s.world.as_ref() else {
        return Ok(());
    };
    let start = leader
        .and_then(|l| world.starts.get(l))
        .map_or_else(convoy_proto::Pose2::default, |p| {
            convoy_proto::Pose2::new(p[0], p[1], p[2])
        });
    let walls: Vec<_> = world
        .walls
        .iter()
        .map(|w| {
            (
                convoy_proto::Vec2::new(w[0], w[1]),
                convoy_proto::Vec2::new(w[2], w[3]),
            )
        })
        .collect();
    let text = route.to_string();
    let misfit = tokio::task::spawn_blocking(move || {
        let program = convoy_proto::smrcl::parse_program(&text).ok()?;
        let robot = convoy_proto::robot::SMR;
        let plan = convoy_proto::smrcl::plan(program, robot.wheel_base_m);
        let m = convoy_proto::smrcl::first_misfit(
            &plan,
            start,
            &walls,
            &robot.footprint,
            margin_m,
        )?;
        let what = convoy_proto::smrcl::statement_text(&text, m.statement).map_or_else(
            || "the start".to_string(),
            |(line, t)| format!("statement {} (line {line}, `{t}`)", m.statement),
        );
        Some(format!(
            "the route does not fit the hall: at {what} the robot would pass {:.2} m from wall {} ({:.2}, {:.2})-({:.2}, {:.2}); the footprint needs {margin_m:.2} m",
            m.clearance_m, m.wall, m.wall_a.x, m.wall_a.y, m.wall_b.x, m.wall_b.y
        ))
    })
    .await
    .map_err(|e| ApiError::Internal(e.to_string()))?;
    match misfit {
        Some(message) => Err(ApiError::invalid(message, Some("route"))),
        None => Ok(()),
    }
}

/// Creates a run: order, route and parameters are checked; it waits to be started.
#[utoipa::path(post, path = "/api/runs", tag = "runs", request_body = CreateRun,
    responses((status = 201, body = Created), (status = 401, body = ErrorBody),
        (status = 409, body = ErrorBody, description = "a robot of the order is unknown or offline"),
        (status = 422, body = ErrorBody)))]
pub async fn create_run(
    State(s): State<Shared>,
    Extension(who): Extension<Principal>,
    body: Result<JsonBody<CreateRun>, BodyError>,
) -> Result<(StatusCode, Json<Created>), ApiError> {
    let JsonBody(req) = body.map_err(|e| e.invalid("invalid run"))?;
    let known: Vec<String> = s.store.robots().await?.into_iter().map(|r| r.id).collect();
    check_order(&req.order, &known, &s)?;
    convoy_proto::smrcl::parse_program(route_text(&req.route))
        .map_err(|e| ApiError::invalid(format!("route does not parse: {e}"), Some("route")))?;
    let params = checked(FollowerParams::from_preset_and_overrides(
        req.preset,
        &req.params,
    ))?;
    let margin_m = params.guard.map_or(0.0, |g| g.margin_m);
    route_fits(&s, route_text(&req.route), req.order.first(), margin_m).await?;
    let id = format!(
        "run-{}",
        crate::rules::tokens::generate()
            .map_err(|e| ApiError::Internal(e.to_string()))?
            .get(..12)
            .unwrap_or("0")
    );
    let now = unix_now_s();
    let run = RunRow {
        id: id.clone(),
        state: RunState::Created,
        order: req.order,
        route: req.route,
        preset: req.preset,
        created_at: now,
        started_at: None,
        finished_at: None,
    };
    s.store.insert_run(run.clone()).await?;
    s.store.add_params(id.clone(), None, params, now).await?;
    s.store
        .add_event(
            EventRow::new(Some(id.clone()), EventKind::Created, "")
                .at(now)
                .by(who.name.clone()),
        )
        .await?;
    let what = format!(
        "order {}, preset {}",
        run.order.join(","),
        run.preset.name()
    );
    audit::record(&s, &who, Some(&id), "create run", what).await;
    crate::services::peers::share(&s, &LiveMsg::Run { run });
    Ok((StatusCode::CREATED, Json(Created { id })))
}

/// Starts a created run: followers are armed first, then the leader starts its route.
#[utoipa::path(post, path = "/api/runs/{id}/start", tag = "runs", params(("id" = String, Path)),
    responses((status = 200, body = RunStateView), (status = 401, body = ErrorBody),
        (status = 404, body = ErrorBody), (status = 409, body = ErrorBody),
        (status = 422, body = ErrorBody)))]
pub async fn start_run(
    State(s): State<Shared>,
    Extension(who): Extension<Principal>,
    Path(id): Path<String>,
) -> Result<Json<RunStateView>, ApiError> {
    crate::services::estop::refuse_while_latched(&s)?;
    let run = find_run(&s, &id).await?;
    if run.state != RunState::Created {
        return Err(ApiError::Conflict(format!(
            "run {id} is {}, only a created run can start",
            run.state.as_str()
        )));
    }
    if let Some(r) = run.order.iter().find(|r| !s.hub.is_reachable(r)) {
        return Err(ApiError::invalid(
            format!("robot {r} is offline"),
            Some("order"),
        ));
    }
    crate::services::runs::start(&s, &run).await?;
    if let Err(e) = arm(&s, &run).await {
        let why = format!("its robots could not be started: {e}");
        crate::services::runs::set_state_because(&s, &run, RunState::Aborted, &why).await?;
        return Err(e);
    }
    audit::record(&s, &who, Some(&id), "start run", String::new()).await;
    Ok(Json(RunStateView {
        id,
        state: RunState::Running,
    }))
}

/// Sends the run's robots their start, followers first, each with its parameters in force.
async fn arm(s: &Shared, run: &RunRow) -> Result<(), ApiError> {
    let id = &run.id;
    s.hub.begin_run(id, &run.order);
    for robot in run.order.iter().rev() {
        let (version, params) = current_params(s, id, Some(robot)).await?;
        let role = role_in(run, robot);
        s.hub.send(
            robot,
            ServerMsg::StartRun {
                run: id.clone(),
                role,
                route: (role == Role::Leader).then(|| route_text(&run.route).to_string()),
                params,
                version,
                resume: false,
            },
        );
    }
    Ok(())
}

/// Stops a run: every robot stops; the run is aborted (a run already over stays as it is).
#[utoipa::path(post, path = "/api/runs/{id}/stop", tag = "runs", params(("id" = String, Path)),
    responses((status = 200, body = RunStateView), (status = 401, body = ErrorBody),
        (status = 404, body = ErrorBody)))]
pub async fn stop_run(
    State(s): State<Shared>,
    Extension(who): Extension<Principal>,
    Path(id): Path<String>,
) -> Result<Json<RunStateView>, ApiError> {
    let run = find_run(&s, &id).await?;
    if run.state.is_over() {
        return Ok(Json(RunStateView {
            id,
            state: run.state,
        }));
    }
    for robot in &run.order {
        s.hub.send(robot, ServerMsg::StopRun { run: id.clone() });
    }
    set_state(&s, &run, RunState::Aborted).await?;
    audit::record(&s, &who, Some(&id), "stop run", String::new()).await;
    Ok(Json(RunStateView {
        id,
        state: RunState::Aborted,
    }))
}

/// Whether a run is held, and why.
#[utoipa::path(get, path = "/api/runs/{id}/hold", tag = "runs", params(("id" = String, Path)),
    responses((status = 200, body = crate::model::RunHoldView), (status = 401, body = ErrorBody),
        (status = 404, body = ErrorBody)))]
pub async fn run_hold(
    State(s): State<Shared>,
    Path(id): Path<String>,
) -> Result<Json<crate::model::RunHoldView>, ApiError> {
    let run = find_run(&s, &id).await?;
    Ok(Json(crate::model::RunHoldView {
        held: s.holds.get(&run.id),
        run: run.id,
    }))
}

/// Resumes a held run once every robot of it is online again: the convoy drives on (an
/// operator's action, audited). 409 when it is not held or a robot is still offline.
#[utoipa::path(post, path = "/api/runs/{id}/resume", tag = "runs", params(("id" = String, Path)),
    responses((status = 200, body = crate::model::RunHoldView, description = "released; `held` is the hold that was lifted"),
        (status = 401, body = ErrorBody), (status = 403, body = ErrorBody),
        (status = 404, body = ErrorBody), (status = 409, body = ErrorBody)))]
pub async fn resume_run(
    State(s): State<Shared>,
    Extension(who): Extension<Principal>,
    Path(id): Path<String>,
) -> Result<Json<crate::model::RunHoldView>, ApiError> {
    let run = find_run(&s, &id).await?;
    if run.state != RunState::Running {
        return Err(ApiError::Conflict(format!(
            "run {id} is {}, not running",
            run.state.as_str()
        )));
    }
    let hold = crate::services::halt::resume(&s, &run.id, &run.order)
        .await
        .map_err(|e| ApiError::Conflict(e.to_string()))?;
    let detail = format!(
        "held since {:.1} ({}: {})",
        hold.since_s, hold.robot, hold.cause
    );
    audit::record(&s, &who, Some(&id), "resume run", detail).await;
    Ok(Json(crate::model::RunHoldView {
        run: id,
        held: Some(hold),
    }))
}

/// E-stop: every connected robot stops at once, ahead of anything queued; running runs
/// abort; the hall stays stopped (the latch) until an operator clears it. A viewer may press
/// it. The body may say where it came from: `{"source": "button"}`.
#[utoipa::path(post, path = "/api/estop", tag = "control", request_body(content = Option<EstopRequest>),
    responses((status = 200, body = Estopped), (status = 401, body = ErrorBody),
        (status = 422, body = ErrorBody, description = "a body that is not an EstopRequest (nothing was stopped)")))]
pub async fn estop(
    State(s): State<Shared>,
    Extension(who): Extension<Principal>,
    body: Result<OptionalJsonBody<Option<EstopRequest>>, BodyError>,
) -> Result<Json<Estopped>, ApiError> {
    // No body is an API press; a body that is not an EstopRequest is refused like any other
    // bad input (nothing is stopped: the client hears at once that its request was wrong).
    let OptionalJsonBody(req) = body.map_err(|e| e.invalid("invalid e-stop"))?;
    let source = req.and_then(|r| r.source).unwrap_or(EstopSource::Api);
    let before = s.hub.online();
    let latch = crate::services::estop::trigger(&s, source, &who.name).await;
    let detail = format!(
        "from the {}, sent to {}",
        source.as_str(),
        crate::services::estop::few(&before)
    );
    audit::record(&s, &who, None, "e-stop", detail).await;
    let estopped = latch.robots.keys().cloned().collect();
    Ok(Json(Estopped { estopped, latch }))
}

/// E-stops one run: its robots stop at once, ahead of anything queued, and the run aborts.
/// The rest of the hall drives on, and nothing is latched (the run is over; a new run of the
/// same robots may start). A viewer may press it.
#[utoipa::path(post, path = "/api/runs/{id}/estop", tag = "control", params(("id" = String, Path)),
    responses((status = 200, body = RunEstopped), (status = 401, body = ErrorBody),
        (status = 404, body = ErrorBody)))]
pub async fn estop_run(
    State(s): State<Shared>,
    Extension(who): Extension<Principal>,
    Path(id): Path<String>,
) -> Result<Json<RunEstopped>, ApiError> {
    let run = find_run(&s, &id).await?;
    let estopped = crate::services::estop::trigger_run(&s, &run, &who.name).await;
    let detail = format!("sent to {}", crate::services::estop::few(&estopped));
    audit::record(&s, &who, Some(&id), "e-stop run", detail).await;
    Ok(Json(RunEstopped { run: id, estopped }))
}

/// The e-stop latch in force, if any, with each robot's confirmation.
#[utoipa::path(get, path = "/api/estop", tag = "control",
    responses((status = 200, body = EstopView), (status = 401, body = ErrorBody)))]
pub async fn estop_state(State(s): State<Shared>) -> Json<EstopView> {
    Json(EstopView {
        latch: s.estop.get(),
    })
}

/// Clears the e-stop (an operator's action, audited): runs may be started again.
#[utoipa::path(post, path = "/api/estop/clear", tag = "control",
    responses((status = 200, body = EstopView, description = "cleared; `latch` is the one cleared"),
        (status = 401, body = ErrorBody), (status = 403, body = ErrorBody),
        (status = 409, body = ErrorBody, description = "not e-stopped")))]
pub async fn estop_clear(
    State(s): State<Shared>,
    Extension(who): Extension<Principal>,
) -> Result<Json<EstopView>, ApiError> {
    let latch = crate::services::estop::clear(&s, &who).await?;
    Ok(Json(EstopView { latch: Some(latch) }))
}

/// Pushes a new parameter version (a partial FollowerParams over the current one) to every
/// robot of the run, or to one; a running robot applies it between two control steps.
#[utoipa::path(put, path = "/api/runs/{id}/params", tag = "params",
    params(("id" = String, Path), RobotQuery),
    request_body = ParamsPatch,
    responses((status = 200, body = Pushed), (status = 401, body = ErrorBody),
        (status = 404, body = ErrorBody), (status = 409, body = ErrorBody),
        (status = 422, body = ErrorBody)))]
pub async fn put_params(
    State(s): State<Shared>,
    Extension(who): Extension<Principal>,
    Path(id): Path<String>,
    Query(q): Query<RobotQuery>,
    body: Result<JsonBody<ParamsPatch>, BodyError>,
) -> Result<Json<Pushed>, ApiError> {
    let JsonBody(ParamsPatch(patch)) = body.map_err(|e| {
        BodyError {
            field: e.field.or_else(|| Some("params".into())),
            ..e
        }
        .invalid("invalid parameters")
    })?;
    if patch.is_empty() {
        return Err(ApiError::invalid(
            "no parameters given: name at least one, e.g. {\"lookahead_m\": 1.0}",
            Some("params"),
        ));
    }
    let patch = serde_json::Value::Object(patch);
    let version = crate::services::runs::push_params(&s, &id, q.robot, &patch, &who).await?;
    Ok(Json(Pushed { version }))
}

/// A run's parameters: its preset, the set in force, and every version with its
/// acknowledgements.
#[utoipa::path(get, path = "/api/runs/{id}/params", tag = "params", params(("id" = String, Path)),
    responses((status = 200, body = ParamsView), (status = 401, body = ErrorBody),
        (status = 404, body = ErrorBody)))]
pub async fn get_params(
    State(s): State<Shared>,
    Path(id): Path<String>,
) -> Result<Json<ParamsView>, ApiError> {
    let run = find_run(&s, &id).await?;
    let acks = s.store.param_acks(id.clone()).await?;
    let history: Vec<ParamVersionView> = s
        .store
        .params_history(id.clone())
        .await?
        .into_iter()
        .map(|v| {
            let acked = run
                .order
                .iter()
                .filter(|r| v.robot.as_ref().is_none_or(|x| x == *r))
                .map(|r| {
                    let ok = acks.iter().any(|(ver, who)| *ver == v.version && who == r);
                    (r.clone(), ok)
                })
                .collect();
            ParamVersionView {
                version: v.version,
                robot: v.robot,
                params: v.params,
                acked,
                created_at: v.created_at,
            }
        })
        .collect();
    let (_, current) = current_params(&s, &id, None).await?;
    Ok(Json(ParamsView {
        preset: run.preset,
        current,
        history,
    }))
}

/// Every preset's full parameter set, by name (the dashboard diffs against them).
#[utoipa::path(get, path = "/api/presets", tag = "params",
    responses((status = 200, body = BTreeMap<String, FollowerParams>),
        (status = 401, body = ErrorBody)))]
pub async fn presets() -> Json<BTreeMap<String, FollowerParams>> {
    Json(
        Preset::ALL
            .iter()
            .map(|p| (p.name().to_string(), p.params()))
            .collect(),
    )
}

/// Every named token: its name and what it is for (never the token itself).
#[utoipa::path(get, path = "/api/tokens", tag = "access",
    responses((status = 200, body = Vec<TokenView>), (status = 401, body = ErrorBody),
        (status = 403, body = ErrorBody)))]
pub async fn list_tokens(State(s): State<Shared>) -> Json<Vec<TokenView>> {
    Json(s.tokens().list().into_iter().map(TokenView::from).collect())
}

/// Adds (or replaces) a named token; the token is in this answer only. Audited.
#[utoipa::path(post, path = "/api/tokens", tag = "access", request_body = AddToken,
    responses((status = 201, body = NewToken), (status = 401, body = ErrorBody),
        (status = 403, body = ErrorBody), (status = 409, body = ErrorBody, description = "the name is the server's own token's"),
        (status = 422, body = ErrorBody)))]
pub async fn add_token(
    State(s): State<Shared>,
    Extension(who): Extension<Principal>,
    body: Result<JsonBody<AddToken>, BodyError>,
) -> Result<(StatusCode, Json<NewToken>), ApiError> {
    let JsonBody(req) = body.map_err(|e| e.invalid("invalid token"))?;
    let (name, scope) = req.into_parts();
    if let Scope::Agent { robot } = &scope
        && !crate::rules::tokens::valid_name(robot)
    {
        let problem =
            format!("a robot id is 1 to 64 letters, digits, '-', '_' or '.', not {robot:?}");
        return Err(ApiError::invalid(problem, Some("robot")));
    }
    let token = s
        .add_token(&name, scope.clone())
        .await
        .map_err(|e| match e {
            BookError::Token(e @ TokenError::BadName(_)) => {
                ApiError::invalid(e.to_string(), Some("name"))
            }
            BookError::Token(e @ TokenError::Reserved(_)) => ApiError::Conflict(e.to_string()),
            BookError::Store(e) => ApiError::from(e),
            e => ApiError::Internal(e.to_string()),
        })?;
    let view = TokenView::from((name, scope));
    let what = format!("{} ({})", view.name, view.role.as_str());
    audit::record(&s, &who, None, "add token", what).await;
    Ok((
        StatusCode::CREATED,
        Json(NewToken {
            name: view.name,
            role: view.role,
            robot: view.robot,
            token,
        }),
    ))
}

/// Revokes a named token: a running server refuses it at once. Audited.
#[utoipa::path(delete, path = "/api/tokens/{name}", tag = "access", params(("name" = String, Path)),
    responses((status = 204, description = "revoked"), (status = 401, body = ErrorBody),
        (status = 403, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn revoke_token(
    State(s): State<Shared>,
    Extension(who): Extension<Principal>,
    Path(name): Path<String>,
) -> Result<StatusCode, ApiError> {
    match s.revoke_token(&name).await {
        Ok(()) => {}
        Err(BookError::Token(TokenError::Unknown(_))) => {
            return Err(ApiError::NotFound(format!("no token named {name}")));
        }
        Err(BookError::Store(e)) => return Err(ApiError::from(e)),
        Err(e) => return Err(ApiError::Internal(e.to_string())),
    }
    audit::record(&s, &who, None, "revoke token", name).await;
    Ok(StatusCode::NO_CONTENT)
}

/// Every parameter's name, group, unit, range and meaning, and which preset uses which: the
/// one description the dashboard's form, the validation and docs/parameters.md share.
#[utoipa::path(get, path = "/api/params/schema", tag = "params",
    responses((status = 200, body = crate::model::ParamSchema), (status = 401, body = ErrorBody)))]
pub async fn param_schema() -> Json<crate::model::ParamSchema> {
    Json(crate::model::ParamSchema::new())
}

/// Every alarm: the active ones and the last cleared, newest first, with their raise, clear
/// and acknowledge times.
#[utoipa::path(get, path = "/api/alarms", tag = "control",
    responses((status = 200, body = Vec<crate::rules::alarms::Alarm>), (status = 401, body = ErrorBody)))]
pub async fn alarms(State(s): State<Shared>) -> Json<Vec<crate::rules::alarms::Alarm>> {
    Json(s.alarms.lock().map(|a| a.list()).unwrap_or_default())
}

/// Acknowledges an alarm (an operator's action, audited; it stays until its condition clears).
#[utoipa::path(post, path = "/api/alarms/{id}/ack", tag = "control", params(("id" = u64, Path)),
    responses((status = 200, body = crate::rules::alarms::Alarm), (status = 401, body = ErrorBody),
        (status = 403, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn ack_alarm(
    State(s): State<Shared>,
    Extension(who): Extension<Principal>,
    Path(id): Path<u64>,
) -> Result<Json<crate::rules::alarms::Alarm>, ApiError> {
    let acked = s
        .alarms
        .lock()
        .map_err(|_| ApiError::Internal("alarms poisoned".into()))?
        .ack(id, &who.name, unix_now_s())
        .ok_or_else(|| ApiError::NotFound(format!("no alarm {id}")))?;
    crate::services::monitor::record(&s, "acknowledged", &acked).await;
    let what = format!("{} #{id}", acked.kind.as_str());
    audit::record(&s, &who, None, "acknowledge alarm", what).await;
    Ok(Json(acked))
}

/// The hall's map: walls in the start-line frame (from the simulation, or `--world FILE`).
#[utoipa::path(get, path = "/api/world", tag = "robots",
    responses((status = 200, body = crate::model::WorldView), (status = 401, body = ErrorBody)))]
pub async fn world(State(s): State<Shared>) -> Json<crate::model::WorldView> {
    Json(s.world.clone().unwrap_or_default())
}

/// The path a named route drives on an ideal robot from the leader's start, for drawing it
/// before any run exists.
#[utoipa::path(get, path = "/api/plan", tag = "runs", params(crate::model::PlanQuery),
    responses((status = 200, body = crate::model::PlanView), (status = 401, body = ErrorBody)))]
pub async fn plan(
    Query(q): Query<crate::model::PlanQuery>,
) -> Result<Json<crate::model::PlanView>, ApiError> {
    let crate::model::RouteName::Thesis = q.route;
    plan_of("thesis").await.map(Json)
}

/// The path a run's route drives on an ideal robot from the leader's start (the dashboard
/// draws it before the run starts).
#[utoipa::path(get, path = "/api/runs/{id}/plan", tag = "runs", params(("id" = String, Path)),
    responses((status = 200, body = crate::model::PlanView), (status = 401, body = ErrorBody),
        (status = 404, body = ErrorBody)))]
pub async fn run_plan(
    State(s): State<Shared>,
    Path(id): Path<String>,
) -> Result<Json<crate::model::PlanView>, ApiError> {
    let run = find_run(&s, &id).await?;
    plan_of(&run.route).await.map(Json)
}

/// mrc's interpreter on an ideal unicycle over `route` (a name or SMR-CL text).
async fn plan_of(route: &str) -> Result<crate::model::PlanView, ApiError> {
    let program = convoy_proto::smrcl::parse_program(route_text(route))
        .map_err(|e| ApiError::Internal(format!("a stored route does not parse: {e}")))?;
    let wheel_base = convoy_proto::robot::SMR.wheel_base_m;
    let p = tokio::task::spawn_blocking(move || convoy_proto::smrcl::plan(program, wheel_base))
        .await
        .map_err(|e| ApiError::Internal(e.to_string()))?;
    Ok(crate::model::PlanView {
        points_m: p.points.iter().map(|v| [v.x, v.y]).collect(),
        length_m: p.length_m,
        duration_s: p.duration_s,
        complete: p.complete,
    })
}
