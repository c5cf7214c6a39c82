//! Named routes (tag `routes`): SMR-CL programs saved under a name (a route drawn on the map,
//! or any), listed with their plan's length and time, downloaded as .smr, removed.

use axum::extract::{Path, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json};
use convoy_proto::clock::unix_now_s;

use crate::error::ApiError;
use crate::http::api::runs::plan_of;
use crate::http::extract::JsonBody;
use crate::model::{ErrorBody, RouteView, SaveDrivenRoute, SaveRoute, SavedRouteView};
use crate::rules::tokens::Principal;
use crate::services::audit;
use crate::services::runs::life;
use crate::state::Shared;
use crate::store::RouteRow;

async fn view(r: RouteRow) -> Result<RouteView, ApiError> {
    let plan = plan_of(&r.program).await?;
    Ok(RouteView {
        name: r.name,
        saved_s: r.saved_s,
        saved_by: r.saved_by,
        length_m: plan.length_m,
        duration_s: plan.duration_s,
        program: r.program,
    })
}

/// Saves a route under a name (201): it must parse and keep clear of the hall's walls (v2's
/// guard margin, from the leader's start where the map knows it); one that does not is
/// answered 200 with `refused` saying why, and nothing is saved. A name already saved is
/// refused (409): remove it first.
#[utoipa::path(post, path = "/api/routes", tag = "routes", request_body = SaveRoute,
    responses((status = 201, body = SavedRouteView, description = "saved"),
        (status = 200, body = SavedRouteView, description = "not saved: `refused` says why"),
        (status = 401, body = ErrorBody), (status = 403, body = ErrorBody), (status = 409, body = ErrorBody),
        (status = 422, body = ErrorBody, description = "not a route: a bad name, a program over 64 KiB")))]
pub async fn save_route(
    State(s): State<Shared>,
    Extension(who): Extension<Principal>,
    JsonBody(req): JsonBody<SaveRoute>,
) -> Result<(StatusCode, Json<SavedRouteView>), ApiError> {
    req.check()
        .map_err(|(message, field)| ApiError::invalid(message, Some(field)))?;
    save(&s, &who, req).await
}

/// A checked route saved: 201 with it, 200 with why not, 409 for a name taken.
async fn save(
    s: &Shared,
    who: &Principal,
    req: SaveRoute,
) -> Result<(StatusCode, Json<SavedRouteView>), ApiError> {
    let margin_m = convoy_proto::Preset::V2
        .params()
        .guard
        .map_or(0.0, |g| g.margin_m);
    match life::program_fits(s, &req.program, req.leader.as_ref(), margin_m).await {
        Ok(()) => {}
        Err(crate::services::runs::RunError::Invalid { message, .. }) => {
            return Ok((StatusCode::OK, Json(refused(message))));
        }
        Err(e) => return Err(e.into()),
    }
    let row = RouteRow {
        name: req.name.clone(),
        program: req.program,
        saved_s: unix_now_s(),
        saved_by: who.name.clone(),
    };
    if !s.store().add_route(row.clone()).await? {
        return Err(ApiError::Conflict(format!(
            "a route named {} is saved already: remove it first, or choose another name",
            req.name
        )));
    }
    audit::record(s.store(), who, None, "save route", req.name).await;
    let saved = SavedRouteView {
        route: Some(view(row).await?),
        refused: None,
    };
    Ok((StatusCode::CREATED, Json(saved)))
}

fn refused(message: String) -> SavedRouteView {
    SavedRouteView {
        route: None,
        refused: Some(message),
    }
}

/// The path run `id`'s leader drove (its odometry from the start), saved as a route: cut
/// where it starts or stops turning, each piece a `drive` or a `turnr` at the radius it was
/// driven (`radius_m` at the tightest). Answered as `POST /api/routes` is; `refused` also when
/// the leader drove too little.
#[utoipa::path(post, path = "/api/runs/{id}/route", tag = "routes", params(("id" = String, Path)),
    request_body = SaveDrivenRoute,
    responses((status = 201, body = SavedRouteView, description = "saved"),
        (status = 200, body = SavedRouteView, description = "not saved: `refused` says why"),
        (status = 401, body = ErrorBody), (status = 403, body = ErrorBody), (status = 404, body = ErrorBody),
        (status = 409, body = ErrorBody), (status = 422, body = ErrorBody)))]
pub async fn save_driven_route(
    State(s): State<Shared>,
    Extension(who): Extension<Principal>,
    Path(id): Path<String>,
    JsonBody(req): JsonBody<SaveDrivenRoute>,
) -> Result<(StatusCode, Json<SavedRouteView>), ApiError> {
    let mut save_req = SaveRoute {
        name: req.name,
        program: String::new(),
        leader: None,
    };
    save_req
        .check()
        .map_err(|(message, field)| ApiError::invalid(message, Some(field)))?;
    let (speed, radius) = (req.speed_mps, req.radius_m);
    let (lo, hi) = convoy_proto::smrcl::SPEED_RANGE_MPS;
    let radius_ok =
        (convoy_proto::smrcl::MIN_RADIUS_M..=convoy_proto::smrcl::MAX_REACH_M).contains(&radius);
    if !(lo..=hi).contains(&speed) || !radius_ok {
        return Err(ApiError::invalid(
            "speed_mps in [0.05, 0.4], radius_m in [0.3, 1000]",
            Some("speed_mps"),
        ));
    }
    let run = crate::services::runs::find_run(s.store(), &id).await?;
    let leader = run.order.first().cloned().unwrap_or_default();
    let odometry = crate::services::recording::odometry_of(&s, &id, &leader).await?;
    let path: Vec<convoy_proto::Vec2> = odometry.iter().map(|o| o.pose.position()).collect();
    let start = convoy_proto::Pose2::default();
    let retraced = tokio::task::spawn_blocking(move || {
        convoy_proto::smrcl::retrace(start, &path, speed, radius)
    })
    .await
    .map_err(|e| ApiError::Internal(e.to_string()))?;
    let program = match retraced {
        Ok(r) => r.program,
        Err(e) => return Ok((StatusCode::OK, Json(refused(e.to_string())))),
    };
    save_req.program = program;
    save_req.leader = Some(leader);
    save(&s, &who, save_req).await
}

/// Every saved route, by name.
#[utoipa::path(get, path = "/api/routes", tag = "routes",
    responses((status = 200, body = Vec<RouteView>), (status = 401, body = ErrorBody)))]
pub async fn list_routes(State(s): State<Shared>) -> Result<Json<Vec<RouteView>>, ApiError> {
    let mut out = Vec::new();
    for r in s.store().routes().await? {
        out.push(view(r).await?);
    }
    Ok(Json(out))
}

async fn found(s: &Shared, name: &str) -> Result<RouteRow, ApiError> {
    s.store()
        .route(name.to_string())
        .await?
        .ok_or_else(|| ApiError::NotFound(format!("no route named {name}")))
}

/// A saved route's SMR-CL as a file (`convoy sim --route FILE.smr` runs it).
#[utoipa::path(get, path = "/api/routes/{name}/route.smr", tag = "routes", params(("name" = String, Path)),
    responses((status = 200, content_type = "text/plain", body = String), (status = 401, body = ErrorBody),
        (status = 404, body = ErrorBody)))]
pub async fn route_smr(
    State(s): State<Shared>,
    Path(name): Path<String>,
) -> Result<Response, ApiError> {
    let r = found(&s, &name).await?;
    let disposition = format!("attachment; filename=\"{}.smr\"", r.name);
    Ok((
        [
            (
                header::CONTENT_TYPE,
                "text/plain; charset=utf-8".to_string(),
            ),
            (header::CONTENT_DISPOSITION, disposition),
        ],
        r.program,
    )
        .into_response())
}

/// Removes a saved route (runs keep their own copy of the route they drove).
#[utoipa::path(delete, path = "/api/routes/{name}", tag = "routes", params(("name" = String, Path)),
    responses((status = 204), (status = 401, body = ErrorBody), (status = 403, body = ErrorBody),
        (status = 404, body = ErrorBody)))]
pub async fn remove_route(
    State(s): State<Shared>,
    Extension(who): Extension<Principal>,
    Path(name): Path<String>,
) -> Result<StatusCode, ApiError> {
    if !s.store().remove_route(name.clone()).await? {
        return Err(ApiError::NotFound(format!("no route named {name}")));
    }
    audit::record(s.store(), &who, None, "remove route", name).await;
    Ok(StatusCode::NO_CONTENT)
}
