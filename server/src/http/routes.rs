//! The router: every API route with its OpenAPI operation, each group behind the role it
//! needs, and the whole application with the dashboard's files and the middleware.

use axum::Router;
use axum::middleware;
use axum::routing::get;
use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use crate::error::ApiError;
use crate::http;
use crate::rules::tokens::Role;
use crate::state::Shared;

/// Every API route, each with its OpenAPI operation: a route cannot be added here without
/// being documented. Each group needs a role (a viewer sees everything and may e-stop; an
/// operator runs the convoy; an admin manages tokens).
pub fn api_routes(state: &Shared) -> OpenApiRouter<Shared> {
    let needs = |role| middleware::from_fn_with_state((state.clone(), role), http::access::require);
    let viewer = OpenApiRouter::new()
        .routes(routes!(http::access::me))
        .routes(routes!(http::api::robots::robots))
        .routes(routes!(http::api::robots::robot_geometry))
        .routes(routes!(http::api::runs::list_runs))
        .routes(routes!(http::api::runs::get_run))
        .routes(routes!(http::api::runs::run_hold))
        .routes(routes!(
            http::api::control::estop,
            http::api::control::estop_state
        ))
        .routes(routes!(http::api::control::estop_run))
        .routes(routes!(http::api::params::presets))
        .routes(routes!(http::api::params::param_schema))
        .routes(routes!(http::api::params::get_params))
        .routes(routes!(http::export::logs_zip))
        .routes(routes!(http::export::run_mcap))
        .routes(routes!(http::playback::playback))
        .routes(routes!(http::ws::live_ws))
        .routes(routes!(http::export::events_jsonl))
        .routes(routes!(http::export::hall_events_jsonl))
        .routes(routes!(http::export::analysis))
        .routes(routes!(http::export::robot_file))
        .routes(routes!(http::metrics::metrics))
        .routes(routes!(http::api::control::alarms))
        .routes(routes!(http::api::control::controls))
        .routes(routes!(http::api::robots::world))
        .routes(routes!(http::api::runs::plan))
        .routes(routes!(http::api::runs::run_plan))
        .routes(routes!(http::api::runs::draw_route))
        .routes(routes!(http::api::saved_routes::list_routes))
        .routes(routes!(http::api::saved_routes::route_smr))
        .route_layer(needs(Role::Viewer));
    let operator = OpenApiRouter::new()
        .routes(routes!(http::api::runs::create_run))
        .routes(routes!(http::api::runs::start_run))
        .routes(routes!(http::api::runs::stop_run))
        .routes(routes!(http::api::runs::resume_run))
        .routes(routes!(http::api::control::sim_reset))
        .routes(routes!(http::api::params::put_params))
        .routes(routes!(http::api::control::estop_clear))
        .routes(routes!(http::api::control::ack_alarm))
        .routes(routes!(http::api::saved_routes::save_route))
        .routes(routes!(http::api::saved_routes::remove_route))
        .routes(routes!(http::api::saved_routes::save_driven_route))
        .route_layer(needs(Role::Operator));
    let admin = OpenApiRouter::new()
        .routes(routes!(
            http::api::tokens::list_tokens,
            http::api::tokens::add_token
        ))
        .routes(routes!(http::api::tokens::revoke_token))
        .routes(routes!(http::api::tokens::list_sessions))
        .routes(routes!(http::api::tokens::revoke_session))
        .route_layer(needs(Role::Admin));
    let public = OpenApiRouter::new()
        .routes(routes!(http::api::meta::health))
        .routes(routes!(http::access::login))
        .routes(routes!(http::access::logout))
        .routes(routes!(http::ws::agent_ws))
        .routes(routes!(http::openapi::document))
        .routes(routes!(http::openapi::docs_index))
        .routes(routes!(http::openapi::docs_file));
    OpenApiRouter::with_openapi(http::openapi::ApiDoc::openapi())
        .merge(viewer)
        .merge(operator)
        .merge(admin)
        .merge(public)
}

/// The OpenAPI document of [`api_routes`].
pub fn openapi_document(state: &Shared) -> utoipa::openapi::OpenApi {
    http::openapi::finish(api_routes(state).split_for_parts().1)
}

/// The whole HTTP application: the API, and the dashboard's page and files (public; everything
/// they fetch needs the token).
pub fn app(state: Shared) -> Router {
    let (api, doc) = api_routes(&state).split_for_parts();
    let doc = http::openapi::finish(doc);
    let _ = state.openapi.set(doc.to_pretty_json().unwrap_or_default());
    let router = Router::new()
        .route("/", get(http::web::index))
        .route("/{file}", get(http::web::file))
        .route("/vendor/{dir}/{file}", get(http::web::vendor))
        .merge(api)
        .fallback(no_route)
        .layer(middleware::from_fn_with_state(
            state.clone(),
            http::access::check_origin,
        ))
        .layer(middleware::from_fn_with_state(
            state.clone(),
            http::metrics::time_requests,
        ))
        .with_state(state);
    http::layers::with_layers(router)
}

/// What the router answers where no route matches.
pub const NO_ROUTE: &str = "no such route";

async fn no_route(uri: axum::http::Uri) -> ApiError {
    ApiError::NotFound(format!("{NO_ROUTE}: {}", uri.path()))
}
