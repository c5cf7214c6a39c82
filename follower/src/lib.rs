//! The follower core of convoy: from a scan, odometry, parameters and the relayed speed of the
//! robot ahead to a wheel command and a log record. Plain synchronous code: no IO, no clock, no
//! runtime, so the lockstep simulator, the real-time agent and a replay call the same code.
//!
//! # Layout
//! - [`command`]: what goes in and out of a step besides the scan: the relayed speed, the
//!   wheel command.
//! - [`perception`]: range window, clustering, projection and selection of the robot ahead.
//! - [`control`]: the discrete speed controller and the Tustin discretisation it comes from.
//! - [`steering`]: look-ahead curvature, its filter and the wheel-speed split.
//! - [`follower`]: the follower state machine (delay buffer, fallback, lost, e-stop) calling the
//!   above, and the choice between the thesis follower and v2.
//! - [`guard`]: the collision guard beneath every follower and the leader's route;
//!   [`route_guard`]: the leader's route through it, as its agent and lockstep both run it.
//! - [`robot`]: a follower robot's loop (orders, parameter versions, blind stops, the hold, the
//!   relayed speed's age) as a pure state machine the agent and the lockstep simulator both run;
//!   [`versions`]: which parameter version is in force.
//! - [`tracking`], [`pathfollow`]: the v2 follower (rear-plate fit, Kalman track, breadcrumb
//!   path with curvature feedforward, time-headway spacing with integral action).

pub mod command;
pub mod control;
pub mod follower;
pub mod guard;
pub mod pathfollow;
pub mod perception;
pub mod robot;
pub mod route_guard;
pub mod steering;
pub mod tracking;
pub mod versions;

pub use command::{Relayed, WheelCommand};
pub use follower::Follower;
