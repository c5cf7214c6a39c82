//! The per-robot follower of convoy. This crate's core is pure: no I/O, no clock.
//!
//! # Layout
//! - [`perception`]: range window, clustering, projection and selection of the robot ahead.
//! - [`control`]: the discrete speed controller and the Tustin discretisation it comes from.
//! - [`steering`]: look-ahead curvature, its filter and the wheel-speed split.
//! - [`scip`]: the SCIP 2.0 codec of the URG-04LX (pure; the serial transport comes later).
//! - [`follower`]: the follower state machine (delay buffer, fallback, lost, e-stop) calling the above.
//! - [`tracking`], [`pathfollow`]: the v2 follower (rear-plate fit, Kalman track, breadcrumb
//!   path with curvature feedforward, time-headway spacing with integral action).

pub mod control;
pub mod follower;
pub mod lidar;
pub mod logs;
pub mod mrc;
pub mod pathfollow;
pub mod perception;
pub mod runtime;
pub mod scip;
pub mod steering;
pub mod tracking;
pub mod uplink;

pub use follower::{Follower, WheelCommand};
