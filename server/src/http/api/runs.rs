//! Runs (tag `runs`): listing, creating (order, route and parameters checked, the route against
//! the walls), starting, stopping, holding and resuming them, and the path a route drives.

use axum::extract::{Path, Query, State};
use axum::http::StatusCode;
use axum::{Extension, Json};
use convoy_proto::clock::unix_now_s;
use convoy_proto::params::FollowerParams;
use convoy_proto::wire::{EventKind, Role, ServerMsg};

use crate::error::ApiError;
use crate::http::extract::{BodyError, JsonBody};
use crate::model::RunRow;
use crate::model::{CreateRun, Created, ErrorBody, LiveMsg, RunState, RunStateView};
use crate::rules::tokens::Principal;
use crate::services::audit;
use crate::services::record_state::RunView;
use crate::services::runs::{checked, current_params, find_run, role_in, route_text, set_state};
use crate::state::Shared;
use crate::store::EventRow;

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
