//! Parameters (tag `params`): a run's versions and a push of a new one, the presets, the schema.

use std::collections::BTreeMap;

use axum::extract::{Path, Query, State};
use axum::{Extension, Json};
use convoy_proto::params::{FollowerParams, Preset};

use crate::error::ApiError;
use crate::http::extract::{BodyError, JsonBody};
use crate::model::{ErrorBody, ParamVersionView, ParamsPatch, ParamsView, Pushed, RobotQuery};
use crate::rules::tokens::Principal;
use crate::services::runs::{current_params, find_run};
use crate::state::Shared;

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
    let version =
        crate::services::runs::params::push_params(&s, &id, q.robot, &patch, &who).await?;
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
    let run = find_run(s.store(), &id).await?;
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
    let (_, current) = current_params(s.store(), &id, None).await?;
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

/// Every parameter's name, group, unit, range and meaning, and which preset uses which: the
/// one description the dashboard's form, the validation and docs/parameters.md share.
#[utoipa::path(get, path = "/api/params/schema", tag = "params",
    responses((status = 200, body = crate::model::ParamSchema), (status = 401, body = ErrorBody)))]
pub async fn param_schema() -> Json<crate::model::ParamSchema> {
    Json(crate::model::ParamSchema::new())
}
