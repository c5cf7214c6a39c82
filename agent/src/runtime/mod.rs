//! The agent: one robot's loop on its real links. A follower is paced by LiDAR scans and
//! calls the pure follower core ([`follower`]); a leader plays an SMR-CL route ([`leader`],
//! [`route`]). Every wheel command carries mrc's own stop behind it (docs/deadman.md). Logs are written as the run goes; the robot is stopped whenever the agent
//! stops or loses its LiDAR.
//!
//! # Layout
//! - [`config`]: what an agent is given and reports, and what both loops share.
//! - [`follower`]: the follower's runner: its links feed the pure loop
//!   (`convoy_follower::robot`) and carry out what it decides.
//! - [`leader`]: the leader's loop; `eyes`: its LiDAR and collision guard.
//! - [`route`]: the route played as dead-man wheel commands (pure).
//! - `hand`: the leader driven by an operator, with its own dead-man (pure).

pub mod config;
mod eyes;
pub mod follower;
mod hand;
pub mod leader;
pub mod route;

use std::future::Future;

pub use config::{AgentConfig, AgentError, AgentReport, SERVER_LOSS_STOP, stats_json};
pub use convoy_follower::robot::LIDAR_TIMEOUT_S;
pub use convoy_proto::wire::Role;

/// Runs the agent until its work is done (a leader's route) or `shutdown` resolves.
pub async fn run(
    cfg: AgentConfig,
    shutdown: impl Future<Output = ()>,
) -> Result<AgentReport, AgentError> {
    match cfg.role {
        Role::Follower => follower::run_follower(cfg, shutdown).await,
        Role::Leader => leader::run_leader(cfg, shutdown).await,
    }
}
