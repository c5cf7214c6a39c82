//! The dashboard's static files (plain HTML, CSS and JS modules), embedded in the binary.

use axum::extract::Path;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};

const INDEX: &str = include_str!("../../../web/index.html");

/// (name, content type, body) of every file besides the index.
const FILES: &[(&str, &str, &str)] = &[
    ("app.js", JS, include_str!("../../../web/app.js")),
    ("map.js", JS, include_str!("../../../web/map.js")),
    ("draw.js", JS, include_str!("../../../web/draw.js")),
    ("teleop.js", JS, include_str!("../../../web/teleop.js")),
    ("plot.js", JS, include_str!("../../../web/plot.js")),
    ("replay.js", JS, include_str!("../../../web/replay.js")),
    ("params.js", JS, include_str!("../../../web/params.js")),
    ("runs.js", JS, include_str!("../../../web/runs.js")),
    ("util.js", JS, include_str!("../../../web/util.js")),
    (
        "style.css",
        "text/css; charset=utf-8",
        include_str!("../../../web/style.css"),
    ),
];
const JS: &str = "text/javascript; charset=utf-8";

pub async fn index() -> Response {
    ([(header::CONTENT_TYPE, "text/html; charset=utf-8")], INDEX).into_response()
}

/// The vendored uPlot (web/vendor/uplot, MIT, its LICENSE beside it).
const VENDOR: &[(&str, &str, &str)] = &[
    (
        "uplot/uPlot.esm.js",
        JS,
        include_str!("../../../web/vendor/uplot/uPlot.esm.js"),
    ),
    (
        "uplot/uPlot.min.css",
        "text/css; charset=utf-8",
        include_str!("../../../web/vendor/uplot/uPlot.min.css"),
    ),
    (
        "uplot/LICENSE",
        "text/plain; charset=utf-8",
        include_str!("../../../web/vendor/uplot/LICENSE"),
    ),
];

pub async fn vendor(Path((dir, name)): Path<(String, String)>) -> Response {
    let path = format!("{dir}/{name}");
    match VENDOR.iter().find(|(n, _, _)| *n == path) {
        Some((_, kind, body)) => ([(header::CONTENT_TYPE, *kind)], *body).into_response(),
        None => (StatusCode::NOT_FOUND, "no such file").into_response(),
    }
}

pub async fn file(Path(name): Path<String>) -> Response {
    match FILES.iter().find(|(n, _, _)| *n == name) {
        Some((_, kind, body)) => ([(header::CONTENT_TYPE, *kind)], *body).into_response(),
        None => (StatusCode::NOT_FOUND, "no such file").into_response(),
    }
}
