//! What the live feed says to browsers: one JSON object a message, with its `type`.

use std::collections::BTreeMap;

use convoy_proto::Pose2;
use convoy_proto::wire::{EventKind, Role, Telemetry};
use serde::Serialize;

use super::run::*;

/// What the live WebSocket (`/api/live/ws`) sends to browsers, one JSON object per message
/// with its `type`.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum LiveMsg {
    /// A robot's agent connected (with its role) or disconnected.
    Robot {
        robot: String,
        online: bool,
        #[serde(skip_serializing_if = "Option::is_none")]
        role: Option<Role>,
    },
    /// A robot's latest telemetry, with its pose on the start-line frame once known.
    Telemetry {
        robot: String,
        telemetry: Box<Telemetry>,
        aligned_pose: Option<Pose2>,
        lidar_x_m: f64,
    },
    /// A run was created.
    Run {
        run: RunRow,
    },
    RunState {
        run: String,
        state: RunState,
    },
    /// A parameter version was pushed (to `robot`, or to all).
    Params {
        run: String,
        version: u32,
        robot: Option<String>,
    },
    ParamsAck {
        run: String,
        version: u32,
        robot: String,
    },
    RouteDone {
        run: String,
        robot: String,
    },
    /// LiDAR points of a follower, mm in its LiDAR frame.
    Beams {
        robot: String,
        time_s: f64,
        points_mm: Vec<[i32; 2]>,
    },
    /// Something an agent reported.
    Event {
        robot: String,
        kind: EventKind,
        detail: String,
    },
    /// The hall's e-stop changed: pressed (`robots` it was sent to), a robot confirmed, or
    /// cleared (`latch` None).
    Estop {
        robots: Vec<String>,
        latch: Option<crate::rules::latch::Latch>,
    },
    /// An alarm was raised, cleared or acknowledged.
    Alarm {
        alarm: crate::rules::alarms::Alarm,
    },
    /// Who drives a hand-driven run's leader now (None: nobody).
    Controls {
        run: String,
        holder: Option<crate::rules::controls::Holder>,
    },
    /// The simulated robots are back on the start line (`convoy demo`).
    SimReset,
    /// The simulation's ground truth, world frame (`convoy demo`).
    Truth {
        poses: BTreeMap<String, Pose2>,
    },
}

impl LiveMsg {
    /// News of a robot connected to this server (its link, telemetry, events, route's end),
    /// which the other replicas' viewers see only if it is passed on to them; the rest is
    /// each replica's own (e-stops, alarms) or already told to the others as it happens.
    pub fn is_of_a_robot_here(&self) -> bool {
        matches!(
            self,
            LiveMsg::Robot { .. }
                | LiveMsg::Telemetry { .. }
                | LiveMsg::Event { .. }
                | LiveMsg::RouteDone { .. }
        )
    }
}
