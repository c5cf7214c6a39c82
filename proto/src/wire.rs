//! The agent uplink protocol (WebSocket, JSON text frames), shared by agent and server.

use serde::{Deserialize, Serialize};

use crate::rawscan::ScanRecord;
use crate::{FollowerParams, FollowerRecord, Pose2, Vec2};

mod decode;

/// The two lossless record streams of a robot in a run, each with its own gap-free `seq`.
/// What a robot does in the convoy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub enum Role {
    Leader,
    Follower,
}

impl Role {
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Leader => "leader",
            Role::Follower => "follower",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        [Role::Leader, Role::Follower]
            .into_iter()
            .find(|r| r.as_str() == name)
    }
}

/// What happened, in a run's event log: the run's own transitions, the operator's e-stop, and
/// what agents report. A kind this build does not know (a newer agent's) is kept as `other`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub enum EventKind {
    Created,
    Running,
    Finished,
    Aborted,
    Estop,
    RouteDone,
    Stopped,
    ServerLost,
    Error,
    /// A person's action (`by` names them): the audit trail.
    Audit,
    /// An alarm raised, cleared or acknowledged.
    Alarm,
    /// A robot's collision guard began to hold it back (what it saw, speeds before and after).
    Guard,
    /// The run was held (the convoy stopped together, with the cause) or released.
    Held,
    /// The hand-driven leader: the controls taken or released, or the leader stopped by its
    /// dead-man when the operator's commands stopped.
    Hand,
    #[serde(other)]
    Other,
}

impl EventKind {
    pub const ALL: [EventKind; 15] = [
        EventKind::Created,
        EventKind::Running,
        EventKind::Finished,
        EventKind::Aborted,
        EventKind::Estop,
        EventKind::RouteDone,
        EventKind::Stopped,
        EventKind::ServerLost,
        EventKind::Error,
        EventKind::Audit,
        EventKind::Alarm,
        EventKind::Guard,
        EventKind::Held,
        EventKind::Hand,
        EventKind::Other,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            EventKind::Created => "created",
            EventKind::Running => "running",
            EventKind::Finished => "finished",
            EventKind::Aborted => "aborted",
            EventKind::Estop => "estop",
            EventKind::RouteDone => "route_done",
            EventKind::Stopped => "stopped",
            EventKind::ServerLost => "server_lost",
            EventKind::Error => "error",
            EventKind::Audit => "audit",
            EventKind::Alarm => "alarm",
            EventKind::Guard => "guard",
            EventKind::Held => "held",
            EventKind::Hand => "hand",
            EventKind::Other => "other",
        }
    }

    /// The kind of a stored name; unknown names are `Other`.
    pub fn from_name(name: &str) -> Self {
        Self::ALL
            .into_iter()
            .find(|k| k.as_str() == name)
            .unwrap_or(EventKind::Other)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StreamKind {
    /// One follower control step (full_log + control_log).
    Step,
    /// One odometry sample (mrc log).
    Odometry,
    /// One follower step's inputs: the raw scan, the pose and relayed speed it used.
    Scan,
    /// Something that happened to the robot during a run (an e-stop, an error), kept like
    /// the records so a restart loses none.
    Event,
    /// An operator's command to a hand-driven leader, as it came to the agent.
    Teleop,
}

impl StreamKind {
    pub fn as_str(self) -> &'static str {
        match self {
            StreamKind::Step => "step",
            StreamKind::Odometry => "odometry",
            StreamKind::Scan => "scan",
            StreamKind::Event => "event",
            StreamKind::Teleop => "teleop",
        }
    }

    pub const ALL: [StreamKind; 5] = [
        Self::Step,
        Self::Odometry,
        Self::Scan,
        Self::Event,
        Self::Teleop,
    ];

    /// The stream of a stored name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.as_str() == name)
    }

    /// Records sent in one message: a scan is a hundred times the size of the others, and a
    /// message stays well under the 1 MiB WebSocket cap.
    pub fn batch_len(self) -> usize {
        match self {
            StreamKind::Step | StreamKind::Odometry | StreamKind::Event | StreamKind::Teleop => 200,
            StreamKind::Scan => 40,
        }
    }
}

/// One odometry sample on the robot's (mrc) clock.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OdometryRecord {
    pub time_s: f64,
    pub pose: Pose2,
    pub velocity_mps: f64,
}

/// A record with its sequence number and the parameter version it was computed with. Read
/// by hand (`decode`): the body's key says which it is.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SeqRecord {
    pub seq: u64,
    pub param_version: u32,
    #[serde(flatten)]
    pub body: RecordBody,
}

/// A record's body, written as one key (`step`, `odometry`, `scan_z`, `event`); read by hand
/// (`decode`), which also takes a scan as plain JSON (`scan`, as older agents wrote it).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum RecordBody {
    Step {
        step: FollowerRecord,
    },
    Odometry {
        odometry: OdometryRecord,
    },
    /// Written packed (`crate::scan_pack`): about a quarter of its plain JSON.
    Scan {
        #[serde(rename = "scan_z", serialize_with = "packed_scan")]
        scan: Box<ScanRecord>,
    },
    Event {
        event: EventRecord,
    },
    Teleop {
        teleop: TeleopRecord,
    },
}

fn packed_scan<S: serde::Serializer>(scan: &ScanRecord, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(&crate::scan_pack::pack(scan))
}

/// An agent's event of a run, on the agent's clock (Unix seconds).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EventRecord {
    pub time_s: f64,
    pub kind: EventKind,
    pub detail: String,
}

/// An operator's command to a hand-driven leader as its agent took it: what the page sent
/// (before the run's `hand` limits), who sent it, and when it came.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TeleopRecord {
    /// The agent's clock when the command came (Unix seconds): the dead-man's clock.
    pub time_s: f64,
    /// The robot's own time (mrc's `$time`) of the newest odometry then, which places the
    /// command among the odometry; None before the first sample.
    pub robot_time_s: Option<f64>,
    pub v_mps: f64,
    pub omega_rad_s: f64,
    /// The operator holding the controls.
    pub by: String,
}

impl TeleopRecord {
    /// Where the command lies on the robot's clock: the odometry's time when it came, the
    /// agent's own before the first sample. Recordings and the live feed place it there.
    pub fn robot_clock_s(&self) -> f64 {
        self.robot_time_s.unwrap_or(self.time_s)
    }
}

/// Latest state of a robot, sent at scan rate (lossy: the newest wins).
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Telemetry {
    /// The agent's clock (Unix seconds).
    pub time_s: f64,
    pub pose: Pose2,
    pub speed_mps: f64,
    /// The forward speed a follower commanded this step (None for the leader, whose mrc does
    /// not report it); relayed to the follower behind.
    #[serde(default)]
    pub speed_cmd_mps: Option<f64>,
    /// The follower fed the robot ahead's relayed speed forward this step (it was fresh).
    #[serde(default)]
    pub relayed: bool,
    /// Range to the robot ahead as the follower measured it (None for the leader or when lost).
    pub distance_m: Option<f64>,
    pub cluster_size: i32,
    pub state: crate::FollowerState,
    pub param_version: u32,
    /// Scans per second over the last second.
    #[serde(default)]
    pub scan_hz: f64,
    /// How fast the robot's own clock (mrc's `$time`, which stamps its odometry) runs against
    /// the agent's wall clock over the last seconds: 1 on a robot, the time scale in a
    /// simulated world run faster than real time. None until measured. The server's ceilings
    /// and rate alarms follow it.
    #[serde(default)]
    pub clock_rate: Option<f64>,
    /// The robot's own time (mrc's `$time`) of the newest odometry when this was made; the
    /// uplink measures `clock_rate` from it.
    #[serde(default)]
    pub robot_time_s: Option<f64>,
    /// The point the steering aims at this step, LiDAR frame (None when not tracking).
    #[serde(default)]
    pub target_lidar_m: Option<Vec2>,
    /// The robot ahead as perceived this scan (cluster target), LiDAR frame.
    #[serde(default)]
    pub ahead_lidar_m: Option<Vec2>,
    /// This step's wheel command was written this long after its scan arrived (followers).
    #[serde(default)]
    pub scan_to_command_ms: Option<f64>,
    /// Scans the LiDAR reader dropped (it fell behind) since the agent started.
    #[serde(default)]
    pub dropped_frames: u64,
    /// Records in the agent's spool the server has not yet acknowledged (set by the uplink
    /// as it sends the telemetry).
    #[serde(default)]
    pub spool_records: u64,
    /// Interventions of the collision guard since the agent started, and the latest one.
    /// The guard limits this step's command.
    #[serde(default)]
    pub guard_holding: bool,
    /// The run is held: the robot stands until it is released.
    #[serde(default)]
    pub held: bool,
    #[serde(default)]
    pub guard_interventions: u64,
    #[serde(default)]
    pub guard_last: Option<crate::GuardNote>,
}

/// The last seq an agent gave out in one stream of a run (None: it gave out none).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct StreamEnd {
    pub stream: StreamKind,
    pub last_seq: Option<u64>,
}

impl StreamEnd {
    /// Records given out: seqs 0..=last.
    pub fn produced(&self) -> u64 {
        self.last_seq.map_or(0, |l| l + 1)
    }
}

/// Agent to server.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum AgentMsg {
    Hello {
        robot: String,
        role: Role,
        version: String,
        lidar: serde_json::Value,
        /// The run this robot is carrying out right now (a leader driving its route, a
        /// follower following), if any: after a server restart the server reconciles its
        /// running runs with it.
        #[serde(default)]
        run: Option<String>,
    },
    Telemetry {
        telemetry: Telemetry,
    },
    Records {
        run: String,
        stream: StreamKind,
        records: Vec<SeqRecord>,
    },
    ParamsAck {
        run: String,
        version: u32,
    },
    Pong {
        id: u64,
        agent_time_s: f64,
    },
    RouteDone {
        run: String,
    },
    Stopped {
        run: String,
    },
    Event {
        run: Option<String>,
        kind: EventKind,
        detail: String,
    },
    /// The last seq this agent gave out in each of its streams of `run` (every stream, None
    /// for one it wrote nothing to): sent when the robot's part in the run ends, and again on every
    /// connection until the server says it has them ([`ServerMsg::EndsStored`]). The run's
    /// record is whole once every robot's records up to these are stored.
    RecordEnds {
        run: String,
        ends: Vec<StreamEnd>,
    },
    /// A decimated scan, sent only while the server asks for beams.
    Beams {
        time_s: f64,
        /// Beam end points in the LiDAR frame, millimetres.
        points_mm: Vec<[i32; 2]>,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_through_serde() {
        for k in EventKind::ALL {
            let json = serde_json::to_string(&k).unwrap_or_default();
            assert_eq!(json, format!("\"{}\"", k.as_str()));
            assert_eq!(EventKind::from_name(k.as_str()), k);
        }
        let newer: EventKind =
            serde_json::from_str("\"lidar_dazzled\"").unwrap_or(EventKind::Error);
        assert_eq!(newer, EventKind::Other);
        for r in [Role::Leader, Role::Follower] {
            assert_eq!(Role::from_name(r.as_str()), Some(r));
            assert_eq!(
                serde_json::to_string(&r).unwrap_or_default(),
                format!("\"{}\"", r.as_str())
            );
        }
    }

    #[test]
    fn records_round_trip_exactly_through_json() {
        // Stored logs must print the same digits as the agent's own log.
        for k in 0..2000u32 {
            let t = 1_797_174_331.0 + f64::from(k) * 0.100_000_1 + 1e-7 * f64::from(k % 7);
            let rec = SeqRecord {
                seq: u64::from(k),
                param_version: 1,
                body: RecordBody::Step {
                    step: FollowerRecord {
                        time_s: t,
                        ..FollowerRecord::default()
                    },
                },
            };
            let back: SeqRecord =
                serde_json::from_str(&serde_json::to_string(&rec).unwrap_or_default())
                    .unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(back, rec);
        }
    }
}

/// Server to agent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerMsg {
    /// Everything up to and including `upto` is stored.
    Ack {
        run: String,
        stream: StreamKind,
        upto: u64,
    },
    Ping {
        id: u64,
        server_time_s: f64,
    },
    /// The [`AgentMsg::RecordEnds`] of `run` are stored: they need not be sent again.
    EndsStored {
        run: String,
    },
    /// Send the stream's records again from seq `from` on: some after the last
    /// acknowledgement were not stored (the store could not write, or the agent was over its
    /// ceiling).
    Resend {
        run: String,
        stream: StreamKind,
        from: u64,
    },
    /// Reset odometry and start: followers follow, the leader drives `route`. With `resume`
    /// the run is already going (the agent reconnected after a restart): odometry is kept.
    StartRun {
        run: String,
        role: Role,
        route: Option<String>,
        params: FollowerParams,
        version: u32,
        #[serde(default)]
        resume: bool,
    },
    Params {
        run: String,
        version: u32,
        params: FollowerParams,
    },
    StopRun {
        run: String,
    },
    /// The run is held (`on`): the robot stands, keeping the run, until it is released; the
    /// convoy stops together when one of its robots stops.
    Hold {
        run: String,
        on: bool,
    },
    EStop,
    /// Start or stop sending [`AgentMsg::Beams`] (a dashboard shows the LiDAR beams).
    Beams {
        on: bool,
    },
    /// The robot ahead's speed, from its latest telemetry: its command if `commanded`, else
    /// its measured speed. A v2 follower feeds it forward while fresh.
    AheadSpeed {
        speed_mps: f64,
        commanded: bool,
    },
    /// The operator's command for the leader of a hand-driven run (route [`HAND_ROUTE`]):
    /// held by the agent for [`HAND_DEADMAN_S`] of its own clock, within the run's `hand`
    /// limits. `by` is the operator who holds the controls.
    Teleop {
        run: String,
        v_mps: f64,
        omega_rad_s: f64,
        by: String,
    },
}

/// The route of a run whose leader an operator drives by hand.
pub const HAND_ROUTE: &str = "hand";

/// A hand-driven leader stops when no operator command has come for this long (wall seconds
/// of its agent's own clock: the operator's link runs in the wall's time).
pub const HAND_DEADMAN_S: f64 = 0.3;
