//! A recording replayed through the follower core, open loop: each recorded scan, pose and
//! relayed speed goes into a follower started afresh where the robot's was, and the command
//! that comes out is set beside the recorded one.

use std::collections::HashMap;

use convoy_follower::Follower;
use convoy_proto::{FollowerParams, FollowerRecord, Pose2, ScanView};
use convoy_record::{Recording, RobotRecording, Versioned};
use serde::Serialize;

/// Which parameters the replay runs with.
#[derive(Debug, Clone)]
pub enum ParamsChoice {
    /// The version each step was computed with, as the recording holds it.
    Recorded,
    /// One set for every step.
    Fixed(Box<FollowerParams>),
}

/// One step's wheel command and forward speed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, utoipa::ToSchema)]
pub struct Command {
    pub time_s: f64,
    pub left_mps: f64,
    pub right_mps: f64,
    pub speed_mps: f64,
}

impl Command {
    fn of(r: &FollowerRecord) -> Self {
        Self {
            time_s: r.time_s,
            left_mps: r.v_left_mps,
            right_mps: r.v_right_mps,
            speed_mps: r.velocity_cmd_mps,
        }
    }

    /// The largest difference of the wheel speeds and forward speed.
    fn diff_mps(&self, other: &Self) -> f64 {
        (self.left_mps - other.left_mps)
            .abs()
            .max((self.right_mps - other.right_mps).abs())
            .max((self.speed_mps - other.speed_mps).abs())
    }
}

/// Where a replayed command differs from the recorded one.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Difference {
    pub seq: u64,
    pub time_s: f64,
    /// The robot's odometry pose at that step.
    pub pose: Pose2,
    pub diff_mps: f64,
    pub recorded: Command,
    pub replayed: Command,
}

/// One robot's replay.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobotReplay {
    pub robot: String,
    /// Recorded scans fed to the core.
    pub scans: usize,
    /// Of them, with a recorded step to compare with.
    pub compared: usize,
    /// Scans whose parameter version the recording does not hold (not replayed).
    pub missing_params: usize,
    /// Compared steps whose command differs at all.
    pub differing: usize,
    pub max_abs_diff_mps: f64,
    pub mean_abs_diff_mps: f64,
    pub first_difference: Option<Difference>,
    pub largest_difference: Option<Difference>,
    /// Both command series, for plotting side by side.
    #[serde(skip)]
    pub recorded: Vec<Command>,
    #[serde(skip)]
    pub replayed: Vec<Command>,
}

/// Replays one robot's recorded scans.
fn replay_robot(rec: &Recording, r: &RobotRecording, choice: &ParamsChoice) -> RobotReplay {
    let by_time: HashMap<u64, &Versioned<FollowerRecord>> = r
        .steps
        .iter()
        .map(|s| (s.value.time_s.to_bits(), s))
        .collect();
    let mut out = RobotReplay {
        robot: r.id.clone(),
        scans: r.scans.len(),
        compared: 0,
        missing_params: 0,
        differing: 0,
        max_abs_diff_mps: 0.0,
        mean_abs_diff_mps: 0.0,
        first_difference: None,
        largest_difference: None,
        recorded: Vec::new(),
        replayed: Vec::new(),
    };
    let mut follower = Follower::new();
    let mut sum = 0.0;
    for scan in &r.scans {
        let s = &scan.value;
        if s.fresh {
            follower = Follower::new();
        }
        let params = match choice {
            ParamsChoice::Recorded => rec.params_of(scan.param_version, &r.id),
            ParamsChoice::Fixed(p) => Some(p.as_ref()),
        };
        let Some(params) = params else {
            out.missing_params += 1;
            continue;
        };
        let view = ScanView {
            geometry: &s.geometry,
            ranges_mm: &s.ranges_mm.0,
        };
        let (_, replayed) = follower.step(s.time_s, &view, s.pose, params, s.relayed);
        let replayed = Command::of(&replayed);
        out.replayed.push(replayed);
        let Some(step) = by_time.get(&s.time_s.to_bits()) else {
            continue;
        };
        let recorded = Command::of(&step.value);
        out.recorded.push(recorded);
        out.compared += 1;
        let diff_mps = recorded.diff_mps(&replayed);
        sum += diff_mps;
        if diff_mps > 0.0 {
            out.differing += 1;
            let d = Difference {
                seq: step.seq,
                time_s: s.time_s,
                pose: s.pose,
                diff_mps,
                recorded,
                replayed,
            };
            out.first_difference.get_or_insert(d);
            if diff_mps > out.max_abs_diff_mps {
                out.max_abs_diff_mps = diff_mps;
                out.largest_difference = Some(d);
            }
        }
    }
    out.mean_abs_diff_mps = if out.compared > 0 {
        sum / out.compared as f64
    } else {
        0.0
    };
    out
}

/// Replays every follower of the recording (or only `robot`); robots without scans (the
/// leader) are left out.
pub fn replay(rec: &Recording, robot: Option<&str>, choice: &ParamsChoice) -> Vec<RobotReplay> {
    rec.robots
        .iter()
        .filter(|r| robot.is_none_or(|want| r.id == want))
        .filter(|r| !r.scans.is_empty())
        .map(|r| replay_robot(rec, r, choice))
        .collect()
}
