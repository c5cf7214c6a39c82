//! A convoy run's recording: what every robot's follower consumed and produced, written as
//! MCAP with the Foxglove schemas through the Foxglove SDK, and read back for replay.
//!
//! # Layout
//! - [`model`]: the recording (per robot raw scans, steps, odometry, ground truth; the run's
//!   parameter versions and events) and the run description stored in the MCAP's metadata.
//! - [`channels`]: the convoy's Foxglove channels on one SDK context (the MCAP writer's and
//!   the live server's): LaserScan, FrameTransform, SceneUpdate, JSON.
//! - [`schema`]: self-contained JSON Schemas of the JSON channels.
//! - [`mcap_out`]: a recording to MCAP, in log-time order.
//! - [`mcap_in`]: an MCAP back to a recording.

pub mod channels;
pub mod mcap_in;
pub mod mcap_out;
pub mod model;
pub mod schema;

pub use model::{
    OdometryColumns, ParamVersion, RecordedEvent, Recording, RobotRecording, TruePose,
    TruthColumns, Versioned,
};

/// Why a recording could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("MCAP writer: {0}")]
    Write(#[from] foxglove::FoxgloveError),
    #[error("MCAP: {0}")]
    Read(#[from] mcap::McapError),
    #[error("recording: {0}")]
    Format(String),
}
