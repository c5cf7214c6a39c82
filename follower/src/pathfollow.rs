//! The v2 follower: the predecessor's path as breadcrumbs, tracked with curvature feedforward,
//! and a constant time-headway gap with integral action.

use std::collections::VecDeque;

use convoy_proto::geom::{point_segment_distance, wrap_angle};
use convoy_proto::{
    FollowerParams, FollowerRecord, FollowerState, Pose2, ScanView, V2Params, Vec2,
};

use crate::command::{Relayed, WheelCommand};
use crate::perception::estop_triggered;
use crate::steering::wheel_speeds;
use crate::tracking::{BeamTable, PlateFit, Track, fit_plate, scan_points};

/// Breadcrumbs closer than this are not kept.
const CRUMB_SPACING_M: f64 = 0.05;
/// Half the chord used for path tangents and curvature.
const CHORD_M: f64 = 0.12;
/// Crumbs further than this behind the follower are dropped.
const KEEP_BEHIND_M: f64 = 0.5;
/// A plate is 0.26 m wide; partial views down to this still count.
const PLATE_EXTENT_M: (f64, f64) = (0.06, 0.45);
/// Beams further than this from the fitted line: not a plate.
const PLATE_RESIDUAL_M: f64 = 0.05;
/// First acquisition: the robot ahead is within this bearing.
const ACQUIRE_HALF_ANGLE_RAD: f64 = 0.5;
/// Neighbouring beams further apart than this belong to different objects.
const SEGMENT_JUMP_M: f64 = 0.1;
/// Fewer beams than this are not a robot (a plate at 1.5 m still gives 28).
const MIN_BEAMS: usize = 8;
/// The lane checked for obstacles: half width (an SMR's 0.14 m plus margin: legs of a route
/// 0.35 m apart still pass side by side), length ahead of the front at standstill, and the
/// extra length per m/s of speed.
const LANE_HALF_WIDTH_M: f64 = 0.17;
/// Spacing of the lane's centre-line points.
const LANE_STEP_M: f64 = 0.05;
const LANE_AHEAD_M: f64 = 0.15;
const LANE_PER_SPEED_S: f64 = 0.8;
/// The front of an SMR ahead of its axle.
const FRONT_M: f64 = convoy_proto::robot::SMR.footprint.front_m;
/// Beams this close to the robot ahead's axle are the robot ahead.
const AHEAD_ROBOT_RADIUS_M: f64 = 0.35;
/// Beams needed in the lane before it counts as blocked (single beams are noise).
const LANE_MIN_BEAMS: usize = 3;
/// While the robot ahead is hidden, the gate grows as a turn or speed change of this much
/// would move it away from the straight-line prediction.
const HIDDEN_ACCEL_MPS2: f64 = 0.5;
/// A sighting this far behind the last breadcrumb is not the robot ahead.
const BEHIND_M: f64 = 0.08;
/// Largest curvature commanded (an SMR turns on the spot, but not in a convoy).
const MAX_CURVATURE_PER_M: f64 = 6.0;

/// A path as points with their arc length, in the follower's odometry frame.
#[derive(Debug, Clone, Default)]
pub struct CrumbPath {
    points: VecDeque<(Vec2, f64)>,
}

/// Where a position lies relative to the path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    pub s_m: f64,
    /// Signed lateral offset, left of the path positive.
    pub lateral_m: f64,
    pub tangent_rad: f64,
}

impl CrumbPath {
    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    pub fn clear(&mut self) {
        self.points.clear();
    }

    pub fn end_s(&self) -> f64 {
        self.points.back().map_or(0.0, |p| p.1)
    }

    pub fn start_s(&self) -> f64 {
        self.points.front().map_or(0.0, |p| p.1)
    }

    pub fn last(&self) -> Option<Vec2> {
        self.points.back().map(|p| p.0)
    }

    /// Appends `p` if it is far enough from the last point.
    pub fn push(&mut self, p: Vec2) {
        match self.points.back() {
            None => self.points.push_back((p, 0.0)),
            Some(&(q, s)) => {
                let d = p.dist(q);
                if d >= CRUMB_SPACING_M {
                    self.points.push_back((p, s + d));
                }
            }
        }
    }

    /// Drops points more than `KEEP_BEHIND_M` behind arc length `s_m`.
    pub fn trim_before(&mut self, s_m: f64) {
        while self.points.len() > 2
            && self
                .points
                .get(1)
                .is_some_and(|p| p.1 < s_m - KEEP_BEHIND_M)
        {
            self.points.pop_front();
        }
    }

    /// The point at arc length `s_m` (clamped to the path; straight beyond its ends).
    pub fn point_at(&self, s_m: f64) -> Option<Vec2> {
        let n = self.points.len();
        if n == 0 {
            return None;
        }
        if n == 1 {
            return Some(self.points[0].0);
        }
        // Binary search on arc length.
        let k = self.points.partition_point(|p| p.1 < s_m).clamp(1, n - 1);
        let (a, sa) = self.points[k - 1];
        let (b, sb) = self.points[k];
        let t = if sb > sa { (s_m - sa) / (sb - sa) } else { 0.0 };
        Some(a + (b - a).scale(t))
    }

    /// Chord direction around `s_m`.
    pub fn tangent_at(&self, s_m: f64) -> Option<f64> {
        let lo = (s_m - CHORD_M).max(self.start_s());
        let hi = (s_m + CHORD_M).min(self.end_s());
        let (lo, hi) = if hi - lo < CHORD_M {
            (
                self.start_s().max(self.end_s() - 2.0 * CHORD_M),
                self.end_s(),
            )
        } else {
            (lo, hi)
        };
        let d = self.point_at(hi)? - self.point_at(lo)?;
        (d.norm() > 1e-6).then(|| d.angle_rad())
    }

    /// Heading change per metre around `s_m` (0 where the path is too short to tell).
    pub fn curvature_at(&self, s_m: f64) -> f64 {
        if s_m - CHORD_M < self.start_s() || s_m + CHORD_M > self.end_s() {
            return 0.0;
        }
        let (Some(a), Some(b), Some(c)) = (
            self.point_at(s_m - CHORD_M),
            self.point_at(s_m),
            self.point_at(s_m + CHORD_M),
        ) else {
            return 0.0;
        };
        let (u, v) = (b - a, c - b);
        if u.norm() < 1e-6 || v.norm() < 1e-6 {
            return 0.0;
        }
        wrap_angle(v.angle_rad() - u.angle_rad()) / (0.5 * (u.norm() + v.norm()))
    }

    /// The nearest point of the path to `p`, searched from arc length `hint_s` onwards (and a
    /// little behind), so that a path crossing itself is followed in order.
    pub fn project(&self, p: Vec2, hint_s: f64) -> Option<Projection> {
        let n = self.points.len();
        if n < 2 {
            return None;
        }
        let start = self
            .points
            .partition_point(|q| q.1 < hint_s - 0.3)
            .saturating_sub(1)
            .min(n - 2);
        let mut best: Option<(f64, f64)> = None; // (distance, s)
        for k in start..n - 1 {
            let (a, sa) = self.points[k];
            if sa > hint_s + 1.5 {
                break;
            }
            let (b, _) = self.points[k + 1];
            let (d, q) = point_segment_distance(p, a, b);
            if best.is_none_or(|b| d < b.0) {
                best = Some((d, sa + q.dist(a)));
            }
        }
        let (_, s) = best?;
        let tangent = self.tangent_at(s)?;
        // Before the first point or past the last, the path continues straight.
        let foot = self.point_at(s)?;
        let dir = Vec2::from_polar(1.0, tangent);
        let off = p - foot;
        Some(Projection {
            s_m: s + off.dot(dir),
            lateral_m: dir.cross(off),
            tangent_rad: tangent,
        })
    }
}

/// The robot ahead as measured in one scan.
#[derive(Debug, Clone, Copy)]
struct Sighting {
    axle_odom: Vec2,
    plate_odom: Vec2,
    plate_lidar: Vec2,
    heading_odom_rad: f64,
    first: usize,
    count: u32,
}

/// What path tracking asks of this step.
#[derive(Debug, Clone, Copy)]
struct Steer {
    kappa_per_m: f64,
    lateral_m: f64,
    heading_err_rad: f64,
}

/// What the spacing controller asks of this step, and what it measured.
#[derive(Debug, Clone, Copy)]
struct Speed {
    v_cmd_mps: f64,
    v_ahead_mps: f64,
    error_m: f64,
    gap_m: f64,
    plate_odom: Vec2,
}

/// The v2 follower's state.
#[derive(Debug, Clone, Default)]
pub struct PathFollower {
    track: Option<Track>,
    path: CrumbPath,
    s_self_m: f64,
    predecessor_heading_rad: f64,
    unseen_s: f64,
    integral_mps: f64,
    speed_cmd_mps: f64,
    own_speed_mps: f64,
    last: Option<(f64, Pose2)>,
    aim_lidar_m: Option<Vec2>,
    /// When the robot ahead was last seen.
    last_fix_s: f64,
    segments: Vec<(usize, usize)>,
    /// This scan's beam end points (LiDAR frame), computed once.
    points: Vec<Option<Vec2>>,
    beam_table: BeamTable,
    /// The lane about to be driven: path points ahead of the front (robot frame).
    lane_robot_m: Vec<Vec2>,
    /// The speed feedforward: the relayed speed through 1 / (1 + h s) while it is fresh, else
    /// the tracked speed.
    feedforward_mps: f64,
    /// Whether this step used a relayed speed.
    relayed: bool,
}

impl PathFollower {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn aim_lidar_m(&self) -> Option<Vec2> {
        self.aim_lidar_m
    }

    /// Whether the last step fed a relayed speed forward.
    pub fn relayed(&self) -> bool {
        self.relayed
    }

    /// The breadcrumb path (odometry frame).
    pub fn path(&self) -> &CrumbPath {
        &self.path
    }

    fn sightings<'a>(
        segments: &'a mut Vec<(usize, usize)>,
        points: &'a [Option<Vec2>],
        scan: &'a ScanView<'_>,
        odom: Pose2,
        p: &'a FollowerParams,
        v2: &'a V2Params,
    ) -> impl Iterator<Item = Sighting> + 'a {
        crate::tracking::segments(scan, p.range_min_m, p.range_max_m, SEGMENT_JUMP_M, segments);
        segments
            .iter()
            .filter(move |(_, n)| *n >= MIN_BEAMS && *n <= p.cluster_max as usize)
            .filter_map(move |&(first, count)| {
                let fit: PlateFit = fit_plate(points.get(first..first + count)?)?;
                let plate_ok = (PLATE_EXTENT_M.0..=PLATE_EXTENT_M.1).contains(&fit.extent_m)
                    && fit.residual_m <= PLATE_RESIDUAL_M;
                plate_ok.then(|| {
                    let lidar = v2.lidar_position_m();
                    let axle = fit.center_lidar_m + fit.normal_lidar.scale(v2.rear_offset_m);
                    Sighting {
                        axle_odom: odom.transform(lidar + axle),
                        plate_odom: odom.transform(lidar + fit.center_lidar_m),
                        plate_lidar: fit.center_lidar_m,
                        heading_odom_rad: wrap_angle(
                            fit.normal_lidar.angle_rad() + odom.heading_rad,
                        ),
                        first,
                        count: count as u32,
                    }
                })
            })
    }

    /// One step at scan time `time_s` with the odometry pose then, and the robot ahead's
    /// speed command as last relayed (same clock as `time_s`).
    pub fn step(
        &mut self,
        time_s: f64,
        scan: &ScanView<'_>,
        odom: Pose2,
        p: &FollowerParams,
        v2: &V2Params,
        relayed: Option<Relayed>,
    ) -> (WheelCommand, FollowerRecord) {
        let dt = self.measure_own_speed(time_s, odom);
        self.aim_lidar_m = None;
        self.relayed = false;
        let mut rec = FollowerRecord::at_scan(time_s, odom);
        let seen = self.find_robot_ahead(time_s, scan, odom, p, v2);
        self.update_track(time_s, odom, seen, dt, v2, &mut rec);
        let Some(track) = self.track.clone() else {
            return self.stopped(rec, FollowerState::Waiting);
        };
        if estop_triggered(scan, p) {
            self.integral_mps = 0.0;
            return self.stopped(rec, FollowerState::Estop);
        }
        if self.lane_is_blocked(time_s, odom, seen, &track, v2) {
            self.integral_mps = 0.0;
            if seen.is_none() {
                // Standing still behind an obstacle is not losing the robot ahead.
                self.unseen_s = (self.unseen_s - dt).max(0.0);
            }
            return self.stopped(rec, FollowerState::Estop);
        }
        let coasting = seen.is_none();
        if coasting && self.unseen_s > v2.coast_s {
            // Cannot see what we follow: stop, keep the track and the path, resume on sight.
            self.integral_mps = 0.0;
            return self.stopped(rec, FollowerState::Lost);
        }
        let Some(steer) = self.steer(odom, v2) else {
            return self.stopped(rec, FollowerState::Waiting);
        };
        self.feed_forward(
            time_s,
            dt,
            track.velocity().norm() * v2.speed_feedforward,
            relayed,
            v2,
        );
        let speed = self.speed(dt, &track, seen, p, v2);
        let (left, right) = wheel_speeds(speed.v_cmd_mps, steer.kappa_per_m, p.wheel_base_m);

        let lidar = v2.lidar_position_m();
        let bearing = odom.inverse_transform(track.position()) - lidar;
        rec.state = if coasting {
            FollowerState::Fallback
        } else {
            FollowerState::Tracking
        };
        rec.angle_deg =
            wrap_angle((speed.plate_odom - odom.transform(lidar)).angle_rad() - odom.heading_rad)
                .to_degrees();
        rec.distance_m = speed.gap_m;
        rec.phi_deg = bearing.angle_rad().to_degrees();
        rec.velocity_cmd_mps = speed.v_cmd_mps;
        rec.v_left_mps = left;
        rec.v_right_mps = right;
        rec.u = [speed.v_cmd_mps, speed.v_ahead_mps, self.integral_mps];
        rec.e = [speed.error_m, steer.lateral_m, steer.heading_err_rad];
        rec.curvature_per_m = steer.kappa_per_m;
        (
            WheelCommand {
                left_mps: left,
                right_mps: right,
            },
            rec,
        )
    }

    /// Our own forward speed from odometry (smoothed), and the time since the last step.
    fn measure_own_speed(&mut self, time_s: f64, odom: Pose2) -> f64 {
        let dt = self.last.map_or(0.1, |(t, _)| (time_s - t).clamp(0.0, 0.5));
        if let Some((_, prev)) = self.last
            && dt > 0.0
        {
            let moved = odom.position() - prev.position();
            let along = moved.dot(Vec2::from_polar(1.0, odom.heading_rad)) / dt;
            self.own_speed_mps = 0.5 * self.own_speed_mps + 0.5 * along;
        }
        self.last = Some((time_s, odom));
        dt
    }

    /// The robot ahead in this scan: the sighting nearest the track's prediction, inside the
    /// gate (or, before the first fix, the nearest plate straight ahead).
    fn find_robot_ahead(
        &mut self,
        time_s: f64,
        scan: &ScanView<'_>,
        odom: Pose2,
        p: &FollowerParams,
        v2: &V2Params,
    ) -> Option<Sighting> {
        let predicted = self.track.as_ref().map(|t| t.predicted(time_s));
        let stale_s = time_s - self.last_fix_s;
        let speed_ahead = self.track.as_ref().map_or(0.0, |t| t.velocity().norm());
        // The gate: where the prediction puts it, give or take one scan of its motion, and
        // what a turn or a speed change could add while it was hidden.
        let gate = v2.gate_m + speed_ahead * 0.1 + 0.5 * HIDDEN_ACCEL_MPS2 * stale_s * stale_s;
        // It drives forwards along its path: something behind the last breadcrumb (a person
        // stepping between us) is not it, however close to the prediction.
        let path_end = self
            .path
            .last()
            .zip(self.path.tangent_at(self.path.end_s()));
        scan_points(
            scan,
            &mut self.beam_table,
            v2.lidar_yaw_deg.to_radians(),
            &mut self.points,
        );
        let path = &self.path;
        Self::sightings(&mut self.segments, &self.points, scan, odom, p, v2)
            .filter_map(|s| match predicted {
                Some(pred) => {
                    let not_behind = path_end.is_none_or(|(last, tangent)| {
                        (s.axle_odom - last).dot(Vec2::from_polar(1.0, tangent)) >= -BEHIND_M
                    });
                    // Near the prediction; once lost, also right where it was last seen (it may
                    // have stopped while hidden, and the prediction has driven on).
                    let d = s.axle_odom.dist(pred);
                    let at_last_fix = stale_s > v2.coast_s
                        && path
                            .last()
                            .is_some_and(|l| s.axle_odom.dist(l) <= v2.gate_m);
                    (not_behind && (d <= gate || at_last_fix)).then_some((d.min(v2.gate_m), s))
                }
                None => {
                    let bearing = s.plate_lidar.angle_rad().abs();
                    (bearing <= ACQUIRE_HALF_ANGLE_RAD).then_some((s.plate_lidar.norm(), s))
                }
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, s)| s)
    }

    /// The Kalman track and the breadcrumb path from this scan's sighting (if any).
    fn update_track(
        &mut self,
        time_s: f64,
        odom: Pose2,
        seen: Option<Sighting>,
        dt: f64,
        v2: &V2Params,
        rec: &mut FollowerRecord,
    ) {
        match (&mut self.track, seen) {
            (Some(track), Some(s)) => {
                track.predict(time_s, v2.accel_noise_mps2);
                track.update(s.axle_odom, v2.measurement_sd_m);
            }
            (Some(track), None) => track.predict(time_s, v2.accel_noise_mps2),
            (None, Some(s)) => {
                // First sight: the path starts where we stand and runs to the robot ahead.
                self.path.clear();
                self.path.push(odom.position());
                self.s_self_m = 0.0;
                self.track = Some(Track::new(s.axle_odom, time_s, v2.measurement_sd_m));
            }
            (None, None) => {}
        }
        if let Some(s) = seen {
            self.unseen_s = 0.0;
            self.last_fix_s = time_s;
            self.predecessor_heading_rad = s.heading_odom_rad;
            rec.centroid_x_m = s.plate_lidar.x;
            rec.centroid_y_m = s.plate_lidar.y;
            rec.cluster_size = s.count as i32;
            if let Some(t) = &self.track {
                self.path.push(t.position());
            }
        } else {
            self.unseen_s += dt;
            rec.cluster_size = if self.track.is_some() { -1 } else { 0 };
        }
    }

    /// Something other than the robot ahead in the lane we are about to drive (a robot
    /// crossing at an intersection of the route, a person): wait for it to go.
    fn lane_is_blocked(
        &mut self,
        time_s: f64,
        odom: Pose2,
        seen: Option<Sighting>,
        track: &Track,
        v2: &V2Params,
    ) -> bool {
        let skip = seen.map_or(0..0, |s| s.first..s.first + s.count as usize);
        let lane_m = LANE_AHEAD_M + self.own_speed_mps.max(0.0) * LANE_PER_SPEED_S;
        // The robot ahead (where it is or is predicted to be) is not an obstacle.
        let ahead_robot = odom.inverse_transform(track.predicted(time_s));
        self.lane_robot_m.clear();
        let steps = (lane_m / LANE_STEP_M).ceil() as usize;
        let s_front = self.s_self_m + FRONT_M;
        let path = &self.path;
        self.lane_robot_m.extend((0..=steps).filter_map(|k| {
            let s = s_front + lane_m * k as f64 / steps.max(1) as f64;
            path.point_at(s).map(|q| odom.inverse_transform(q))
        }));
        lane_blocked(
            &self.points,
            skip,
            ahead_robot,
            &self.lane_robot_m,
            v2.lidar_position_m(),
        )
    }

    /// Path tracking: curvature feedforward previewed by the wheels' lag, plus lateral and
    /// heading feedback; None before there is a path to project on.
    fn steer(&mut self, odom: Pose2, v2: &V2Params) -> Option<Steer> {
        let proj = self.path.project(odom.position(), self.s_self_m)?;
        self.s_self_m = proj.s_m.max(self.s_self_m - 0.05);
        self.path.trim_before(self.s_self_m);
        let heading_err = wrap_angle(odom.heading_rad - proj.tangent_rad);
        let preview_s = self.s_self_m + self.own_speed_mps.max(0.05) * v2.preview_s;
        let kappa_ff = self.path.curvature_at(preview_s);
        let kappa = (kappa_ff
            - v2.lateral_gain_per_m2 * proj.lateral_m
            - v2.heading_gain_per_m * heading_err.sin())
        .clamp(-MAX_CURVATURE_PER_M, MAX_CURVATURE_PER_M);
        if let Some(aim) = self.path.point_at(self.s_self_m + 0.3) {
            self.aim_lidar_m = Some(odom.inverse_transform(aim) - v2.lidar_position_m());
        }
        Some(Steer {
            kappa_per_m: kappa,
            lateral_m: proj.lateral_m,
            heading_err_rad: heading_err,
        })
    }

    /// Spacing: the gap along the path to the robot ahead's rear plate against d0 + h v, with
    /// the speed feedforward (see [`Self::feed_forward`]), integral action and anti-windup,
    /// slowed while unseen, and the acceleration limit.
    fn speed(
        &mut self,
        dt: f64,
        track: &Track,
        seen: Option<Sighting>,
        p: &FollowerParams,
        v2: &V2Params,
    ) -> Speed {
        let coasting = seen.is_none();
        let velocity = track.velocity();
        let heading_ahead = if velocity.norm() > 0.05 {
            velocity.angle_rad()
        } else {
            self.predecessor_heading_rad
        };
        let plate_odom = match seen {
            Some(s) => s.plate_odom,
            None => track.position() - Vec2::from_polar(v2.rear_offset_m, heading_ahead),
        };
        // Along the path from our LiDAR to its rear plate: on a straight what the LiDAR
        // measures, in a turn not shortened by the chord (which would brake every follower
        // in every turn and stretch the line after it).
        // Signed: a track that has fallen back behind the last crumb shortens the gap.
        let end_s = self.path.end_s();
        let beyond_m = match (self.path.last(), self.path.tangent_at(end_s)) {
            (Some(l), Some(t)) => (track.position() - l).dot(Vec2::from_polar(1.0, t)),
            (Some(l), None) => track.position().dist(l),
            _ => 0.0,
        };
        let gap_m = end_s + beyond_m - self.s_self_m - v2.lidar_x_m - v2.rear_offset_m;
        let wanted_m = p.desired_distance_m + v2.time_headway_s * self.own_speed_mps.max(0.0);
        let e = gap_m - wanted_m;
        let mut v_ahead = self.feedforward_mps;
        let u_max = p.controller.u_max;
        if coasting {
            // Unseen: slow down towards a stop at coast_s, and never past the path's end.
            let left = (1.0 - self.unseen_s / v2.coast_s.max(1e-6)).max(0.0);
            v_ahead *= v2.coast_speed_fraction * left;
        }
        let raw = v_ahead + v2.spacing_gain_per_s * e + self.integral_mps;
        let saturated_high = raw >= u_max && e > 0.0;
        let saturated_low = raw <= 0.0 && e < 0.0;
        if !coasting && !saturated_high && !saturated_low {
            self.integral_mps = (self.integral_mps + v2.spacing_integral_per_s2 * e * dt)
                .clamp(-v2.integral_limit_mps, v2.integral_limit_mps);
        }
        let mut v_cmd = raw.clamp(0.0, u_max);
        if coasting {
            let stop_at =
                self.path.end_s() - (p.desired_distance_m + v2.lidar_x_m + v2.rear_offset_m);
            v_cmd = v_cmd.min((stop_at - self.s_self_m).max(0.0));
        }
        let step = v2.accel_limit_mps2 * dt.max(0.01);
        v_cmd = v_cmd
            .clamp(self.speed_cmd_mps - step, self.speed_cmd_mps + step)
            .max(0.0);
        self.speed_cmd_mps = v_cmd;
        Speed {
            v_cmd_mps: v_cmd,
            v_ahead_mps: v_ahead,
            error_m: e,
            gap_m,
            plate_odom,
        }
    }

    /// The speed feedforward: the relayed command of the robot ahead while fresh (filtered by
    /// the headway), else a relayed measurement, else what the track estimates.
    fn feed_forward(
        &mut self,
        time_s: f64,
        dt: f64,
        tracked_mps: f64,
        relayed: Option<Relayed>,
        v2: &V2Params,
    ) {
        // Fresh: at most relay_max_age_s old (and not from after this scan, bar clock jitter).
        let fresh = relayed.filter(|r| {
            let age = time_s - r.received_s;
            v2.relay_feedforward > 0.0 && (-0.05..=v2.relay_max_age_s).contains(&age)
        });
        self.feedforward_mps = match fresh {
            // A relayed command leads the robot ahead's motion by its wheels' lag; filtered by
            // the headway it is what the spacing policy asks of us (string stable for small h,
            // where a measured speed is not).
            Some(r) if r.commanded => {
                let a = if v2.time_headway_s > 0.0 {
                    1.0 - (-dt / v2.time_headway_s).exp()
                } else {
                    1.0
                };
                let target = r.speed_mps.max(0.0) * v2.relay_feedforward;
                self.feedforward_mps + a * (target - self.feedforward_mps)
            }
            // A relayed measurement: what the LiDAR estimates, without its noise.
            Some(r) => r.speed_mps.max(0.0) * v2.speed_feedforward,
            None => tracked_mps,
        };
        self.relayed = fresh.is_some();
    }

    fn stopped(
        &mut self,
        mut rec: FollowerRecord,
        state: FollowerState,
    ) -> (WheelCommand, FollowerRecord) {
        self.speed_cmd_mps = 0.0;
        rec.state = state;
        rec.u = [0.0, 0.0, self.integral_mps];
        (WheelCommand::STOP, rec)
    }
}

/// Whether at least `LANE_MIN_BEAMS` beams outside `skip` and away from `ahead_robot` lie in
/// the lane about to be driven: within `LANE_HALF_WIDTH_M` of its centre line `lane` (robot
/// frame, starting at the front) and ahead of the front.
fn lane_blocked(
    points: &[Option<Vec2>],
    skip: std::ops::Range<usize>,
    ahead_robot: Vec2,
    lane: &[Vec2],
    lidar_m: Vec2,
) -> bool {
    let reach = lane.iter().map(|q| q.norm()).fold(0.0, f64::max) + LANE_HALF_WIDTH_M;
    let in_lane = |p: Vec2| match lane {
        [] => false,
        [q] => p.dist(*q) < LANE_HALF_WIDTH_M,
        _ => lane
            .windows(2)
            .any(|w| point_segment_distance(p, w[0], w[1]).0 < LANE_HALF_WIDTH_M),
    };
    let mut hits = 0;
    for (_, beam) in points.iter().enumerate().filter(|(i, _)| !skip.contains(i)) {
        // Squared lengths: this runs for every beam of every scan.
        let Some(beam) = beam.filter(|b| b.dot(*b) > 0.02 * 0.02) else {
            continue;
        };
        let p = beam + lidar_m;
        let near_ahead =
            (p - ahead_robot).dot(p - ahead_robot) < AHEAD_ROBOT_RADIUS_M * AHEAD_ROBOT_RADIUS_M;
        if p.x <= FRONT_M || p.dot(p) > reach * reach || near_ahead {
            continue;
        }
        if in_lane(p) {
            hits += 1;
            if hits >= LANE_MIN_BEAMS {
                return true;
            }
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arc_path(radius: f64, step: f64) -> CrumbPath {
        let mut p = CrumbPath::default();
        // 1 m straight, then a quarter circle to the left.
        let mut s = 0.0;
        while s <= 1.0 {
            p.push(Vec2::new(s, 0.0));
            s += step;
        }
        let mut a = 0.0;
        while a <= std::f64::consts::FRAC_PI_2 {
            p.push(Vec2::new(1.0 + radius * a.sin(), radius * (1.0 - a.cos())));
            a += step / radius;
        }
        p
    }

    #[test]
    fn the_real_scan_holds_one_plate_where_the_robot_stands() {
        let (geometry, mm) = crate::perception::tests::real_scan();
        let scan = ScanView {
            geometry: &geometry,
            ranges_mm: &mm,
        };
        let p = convoy_proto::Preset::V2.params();
        let v2 = p.v2.clone().unwrap_or_else(V2Params::defaults);
        let (mut segs, mut points) = (Vec::new(), Vec::new());
        scan_points(&scan, &mut BeamTable::default(), 0.0, &mut points);
        let seen: Vec<Sighting> =
            PathFollower::sightings(&mut segs, &points, &scan, Pose2::default(), &p, &v2).collect();
        // The robot (and, further out, a piece of wall the range window now takes in).
        let near: Vec<_> = seen.iter().filter(|s| s.plate_lidar.norm() < 1.0).collect();
        assert_eq!(near.len(), 1, "{seen:?}");
        let plate = near[0].plate_lidar;
        assert!((plate.norm() - 0.51).abs() < 0.04, "{plate:?}");
        assert!(
            (plate.angle_rad().to_degrees() + 32.2).abs() < 3.0,
            "{plate:?}"
        );
    }

    fn points_of(ranges: &[(f64, f64)]) -> Vec<Option<Vec2>> {
        ranges
            .iter()
            .map(|&(r, deg)| Some(Vec2::from_polar(r, deg.to_radians())))
            .collect()
    }

    /// A lane `length_m` long from the front, bending with `curvature_per_m` (robot frame).
    fn arc_lane(curvature_per_m: f64, length_m: f64) -> Vec<Vec2> {
        (0..=10)
            .map(|k| {
                let s = length_m * f64::from(k) / 10.0;
                let p = if curvature_per_m.abs() < 1e-9 {
                    Vec2::new(s, 0.0)
                } else {
                    let a = curvature_per_m * s;
                    Vec2::new(a.sin(), 1.0 - a.cos()).scale(1.0 / curvature_per_m)
                };
                p + Vec2::new(FRONT_M, 0.0)
            })
            .collect()
    }

    #[test]
    fn the_lane_is_blocked_by_what_is_in_it_but_not_by_the_robot_ahead() {
        const LIDAR: Vec2 = Vec2::new(0.255, 0.0);
        // Three beams 0.15 m ahead of the LiDAR, straight ahead: the front is at 0.25 - 0.255.
        let near = points_of(&[(0.15, -2.0), (0.15, 0.0), (0.15, 2.0)]);
        let far_ahead = Vec2::new(5.0, 0.0);
        let straight = arc_lane(0.0, 0.3);
        assert!(lane_blocked(&near, 0..0, far_ahead, &straight, LIDAR));
        // Skipped (they are the robot ahead's beams), or next to the robot ahead: not blocked.
        assert!(!lane_blocked(&near, 0..3, far_ahead, &straight, LIDAR));
        assert!(!lane_blocked(
            &near,
            0..0,
            Vec2::new(0.45, 0.0),
            &straight,
            LIDAR
        ));
        // Beside the lane, or beyond its length, or only two beams, or no lane: not blocked.
        let beside = points_of(&[(0.4, 60.0), (0.4, 61.0), (0.4, 62.0)]);
        assert!(!lane_blocked(&beside, 0..0, far_ahead, &straight, LIDAR));
        let beyond = points_of(&[(0.8, -1.0), (0.8, 0.0), (0.8, 1.0)]);
        assert!(!lane_blocked(&beyond, 0..0, far_ahead, &straight, LIDAR));
        assert!(!lane_blocked(&near[..2], 0..0, far_ahead, &straight, LIDAR));
        assert!(!lane_blocked(&near, 0..0, far_ahead, &[], LIDAR));
        // On a left curve the lane bends left: a point ahead-left is in it.
        let left = points_of(&[(0.34, 35.2), (0.34, 36.0), (0.34, 36.8)]);
        assert!(!lane_blocked(&left, 0..0, far_ahead, &straight, LIDAR));
        assert!(lane_blocked(
            &left,
            0..0,
            far_ahead,
            &arc_lane(2.0, 0.3),
            LIDAR
        ));
        // A robot on a parallel leg 0.35 m to the side (its near edge 0.21 m out) is not in it.
        let parallel: Vec<Option<Vec2>> = (0..5)
            .map(|k| Some(Vec2::new(0.1 + 0.04 * f64::from(k), 0.21)))
            .collect();
        assert!(!lane_blocked(&parallel, 0..0, far_ahead, &straight, LIDAR));
    }

    /// A plate 0.26 m wide facing the LiDAR at `range_m` straight ahead.
    fn plate_ahead(g: &convoy_proto::ScanGeometry, range_m: f64) -> Vec<u32> {
        (0..g.count)
            .map(|i| {
                let a = g.angle_rad(i);
                let hit = range_m / a.cos();
                if a.cos() > 0.0 && (hit * a.sin()).abs() <= 0.13 {
                    (hit * 1000.0).round() as u32
                } else {
                    0
                }
            })
            .collect()
    }

    #[test]
    fn unseen_it_slows_to_a_stop_then_resumes_on_sight() {
        let g = convoy_proto::ScanGeometry::urg04lx();
        let p = convoy_proto::Preset::V2.params();
        let v2 = p.v2.clone().unwrap_or_else(V2Params::defaults);
        let mut f = PathFollower::new();
        let empty = vec![0u32; g.count];
        let mut t = 0.0;
        let step = |f: &mut PathFollower, mm: &[u32], t: f64| {
            let scan = ScanView {
                geometry: &g,
                ranges_mm: mm,
            };
            f.step(t, &scan, Pose2::default(), &p, &v2, None)
        };
        // The robot ahead drives away from 0.385 m: we are told to follow.
        for k in 0..20 {
            t = f64::from(k) * 0.1;
            let (cmd, rec) = step(&mut f, &plate_ahead(&g, 0.385 + 0.03 * f64::from(k)), t);
            assert_ne!(rec.state, FollowerState::Lost);
            if k == 19 {
                assert!(cmd.left_mps > 0.05, "{cmd:?}");
            }
        }
        // Gone: never faster than before, stopped by coast_s, and lost after it.
        let mut last = f64::INFINITY;
        let mut states = Vec::new();
        for k in 1..=30 {
            let (cmd, rec) = step(&mut f, &empty, t + f64::from(k) * 0.1);
            assert!(cmd.left_mps <= last + 1e-9, "k={k}: {cmd:?}");
            last = cmd.left_mps;
            states.push(rec.state);
        }
        assert_eq!(last, 0.0);
        assert_eq!(states.last(), Some(&FollowerState::Lost));
        assert!(states.contains(&FollowerState::Fallback));
        // Back in sight where it was: tracking again.
        let (_, rec) = step(&mut f, &plate_ahead(&g, 0.385 + 0.03 * 19.0), t + 3.1);
        assert_eq!(rec.state, FollowerState::Tracking);
    }

    #[test]
    fn a_relayed_speed_is_fed_forward_only_while_fresh() {
        let g = convoy_proto::ScanGeometry::urg04lx();
        let p = convoy_proto::Preset::V2.params();
        let v2 = p.v2.clone().unwrap_or_else(V2Params::defaults);
        let mut f = PathFollower::new();
        let mut last_ff = 0.0;
        for k in 0..30 {
            let t = f64::from(k) * 0.1;
            let mm = plate_ahead(&g, 0.385 + 0.03 * f64::from(k));
            let scan = ScanView {
                geometry: &g,
                ranges_mm: &mm,
            };
            // A command of 0.3 m/s relayed 50 ms ago: fed forward, rising through 1/(1 + h s).
            let fresh = Relayed {
                speed_mps: 0.3,
                commanded: true,
                received_s: t - 0.05,
            };
            let (_, rec) = f.step(t, &scan, Pose2::default(), &p, &v2, Some(fresh));
            assert!(f.relayed(), "k={k}");
            assert!(rec.u[1] >= last_ff && rec.u[1] < 0.3, "k={k}: {:?}", rec.u);
            last_ff = rec.u[1];
        }
        assert!(last_ff > 0.2, "{last_ff}");
        let (t, mm) = (3.0, plate_ahead(&g, 0.385 + 0.9));
        let scan = ScanView {
            geometry: &g,
            ranges_mm: &mm,
        };
        // Stale (older than relay_max_age_s): LiDAR alone.
        let stale = Relayed {
            speed_mps: 0.3,
            commanded: true,
            received_s: t - v2.relay_max_age_s - 0.1,
        };
        f.step(t, &scan, Pose2::default(), &p, &v2, Some(stale));
        assert!(!f.relayed());
        // A measured speed (the leader's) is taken as it is, weighted like the tracked one.
        let measured = Relayed {
            speed_mps: 0.3,
            commanded: false,
            received_s: 3.1,
        };
        let (_, rec) = f.step(3.1, &scan, Pose2::default(), &p, &v2, Some(measured));
        assert!(f.relayed());
        assert!(
            (rec.u[1] - 0.3 * v2.speed_feedforward).abs() < 1e-12,
            "{:?}",
            rec.u
        );
    }

    #[test]
    fn curvature_and_projection_on_a_known_path() {
        let p = arc_path(0.5, 0.02);
        assert!(p.curvature_at(0.5).abs() < 1e-6);
        let mid_arc = 1.0 + 0.5 * std::f64::consts::FRAC_PI_4;
        assert!(
            (p.curvature_at(mid_arc) - 2.0).abs() < 0.05,
            "{}",
            p.curvature_at(mid_arc)
        );
        let proj = p
            .project(Vec2::new(0.4, 0.05), 0.0)
            .unwrap_or_else(|| panic!("none"));
        assert!((proj.s_m - 0.4).abs() < 1e-6 && (proj.lateral_m - 0.05).abs() < 1e-6);
        let proj = p
            .project(Vec2::new(0.4, -0.05), 0.0)
            .unwrap_or_else(|| panic!("none"));
        assert!((proj.lateral_m + 0.05).abs() < 1e-6);
        // Before the start the path continues straight backwards.
        let proj = p
            .project(Vec2::new(-0.3, 0.0), 0.0)
            .unwrap_or_else(|| panic!("none"));
        assert!((proj.s_m + 0.3).abs() < 1e-6);
    }

    #[test]
    fn a_path_crossing_itself_is_followed_in_order() {
        let mut p = CrumbPath::default();
        for k in 0..=100 {
            p.push(Vec2::new(f64::from(k) * 0.02, 0.0));
        }
        // Up, back across the first leg at x = 1, and away.
        for k in 1..=50 {
            p.push(Vec2::new(2.0, f64::from(k) * 0.02));
        }
        for k in 1..=50 {
            p.push(Vec2::new(2.0 - f64::from(k) * 0.02, 1.0));
        }
        for k in 1..=100 {
            p.push(Vec2::new(1.0, 1.0 - f64::from(k) * 0.02));
        }
        let proj = p
            .project(Vec2::new(1.0, 0.0), 0.9)
            .unwrap_or_else(|| panic!("none"));
        assert!((proj.s_m - 1.0).abs() < 0.06, "{proj:?}");
        let proj = p
            .project(Vec2::new(1.0, 0.0), 4.9)
            .unwrap_or_else(|| panic!("none"));
        // Corners are cut by the crumb spacing (5 cm), so arc lengths are a little short.
        assert!((proj.s_m - 5.0).abs() < 0.06, "{proj:?}");
    }
}
