//! The OpenAPI document, generated from the handlers' `#[utoipa::path]` attributes and the
//! types' schemas, and the docs page that shows it (`/api/docs/`, Swagger UI, vendored).

use axum::extract::Path;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use utoipa::openapi::security::{Http, HttpAuthScheme, SecurityScheme};
use utoipa::{Modify, OpenApi};

/// The document's frame; the paths come from the router (`http::routes`).
#[derive(Debug, OpenApi)]
#[openapi(
    info(title = "convoy", description = "The coordinator of a LiDAR convoy of small mobile \
        robots: runs, live parameters, e-stop, run logs. Every route but /api/health, \
        /api/openapi.json and /api/docs needs `Authorization: Bearer TOKEN`: the operator's \
        token, or for /api/agents/ws an agent's."),
    modifiers(&Bearer),
    security(("bearer" = [])),
    tags(
        (name = "runs", description = "Create, start and stop runs"),
        (name = "params", description = "Parameter sets and live pushes"),
        (name = "robots", description = "Connected robots and their geometry"),
        (name = "control", description = "E-stop and the simulation"),
        (name = "routes", description = "Named routes: saved, listed, downloaded as .smr"),
        (name = "logs", description = "Run logs and analysis"),
        (name = "live", description = "WebSockets: the live feed and the agent uplink"),
        (name = "meta", description = "Health and this document"),
    )
)]
pub struct ApiDoc;

#[derive(Debug)]
struct Bearer;

impl Modify for Bearer {
    fn modify(&self, doc: &mut utoipa::openapi::OpenApi) {
        if let Some(c) = doc.components.as_mut() {
            c.add_security_scheme(
                "bearer",
                SecurityScheme::Http(Http::new(HttpAuthScheme::Bearer)),
            );
        }
    }
}

/// What any route may answer besides its own codes: a malformed path or query (400), a
/// request still unanswered after the timeout (408), a body past the limit (413, on any
/// method), an internal error (500), a store that cannot write (503). Added to every operation, so the document lists every
/// code the server can give.
const COMMON_RESPONSES: &[(&str, &str)] = &[
    ("400", "malformed path or query"),
    ("408", "the request took longer than the server's timeout"),
    ("413", "the request body is over the limit (1 MiB)"),
    (
        "500",
        "internal error (the log has the details, under the request id)",
    ),
];

/// The document as served: the router's operations, each with [`COMMON_RESPONSES`].
pub fn finish(mut doc: utoipa::openapi::OpenApi) -> utoipa::openapi::OpenApi {
    use utoipa::openapi::{ContentBuilder, Ref, RefOr, ResponseBuilder};
    for item in doc.paths.paths.values_mut() {
        let ops = [
            &mut item.get,
            &mut item.put,
            &mut item.post,
            &mut item.delete,
            &mut item.patch,
        ];
        for op in ops.into_iter().flatten() {
            for (code, description) in COMMON_RESPONSES {
                let error = ContentBuilder::new()
                    .schema(Some(Ref::from_schema_name("ErrorBody")))
                    .build();
                let response = ResponseBuilder::new()
                    .description(*description)
                    .content("application/json", error)
                    .build();
                op.responses
                    .responses
                    .entry((*code).to_string())
                    .or_insert(RefOr::T(response));
            }
        }
    }
    with_param_fields(doc)
}

/// The FollowerParams schemas (and the controller's and v2's) with each field's range, unit
/// (`x-unit`), group (`x-group`) and meaning from [`convoy_proto::fields::FIELDS`], the same
/// table the server validates with.
fn with_param_fields(doc: utoipa::openapi::OpenApi) -> utoipa::openapi::OpenApi {
    let Ok(mut v) = serde_json::to_value(&doc) else {
        return doc;
    };
    for f in convoy_proto::fields::FIELDS {
        let (component, key) = match f.name.split_once('.') {
            Some(("v2", k)) => ("V2Params", k),
            Some(("controller", k)) => ("ControllerParams", k),
            _ => ("FollowerParams", f.name),
        };
        let Some(prop) = v
            .pointer_mut(&format!("/components/schemas/{component}/properties/{key}"))
            .and_then(|p| p.as_object_mut())
        else {
            continue;
        };
        let range = f.range_text();
        let mut text = f.description.to_string();
        if !range.is_empty() {
            text = format!("{text} Range {range}.");
        }
        prop.insert("description".into(), text.into());
        if !f.unit.is_empty() {
            prop.insert("x-unit".into(), f.unit.into());
        }
        prop.insert("x-group".into(), serde_json::json!(f.group));
        prop.insert("x-used-by".into(), serde_json::json!(f.used_by));
        if let (Some(lo), Some(hi)) = (f.min, f.max) {
            let low = if f.min_exclusive {
                "exclusiveMinimum"
            } else {
                "minimum"
            };
            prop.insert(low.into(), lo.into());
            prop.insert("maximum".into(), hi.into());
        }
    }
    // utoipa does not carry serde's `deny_unknown_fields` of a tagged enum into its variants'
    // schemas: the server refuses unknown fields, so the document says so.
    for tagged in TAGGED_STRICT {
        let members = v
            .pointer_mut(&format!("/components/schemas/{tagged}/oneOf"))
            .and_then(|m| m.as_array_mut());
        for m in members.into_iter().flatten() {
            if let Some(o) = m.as_object_mut() {
                o.insert("additionalProperties".into(), false.into());
            }
        }
    }
    serde_json::from_value(v).unwrap_or(doc)
}

/// Request bodies that are internally tagged enums with `deny_unknown_fields`.
const TAGGED_STRICT: &[&str] = &["AddToken"];

/// This document (no token needed).
#[utoipa::path(get, path = "/api/openapi.json", tag = "meta", security(()),
    responses((status = 200, description = "the OpenAPI 3.1 document", body = Object)))]
pub async fn document(
    axum::extract::State(s): axum::extract::State<crate::state::Shared>,
) -> Response {
    let doc = s.openapi.get().cloned().unwrap_or_default();
    ([(header::CONTENT_TYPE, "application/json")], doc).into_response()
}

const DOCS_INDEX: &str = r##"<!doctype html>
<html lang="en">
<head><meta charset="utf-8"><title>convoy API</title>
<link rel="stylesheet" href="swagger-ui.css"></head>
<body><div id="api"></div>
<script src="swagger-ui-bundle.js"></script>
<script>SwaggerUIBundle({ url: "../openapi.json", dom_id: "#api" });</script>
</body></html>
"##;

/// (name, content type, body) of the vendored Swagger UI.
const DOCS_FILES: &[(&str, &str, &[u8])] = &[
    (
        "swagger-ui-bundle.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/vendor/swagger-ui/swagger-ui-bundle.js"),
    ),
    (
        "swagger-ui.css",
        "text/css; charset=utf-8",
        include_bytes!("../../../web/vendor/swagger-ui/swagger-ui.css"),
    ),
];

/// The docs page (no token needed).
#[utoipa::path(get, path = "/api/docs/", tag = "meta", security(()),
    responses((status = 200, content_type = "text/html", body = String)))]
pub async fn docs_index() -> Response {
    (
        [(header::CONTENT_TYPE, "text/html; charset=utf-8")],
        DOCS_INDEX,
    )
        .into_response()
}

/// The docs page's script and style (no token needed).
#[utoipa::path(get, path = "/api/docs/{file}", tag = "meta", security(()),
    params(("file" = String, Path)),
    responses((status = 200, body = String), (status = 404, body = crate::model::ErrorBody)))]
pub async fn docs_file(Path(file): Path<String>) -> Response {
    match DOCS_FILES.iter().find(|(n, _, _)| *n == file) {
        Some((_, kind, body)) => ([(header::CONTENT_TYPE, *kind)], *body).into_response(),
        None => (StatusCode::NOT_FOUND, "no such file").into_response(),
    }
}
