//! The HTTP middleware every route runs behind: request ids, tracing with the Authorization
//! header hidden, compression (downloads, static files, JSON), a body limit (413), a timeout,
//! panics caught into a JSON 500, and JSON error bodies that carry the request id.

use std::time::Duration;

use axum::Router;
use axum::body::Body;
use axum::extract::Request;
use axum::http::header::{AUTHORIZATION, CONTENT_TYPE, COOKIE};
use axum::http::{HeaderValue, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use tower::ServiceBuilder;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::compression::CompressionLayer;
use tower_http::compression::predicate::{DefaultPredicate, NotForContentType, Predicate};
use tower_http::limit::RequestBodyLimitLayer;
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::sensitive_headers::SetSensitiveRequestHeadersLayer;
use tower_http::timeout::TimeoutLayer;
use tower_http::trace::TraceLayer;

/// Request bodies past this are refused with 413 before a handler sees them.
pub const BODY_LIMIT_BYTES: usize = 1024 * 1024;
/// A request still unanswered after this gets 408 (WebSockets are not affected once upgraded).
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(30);
/// Error bodies are read up to this size (ours are a few hundred bytes); a longer one is
/// replaced by the status's own reason.
const ERROR_BODY_MAX_BYTES: usize = 64 * 1024;

const REQUEST_ID: &str = "x-request-id";

/// Wraps `router` in the middleware stack, outermost first.
pub fn with_layers(router: Router) -> Router {
    router.layer(
        ServiceBuilder::new()
            .layer(SetSensitiveRequestHeadersLayer::new([AUTHORIZATION, COOKIE]))
            .layer(SetRequestIdLayer::x_request_id(MakeRequestUuid))
            .layer(
                TraceLayer::new_for_http().make_span_with(|req: &Request| {
                    // The path only: the query may carry `token=`.
                    let id = req
                        .headers()
                        .get(REQUEST_ID)
                        .and_then(|v| v.to_str().ok())
                        .unwrap_or("");
                    tracing::info_span!("http", method = %req.method(), path = %req.uri().path(), request_id = %id)
                }),
            )
            .layer(PropagateRequestIdLayer::x_request_id())
            // Outside the error rewriting, so that sees bodies as the handlers made them.
            // Not what is compressed already: logs.zip and run.mcap (zstd chunks).
            .layer(CompressionLayer::new().compress_when(
                DefaultPredicate::new()
                    .and(NotForContentType::const_new("application/zip"))
                    .and(NotForContentType::const_new("application/octet-stream")),
            ))
            .layer(middleware::from_fn(json_errors))
            .layer(CatchPanicLayer::custom(panic_response))
            .layer(TimeoutLayer::with_status_code(
                StatusCode::REQUEST_TIMEOUT,
                REQUEST_TIMEOUT,
            ))
            .layer(RequestBodyLimitLayer::new(BODY_LIMIT_BYTES)),
    )
}

/// A panicking handler: logged with its message, answered with a JSON 500 that says nothing
/// of the internals.
fn panic_response(err: Box<dyn std::any::Any + Send + 'static>) -> Response {
    let detail = err
        .downcast_ref::<String>()
        .map(String::as_str)
        .or_else(|| err.downcast_ref::<&str>().copied())
        .unwrap_or("(no message)");
    tracing::error!(panic = detail, "handler panicked");
    (
        StatusCode::INTERNAL_SERVER_ERROR,
        axum::Json(serde_json::json!({"error": "internal error"})),
    )
        .into_response()
}

/// Every error response is JSON with the request id, so a user can quote it and an operator
/// find the log line: `{"error": ..., "request_id": ...}` (a handler's `field` is kept).
async fn json_errors(req: Request, next: Next) -> Response {
    let id = req.headers().get(REQUEST_ID).cloned();
    let res = next.run(req).await;
    let status = res.status();
    if !(status.is_client_error() || status.is_server_error()) {
        return res;
    }
    let (mut parts, body) = res.into_parts();
    let bytes = axum::body::to_bytes(body, ERROR_BODY_MAX_BYTES)
        .await
        .unwrap_or_default();
    let mut v: serde_json::Value = serde_json::from_slice(&bytes).unwrap_or_else(|_| {
        let text = String::from_utf8_lossy(&bytes).trim().to_string();
        let text = if text.is_empty() {
            status.canonical_reason().unwrap_or("error").to_lowercase()
        } else {
            text
        };
        serde_json::json!({ "error": text })
    });
    if let (Some(obj), Some(id)) = (v.as_object_mut(), id.as_ref().and_then(|i| i.to_str().ok())) {
        obj.insert("request_id".into(), id.into());
    }
    let body = v.to_string();
    parts.headers.remove(axum::http::header::CONTENT_LENGTH);
    parts
        .headers
        .insert(CONTENT_TYPE, HeaderValue::from_static("application/json"));
    (parts, Body::from(body)).into_response()
}
