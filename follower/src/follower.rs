//! The follower state machine: one step per scan, from scan and odometry to wheel speeds.

use std::collections::VecDeque;

use convoy_proto::geom::wrap_angle;
use convoy_proto::{FollowerParams, FollowerRecord, FollowerState, Pose2, ScanView, Vec2};

use crate::command::{Relayed, WheelCommand};
use crate::control::SpeedController;
use crate::guard::{Body, Guard};
use crate::pathfollow::PathFollower;
use crate::perception::{Perception, estop_triggered};
use crate::steering::{filtered_curvature, wheel_speeds};

/// A target as (angle, range) in the robot's LiDAR frame of the moment it was seen.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Target {
    angle_rad: f64,
    range_m: f64,
}

/// One robot's follower: the thesis one, or v2 when the parameters carry a `v2` section (a
/// parameter push that switches between them starts the other afresh), with the collision
/// guard beneath either while the parameters carry a `guard` section.
#[derive(Debug, Clone, Default)]
pub struct Follower {
    core: Core,
    guard: Guard,
}

#[derive(Debug, Clone)]
enum Core {
    Thesis(ThesisFollower),
    V2(PathFollower),
}

impl Default for Core {
    fn default() -> Self {
        Self::Thesis(ThesisFollower::new())
    }
}

impl Follower {
    /// Waiting for its first step (the thesis follower until parameters say otherwise).
    pub fn new() -> Self {
        Self::default()
    }

    /// The point the last step steered towards, LiDAR frame (None unless it drove).
    pub fn aim_lidar_m(&self) -> Option<Vec2> {
        match &self.core {
            Core::Thesis(f) => f.aim_lidar_m,
            Core::V2(f) => f.aim_lidar_m(),
        }
    }

    /// Whether the last step fed the robot ahead's relayed speed forward (v2 only).
    pub fn relayed(&self) -> bool {
        matches!(&self.core, Core::V2(f) if f.relayed())
    }

    /// Interventions of the collision guard so far.
    pub fn guard_interventions(&self) -> u64 {
        self.guard.interventions()
    }

    /// One control step at scan time `time_s`, with the odometry pose at that time and the
    /// robot ahead's speed as the server last relayed it (used by the v2 follower while fresh);
    /// the command is the guard's when it limited the controller's (the record says so).
    pub fn step(
        &mut self,
        time_s: f64,
        scan: &ScanView<'_>,
        odom: Pose2,
        p: &FollowerParams,
        relayed: Option<Relayed>,
    ) -> (WheelCommand, FollowerRecord) {
        let (cmd, mut rec) = self.core.step(time_s, scan, odom, p, relayed);
        // Written as the program writes it (the thesis's `%.2f`), before the guard checks it.
        let cmd = WheelCommand {
            left_mps: p.written_mps(cmd.left_mps),
            right_mps: p.written_mps(cmd.right_mps),
        };
        rec.v_left_mps = cmd.left_mps;
        rec.v_right_mps = cmd.right_mps;
        let Some(g) = &p.guard else {
            return (cmd, rec);
        };
        let out = self.guard.check(time_s, scan, cmd, g, &body_of(p));
        if let Some(note) = out.note {
            rec.guard = Some(note);
            rec.velocity_cmd_mps = note.speed_after_mps;
            rec.v_left_mps = out.command.left_mps;
            rec.v_right_mps = out.command.right_mps;
        }
        (out.command, rec)
    }
}

/// The robot a follower's guard protects: an SMR, its LiDAR where v2's calibration puts it.
pub fn body_of(p: &FollowerParams) -> Body {
    let mut body = Body::smr();
    body.wheel_base_m = p.wheel_base_m;
    if let Some(v2) = &p.v2 {
        body.lidar_m = v2.lidar_position_m();
        body.lidar_yaw_rad = v2.lidar_yaw_deg.to_radians();
    }
    body
}

impl Core {
    fn step(
        &mut self,
        time_s: f64,
        scan: &ScanView<'_>,
        odom: Pose2,
        p: &FollowerParams,
        relayed: Option<Relayed>,
    ) -> (WheelCommand, FollowerRecord) {
        match (&mut *self, &p.v2) {
            (Self::V2(f), Some(v2)) => f.step(time_s, scan, odom, p, v2, relayed),
            (Self::Thesis(f), None) => f.step(time_s, scan, odom, p),
            (_, Some(_)) => {
                *self = Self::V2(PathFollower::new());
                self.step(time_s, scan, odom, p, relayed)
            }
            (_, None) => {
                *self = Self::Thesis(ThesisFollower::new());
                self.step(time_s, scan, odom, p, relayed)
            }
        }
    }
}

/// The thesis follower (docs/thesis.md sections 3-5), with one deliberate change: when the
/// fallback frames run out it stops and reports [`FollowerState::Lost`] instead of driving on.
#[derive(Debug, Clone)]
pub struct ThesisFollower {
    perception: Perception,
    controller: SpeedController,
    delay: VecDeque<Target>,
    last_valid: Option<Target>,
    fallback_used: u32,
    phi_rad: f64,
    curvature_per_m: f64,
    last_heading_rad: Option<f64>,
    aim_lidar_m: Option<Vec2>,
}

impl Default for ThesisFollower {
    fn default() -> Self {
        Self::new()
    }
}

impl ThesisFollower {
    pub fn new() -> Self {
        Self {
            perception: Perception::new(),
            controller: SpeedController::new(),
            delay: VecDeque::with_capacity(64),
            last_valid: None,
            fallback_used: 0,
            phi_rad: 0.0,
            curvature_per_m: 0.0,
            last_heading_rad: None,
            aim_lidar_m: None,
        }
    }

    /// The current search angle phi.
    pub fn search_angle_rad(&self) -> f64 {
        self.phi_rad
    }

    /// One control step at scan time `time_s`, with the odometry pose at that time.
    pub fn step(
        &mut self,
        time_s: f64,
        scan: &ScanView<'_>,
        odom: Pose2,
        p: &FollowerParams,
    ) -> (WheelCommand, FollowerRecord) {
        let turned_rad = self
            .last_heading_rad
            .map_or(0.0, |h| wrap_angle(odom.heading_rad - h));
        self.last_heading_rad = Some(odom.heading_rad);
        self.aim_lidar_m = None;

        let mut rec = FollowerRecord::at_scan(time_s, odom);

        self.perception.find_clusters(scan, p);
        let selected = self
            .perception
            .select(self.phi_rad, scan.geometry.angle_increment_rad, p)
            .copied();
        if let Some(c) = selected {
            rec.centroid_x_m = c.target_in_lidar.x;
            rec.centroid_y_m = c.target_in_lidar.y;
            rec.cluster_size = c.count as i32;
        }

        if estop_triggered(scan, p) {
            self.controller.reset();
            return self.stopped(rec, FollowerState::Estop);
        }

        let (target, state) = match selected {
            Some(c) => {
                let t = Target {
                    angle_rad: c.target_angle_rad(),
                    range_m: c.target_range_m(),
                };
                self.last_valid = Some(t);
                self.fallback_used = 0;
                (t, FollowerState::Tracking)
            }
            None => match self.last_valid.as_mut() {
                Some(last) if self.fallback_used < p.fallback_frames => {
                    // Turn the remembered target by our own heading change.
                    last.angle_rad = wrap_angle(last.angle_rad - turned_rad);
                    self.phi_rad = wrap_angle(self.phi_rad - turned_rad);
                    self.fallback_used += 1;
                    rec.cluster_size = -1;
                    (*last, FollowerState::Fallback)
                }
                _ => {
                    // Cannot see what we follow: stop, forget, and refill the delay buffer later.
                    self.last_valid = None;
                    self.delay.clear();
                    self.controller.reset();
                    self.curvature_per_m = 0.0;
                    return self.stopped(rec, FollowerState::Lost);
                }
            },
        };

        // Search angle follows the angle just seen.
        let gain = if target.angle_rad.abs() > p.phi_threshold_deg.to_radians() {
            p.phi_gain_turning
        } else {
            p.phi_gain_straight
        };
        self.phi_rad = (1.0 - gain) * self.phi_rad + gain * target.angle_rad;
        rec.phi_deg = self.phi_rad.to_degrees();

        // Steer on the target seen delay_frames ago (C[n - d]).
        let needed = p.delay_frames as usize + 1;
        self.delay.push_back(target);
        while self.delay.len() > needed {
            self.delay.pop_front();
        }
        let Some(used) = self
            .delay
            .front()
            .copied()
            .filter(|_| self.delay.len() == needed)
        else {
            return self.stopped(rec, FollowerState::Waiting);
        };

        let e = used.range_m - p.desired_distance_m;
        let u = self.controller.step(e, &p.controller);
        self.curvature_per_m = filtered_curvature(used.angle_rad, self.curvature_per_m, p);
        let (left, right) = wheel_speeds(u, self.curvature_per_m, p.wheel_base_m);

        self.aim_lidar_m = Some(Vec2::from_polar(used.range_m, used.angle_rad));
        rec.state = state;
        rec.angle_deg = used.angle_rad.to_degrees();
        rec.distance_m = used.range_m;
        rec.velocity_cmd_mps = u;
        rec.v_left_mps = left;
        rec.v_right_mps = right;
        rec.u = self.controller.u_history();
        rec.e = self.controller.e_history();
        rec.curvature_per_m = self.curvature_per_m;
        (
            WheelCommand {
                left_mps: left,
                right_mps: right,
            },
            rec,
        )
    }

    fn stopped(
        &self,
        mut rec: FollowerRecord,
        state: FollowerState,
    ) -> (WheelCommand, FollowerRecord) {
        rec.state = state;
        rec.phi_deg = self.phi_rad.to_degrees();
        rec.u = self.controller.u_history();
        rec.e = self.controller.e_history();
        (WheelCommand::STOP, rec)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use convoy_proto::ScanGeometry;
    use convoy_proto::params::Preset;

    fn robot_ahead(g: &ScanGeometry, range_mm: u32, center_deg: f64) -> Vec<u32> {
        let mut mm = vec![0u32; g.count];
        let half = (convoy_proto::robot::SMR.footprint.half_width_m
            / (f64::from(range_mm) / 1000.0))
            .atan();
        for (i, v) in mm.iter_mut().enumerate() {
            if (g.angle_rad(i) - center_deg.to_radians()).abs() <= half {
                *v = range_mm;
            }
        }
        mm
    }

    #[test]
    fn waits_for_the_delay_buffer_then_drives() {
        let g = ScanGeometry::urg04lx();
        let p = Preset::Thesis.params();
        let mm = robot_ahead(&g, 600, 0.0);
        let scan = ScanView {
            geometry: &g,
            ranges_mm: &mm,
        };
        let mut f = Follower::new();
        for k in 0..5 {
            let (cmd, rec) = f.step(k as f64 * 0.1, &scan, Pose2::default(), &p, None);
            assert_eq!(rec.state, FollowerState::Waiting, "k={k}");
            assert_eq!(cmd, WheelCommand::STOP);
        }
        let (cmd, rec) = f.step(0.5, &scan, Pose2::default(), &p, None);
        assert_eq!(rec.state, FollowerState::Tracking);
        assert!(cmd.left_mps > 0.0 && (cmd.left_mps - cmd.right_mps).abs() < 1e-9);
        assert!((rec.e[0] - 0.35).abs() < 1e-9);
    }

    #[test]
    fn both_scan_layouts_see_the_same_target() {
        // The native 682-beam URG-04LX layout and the thesis's 512 x 0.36 deg one.
        let p = Preset::Thesis.params();
        for g in [ScanGeometry::urg04lx(), ScanGeometry::thesis_512()] {
            let mm = robot_ahead(&g, 550, 12.0);
            let scan = ScanView {
                geometry: &g,
                ranges_mm: &mm,
            };
            let mut f = Follower::new();
            let mut rec = FollowerRecord::default();
            for k in 0..6 {
                rec = f.step(k as f64 * 0.1, &scan, Pose2::default(), &p, None).1;
            }
            assert_eq!(rec.state, FollowerState::Tracking, "{g:?}");
            assert!((rec.angle_deg - 12.0).abs() < 0.5, "{g:?}: {rec:?}");
            assert!((rec.distance_m - 0.55).abs() < 1e-9);
            let expected = crate::perception::expected_beams(0.55, g.angle_increment_rad, 0.14);
            assert!(
                (f64::from(rec.cluster_size) - expected).abs() <= 2.0,
                "{g:?}: {rec:?}"
            );
        }
    }

    #[test]
    fn fallback_then_stops_and_says_lost() {
        let g = ScanGeometry::urg04lx();
        let p = Preset::Thesis.params();
        let seen = robot_ahead(&g, 600, 5.0);
        let empty = vec![0u32; g.count];
        let mut f = Follower::new();
        for k in 0..10 {
            f.step(
                k as f64 * 0.1,
                &ScanView {
                    geometry: &g,
                    ranges_mm: &seen,
                },
                Pose2::default(),
                &p,
                None,
            );
        }
        let blind = ScanView {
            geometry: &g,
            ranges_mm: &empty,
        };
        for k in 0..5 {
            let (cmd, rec) = f.step(
                1.0 + k as f64 * 0.1,
                &blind,
                Pose2::new(0.0, 0.0, 0.01 * k as f64),
                &p,
                None,
            );
            assert_eq!(rec.state, FollowerState::Fallback);
            assert_eq!(rec.cluster_size, -1);
            assert!(cmd.left_mps > 0.0);
        }
        let (cmd, rec) = f.step(1.5, &blind, Pose2::default(), &p, None);
        assert_eq!(rec.state, FollowerState::Lost);
        assert_eq!(cmd, WheelCommand::STOP);
        assert_eq!(rec.distance_m, -1.0);
    }

    #[test]
    fn estop_overrides_everything() {
        let g = ScanGeometry::urg04lx();
        let p = Preset::Thesis.params();
        let mut mm = robot_ahead(&g, 600, 0.0);
        let mut f = Follower::new();
        for k in 0..8 {
            f.step(
                k as f64 * 0.1,
                &ScanView {
                    geometry: &g,
                    ranges_mm: &mm,
                },
                Pose2::default(),
                &p,
                None,
            );
        }
        mm[340] = 100;
        let (cmd, rec) = f.step(
            0.9,
            &ScanView {
                geometry: &g,
                ranges_mm: &mm,
            },
            Pose2::default(),
            &p,
            None,
        );
        assert_eq!(rec.state, FollowerState::Estop);
        assert_eq!(cmd, WheelCommand::STOP);
        assert_eq!(rec.u, [0.0; 3]);
    }
}
