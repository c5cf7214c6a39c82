//! A JSON request body whose errors say where (the path of the offending field, so a client
//! can put the message beside it), and the address a request came from.

use axum::body::Bytes;
use axum::extract::{FromRequest, Request};
use axum::http::header::CONTENT_TYPE;
use axum::response::{IntoResponse, Response};
use serde::de::DeserializeOwned;

use crate::error::ApiError;

/// The body, parsed as `T`.
#[derive(Debug)]
pub struct JsonBody<T>(pub T);

/// Why a body was refused: the parser's message and the field's path (`order[1]`), if any;
/// or a body past the limit (sent without a length, so only reading it found out).
#[derive(Debug)]
pub struct BodyError {
    pub message: String,
    pub field: Option<String>,
    pub too_large: bool,
}

impl BodyError {
    fn new(message: impl Into<String>, field: Option<String>) -> Self {
        Self {
            message: message.into(),
            field,
            too_large: false,
        }
    }

    /// As a 422 that starts with `what` ("invalid run: ..."), or a 413 for a body too large.
    pub fn invalid(self, what: &str) -> ApiError {
        if self.too_large {
            return ApiError::TooLarge {
                limit_bytes: crate::http::layers::BODY_LIMIT_BYTES,
            };
        }
        ApiError::invalid(format!("{what}: {}", self.message), self.field.as_deref())
    }
}

impl IntoResponse for BodyError {
    fn into_response(self) -> Response {
        self.invalid("invalid body").into_response()
    }
}

/// A JSON body that may be left out: an empty body is `T::default()`; one that is there is
/// checked as strictly as a [`JsonBody`].
#[derive(Debug)]
pub struct OptionalJsonBody<T>(pub T);

fn is_json(req: &Request) -> bool {
    req.headers()
        .get(CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/json"))
}

async fn read_body<S: Send + Sync>(req: Request, state: &S) -> Result<Bytes, BodyError> {
    Bytes::from_request(req, state).await.map_err(|e| {
        let too_large = e.status() == axum::http::StatusCode::PAYLOAD_TOO_LARGE;
        BodyError {
            too_large,
            ..BodyError::new(e.body_text(), None)
        }
    })
}

fn parse<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, BodyError> {
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let value = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let path = e.path().to_string();
        BodyError::new(e.inner().to_string(), (path != ".").then_some(path))
    })?;
    de.end().map_err(|e| BodyError::new(e.to_string(), None))?;
    Ok(value)
}

const NOT_JSON: &str = "expected Content-Type: application/json";

impl<S: Send + Sync, T: DeserializeOwned> FromRequest<S> for JsonBody<T> {
    type Rejection = BodyError;

    async fn from_request(req: Request, state: &S) -> Result<Self, BodyError> {
        if !is_json(&req) {
            return Err(BodyError::new(NOT_JSON, None));
        }
        Ok(JsonBody(parse(&read_body(req, state).await?)?))
    }
}

impl<S: Send + Sync, T: DeserializeOwned + Default> FromRequest<S> for OptionalJsonBody<T> {
    type Rejection = BodyError;

    async fn from_request(req: Request, state: &S) -> Result<Self, BodyError> {
        let json = is_json(&req);
        let bytes = read_body(req, state).await?;
        if bytes.is_empty() {
            return Ok(OptionalJsonBody(T::default()));
        }
        if !json {
            return Err(BodyError::new(NOT_JSON, None));
        }
        Ok(OptionalJsonBody(parse(&bytes)?))
    }
}

/// The address a request came from (None where the server was not told, as under a test's
/// router without a listener).
#[derive(Debug, Clone, Copy)]
pub struct Source(pub Option<std::net::IpAddr>);

impl<S: Send + Sync> axum::extract::FromRequestParts<S> for Source {
    type Rejection = std::convert::Infallible;

    async fn from_request_parts(
        parts: &mut axum::http::request::Parts,
        _state: &S,
    ) -> Result<Self, Self::Rejection> {
        let addr = parts
            .extensions
            .get::<axum::extract::ConnectInfo<std::net::SocketAddr>>()
            .map(|c| c.0.ip());
        Ok(Self(addr))
    }
}
