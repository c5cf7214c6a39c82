//! The server's health (tag `meta`).

use axum::Json;
use axum::extract::State;

use crate::model::{Health, HealthStatus};
use crate::state::Shared;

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
