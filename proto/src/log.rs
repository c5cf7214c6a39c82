//! The follower's per-step record and the thesis log formats (full_log, control_log, mrc log).

use serde::{Deserialize, Serialize};

/// What the follower is doing at a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub enum FollowerState {
    /// Filling the delay buffer; not moving yet.
    #[default]
    Waiting,
    /// A cluster was selected this scan.
    Tracking,
    /// No cluster; extrapolating the last target.
    Fallback,
    /// Fallback exhausted: stopped because the robot ahead cannot be seen.
    Lost,
    /// Something is within the emergency-stop window: stopped.
    Estop,
}

impl FollowerState {
    pub fn as_str(self) -> &'static str {
        match self {
            FollowerState::Waiting => "waiting",
            FollowerState::Tracking => "tracking",
            FollowerState::Fallback => "fallback",
            FollowerState::Lost => "lost",
            FollowerState::Estop => "estop",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        [
            Self::Waiting,
            Self::Tracking,
            Self::Fallback,
            Self::Lost,
            Self::Estop,
        ]
        .into_iter()
        .find(|v| v.as_str() == s)
    }
}

/// Everything one follower step decided, covering every column of the thesis logs.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct FollowerRecord {
    pub time_s: f64,
    /// Target used for control (delayed), LiDAR frame; -1 when lost (thesis convention).
    pub angle_deg: f64,
    pub distance_m: f64,
    /// Odometry pose at scan time.
    pub robot_x_m: f64,
    pub robot_y_m: f64,
    pub robot_heading_deg: f64,
    /// The selected target this scan, LiDAR frame.
    pub centroid_x_m: f64,
    pub centroid_y_m: f64,
    /// Beams in the selected cluster; -1 on a fallback frame, 0 when none and no fallback.
    pub cluster_size: i32,
    pub velocity_cmd_mps: f64,
    pub v_left_mps: f64,
    pub v_right_mps: f64,
    /// Controller output history u[k], u[k-1], u[k-2] and error history.
    pub u: [f64; 3],
    pub e: [f64; 3],
    pub state: FollowerState,
    pub phi_deg: f64,
    pub curvature_per_m: f64,
    /// The collision guard limited this step's command (the speeds above are the limited
    /// ones, the ones written); None when it let the controller's command through.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub guard: Option<GuardNote>,
}

impl GuardNote {
    /// One line for a run's events and an operator's log.
    pub fn describe(&self) -> String {
        let contact = self.contact_in_s.map_or(String::new(), |s| {
            format!(", contact predicted in {s:.2} s")
        });
        let limit = self.free_m.map_or_else(
            || "nothing within reach, ramping back up".to_string(),
            |free_m| {
                format!(
                    "a return at ({:.2}, {:.2}) m, {free_m:.2} m free",
                    self.nearest_x_m, self.nearest_y_m
                )
            },
        );
        format!(
            "guard: {:.2} -> {:.2} m/s, {limit}{contact}",
            self.speed_before_mps, self.speed_after_mps,
        )
    }
}

/// What the collision guard did in one step: what limited the motion, and the speed before
/// and after (`convoy_follower::guard`).
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct GuardNote {
    pub time_s: f64,
    /// The return that limits the motion, robot frame (x ahead of the axle, y left); (0, 0)
    /// when `free_m` is None.
    pub nearest_x_m: f64,
    pub nearest_y_m: f64,
    /// How far the footprint could move along the commanded arc before it came within the
    /// margin of that return. None when no return is within reach: the guard is still holding
    /// the speed down as it ramps back up. (Never an infinity: JSON cannot carry one, and a
    /// record or telemetry holding one could not be read by the server.)
    #[serde(default)]
    pub free_m: Option<f64>,
    /// When the controller's command, held one scan and then stopped, would have brought it
    /// within the margin: seconds after the scan.
    pub contact_in_s: Option<f64>,
    /// Forward speed the controller (or the route) asked for, and the one written.
    pub speed_before_mps: f64,
    pub speed_after_mps: f64,
    /// This step began an intervention (the guard was not limiting at the step before).
    pub began: bool,
}

pub const FULL_LOG_HEADER: &str = "Time,Angle,Distance,Robot_X,Robot_Y,Robot_Heading_deg,Centroid_X,Centroid_Y,ClusterSize,Velocity_cmd,state,phi_deg,curvature";
pub const CONTROL_LOG_HEADER: &str = "Time,v_l,v_r,u0,u1,u2,e0,e1,e2";
pub const GROUND_TRUTH_HEADER: &str = "t,x,y,heading";

impl FollowerRecord {
    /// A step's record before anything is known: time, odometry pose, no target (-1).
    pub fn at_scan(time_s: f64, odom: crate::Pose2) -> Self {
        Self {
            time_s,
            robot_x_m: odom.x,
            robot_y_m: odom.y,
            robot_heading_deg: odom.heading_rad.to_degrees(),
            angle_deg: -1.0,
            distance_m: -1.0,
            ..Self::default()
        }
    }

    /// One `full_log.csv` row: the thesis's ten columns, then ours.
    pub fn full_log_row(&self) -> String {
        format!(
            "{:.4},{:.2},{:.3},{:.3},{:.3},{:.2},{:.3},{:.3},{},{:.3},{},{:.2},{:.4}",
            self.time_s,
            self.angle_deg,
            self.distance_m,
            self.robot_x_m,
            self.robot_y_m,
            self.robot_heading_deg,
            self.centroid_x_m,
            self.centroid_y_m,
            self.cluster_size,
            self.velocity_cmd_mps,
            self.state.as_str(),
            self.phi_deg,
            self.curvature_per_m
        )
    }

    /// One `control_log.csv` row in the thesis's columns.
    pub fn control_log_row(&self) -> String {
        format!(
            "{:.4},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3}",
            self.time_s,
            self.v_left_mps,
            self.v_right_mps,
            self.u[0],
            self.u[1],
            self.u[2],
            self.e[0],
            self.e[1],
            self.e[2]
        )
    }

    /// Rebuilds a record from a `full_log.csv` and a `control_log.csv` row (thesis files
    /// without our extra columns are accepted; the state is then inferred).
    pub fn from_rows(full: &str, control: &str) -> Result<Self, String> {
        let f: Vec<&str> = full.trim().split(',').collect();
        let c: Vec<&str> = control.trim().split(',').collect();
        if f.len() < 10 || c.len() < 9 {
            return Err(format!("short row: {full:?} / {control:?}"));
        }
        let num = |s: &str| s.trim().parse::<f64>().map_err(|e| format!("{s:?}: {e}"));
        let cluster_size = f[8]
            .trim()
            .parse::<i32>()
            .map_err(|e| format!("{:?}: {e}", f[8]))?;
        let distance_m = num(f[2])?;
        let state = match f.get(10) {
            Some(s) => {
                FollowerState::parse(s.trim()).ok_or_else(|| format!("unknown state {s:?}"))?
            }
            None if distance_m < 0.0 => FollowerState::Lost,
            None if cluster_size < 0 => FollowerState::Fallback,
            None => FollowerState::Tracking,
        };
        Ok(Self {
            time_s: num(f[0])?,
            angle_deg: num(f[1])?,
            distance_m,
            robot_x_m: num(f[3])?,
            robot_y_m: num(f[4])?,
            robot_heading_deg: num(f[5])?,
            centroid_x_m: num(f[6])?,
            centroid_y_m: num(f[7])?,
            cluster_size,
            velocity_cmd_mps: num(f[9])?,
            v_left_mps: num(c[1])?,
            v_right_mps: num(c[2])?,
            u: [num(c[3])?, num(c[4])?, num(c[5])?],
            e: [num(c[6])?, num(c[7])?, num(c[8])?],
            state,
            phi_deg: f.get(11).map(|s| num(s)).transpose()?.unwrap_or(0.0),
            curvature_per_m: f.get(12).map(|s| num(s)).transpose()?.unwrap_or(0.0),
            guard: None,
        })
    }
}

/// One line of an mrc log of `$odox $odoy $odoth $odovelocity $time` (space separated `%lf`).
pub fn mrc_log_line(
    x_m: f64,
    y_m: f64,
    heading_rad: f64,
    velocity_mps: f64,
    time_s: f64,
) -> String {
    format!("{x_m:.6} {y_m:.6} {heading_rad:.6} {velocity_mps:.6} {time_s:.6} ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_round_trip() {
        let r = FollowerRecord {
            time_s: 1.5,
            angle_deg: -1.62,
            distance_m: 0.385,
            cluster_size: -1,
            state: FollowerState::Fallback,
            u: [0.1, 0.2, 0.3],
            e: [0.135, 0.136, 0.0],
            ..Default::default()
        };
        let back = FollowerRecord::from_rows(&r.full_log_row(), &r.control_log_row()).unwrap();
        assert_eq!(back, r);
        assert_eq!(
            FULL_LOG_HEADER.split(',').count(),
            r.full_log_row().split(',').count()
        );
    }

    #[test]
    fn reads_a_real_thesis_row() {
        let full = "1749039388.3762679100,-1.62,0.385,0.003,0.000,-0.00,0.388,-0.011,104,0.160";
        let control = "1749039388.3762679100,0.161,0.159,0.160,0.160,0.000,0.135,0.135,0.136";
        let r = FollowerRecord::from_rows(full, control).unwrap();
        assert_eq!(r.cluster_size, 104);
        assert_eq!(r.state, FollowerState::Tracking);
        assert_eq!(r.e, [0.135, 0.135, 0.136]);
    }
}
