//! The robots (tag `robots`): every one registered with its live state, their geometry, and the
//! hall's map.

use axum::Json;
use axum::extract::State;
use convoy_proto::robot::RobotGeometry;

use crate::error::ApiError;
use crate::model::{ErrorBody, RobotView};
use crate::state::Shared;
use crate::store::RobotRow;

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

/// The hall's map: walls in the start-line frame (from the simulation, or `--world FILE`).
#[utoipa::path(get, path = "/api/world", tag = "robots",
    responses((status = 200, body = crate::model::WorldView), (status = 401, body = ErrorBody)))]
pub async fn world(State(s): State<Shared>) -> Json<crate::model::WorldView> {
    Json(s.world.clone().unwrap_or_default())
}
