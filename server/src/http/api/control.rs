//! The hall's controls (tag `control`): the e-stop, a run's e-stop, the latch, alarms, who
//! drives a hand-driven leader, and the demo's reset of the simulated robots.

use axum::extract::{Path, State};
use axum::{Extension, Json};
use convoy_proto::clock::unix_now_s;

use crate::error::ApiError;
use crate::http::extract::{BodyError, OptionalJsonBody};
use crate::model::{ErrorBody, EstopRequest, EstopView, Estopped, LiveMsg, RunEstopped, SimReset};
use crate::rules::latch::EstopSource;
use crate::rules::tokens::Principal;
use crate::services::audit;
use crate::services::runs::{find_run, running_runs};
use crate::state::Shared;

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
    if let Some(run) = running_runs(s.store()).await?.first() {
        return Err(ApiError::Conflict(format!(
            "run {} is running; stop it first",
            run.id
        )));
    }
    // A full queue means a reset is already on its way.
    if let Err(tokio::sync::mpsc::error::TrySendError::Closed(())) = tx.try_send(()) {
        return Err(ApiError::Internal("the simulation has stopped".into()));
    }
    audit::record(s.store(), &who, None, "reset the simulation", String::new()).await;
    s.hub.publish(&LiveMsg::SimReset);
    Ok(Json(SimReset { reset: true }))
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
    audit::record(s.store(), &who, None, "e-stop", detail).await;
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
    let run = find_run(s.store(), &id).await?;
    let estopped = crate::services::estop::trigger_run(&s, &run, &who.name).await;
    let detail = format!("sent to {}", crate::services::estop::few(&estopped));
    audit::record(s.store(), &who, Some(&id), "e-stop run", detail).await;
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
    audit::record(s.store(), &who, None, "acknowledge alarm", what).await;
    Ok(Json(acked))
}

/// Who drives each hand-driven run's leader now (taken on a page's live WebSocket), oldest
/// first.
#[utoipa::path(get, path = "/api/controls", tag = "control",
    responses((status = 200, body = Vec<crate::rules::controls::Holder>), (status = 401, body = ErrorBody)))]
pub async fn controls(State(s): State<Shared>) -> Json<Vec<crate::rules::controls::Holder>> {
    Json(crate::services::hand::holders(&s))
}
