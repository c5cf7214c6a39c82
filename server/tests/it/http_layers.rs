//! The middleware every route runs behind, over the real router: a body past the limit is
//! refused with 413, a panicking handler becomes a JSON 500 without its message, and errors
//! carry a request id.

use axum::body::Body;
use axum::http::{Request, StatusCode};
use axum::routing::get;
use convoy_server::http::layers::{BODY_LIMIT_BYTES, with_layers};
use convoy_server::{AppState, app};
use serde_json::Value;
use tower::ServiceExt;

/// The real app on a fresh data directory, with operator token `tok`.
fn app_in(name: &str) -> (axum::Router, std::path::PathBuf) {
    let d = std::env::temp_dir().join(format!("convoy-layers-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    let (state, _) = AppState::open(&d, Some("tok".into())).unwrap_or_else(|e| panic!("{e}"));
    (app(state), d)
}

/// One request through a clone of the app.
async fn send(app: &axum::Router, req: Request<Body>) -> axum::response::Response {
    app.clone()
        .oneshot(req)
        .await
        .unwrap_or_else(|e| panic!("{e}"))
}

async fn body_json(resp: axum::response::Response) -> Value {
    let bytes = axum::body::to_bytes(resp.into_body(), 1 << 20)
        .await
        .unwrap_or_default();
    serde_json::from_slice(&bytes).unwrap_or(Value::Null)
}

#[tokio::test]
async fn a_ten_megabyte_post_gets_413_as_json() {
    let (app, dir) = app_in("413");
    let big = vec![b'x'; 10 * 1024 * 1024];
    assert!(big.len() > BODY_LIMIT_BYTES);
    let req = Request::post("/api/runs")
        .header("authorization", "Bearer tok")
        .header("content-type", "application/json")
        .header("content-length", big.len())
        .body(Body::from(big))
        .unwrap_or_else(|e| panic!("{e}"));
    let resp = app.oneshot(req).await.unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(resp.status(), StatusCode::PAYLOAD_TOO_LARGE);
    let v = body_json(resp).await;
    assert!(v["error"].is_string(), "{v}");
    assert!(v["request_id"].is_string(), "{v}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test]
async fn a_panicking_handler_gets_a_json_500_without_internals() {
    async fn boom() -> &'static str {
        let secret = "db password is hunter2";
        panic!("{secret}");
    }
    let router = with_layers(axum::Router::new().route("/boom", get(boom)));
    let req = Request::get("/boom")
        .body(Body::empty())
        .unwrap_or_else(|e| panic!("{e}"));
    let resp = router.oneshot(req).await.unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(resp.status(), StatusCode::INTERNAL_SERVER_ERROR);
    assert!(resp.headers().contains_key("x-request-id"));
    let v = body_json(resp).await;
    assert_eq!(v["error"], "internal error", "{v}");
    assert!(!v.to_string().contains("hunter2"), "{v}");
    assert!(
        v["request_id"].as_str().is_some_and(|s| !s.is_empty()),
        "{v}"
    );
}

#[tokio::test]
async fn not_found_and_unauthorized_are_json_with_a_request_id() {
    let (app, dir) = app_in("401");
    let req = Request::get("/api/runs")
        .body(Body::empty())
        .unwrap_or_else(|e| panic!("{e}"));
    let resp = app.oneshot(req).await.unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(resp.status(), StatusCode::UNAUTHORIZED);
    let v = body_json(resp).await;
    assert!(v["error"].is_string() && v["request_id"].is_string(), "{v}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test]
async fn a_compressed_error_is_still_json_with_a_request_id() {
    use std::io::Read as _;
    let (app, dir) = app_in("gzip");
    // Long enough that the compression layer compresses the answer (it skips tiny bodies).
    let id = "run-that-does-not-exist-and-has-a-long-name-0123456789";
    let req = Request::get(format!("/api/runs/{id}/events.jsonl"))
        .header("authorization", "Bearer tok")
        .header("accept-encoding", "gzip")
        .body(Body::empty())
        .unwrap_or_else(|e| panic!("{e}"));
    let resp = app.oneshot(req).await.unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(resp.status(), StatusCode::NOT_FOUND);
    let gzipped = resp
        .headers()
        .get("content-encoding")
        .is_some_and(|v| v == "gzip");
    let bytes = axum::body::to_bytes(resp.into_body(), 1 << 20)
        .await
        .unwrap_or_default();
    assert!(gzipped, "an error body this long is compressed when asked");
    let mut text = String::new();
    flate2::read::GzDecoder::new(&bytes[..])
        .read_to_string(&mut text)
        .unwrap_or_else(|e| panic!("says gzip but is not: {e}"));
    let v: Value = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}: {text}"));
    assert!(
        v["error"].as_str().is_some_and(|e| e.contains("no run")),
        "{v}"
    );
    assert!(v["request_id"].is_string(), "{v}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test]
async fn a_body_past_the_limit_without_a_length_gets_413() {
    // Streamed (chunked): the limit is found while reading, inside the JSON extractor.
    let (app, dir) = app_in("413-chunked");
    let chunk = vec![b' '; 64 * 1024];
    let chunks = (0..32).map(move |_| Ok::<_, std::io::Error>(chunk.clone()));
    const { assert!(32 * 64 * 1024 > BODY_LIMIT_BYTES) };
    let req = Request::post("/api/runs")
        .header("authorization", "Bearer tok")
        .header("content-type", "application/json")
        .body(Body::from_stream(futures_util::stream::iter(chunks)))
        .unwrap_or_else(|e| panic!("{e}"));
    let resp = app.oneshot(req).await.unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(resp.status(), StatusCode::PAYLOAD_TOO_LARGE);
    let v = body_json(resp).await;
    assert!(v["error"].is_string(), "{v}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test]
async fn a_null_or_empty_parameter_push_gets_422() {
    let (app, dir) = app_in("params-null");
    for body in ["null", "", "{}", "[]", "1"] {
        let req = Request::put("/api/runs/run-x/params")
            .header("authorization", "Bearer tok")
            .header("content-type", "application/json")
            .body(Body::from(body))
            .unwrap_or_else(|e| panic!("{e}"));
        let resp = send(&app, req).await;
        assert_eq!(resp.status(), StatusCode::UNPROCESSABLE_ENTITY, "{body:?}");
        let v = body_json(resp).await;
        assert_eq!(v["field"], "params", "{body:?}: {v}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test]
async fn downloads_compressed_already_are_sent_as_they_are_when_gzip_is_asked() {
    use convoy_server::model::{RunRow, RunState};
    let d = std::env::temp_dir().join(format!("convoy-layers-{}-identity", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    let (state, _) = AppState::open(&d, Some("tok".into())).unwrap_or_else(|e| panic!("{e}"));
    state
        .store()
        .insert_run(RunRow {
            id: "run-z".into(),
            state: RunState::Finished,
            order: vec!["smr11".into(), "smr8".into()],
            route: "thesis".into(),
            preset: convoy_proto::Preset::V2,
            created_at: 1.0,
            started_at: Some(2.0),
            finished_at: Some(3.0),
        })
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let app = app(state);
    for (path, magic) in [
        ("/api/runs/run-z/logs.zip", &b"PK"[..]),
        ("/api/runs/run-z/run.mcap", &b"\x89MCAP0\r\n"[..]),
    ] {
        let req = Request::get(path)
            .header("authorization", "Bearer tok")
            .header("accept-encoding", "gzip")
            .body(Body::empty())
            .unwrap_or_else(|e| panic!("{e}"));
        let resp = send(&app, req).await;
        assert_eq!(resp.status(), StatusCode::OK, "{path}");
        assert!(
            !resp.headers().contains_key("content-encoding"),
            "{path}: {:?}",
            resp.headers()
        );
        let bytes = axum::body::to_bytes(resp.into_body(), 1 << 24)
            .await
            .unwrap_or_else(|e| panic!("{path}: {e}"));
        assert!(
            bytes.starts_with(magic),
            "{path}: {:?}",
            &bytes[..8.min(bytes.len())]
        );
    }
    let _ = std::fs::remove_dir_all(&d);
}
