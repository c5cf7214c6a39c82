//! The OpenAPI document of the REST API.

use serde_json::{Value, json};

/// The REST API as OpenAPI 3.
pub fn openapi_document() -> Value {
    let err = json!({"description": "error", "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}});
    let ok = |d: &str| json!({"description": d});
    let run_id =
        json!([{"name": "id", "in": "path", "required": true, "schema": {"type": "string"}}]);
    json!({
        "openapi": "3.0.3",
        "info": {"title": "convoy coordinator", "version": env!("CARGO_PKG_VERSION")},
        "components": {
            "securitySchemes": {"bearer": {"type": "http", "scheme": "bearer"}},
            "schemas": {
                "Error": {"type": "object", "properties": {"error": {"type": "string"}, "field": {"type": "string"}}, "required": ["error"]},
                "CreateRun": {"type": "object", "required": ["order"], "properties": {
                    "order": {"type": "array", "items": {"type": "string"}, "minItems": 1},
                    "route": {"type": "string", "description": "`thesis` or SMR-CL text"},
                    "preset": {"type": "string", "enum": ["thesis", "thesis-text", "thesis-unscaled"]},
                    "params": {"type": "object", "description": "partial FollowerParams over the preset"}}},
            }
        },
        "security": [{"bearer": []}],
        "paths": {
            "/api/health": {"get": {"security": [], "responses": {"200": ok("{\"status\": \"ok\"}")}}},
            "/api/robots": {"get": {"responses": {"200": ok("robots with online state and telemetry"), "401": err}}},
            "/api/runs": {
                "get": {"responses": {"200": ok("runs, newest first"), "401": err}},
                "post": {"requestBody": {"required": true, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/CreateRun"}}}},
                         "responses": {"201": ok("{\"id\": ...}"), "401": err, "422": err}}},
            "/api/runs/{id}": {"get": {"parameters": run_id, "responses": {"200": ok("the run"), "401": err, "404": err}}},
            "/api/runs/{id}/start": {"post": {"parameters": run_id, "responses": {"200": ok("running"), "401": err, "404": err, "409": err, "422": err}}},
            "/api/runs/{id}/stop": {"post": {"parameters": run_id, "responses": {"200": ok("aborted"), "401": err, "404": err}}},
            "/api/estop": {"post": {"responses": {"200": ok("robots that got the e-stop"), "401": err}}},
            "/api/sim/reset": {"post": {"responses": {"200": ok("simulated robots back on the start line"), "404": err, "409": err, "401": err}}},
            "/api/presets": {"get": {"responses": {"200": ok("every preset's parameters by name"), "401": err}}},
            "/api/runs/{id}/params": {
                "get": {"parameters": run_id, "responses": {"200": ok("current and history with acknowledgements"), "401": err, "404": err}},
                "put": {"parameters": [run_id[0], {"name": "robot", "in": "query", "required": false, "schema": {"type": "string"}}],
                        "requestBody": {"required": true, "content": {"application/json": {"schema": {"type": "object"}}}},
                        "responses": {"200": ok("{\"version\": N}"), "401": err, "404": err, "409": err, "422": err}}},
            "/api/runs/{id}/logs.zip": {"get": {"parameters": run_id, "responses": {"200": ok("zip of ROBOT/ logs and run.json"), "401": err, "404": err}}},
            "/api/runs/{id}/events.jsonl": {"get": {"parameters": run_id, "responses": {"200": ok("events, one JSON per line"), "401": err, "404": err}}},
            "/api/runs/{id}/analysis": {"get": {"parameters": run_id, "responses": {"200": ok("the run report"), "401": err, "404": err}}},
            "/api/runs/{id}/robots/{robot}/{file}": {"get": {"parameters": [run_id[0],
                {"name": "robot", "in": "path", "required": true, "schema": {"type": "string"}},
                {"name": "file", "in": "path", "required": true, "schema": {"type": "string", "enum": ["full_log.csv", "control_log.csv", "odometry.log"]}}],
                "responses": {"200": ok("the file"), "401": err, "404": err}}},
            "/api/agents/ws": {"get": {"description": "agent uplink (agent token)", "responses": {"101": ok("switching protocols"), "401": err}}},
            "/api/live/ws": {"get": {"description": "live feed (operator token; ?token= allowed)", "responses": {"101": ok("switching protocols"), "401": err}}},
        }
    })
}
