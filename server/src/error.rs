//! The one API error type: a status, a message and the field it concerns, as JSON; internal
//! details go to the log, never to the client.

use axum::Json;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde_json::json;

#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    #[error("missing or invalid token: sign in, or send Authorization: Bearer TOKEN")]
    Unauthorized,
    /// Signed in, but the role does not allow it (or a cross-origin change).
    #[error("{0}")]
    Forbidden(String),
    #[error("{0}")]
    NotFound(String),
    #[error("{message}")]
    Invalid {
        message: String,
        field: Option<String>,
    },
    #[error("{0}")]
    Conflict(String),
    /// The request is well formed but names something in the wrong state (a robot offline).
    #[error("{message}")]
    ConflictField { message: String, field: String },
    /// A robot the request needs is in another run, which is named.
    #[error("{message}")]
    Held { message: String, run: String },
    #[error("request body over {limit_bytes} bytes")]
    TooLarge { limit_bytes: usize },
    /// Too many attempts lately (failed logins): not checked; try again in `retry_after_s`.
    #[error("{message}")]
    TooMany { message: String, retry_after_s: f64 },
    /// The store cannot write (disk full, failing): nothing was changed; try again later.
    #[error("the run store cannot write ({0}); nothing was changed")]
    Unavailable(&'static str),
    #[error("internal error: {0}")]
    Internal(String),
}

impl ApiError {
    pub fn invalid(message: impl Into<String>, field: Option<&str>) -> Self {
        ApiError::Invalid {
            message: message.into(),
            field: field.map(String::from),
        }
    }
}

impl From<crate::store::StoreError> for ApiError {
    fn from(e: crate::store::StoreError) -> Self {
        match crate::store::unwritable(&e) {
            Some(reason) => ApiError::Unavailable(reason),
            None => ApiError::Internal(e.to_string()),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = match &self {
            ApiError::Unauthorized => StatusCode::UNAUTHORIZED,
            ApiError::Forbidden(_) => StatusCode::FORBIDDEN,
            ApiError::NotFound(_) => StatusCode::NOT_FOUND,
            ApiError::Invalid { .. } => StatusCode::UNPROCESSABLE_ENTITY,
            ApiError::Conflict(_) | ApiError::ConflictField { .. } | ApiError::Held { .. } => {
                StatusCode::CONFLICT
            }
            ApiError::TooLarge { .. } => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::TooMany { .. } => StatusCode::TOO_MANY_REQUESTS,
            ApiError::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
            ApiError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        };
        let body = match &self {
            ApiError::Invalid {
                message,
                field: Some(f),
            }
            | ApiError::ConflictField { message, field: f } => {
                json!({"error": message, "field": f})
            }
            ApiError::Held { message, run } => json!({"error": message, "run": run}),
            ApiError::Internal(detail) => {
                // Logged here, once, inside the request's span; the client gets the request id.
                tracing::error!(error = %detail, "internal error");
                json!({"error": "internal error"})
            }
            e => json!({"error": e.to_string()}),
        };
        let mut res = (status, Json(body)).into_response();
        if let ApiError::TooMany { retry_after_s, .. } = &self
            && let Ok(v) =
                axum::http::HeaderValue::from_str(&format!("{:.0}", retry_after_s.ceil().max(1.0)))
        {
            res.headers_mut().insert(axum::http::header::RETRY_AFTER, v);
        }
        res
    }
}
