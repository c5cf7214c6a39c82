//! The leader's LiDAR and collision guard: every SMR has its URG, and the leader's scans hold
//! its route's wheel commands back before anything in its way (`convoy_follower::route_guard`,
//! the pure guard lockstep runs too), as every follower's do. Without a LiDAR (`--lidar` not given) the leader drives unguarded.

use convoy_follower::WheelCommand;
use convoy_follower::route_guard::{Checked, RouteGuard};
use convoy_proto::{FollowerParams, GuardNote, ScanGeometry, ScanView};
use tokio::sync::{mpsc, watch};

use super::config::{AgentConfig, AgentError};
use crate::lidar::{LidarEvent, LidarLink, Scan, stream_scans};

/// The leader's LiDAR stream and the guard it feeds.
#[derive(Debug)]
pub(crate) struct Eyes {
    scans: mpsc::Receiver<LidarEvent>,
    stop_tx: watch::Sender<bool>,
    task: tokio::task::JoinHandle<()>,
    geometry: ScanGeometry,
    guard: RouteGuard,
    /// mrc's clock at the latest odometry sample.
    time_s: f64,
}

impl Eyes {
    /// The leader's LiDAR, streaming; none when the agent was given no `--lidar`.
    pub(crate) async fn open(cfg: &AgentConfig) -> Result<Option<Self>, AgentError> {
        let Some(source) = cfg.lidar.clone() else {
            tracing::warn!(robot = %cfg.robot, "leader without --lidar: its route has no collision guard");
            return Ok(None);
        };
        let mut link = LidarLink::open(&source).await?;
        link.start_streaming().await?;
        let geometry = link.geometry();
        tracing::info!(robot = %cfg.robot, lidar = %source, beams = geometry.count, "leader's LiDAR connected: the route is guarded");
        let (tx, scans) = mpsc::channel(2);
        let (stop_tx, stop_rx) = watch::channel(false);
        let task = tokio::spawn(stream_scans(link, source, tx, stop_rx));
        Ok(Some(Self {
            scans,
            stop_tx,
            task,
            geometry,
            guard: RouteGuard::new(&cfg.params),
            time_s: 0.0,
        }))
    }

    /// The guard the run's parameters describe (none when they turn it off).
    pub(crate) fn set_params(&mut self, p: &FollowerParams) {
        self.guard.set_params(p);
    }

    /// A new route: the guard starts afresh.
    pub(crate) fn restart(&mut self) {
        self.guard.restart();
    }

    /// Interventions since the agent started, and the latest.
    pub(crate) fn interventions(&self) -> (u64, Option<GuardNote>) {
        self.guard.interventions()
    }

    /// The route's command at mrc time `t_s`, through the guard's limit: what to write.
    pub(crate) fn drive(&mut self, t_s: f64, left_mps: f64, right_mps: f64) -> WheelCommand {
        self.time_s = t_s;
        self.guard.drive(
            t_s,
            WheelCommand {
                left_mps,
                right_mps,
            },
        )
    }

    /// Whether the guard holds the route back now.
    pub(crate) fn holding(&self) -> bool {
        self.guard.holding()
    }

    /// mrc's clock moved on (an odometry sample).
    pub(crate) fn tick(&mut self, t_s: f64) {
        self.time_s = t_s;
    }

    /// A scan: the command to write at once when the guard holds the route back, with its
    /// note.
    pub(crate) fn on_scan(&mut self, scan: &Scan) -> Checked {
        let view = ScanView {
            geometry: &self.geometry,
            ranges_mm: &scan.ranges_mm,
        };
        self.guard.on_scan(self.time_s, &view)
    }

    /// The LiDAR went away (true) or is back: blind, the route is held at zero.
    pub(crate) fn set_blind(&mut self, blind: bool) {
        self.guard.set_blind(blind);
    }

    /// The next LiDAR event (never, once the stream has ended).
    pub(crate) async fn next(&mut self) -> LidarEvent {
        match self.scans.recv().await {
            Some(e) => e,
            None => std::future::pending().await,
        }
    }

    /// Stops the stream (`QT`) and waits for it.
    pub(crate) async fn close(self) {
        let _ = self.stop_tx.send(true);
        let _ = self.task.await;
    }
}

/// The next event of the leader's LiDAR, if it has one.
pub(crate) async fn next_event(eyes: &mut Option<Eyes>) -> LidarEvent {
    match eyes {
        Some(e) => e.next().await,
        None => std::future::pending().await,
    }
}
