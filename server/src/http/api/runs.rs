//! Runs (tag `runs`): listing, creating (order, route and parameters checked, the route against
//! the walls), starting, stopping, holding and resuming them, and the path a route drives.

use axum::extract::{Path, Query, State};
use axum::http::StatusCode;
use axum::{Extension, Json};

use crate::error::ApiError;
use crate::http::extract::{BodyError, JsonBody};
use crate::model::{CreateRun, Created, ErrorBody, RunState, RunStateView};
use crate::rules::tokens::Principal;
use crate::services::record_state::RunView;
use crate::services::runs::{find_run, life, route_text};
use crate::state::Shared;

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
    let run = find_run(s.store(), &id).await?;
    Ok(Json(RunView::of(&s, run).await?))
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
    let id = life::create(&s, &who, req).await?;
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
    life::start(&s, &who, &id).await?;
    Ok(Json(RunStateView {
        id,
        state: RunState::Running,
    }))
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
    let state = life::stop(&s, &who, &id).await?;
    Ok(Json(RunStateView { id, state }))
}

/// Whether a run is held, and why.
#[utoipa::path(get, path = "/api/runs/{id}/hold", tag = "runs", params(("id" = String, Path)),
    responses((status = 200, body = crate::model::RunHoldView), (status = 401, body = ErrorBody),
        (status = 404, body = ErrorBody)))]
pub async fn run_hold(
    State(s): State<Shared>,
    Path(id): Path<String>,
) -> Result<Json<crate::model::RunHoldView>, ApiError> {
    let run = find_run(s.store(), &id).await?;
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
    let hold = life::resume(&s, &who, &id).await?;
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
    let run = find_run(s.store(), &id).await?;
    plan_of(&run.route).await.map(Json)
}

/// Waypoints turned into a route (straights and `turnr` arcs of the radius), planned and
/// checked against the hall's walls with v2's guard margin. A drawing that cannot be driven is
/// answered with `refused` naming the waypoint, or the segment that passes a wall too close.
#[utoipa::path(post, path = "/api/routes/draw", tag = "runs", request_body = crate::model::DrawRoute,
    responses((status = 200, body = crate::model::DrawnRouteView), (status = 401, body = ErrorBody),
        (status = 422, body = ErrorBody, description = "not a drawing: a field out of its range")))]
pub async fn draw_route(
    State(s): State<Shared>,
    JsonBody(req): JsonBody<crate::model::DrawRoute>,
) -> Result<Json<crate::model::DrawnRouteView>, ApiError> {
    req.check()
        .map_err(|(message, field)| ApiError::invalid(message, Some(field)))?;
    let waypoints: Vec<convoy_proto::Vec2> = req
        .waypoints
        .iter()
        .map(|w| convoy_proto::Vec2::new(w.x_m, w.y_m))
        .collect();
    let refused = |message: String| crate::model::DrawnRouteView {
        program: None,
        plan: None,
        refused: Some(message),
        walls_checked: s.world.is_some(),
    };
    // Drawn in the leader's start frame (the waypoints are given in it); the check places it
    // where the hall's map puts the leader.
    let drawn = match convoy_proto::smrcl::draw_route(
        convoy_proto::Pose2::default(),
        &waypoints,
        req.speed_mps,
        req.radius_m,
    ) {
        Ok(d) => d,
        Err(e) => return Ok(Json(refused(e.to_string()))),
    };
    let margin_m = convoy_proto::Preset::V2
        .params()
        .guard
        .map_or(0.0, |g| g.margin_m);
    match life::drawn_fits(&s, &drawn, req.leader.as_ref(), margin_m).await {
        Ok(()) => {}
        Err(crate::services::runs::RunError::Invalid { message, .. }) => {
            return Ok(Json(refused(message)));
        }
        Err(e) => return Err(e.into()),
    }
    Ok(Json(crate::model::DrawnRouteView {
        plan: Some(plan_of(&drawn.program).await?),
        program: Some(drawn.program),
        refused: None,
        walls_checked: s.world.is_some(),
    }))
}

/// mrc's interpreter on an ideal unicycle over `route` (a name or SMR-CL text).
pub(crate) async fn plan_of(route: &str) -> Result<crate::model::PlanView, ApiError> {
    if route == convoy_proto::wire::HAND_ROUTE {
        // Driven by hand: nothing is planned.
        return Ok(crate::model::PlanView {
            points_m: Vec::new(),
            length_m: 0.0,
            duration_s: 0.0,
            complete: false,
        });
    }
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
