//! A run's recording: per robot what its follower consumed and produced, the odometry, an
//! operator's commands, and the run's parameter versions and events; the one input of the
//! MCAP writer and of replay.

use convoy_proto::wire::{EventKind, OdometryRecord, Role, TeleopRecord};
use convoy_proto::{FollowerParams, FollowerRecord, Footprint, Pose2, ScanRecord};
use serde::{Deserialize, Serialize};

/// A record with its stream's sequence number and the parameter version in force.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Versioned<T> {
    pub seq: u64,
    pub param_version: u32,
    #[serde(flatten)]
    pub value: T,
}

/// One parameter version of the run, from the time it was pushed (log clock).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ParamVersion {
    pub version: u32,
    /// Pushed to this robot only; to every robot when absent.
    #[serde(default)]
    pub robot: Option<String>,
    pub time_s: f64,
    pub params: FollowerParams,
}

/// One event of the run (log clock).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct RecordedEvent {
    pub time_s: f64,
    pub robot: Option<String>,
    pub kind: EventKind,
    pub detail: String,
}

/// A scan's inputs as `/ROBOT/input` carries them: everything of the [`ScanRecord`] but the
/// ranges, which `/ROBOT/scan` (the LaserScan logged at the same time) holds exactly, in metres
/// (mm / 1000); the beams it shows as NaN are error codes (below 20 mm), given here in beam
/// order. The two together read back as the scan record, range for range.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ScanInput {
    pub time_s: f64,
    pub sensor_ms: u32,
    pub host_time_s: f64,
    pub geometry: convoy_proto::ScanGeometry,
    /// The error codes of the beams NaN in `/ROBOT/scan`, in beam order (SCIP's encoding).
    #[schema(value_type = String)]
    pub error_codes_mm: convoy_proto::rawscan::RangesMm,
    pub pose: Pose2,
    pub relayed: Option<convoy_proto::rawscan::Relayed>,
    pub fresh: bool,
}

impl ScanInput {
    /// The inputs of `scan` without its ranges, and its ranges in metres for the LaserScan
    /// (NaN for an error code).
    pub fn split(scan: &ScanRecord) -> (Self, Vec<f64>) {
        let limit = convoy_proto::scan::ERROR_CODE_LIMIT_MM;
        let codes = scan
            .ranges_mm
            .0
            .iter()
            .copied()
            .filter(|&mm| mm < limit)
            .collect();
        let ranges_m = scan
            .ranges_mm
            .0
            .iter()
            .map(|&mm| {
                if mm < limit {
                    f64::NAN
                } else {
                    f64::from(mm) / 1000.0
                }
            })
            .collect();
        let input = Self {
            time_s: scan.time_s,
            sensor_ms: scan.sensor_ms,
            host_time_s: scan.host_time_s,
            geometry: scan.geometry,
            error_codes_mm: convoy_proto::rawscan::RangesMm(codes),
            pose: scan.pose,
            relayed: scan.relayed,
            fresh: scan.fresh,
        };
        (input, ranges_m)
    }

    /// The scan record again from these inputs and the LaserScan's ranges; None if they do not
    /// fit (a NaN without its code, a code left over, a range that is not whole millimetres).
    pub fn join(self, ranges_m: &[f64]) -> Option<ScanRecord> {
        let mut codes = self.error_codes_mm.0.into_iter();
        let mut ranges = Vec::with_capacity(ranges_m.len());
        for &r in ranges_m {
            if r.is_nan() {
                ranges.push(codes.next()?);
            } else {
                let mm = (r * 1000.0).round();
                // Exactly the metres the LaserScan was written with (mm / 1000), or not ours.
                if !(0.0..=f64::from(u32::MAX)).contains(&mm) || mm / 1000.0 != r {
                    return None;
                }
                ranges.push(mm as u32);
            }
        }
        if codes.next().is_some() {
            return None;
        }
        Some(ScanRecord {
            time_s: self.time_s,
            sensor_ms: self.sensor_ms,
            host_time_s: self.host_time_s,
            geometry: self.geometry,
            ranges_mm: convoy_proto::rawscan::RangesMm(ranges),
            pose: self.pose,
            relayed: self.relayed,
            fresh: self.fresh,
        })
    }
}

/// A ground-truth pose (simulation only), world frame, on the robot's clock.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct TruePose {
    pub time_s: f64,
    pub pose: Pose2,
}

/// Consecutive odometry samples of one robot in one message of `/ROBOT/odometry`, in columns:
/// sample `i` is index `i` of every list, each with its own time (the field names and the
/// message's record and index entry written once for the batch: fifty samples in run.mcap).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, utoipa::ToSchema)]
pub struct OdometryColumns {
    pub time_s: Vec<f64>,
    pub x_m: Vec<f64>,
    pub y_m: Vec<f64>,
    pub heading_rad: Vec<f64>,
    pub velocity_mps: Vec<f64>,
}

impl OdometryColumns {
    pub fn from_samples(samples: &[OdometryRecord]) -> Self {
        let column = |f: fn(&OdometryRecord) -> f64| samples.iter().map(f).collect();
        Self {
            time_s: column(|o| o.time_s),
            x_m: column(|o| o.pose.x),
            y_m: column(|o| o.pose.y),
            heading_rad: column(|o| o.pose.heading_rad),
            velocity_mps: column(|o| o.velocity_mps),
        }
    }

    /// The samples, in order; `None` where the columns are not all as long.
    pub fn samples(&self) -> Option<Vec<OdometryRecord>> {
        let n = self.time_s.len();
        all_as_long(
            n,
            &[&self.x_m, &self.y_m, &self.heading_rad, &self.velocity_mps],
        )
        .then(|| {
            (0..n)
                .map(|i| OdometryRecord {
                    time_s: self.time_s[i],
                    pose: Pose2::new(self.x_m[i], self.y_m[i], self.heading_rad[i]),
                    velocity_mps: self.velocity_mps[i],
                })
                .collect()
        })
    }
}

/// Whether every column holds `n` samples.
fn all_as_long(n: usize, columns: &[&Vec<f64>]) -> bool {
    columns.iter().all(|c| c.len() == n)
}

/// Consecutive ground-truth poses (simulation only) of one robot in one message of
/// `/ROBOT/ground_truth`, in columns as [`OdometryColumns`].
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, utoipa::ToSchema)]
pub struct TruthColumns {
    pub time_s: Vec<f64>,
    pub x_m: Vec<f64>,
    pub y_m: Vec<f64>,
    pub heading_rad: Vec<f64>,
}

impl TruthColumns {
    pub fn from_samples(samples: &[TruePose]) -> Self {
        let column = |f: fn(&TruePose) -> f64| samples.iter().map(f).collect();
        Self {
            time_s: column(|g| g.time_s),
            x_m: column(|g| g.pose.x),
            y_m: column(|g| g.pose.y),
            heading_rad: column(|g| g.pose.heading_rad),
        }
    }

    /// The poses, in order; `None` where the columns are not all as long.
    pub fn samples(&self) -> Option<Vec<TruePose>> {
        let n = self.time_s.len();
        all_as_long(n, &[&self.x_m, &self.y_m, &self.heading_rad]).then(|| {
            (0..n)
                .map(|i| TruePose {
                    time_s: self.time_s[i],
                    pose: Pose2::new(self.x_m[i], self.y_m[i], self.heading_rad[i]),
                })
                .collect()
        })
    }
}

/// One robot's part of a run.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RobotRecording {
    pub id: String,
    pub role: Option<Role>,
    /// Added to this robot's times (its mrc clock) to put them on the log clock: minus the
    /// agent's measured clock offset on a server, 0 in a lockstep simulation.
    pub to_log_clock_s: f64,
    /// Where the robot's odometry frame lies in the world: the start-line alignment (the leader
    /// at the origin, each follower behind the robot ahead by its first fix), or the true start
    /// in a simulation.
    pub world_from_odom: Pose2,
    pub scans: Vec<Versioned<ScanRecord>>,
    pub steps: Vec<Versioned<FollowerRecord>>,
    pub odometry: Vec<OdometryRecord>,
    pub ground_truth: Vec<TruePose>,
    /// The operator's commands to a hand-driven leader, as its agent took them.
    pub teleop: Vec<Versioned<TeleopRecord>>,
}

impl RobotRecording {
    /// A time of this robot's on the log clock, in nanoseconds (clamped at 0).
    pub fn log_time_ns(&self, time_s: f64) -> u64 {
        seconds_to_ns(time_s + self.to_log_clock_s)
    }

    /// An operator's command on the log clock ([`TeleopRecord::robot_clock_s`]).
    pub fn teleop_log_time_ns(&self, t: &TeleopRecord) -> u64 {
        self.log_time_ns(t.robot_clock_s())
    }
}

/// Seconds to whole nanoseconds, clamped at 0.
pub fn seconds_to_ns(time_s: f64) -> u64 {
    (time_s * 1e9).round().max(0.0) as u64
}

/// What a run left: robots in convoy order (the leader first).
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    pub run: String,
    pub route: String,
    pub footprint: Footprint,
    /// The LiDAR's position ahead of the axle.
    pub lidar_x_m: f64,
    pub robots: Vec<RobotRecording>,
    pub params: Vec<ParamVersion>,
    pub events: Vec<RecordedEvent>,
}

impl Recording {
    /// A recording of an SMR convoy with nothing in it yet.
    pub fn new(run: String, route: String) -> Self {
        Self {
            run,
            route,
            footprint: convoy_proto::robot::SMR.footprint,
            lidar_x_m: convoy_proto::robot::SMR.lidar_x_m,
            robots: Vec::new(),
            params: Vec::new(),
            events: Vec::new(),
        }
    }

    /// The parameters robot `robot` ran with at `version`: the version pushed to it alone,
    /// else the one pushed to every robot.
    pub fn params_of(&self, version: u32, robot: &str) -> Option<&FollowerParams> {
        let of = |to: Option<&str>| {
            self.params
                .iter()
                .find(|p| p.version == version && p.robot.as_deref() == to)
        };
        of(Some(robot)).or_else(|| of(None)).map(|p| &p.params)
    }
}

/// What an MCAP's metadata record says of the run: what the channels do not.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunInfo {
    pub run: String,
    pub route: String,
    pub footprint: Footprint,
    pub lidar_x_m: f64,
    /// Per robot, in convoy order.
    pub robots: Vec<RobotInfo>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotInfo {
    pub id: String,
    pub role: Option<Role>,
    pub to_log_clock_s: f64,
    pub world_from_odom: Pose2,
}

impl Recording {
    pub fn info(&self) -> RunInfo {
        RunInfo {
            run: self.run.clone(),
            route: self.route.clone(),
            footprint: self.footprint,
            lidar_x_m: self.lidar_x_m,
            robots: self
                .robots
                .iter()
                .map(|r| RobotInfo {
                    id: r.id.clone(),
                    role: r.role,
                    to_log_clock_s: r.to_log_clock_s,
                    world_from_odom: r.world_from_odom,
                })
                .collect(),
        }
    }
}
