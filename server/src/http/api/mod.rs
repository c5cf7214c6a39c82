//! The REST routes, one file per OpenAPI tag. Each handler takes and returns the typed bodies
//! of [`crate::model`]; their `#[utoipa::path]` attributes make the OpenAPI document.

pub mod control;
pub mod meta;
pub mod params;
pub mod robots;
pub mod runs;
pub mod saved_routes;
pub mod tokens;
