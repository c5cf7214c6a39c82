//! `RunData`: what one convoy run produced, from the simulator or read back from its logs.

use convoy_proto::{FollowerParams, FollowerRecord, Footprint, Pose2, Vec2};
use serde::{Deserialize, Serialize};

/// A ground-truth pose at a time (world frame).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseSample {
    pub t_s: f64,
    pub pose: Pose2,
}

/// The robot footprint and LiDAR mount the gap is measured with.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BodyDims {
    pub footprint: Footprint,
    pub lidar_x_m: f64,
}

impl Default for BodyDims {
    fn default() -> Self {
        Self {
            footprint: convoy_proto::robot::SMR.footprint,
            lidar_x_m: convoy_proto::robot::SMR.lidar_x_m,
        }
    }
}

impl BodyDims {
    /// Where a follower's odometry frame starts, given its predecessor's start pose and the
    /// first LiDAR fix of the predecessor's rear edge (LiDAR frame): straight behind it,
    /// both facing the same way, as on the start line.
    pub fn start_behind(&self, predecessor_start: Pose2, first_fix_lidar_m: Vec2) -> Pose2 {
        let back_m = self.lidar_x_m + first_fix_lidar_m.x + self.footprint.rear_m;
        let offset = Vec2::new(-back_m, -first_fix_lidar_m.y).rotate(predecessor_start.heading_rad);
        let p = predecessor_start.position() + offset;
        Pose2::new(p.x, p.y, predecessor_start.heading_rad)
    }
}

/// One robot's part of a run.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct RobotRun {
    pub id: String,
    /// Ground truth, time-ordered.
    pub ground_truth: Vec<PoseSample>,
    /// Follower records (empty for the leader).
    pub records: Vec<FollowerRecord>,
}

impl RobotRun {
    /// Ground-truth pose nearest in time to `t_s`.
    pub fn pose_at(&self, t_s: f64) -> Option<Pose2> {
        let gt = &self.ground_truth;
        if gt.is_empty() {
            return None;
        }
        let i = gt.partition_point(|s| s.t_s < t_s);
        let best = match (i.checked_sub(1), gt.get(i)) {
            (Some(a), Some(b)) if (t_s - gt[a].t_s).abs() <= (b.t_s - t_s).abs() => a,
            (Some(a), None) => a,
            _ => i.min(gt.len() - 1),
        };
        Some(gt[best].pose)
    }
}

/// What a run was run with and how it ended: everything but the per-robot data.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunSummary {
    pub params: FollowerParams,
    pub body: BodyDims,
    /// When the leader's route finished (None if it never did).
    pub route_done_s: Option<f64>,
    pub completed: bool,
    pub collisions: u32,
    pub sim_seconds: f64,
    pub wall_seconds: f64,
}

/// Everything the report needs about a run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunData {
    /// Robots in convoy order, leader first.
    pub robots: Vec<RobotRun>,
    pub summary: RunSummary,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_follower_starts_behind_its_predecessor_along_the_heading() {
        let body = BodyDims::default();
        let fix = Vec2::new(0.5, 0.02);
        let back = body.lidar_x_m + 0.5 + body.footprint.rear_m;
        let s = body.start_behind(Pose2::new(1.0, 2.0, 0.0), fix);
        assert!((s.x - (1.0 - back)).abs() < 1e-12 && (s.y - 1.98).abs() < 1e-12);
        // Facing +y, "behind" is -y.
        let s = body.start_behind(Pose2::new(0.0, 0.0, std::f64::consts::FRAC_PI_2), fix);
        assert!((s.y + back).abs() < 1e-12 && (s.x - 0.02).abs() < 1e-12);
        // The predecessor seen where the fix says: its rear edge at our LiDAR plus the fix.
        let rear = s.transform(Vec2::new(body.lidar_x_m, 0.0) + fix);
        assert!((rear.y - (-body.footprint.rear_m)).abs() < 1e-12 && rear.x.abs() < 1e-12);
    }
}
