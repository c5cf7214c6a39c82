//! Shared, pure vocabulary of convoy: follower parameters and presets, scans, log schemas.
//!
//! # Layout
//! - [`params`]: `FollowerParams`, the presets and their validation.
//! - [`fields`]: every parameter's name, group, unit, range and meaning, in one table, and
//!   the validation that reads it.
//! - [`wheel`]: a wheel's continuous model (the thesis's G(s), or an identified one).
//! - [`plant`]: the SMR wheel plant G(s), discretised, and the distance-loop stability check.
//! - [`profile`]: robot profiles: how each real SMR differs from the ideal one.
//! - [`poly`]: polynomial roots, used to check controller poles.
//! - [`robot`]: the robot's geometry (footprint, wheel base, LiDAR mount), once.
//! - [`scan`]: scan geometry (from the sensor's PP values) and one scan's ranges.
//! - [`log`]: the follower's per-step record and the thesis CSV columns.
//! - [`rawscan`]: a step's recorded inputs (raw scan, pose, relayed speed) for replay.
//! - [`scip`]: the SCIP 2.0 codec of the URG-04LX: commands and replies, both directions.
//! - [`smrcl`]: SMR-CL statements, the parser, and the thesis route.
//! - [`ulms`]: DTU's laser server (`ulmsserver`): the push request and its XML scans, both directions.
//! - [`wire`]: the agent uplink messages.
//! - [`clock`]: the wall clock as Unix seconds, for the IO edges only.
//! - [`latency`]: latency percentiles from an HDR histogram, one definition for everyone.
//! - [`geom`]: 2-D poses and the small amount of geometry every crate shares.

pub mod clock;
pub mod fields;
pub mod geom;
pub mod latency;
pub mod log;
pub mod params;
pub mod plant;
pub mod poly;
pub mod profile;
pub mod rawscan;
pub mod robot;
pub mod scan;
pub mod scan_pack;
pub mod scip;
pub mod smrcl;
pub mod ulms;
pub mod wheel;
pub mod wire;

pub use geom::{Footprint, Pose2, Vec2};
pub use log::{FollowerRecord, FollowerState, GuardNote};
pub use params::{
    ControllerParams, FollowerParams, GuardParams, HandParams, ParamError, Preset, Projection,
    Selection, V2Params,
};
pub use rawscan::{RangesMm, Relayed, ScanRecord};
pub use scan::{ScanGeometry, ScanView};
