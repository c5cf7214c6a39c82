//! Who may do what: a person's role per route group, the login that trades a token for an
//! HttpOnly session cookie (so no token travels in a URL), throttled per source and token
//! name, the Host check on every request and the Origin check on every state-changing one.

use axum::Json;
use axum::extract::{Request, State};
use axum::http::header::{AUTHORIZATION, COOKIE, HOST, ORIGIN, SET_COOKIE};
use axum::http::{HeaderMap, HeaderValue, Method};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use utoipa::ToSchema;

use crate::error::ApiError;
use crate::http::extract::{BodyError, JsonBody, Source};
use crate::rules::tokens::{Principal, Role};
use crate::services::logins;
pub use crate::state::sessions::{SESSION_RECHECK, SESSION_TTL_S, Sessions};
use crate::state::{AppState, Shared};

/// The session cookie's name.
pub const COOKIE_NAME: &str = "convoy_session";

/// The session id in a request's cookies.
fn session_cookie(headers: &HeaderMap) -> Option<String> {
    headers
        .get_all(COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .find_map(|kv| kv.trim().strip_prefix(&format!("{COOKIE_NAME}=")))
        .map(String::from)
}

fn bearer(headers: &HeaderMap) -> Option<String> {
    headers
        .get(AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "))
        .map(|t| t.trim().to_string())
}

/// How a request proved who it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Via {
    Bearer,
    Cookie,
}

/// The person behind a request: its `Authorization: Bearer` token, else its session cookie.
async fn authenticate(s: &Shared, headers: &HeaderMap) -> Option<(Principal, Via)> {
    if let Some(t) = bearer(headers) {
        let who = s.look_up_token(|tokens| tokens.person(&t)).await;
        return who.map(|p| (p, Via::Bearer));
    }
    let id = session_cookie(headers)?;
    let now = convoy_proto::clock::unix_now_s();
    let name = s.sessions.lookup(&s.store, &id, now).await?;
    let who = s.look_up_token(|tokens| tokens.person_named(&name)).await;
    who.map(|p| (p, Via::Cookie))
}

/// Whether the headers that opened a live page still prove `who` (same name, still an
/// operator): a session logged out or expired, or a token revoked, does not.
pub async fn still_signed_in(s: &Shared, headers: &HeaderMap, who: &Principal) -> bool {
    authenticate(s, headers)
        .await
        .is_some_and(|(p, _)| p.name == who.name && p.role >= Role::Operator)
}

/// A request that changes something: not a GET/HEAD/OPTIONS, or a WebSocket upgrade (which a
/// page on another site could otherwise open with the user's cookie).
fn changes_state(req: &Request) -> bool {
    let upgrade = req
        .headers()
        .get(axum::http::header::UPGRADE)
        .is_some_and(|v| v.as_bytes().eq_ignore_ascii_case(b"websocket"));
    upgrade || !matches!(*req.method(), Method::GET | Method::HEAD | Method::OPTIONS)
}

/// Whether the request's Origin is this server itself (scheme aside, its host and port are
/// the Host the request was sent to) or one of `allowed`.
fn same_origin(headers: &HeaderMap, allowed: &[String]) -> Option<bool> {
    // Present but unreadable, or `null` (a sandboxed frame, a file): not this server.
    let origin = headers
        .get(ORIGIN)?
        .to_str()
        .unwrap_or("")
        .trim_end_matches('/');
    if allowed.iter().any(|a| a.trim_end_matches('/') == origin) {
        return Some(true);
    }
    let authority = origin
        .strip_prefix("http://")
        .or_else(|| origin.strip_prefix("https://"));
    let host = headers.get(HOST).and_then(|h| h.to_str().ok());
    Some(
        authority
            .zip(host)
            .is_some_and(|(a, h)| a.eq_ignore_ascii_case(h)),
    )
}

/// Whether a request's Host names this server: absent (not a browser), an IP address, a
/// loopback name (`localhost`, `*.localhost`) or one of `allowed` (the public and allowed
/// origins' hosts). A page on `evil.example` whose name was rebound to this server's address
/// sends `Host: evil.example` (DNS rebinding): refused.
fn host_allowed(headers: &HeaderMap, allowed: &[String]) -> Result<(), String> {
    let Some(host) = headers.get(HOST) else {
        return Ok(());
    };
    let host = host.to_str().unwrap_or("").trim().to_ascii_lowercase();
    let name = crate::state::host_of_origin(&host).unwrap_or_default();
    let ip = host.starts_with('[') || name.parse::<std::net::IpAddr>().is_ok();
    let loopback = name == "localhost" || name.ends_with(".localhost");
    if ip || loopback || allowed.contains(&name) {
        Ok(())
    } else {
        Err(name)
    }
}

/// What a request sent to a foreign name is told.
fn foreign_host(name: &str) -> String {
    format!(
        "this server does not answer to the name {name:?} (a page elsewhere may have pointed \
         that name at it); if it is this server's own name, start it with --public-origin \
         http://{name}:PORT"
    )
}

/// For a connection outside the router (the Foxglove port's upgrade): its Host must name this
/// server, and its Origin, if it has one (a page in a browser), be this server's or an
/// allowed one; why not, if not.
pub(crate) fn check_host_and_origin(s: &AppState, headers: &HeaderMap) -> Result<(), String> {
    host_allowed(headers, &s.allowed_hosts).map_err(|name| foreign_host(&name))?;
    match same_origin(headers, &s.allowed_origins) {
        Some(false) => Err(format!(
            "cross-origin connection refused: a page on {:?} may not connect here (allow it \
             with --allow-origin)",
            headers
                .get(ORIGIN)
                .and_then(|o| o.to_str().ok())
                .unwrap_or("")
        )),
        _ => Ok(()),
    }
}

/// Refuses a request sent to a name this server does not answer to ([`host_allowed`]), then
/// a state-changing request from another site: one whose Origin is not this server's
/// (or an allowed one), and one that proves itself by the session cookie without an Origin at
/// all. Requests without an Origin and without a cookie (agents, curl, scripts) pass.
pub async fn check_origin(State(s): State<Shared>, req: Request, next: Next) -> Response {
    if let Err(name) = host_allowed(req.headers(), &s.allowed_hosts) {
        tracing::debug!(host = %name, path = %req.uri().path(), "request to a foreign host name refused");
        return ApiError::Forbidden(foreign_host(&name)).into_response();
    }
    if changes_state(&req) {
        let cookie = session_cookie(req.headers()).is_some();
        match same_origin(req.headers(), &s.allowed_origins) {
            Some(true) => {}
            Some(false) => {
                let origin = req.headers().get(ORIGIN).cloned();
                tracing::warn!(path = %req.uri().path(), origin = ?origin, "cross-origin request refused");
                return ApiError::Forbidden(
                    "cross-origin request refused: this server only takes changes from its own pages".into(),
                )
                .into_response();
            }
            None if cookie => {
                return ApiError::Forbidden(
                    "a request signed in by cookie must carry an Origin header".into(),
                )
                .into_response();
            }
            None => {}
        }
    }
    next.run(req).await
}

/// Lets a request through if its person has at least the role the route group needs; puts
/// the [`Principal`] in the request's extensions for the audit trail.
pub async fn require(
    State((s, needed)): State<(Shared, Role)>,
    mut req: Request,
    next: Next,
) -> Result<Response, ApiError> {
    let Some((who, _via)) = authenticate(&s, req.headers()).await else {
        return Err(ApiError::Unauthorized);
    };
    if who.role < needed {
        return Err(ApiError::Forbidden(format!(
            "this needs the {needed} role; {} is a {}",
            who.name, who.role
        )));
    }
    req.extensions_mut().insert(who);
    Ok(next.run(req).await)
}

/// `POST /api/login`.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Login {
    /// A person's token (viewer, operator or admin), as `convoy server token add` printed it.
    pub token: String,
    /// The token's name, if the person gives it: then the token must be that name's, and
    /// failures are throttled for the name as well as for the address they come from.
    #[serde(default)]
    #[schema(pattern = r"^[A-Za-z0-9._-]{1,64}$")]
    pub name: Option<String>,
}

fn cookie(id: &str, max_age_s: f64, secure: bool) -> Result<HeaderValue, ApiError> {
    let secure = if secure { "; Secure" } else { "" };
    HeaderValue::from_str(&format!(
        "{COOKIE_NAME}={id}; HttpOnly; SameSite=Strict; Path=/; Max-Age={max_age_s:.0}{secure}"
    ))
    .map_err(|e| ApiError::Internal(e.to_string()))
}

/// Trades a person's token for a session cookie (HttpOnly, SameSite=Strict): the page keeps
/// no token, and none travels in a URL. Audited.
#[utoipa::path(post, path = "/api/login", tag = "access", security(()), request_body = Login,
    responses((status = 200, body = Principal, description = "signed in; the session cookie is set"),
        (status = 401, body = crate::model::ErrorBody), (status = 403, body = crate::model::ErrorBody),
        (status = 422, body = crate::model::ErrorBody),
        (status = 429, body = crate::model::ErrorBody, description = "too many failed logins from this address or for this name: not checked; see Retry-After")))]
pub async fn login(
    State(s): State<Shared>,
    Source(source): Source,
    body: Result<JsonBody<Login>, BodyError>,
) -> Result<Response, ApiError> {
    let JsonBody(Login { token, name }) = body.map_err(|e| e.invalid("invalid login"))?;
    if let Some(n) = name.as_deref()
        && !crate::rules::tokens::valid_name(n)
    {
        let problem =
            format!("a token name is 1 to 64 letters, digits, '-', '_' or '.', not {n:?}");
        return Err(ApiError::invalid(problem, Some("name")));
    }
    let keys = logins::keys(source, name.as_deref());
    logins::admit(&s, &keys).map_err(ApiError::from)?;
    let who = s
        .look_up_token(|t| t.person(token.trim()))
        .await
        .filter(|p| name.as_ref().is_none_or(|n| *n == p.name));
    logins::checked(&s, &keys, who.is_some());
    let Some(who) = who else {
        return Err(ApiError::Unauthorized);
    };
    let now = convoy_proto::clock::unix_now_s();
    let id = s.sessions.create(&s.store, &who.name, now).await?;
    crate::services::audit::record(s.store(), &who, None, "login", String::new()).await;
    let mut res = Json(who).into_response();
    res.headers_mut()
        .insert(SET_COOKIE, cookie(&id, SESSION_TTL_S, s.secure_cookie)?);
    Ok(res)
}

/// Ends this browser's session and clears its cookie.
#[utoipa::path(post, path = "/api/logout", tag = "access", security(()),
    responses((status = 204, description = "signed out")))]
pub async fn logout(State(s): State<Shared>, headers: HeaderMap) -> Result<Response, ApiError> {
    if let Some(id) = session_cookie(&headers) {
        s.sessions.remove(&s.store, &id).await?;
    }
    let mut res = axum::http::StatusCode::NO_CONTENT.into_response();
    res.headers_mut()
        .insert(SET_COOKIE, cookie("", 0.0, s.secure_cookie)?);
    Ok(res)
}

/// Who this request is signed in as.
#[utoipa::path(get, path = "/api/me", tag = "access",
    responses((status = 200, body = Principal), (status = 401, body = crate::model::ErrorBody)))]
pub async fn me(axum::Extension(who): axum::Extension<Principal>) -> Json<Principal> {
    Json(who)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn headers(pairs: &[(&'static str, &str)]) -> HeaderMap {
        let mut h = HeaderMap::new();
        for (k, v) in pairs {
            h.append(
                *k,
                HeaderValue::from_str(v).unwrap_or_else(|e| panic!("{e}")),
            );
        }
        h
    }

    #[test]
    fn origin_must_be_the_host_it_was_sent_to() {
        let h = headers(&[
            ("host", "127.0.0.1:8080"),
            ("origin", "http://127.0.0.1:8080"),
        ]);
        assert_eq!(same_origin(&h, &[]), Some(true));
        let h = headers(&[
            ("host", "127.0.0.1:8080"),
            ("origin", "http://evil.example"),
        ]);
        assert_eq!(same_origin(&h, &[]), Some(false));
        assert_eq!(
            same_origin(&h, &["http://evil.example".into()]),
            Some(true),
            "an allowed origin (a reverse proxy's) passes"
        );
        let h = headers(&[("host", "127.0.0.1:8080"), ("origin", "null")]);
        assert_eq!(
            same_origin(&h, &[]),
            Some(false),
            "a null origin is not this server"
        );
        assert_eq!(same_origin(&headers(&[("host", "a")]), &[]), None);
    }

    #[test]
    fn a_host_must_be_an_address_a_loopback_name_or_a_public_one() {
        let allowed = ["convoy.lab".to_string()];
        for ok in [
            "127.0.0.1:8080",
            "[::1]:8080",
            "10.0.0.7",
            "localhost:8080",
            "app.localhost",
            "CONVOY.lab:443",
        ] {
            assert_eq!(
                host_allowed(&headers(&[("host", ok)]), &allowed),
                Ok(()),
                "{ok}"
            );
        }
        for bad in [
            "evil.example",
            "evil.example:8080",
            "localhost.evil.example",
            "127.0.0.1.nip.io",
        ] {
            assert!(
                host_allowed(&headers(&[("host", bad)]), &allowed).is_err(),
                "{bad}"
            );
        }
        assert_eq!(
            host_allowed(&HeaderMap::new(), &[]),
            Ok(()),
            "no Host: not a browser"
        );
    }

    #[test]
    fn the_session_cookie_is_found_among_others() {
        let h = headers(&[("cookie", "a=1; convoy_session=abc; b=2")]);
        assert_eq!(session_cookie(&h).as_deref(), Some("abc"));
        assert_eq!(session_cookie(&headers(&[("cookie", "a=1")])), None);
    }
}
