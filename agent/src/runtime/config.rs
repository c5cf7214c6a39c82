//! What an agent is given and what it reports, and the small pieces both loops share.

use std::path::PathBuf;
use std::time::Duration;

use convoy_proto::clock::unix_now_s;
use convoy_proto::latency::LatencyMs;
use convoy_proto::smrcl::{OdoSample, Request};
use convoy_proto::wire::{
    AgentMsg, EventKind, EventRecord, OdometryRecord, RecordBody, Role, StreamKind,
};
use convoy_proto::{FollowerParams, FollowerRecord, ScanGeometry, ScanView, Vec2};
use serde_json::json;

use crate::lidar::{LidarError, LidarSource};
use crate::logs::LogError;
use crate::mrc::{MrcError, MrcLink};
use crate::uplink::{Control, Uplink, UplinkConfig, UplinkError};

/// Everything an agent needs.
#[derive(Debug, Clone)]
pub struct AgentConfig {
    pub robot: String,
    pub role: Role,
    pub lidar: Option<LidarSource>,
    pub mrc_addr: String,
    /// The leader's SMR-CL route.
    pub route: Option<String>,
    pub params: FollowerParams,
    pub log_dir: Option<PathBuf>,
    /// Keep every record in memory for the report (the in-process simulator uses them).
    pub keep_records: bool,
    /// The coordinator: with it, the agent waits for runs and follows the server's orders;
    /// without it, a follower follows at once and a leader plays `route` once.
    pub server: Option<UplinkConfig>,
}

/// What an agent did.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct AgentReport {
    pub robot: String,
    pub scans: u64,
    pub dropped_frames: u64,
    /// Scan received to `motorcmds` written (none for a leader, or before the first scan).
    pub latency_ms: Option<LatencyMs>,
    pub lidar_losses: u32,
    pub lidar_stops: u32,
    pub mrc_reconnects: u32,
    pub route_done: bool,
    #[serde(skip)]
    pub records: Vec<FollowerRecord>,
}

/// Why an agent could not start or had to stop.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    #[error(transparent)]
    Lidar(#[from] LidarError),
    #[error(transparent)]
    Mrc(#[from] MrcError),
    #[error(transparent)]
    Log(#[from] LogError),
    #[error("{0}")]
    Config(String),
    #[error(transparent)]
    Uplink(#[from] UplinkError),
}

/// A leader stops its route after this long without the server.
pub const SERVER_LOSS_STOP: Duration = Duration::from_secs(2);

/// The next order from the server, or pending forever without one.
pub(crate) async fn next_control(uplink: &mut Option<Uplink>) -> Control {
    match uplink {
        Some(u) => match u.control.recv().await {
            Some(c) => c,
            None => std::future::pending().await,
        },
        None => std::future::pending().await,
    }
}

/// A message for the server, if there is one.
pub(crate) fn tell(uplink: &mut Option<Uplink>, msg: AgentMsg) {
    if let Some(u) = uplink {
        u.send(msg);
    }
}

/// The robot's part in `run` is over: the uplink tells the server each stream's last seq.
pub(crate) fn end_run(uplink: &mut Option<Uplink>, run: &str) {
    if let Some(u) = uplink {
        u.end_run(run);
    }
}

/// An event of a run, spooled and acknowledged like the records (so a restart loses none);
/// without a run it goes as a message.
pub(crate) fn record_event(
    uplink: &mut Option<Uplink>,
    run: Option<(&str, u32)>,
    kind: EventKind,
    detail: String,
) {
    let Some(u) = uplink else { return };
    match run {
        Some((r, version)) => u.record(
            r,
            StreamKind::Event,
            version,
            RecordBody::Event {
                event: EventRecord {
                    time_s: unix_now_s(),
                    kind,
                    detail,
                },
            },
        ),
        None => u.send(AgentMsg::Event {
            run: None,
            kind,
            detail,
        }),
    }
}

/// Zero odometry at the start of a run (queued, so it happens before anything queued after).
pub(crate) async fn reset_odometry(mrc: &mut MrcLink) {
    for v in ["$odox", "$odoy", "$odoth"] {
        if let Ok(set) = Request::statement(&format!("set \"{v}\" 0")) {
            mrc.write(&set).await;
        }
    }
}

pub(crate) fn odometry_body(s: &OdoSample) -> RecordBody {
    RecordBody::Odometry {
        odometry: OdometryRecord {
            time_s: s.time_s,
            pose: s.pose,
            velocity_mps: s.velocity_mps,
        },
    }
}

/// The stats summary as one JSON object.
pub fn stats_json(r: &AgentReport) -> serde_json::Value {
    json!({
        "robot": r.robot,
        "scans": r.scans,
        "dropped_frames": r.dropped_frames,
        "latency_ms": r.latency_ms,
        "lidar_losses": r.lidar_losses,
        "lidar_stops": r.lidar_stops,
        "mrc_reconnects": r.mrc_reconnects,
        "route_done": r.route_done,
    })
}

/// Every 2nd valid beam's end point in the LiDAR frame, in millimetres (for the dashboard).
pub(crate) fn beams_msg(g: &ScanGeometry, ranges_mm: &[u32]) -> AgentMsg {
    let view = ScanView {
        geometry: g,
        ranges_mm,
    };
    let points_mm = (0..view.len())
        .step_by(2)
        .filter_map(|i| {
            let p = Vec2::from_polar(view.range_m(i)? * 1000.0, g.angle_rad(i));
            Some([p.x.round() as i32, p.y.round() as i32])
        })
        .collect();
    AgentMsg::Beams {
        time_s: unix_now_s(),
        points_mm,
    }
}
