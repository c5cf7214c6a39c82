//! The running convoys as the hub sees them: whose speed goes to whom, and each robot placed
//! at the start line behind the robot ahead.

use std::collections::HashMap;

use convoy_analysis::BodyDims;
use convoy_proto::Pose2;
use convoy_proto::wire::Telemetry;

/// A running convoy: its order (whose speed is relayed to whom) and each robot's start pose,
/// for aligning odometry at the start line (see [`BodyDims::start_behind`]).
#[derive(Debug, Default)]
struct LiveRun {
    order: Vec<String>,
    starts: HashMap<String, Pose2>,
}

/// The running convoys, and which one each robot is in.
#[derive(Debug, Default)]
pub(super) struct LiveRuns {
    runs: HashMap<String, LiveRun>,
    of_robot: HashMap<String, String>,
}

impl LiveRuns {
    fn of(&mut self, robot: &str) -> Option<&mut LiveRun> {
        let run = self.of_robot.get(robot)?;
        self.runs.get_mut(run)
    }

    /// The robot behind `robot` in its running convoy, if any.
    pub(super) fn behind(&mut self, robot: &str) -> Option<String> {
        let a = self.of(robot)?;
        let pos = a.order.iter().position(|r| r == robot)?;
        a.order.get(pos + 1).cloned()
    }

    /// A run starts in this order: alignment starts over (odometry is reset). Its robots leave
    /// the run they were in last (kept until then, so a finished convoy stays drawn where it
    /// stopped); a run left by all is forgotten.
    pub(super) fn begin(&mut self, run: &str, order: &[String]) {
        for robot in order {
            if let Some(old) = self.of_robot.insert(robot.clone(), run.to_string())
                && old != run
                && let Some(r) = self.runs.get_mut(&old)
            {
                r.order.retain(|x| x != robot);
                if r.order.is_empty() {
                    self.runs.remove(&old);
                }
            }
        }
        self.runs.insert(
            run.to_string(),
            LiveRun {
                order: order.to_vec(),
                starts: HashMap::new(),
            },
        );
    }

    /// The robot's pose in its convoy's start-line frame (the leader's start), once the
    /// robots ahead of it are placed.
    pub(super) fn align(&mut self, robot: &str, t: &Telemetry, body: &BodyDims) -> Option<Pose2> {
        let a = self.of(robot)?;
        let pos = a.order.iter().position(|r| r == robot)?;
        if !a.starts.contains_key(robot) {
            let start = if pos == 0 {
                Pose2::default()
            } else {
                let ahead = a.starts.get(&a.order[pos - 1]).copied()?;
                body.start_behind(ahead, t.ahead_lidar_m?)
            };
            a.starts.insert(robot.to_string(), start);
        }
        Some(a.starts.get(robot)?.compose(t.pose))
    }
}
