//! The OpenAPI document is generated from the router and matches it: served without a token,
//! every documented operation is routed and asks for the token the document says, every route
//! the dashboard calls is documented, and no API route is added outside the documented table.

use axum::body::Body;
use axum::http::{Request, StatusCode};
use convoy_server::{AppState, NO_ROUTE, app};
use serde_json::Value;
use tower::ServiceExt;

const TOKEN: &str = "doc-token";

async fn call(router: &axum::Router, method: &str, uri: &str, token: bool) -> (StatusCode, Value) {
    let mut req = Request::builder().method(method).uri(uri);
    if token {
        req = req.header("authorization", format!("Bearer {TOKEN}"));
    }
    let req = req
        .header("content-type", "application/json")
        .body(Body::from("{}"))
        .unwrap_or_else(|e| panic!("{e}"));
    let resp = router
        .clone()
        .oneshot(req)
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let status = resp.status();
    let bytes = axum::body::to_bytes(resp.into_body(), 1 << 24)
        .await
        .unwrap_or_default();
    (
        status,
        serde_json::from_slice(&bytes).unwrap_or(Value::Null),
    )
}

fn router(name: &str) -> (axum::Router, std::path::PathBuf) {
    let dir = std::env::temp_dir().join(format!("convoy-openapi-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let (state, _) = AppState::open(&dir, Some(TOKEN.into())).unwrap_or_else(|e| panic!("{e}"));
    (app(state), dir)
}

/// A documented path with its parameters filled in.
fn concrete(path: &str) -> String {
    path.replace("{id}", "run-none")
        .replace("{robot}", "smr8")
        .replace("{file}", "full_log.csv")
}

#[tokio::test]
async fn the_document_matches_the_router() {
    let (router, dir) = router("match");
    let (st, doc) = call(&router, "GET", "/api/openapi.json", false).await;
    assert_eq!(st, StatusCode::OK, "{doc}");
    let paths = doc["paths"]
        .as_object()
        .unwrap_or_else(|| panic!("no paths in {doc}"));
    assert!(paths.len() >= 20, "{} paths", paths.len());

    // The presets, including v2, and the full parameter schema.
    let schemas = &doc["components"]["schemas"];
    let presets = schemas["Preset"]["enum"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    for p in ["thesis", "thesis-text", "thesis-unscaled", "v2"] {
        assert!(presets.contains(&Value::from(p)), "{presets:?}");
    }
    for field in ["lookahead_m", "controller", "v2", "delay_frames"] {
        assert!(
            schemas["FollowerParams"]["properties"][field].is_object(),
            "FollowerParams.{field}"
        );
    }
    // Each field's unit, range and meaning, from the table the server validates with.
    let headway = &schemas["V2Params"]["properties"]["time_headway_s"];
    assert_eq!(
        (
            headway["x-unit"].as_str(),
            headway["minimum"].as_f64(),
            headway["maximum"].as_f64()
        ),
        (Some("s"), Some(0.0), Some(5.0)),
        "{headway}"
    );
    assert!(
        headway["description"]
            .as_str()
            .is_some_and(|d| d.contains("Range [0, 5] s")),
        "{headway}"
    );
    let scale = &schemas["ControllerParams"]["properties"]["scale"];
    assert_eq!(scale["exclusiveMinimum"].as_f64(), Some(0.0), "{scale}");
    assert_eq!(
        schemas["FollowerParams"]["properties"]["lookahead_m"]["x-group"],
        "steering"
    );

    let mut operations = 0;
    for (path, item) in paths {
        let ops = item.as_object().cloned().unwrap_or_default();
        for (method, op) in ops {
            let method = method.to_uppercase();
            if !["GET", "POST", "PUT", "DELETE", "PATCH"].contains(&method.as_str()) {
                continue;
            }
            operations += 1;
            let uri = concrete(path);
            let public = op["security"].as_array().is_some_and(|s| {
                s.iter()
                    .any(|r| r.as_object().is_some_and(|o| o.is_empty()))
            });
            // Without a token: refused exactly where the document asks for one.
            let (st, _) = call(&router, &method, &uri, false).await;
            if public {
                assert_ne!(
                    st,
                    StatusCode::UNAUTHORIZED,
                    "{method} {path} is documented public"
                );
            } else {
                assert_eq!(
                    st,
                    StatusCode::UNAUTHORIZED,
                    "{method} {path} needs a token"
                );
            }
            // With it: the route exists (whatever the handler then thinks of the request).
            let (st, v) = call(&router, &method, &uri, true).await;
            assert_ne!(st, StatusCode::METHOD_NOT_ALLOWED, "{method} {path}");
            let unrouted = v["error"].as_str().is_some_and(|e| e.starts_with(NO_ROUTE));
            assert!(!unrouted, "{method} {path} is documented but not routed");
        }
    }
    assert!(operations >= 22, "{operations} operations");
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test]
async fn every_route_the_dashboard_calls_is_documented() {
    let (router, dir) = router("web");
    let (_, doc) = call(&router, "GET", "/api/openapi.json", false).await;
    let documented: Vec<String> = doc["paths"]
        .as_object()
        .map(|p| p.keys().cloned().collect())
        .unwrap_or_default();
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../web");
    let mut used = 0;
    for file in ["app.js", "map.js", "plot.js"] {
        let js = std::fs::read_to_string(root.join(file)).unwrap_or_default();
        for (k, _) in js
            .match_indices("\"/api/")
            .chain(js.match_indices("`/api/"))
        {
            let rest = &js[k + 1..];
            let end = rest.find(['"', '`', '?']).unwrap_or(rest.len());
            // `${...}` parts of template strings: a whole segment is a path parameter; one
            // glued to a segment is a query string and ends the path.
            let mut path = String::new();
            let mut parts = rest[..end].split("${");
            path.push_str(parts.next().unwrap_or(""));
            for p in parts {
                if !path.ends_with('/') {
                    break;
                }
                path.push_str("{}");
                path.push_str(p.split_once('}').map_or("", |(_, tail)| tail));
            }
            let pattern: Vec<&str> = path.split('/').collect();
            let found = documented.iter().any(|d| {
                let segs: Vec<&str> = d.split('/').collect();
                segs.len() == pattern.len()
                    && segs.iter().zip(&pattern).all(|(a, b)| {
                        a == b || (a.starts_with('{') && (b.contains("{}") || !b.is_empty()))
                    })
            });
            assert!(found, "{file} calls {path}, which the document lacks");
            used += 1;
        }
    }
    assert!(used >= 5, "found only {used} API calls in web/");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn api_routes_are_added_only_with_their_documentation() {
    // `routes!(handler)` adds a route and its operation together; `.route("/api...")` would
    // add one the document does not know.
    let routes = include_str!("../../src/http/routes.rs");
    assert!(
        !routes.contains(".route(\"/api"),
        "an /api route is added outside routes!()"
    );
}
