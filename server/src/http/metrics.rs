//! `/metrics` served, and every request timed by its route into the registry
//! (`state::metrics`).

use std::time::Instant;

use axum::extract::{MatchedPath, Request, State};
use axum::http::header;
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use prometheus::{Encoder, TextEncoder};

use crate::state::Shared;
use crate::state::metrics::Metrics;

/// Times every request by its route (the matched pattern, never the raw path: bounded labels).
pub async fn time_requests(State(metrics): State<Metrics>, req: Request, next: Next) -> Response {
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map_or("unmatched", MatchedPath::as_str)
        .to_string();
    let method = req.method().as_str().to_string();
    let start = Instant::now();
    let res = next.run(req).await;
    let class = format!("{}xx", res.status().as_u16() / 100);
    metrics
        .request_s
        .with_label_values(&[method.as_str(), route.as_str(), class.as_str()])
        .observe(start.elapsed().as_secs_f64());
    res
}

/// The metrics (a viewer's token, or the `--metrics-bind` listener with none).
#[utoipa::path(get, path = "/metrics", tag = "meta",
    responses((status = 200, content_type = "text/plain; version=0.0.4", body = String),
        (status = 401, body = crate::model::ErrorBody)))]
pub async fn metrics(State(s): State<Shared>) -> Response {
    (
        [(
            header::CONTENT_TYPE,
            TextEncoder::new().format_type().to_string(),
        )],
        s.metrics.render(&s.hub, s.estop.is_latched()),
    )
        .into_response()
}
