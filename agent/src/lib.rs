//! The IO shell of one robot: it owns the serial LiDAR and the SMR-CL link to mrc, runs the
//! real-time loop around the follower core (`convoy-follower`), spools every log record and
//! talks to the server. The logic lives in the core; here is what waits on devices and sockets.
//!
//! # Layout
//! - [`lidar`]: the URG-04LX link (tokio-serial, or TCP), speaking SCIP 2.0 through
//!   `convoy_proto::scip`.
//! - [`mrc`]: the SMR-CL link to mrc over TCP, odometry interpolation and mrc's clock.
//! - [`logs`]: the robot's local log files (the thesis's CSV columns, mrc's odometry log).
//! - [`uplink`]: the WebSocket to the server and the on-disk spool of unacknowledged records.
//! - [`runtime`]: the loop of one robot, follower or leader.
//! - [`doctor`]: bring-up checks of the links, each with its figure.

pub mod doctor;
pub mod lidar;
pub mod logs;
pub mod mrc;
pub mod runtime;
pub mod uplink;
