//! The server's own vocabulary: a run's state, the API's request and response bodies (their
//! schemas make the OpenAPI document), and what the live feed says to browsers.

mod api;
mod live;
mod run;

pub use api::*;
pub use live::*;
pub use run::*;
