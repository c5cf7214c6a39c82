//! Named tokens and browser sessions (tag `access`): listing, adding, revoking them.

use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::{Extension, Json};

use crate::error::ApiError;
use crate::http::extract::{BodyError, JsonBody};
use crate::model::{AddToken, ErrorBody, NewToken, TokenView};
use crate::rules::tokens::{Principal, Scope, TokenError};
use crate::services::audit;
use crate::services::token_book::BookError;
use crate::state::Shared;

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
    audit::record(s.store(), &who, None, "add token", what).await;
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
    audit::record(s.store(), &who, None, "revoke token", name).await;
    Ok(StatusCode::NO_CONTENT)
}

/// Every browser session not yet over: its id's digest (the id is only in the browser's
/// cookie), its token's name and when it ends.
#[utoipa::path(get, path = "/api/sessions", tag = "access",
    responses((status = 200, body = Vec<crate::store::SessionRow>), (status = 401, body = ErrorBody),
        (status = 403, body = ErrorBody), (status = 503, body = ErrorBody)))]
pub async fn list_sessions(
    State(store): State<crate::store::Store>,
) -> Result<Json<Vec<crate::store::SessionRow>>, ApiError> {
    let now = convoy_proto::clock::unix_now_s();
    Ok(Json(store.sessions(now).await?))
}

/// Ends a browser session by its id's digest (as listed): its next request is refused. Audited.
#[utoipa::path(delete, path = "/api/sessions/{id_sha256}", tag = "access",
    params(("id_sha256" = String, Path)),
    responses((status = 204, description = "ended"), (status = 401, body = ErrorBody),
        (status = 403, body = ErrorBody), (status = 404, body = ErrorBody),
        (status = 503, body = ErrorBody)))]
pub async fn revoke_session(
    State(s): State<Shared>,
    Extension(who): Extension<Principal>,
    Path(id_sha256): Path<String>,
) -> Result<StatusCode, ApiError> {
    let now = convoy_proto::clock::unix_now_s();
    let Some(found) = s
        .store
        .sessions(now)
        .await?
        .into_iter()
        .find(|r| r.id_sha256 == id_sha256)
    else {
        return Err(ApiError::NotFound(format!("no session {id_sha256}")));
    };
    s.sessions.revoke(&s.store, &found.id_sha256).await?;
    audit::record(s.store(), &who, None, "revoke session", found.name).await;
    Ok(StatusCode::NO_CONTENT)
}
