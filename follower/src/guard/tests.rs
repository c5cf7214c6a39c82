//! Unit tests of the collision guard: its stopping distance against the wheel model's own
//! figure, a robot standing anywhere in the sweep never touched by a robot whose wheels follow
//! the model, walls beside the lane left alone, and no allocation on the scan path.

use std::collections::VecDeque;

use convoy_proto::plant::WheelPlant;
use convoy_proto::{Footprint, GuardParams, Pose2, ScanGeometry, ScanView, Vec2};
use proptest::prelude::*;

use super::*;

/// Counts each thread's allocations inside `assert_no_alloc` (it warns and counts; the test
/// asserts the count).
#[global_allocator]
static ALLOC: assert_no_alloc::AllocDisabler = assert_no_alloc::AllocDisabler;

fn thesis_lab_like() -> GuardParams {
    // smr8's identified wheels (docs/lab-profile.md) and a 30 ms link.
    GuardParams {
        wheel_num: [7.0, 22.7],
        wheel_den: [8.42, 22.14],
        dead_time_s: 0.274,
        command_latency_s: 0.03,
        ..GuardParams::defaults()
    }
}

/// The distance the guard predicts the robot covers once commanded to zero from a steady
/// `v_mps`, its peak, and how long until the wheels stop moving forward.
fn coast_from_steady(p: &GuardParams, v_mps: f64) -> (f64, f64, f64) {
    let mut g = Guard::new();
    g.model = Some(StopModel::new(p));
    let body = Body::smr();
    g.commanded(
        0.0,
        WheelCommand {
            left_mps: v_mps,
            right_mps: v_mps,
        },
        &body,
    );
    g.advance(4.0);
    g.in_force_mps = 0.0;
    let model = g.model.clone().unwrap_or_else(|| StopModel::new(p));
    let line = g.line;
    let d = model.delay_steps;
    let mut coast = [0.0; HORIZON];
    predict(
        &model.plant,
        g.x,
        |j| if j < d { line[j] } else { 0.0 },
        &mut coast,
    );
    let peak = coast.iter().fold(0.0f64, |m, &v| m.max(v));
    // Stopped: the first sample at which the wheels no longer move forward.
    let still = coast
        .windows(2)
        .position(|w| w[1] - w[0] <= 0.0)
        .map_or(f64::INFINITY, |j| (j + 2) as f64 * STEP_S);
    (coast[HORIZON - 1], peak, still)
}

#[test]
fn stopping_distance_is_the_wheel_models() {
    // Thesis G(s) = 21.1 / (s^2 + 5.705 s + 20.58), steady at 0.3 m/s command: the distance to
    // a stop is the speed times the model's mean lag (a1/a0 - b1/b0, plus the dead time).
    let p = GuardParams::defaults();
    let dc = p.wheel().dc_gain();
    let (end_m, peak_m, still_s) = coast_from_steady(&p, 0.3);
    let expected_m = 0.3 * dc * p.wheel().equivalent_lag_s();
    assert!((end_m - expected_m).abs() < 1e-3, "{end_m} vs {expected_m}");
    // Underdamped (zeta 0.63): the wheels overshoot backwards, so the peak the guard keeps
    // lies beyond where they come to rest.
    assert!(peak_m > end_m + 1e-4, "{peak_m} {end_m}");
    // "From 0.3 m/s the thesis plant needs about 0.6 s to stop" (the safety issue's figure).
    assert!((0.5..=0.8).contains(&still_s), "stopped after {still_s} s");

    // With dead time and link latency the commands in flight still run: 0.3 m/s more for them.
    let p = thesis_lab_like();
    let dc = p.wheel().dc_gain();
    let (end_m, _, _) = coast_from_steady(&p, 0.3);
    let model = p.wheel();
    let in_flight_s = ((p.dead_time_s + p.command_latency_s) / STEP_S).ceil() * STEP_S;
    let expected_m = 0.3 * dc * (model.equivalent_lag_s() - model.dead_time_s + in_flight_s);
    assert!((end_m - expected_m).abs() < 2e-3, "{end_m} vs {expected_m}");
}

/// A robot whose wheels follow `p`'s model exactly, driven by the commands written to it.
struct Plant {
    plant: WheelPlant,
    delay: VecDeque<(f64, f64)>,
    x: [[f64; 2]; 2],
    pose: Pose2,
}

impl Plant {
    fn new(p: &GuardParams, pose: Pose2) -> Self {
        let steps = ((p.dead_time_s + p.command_latency_s) / STEP_S).round() as usize;
        Self {
            plant: WheelPlant::from_model(&p.wheel(), STEP_S),
            delay: std::iter::repeat_n((0.0, 0.0), steps).collect(),
            x: [[0.0; 2]; 2],
            pose,
        }
    }

    fn step(&mut self, cmd: WheelCommand) {
        self.delay.push_back((cmd.left_mps, cmd.right_mps));
        let (l, r) = self.delay.pop_front().unwrap_or_default();
        let y0 = [self.plant.output(self.x[0]), self.plant.output(self.x[1])];
        self.x[0] = step(&self.plant, self.x[0], l);
        self.x[1] = step(&self.plant, self.x[1], r);
        let y1 = [self.plant.output(self.x[0]), self.plant.output(self.x[1])];
        let dl = 0.5 * (y0[0] + y1[0]) * STEP_S;
        let dr = 0.5 * (y0[1] + y1[1]) * STEP_S;
        let b = Body::smr().wheel_base_m;
        let dth = (dr - dl) / b;
        let ds = (dl + dr) / 2.0;
        let mid = self.pose.heading_rad + dth / 2.0;
        self.pose = Pose2::new(
            self.pose.x + ds * mid.cos(),
            self.pose.y + ds * mid.sin(),
            self.pose.heading_rad + dth,
        );
    }
}

/// What a LiDAR at `lidar` (world pose) sees of a rectangle standing at `other`.
fn scan_of(g: &ScanGeometry, lidar: Pose2, body: &Footprint, other: Pose2, out: &mut [u32]) {
    let c = body.corners(other);
    for (i, r) in out.iter_mut().enumerate() {
        let a = lidar.heading_rad + g.angle_rad(i);
        let dir = Vec2::new(a.cos(), a.sin());
        let o = lidar.position();
        let mut best = f64::INFINITY;
        for k in 0..4 {
            let (p, q) = (c[k], c[(k + 1) % 4]);
            let e = q - p;
            let den = dir.cross(e);
            if den.abs() < 1e-12 {
                continue;
            }
            let t = (p - o).cross(e) / den;
            let u = (p - o).cross(dir) / den;
            if t > 0.0 && (0.0..=1.0).contains(&u) {
                best = best.min(t);
            }
        }
        *r = if best <= 5.6 {
            (best * 1000.0).round() as u32
        } else {
            0
        };
    }
}

/// Drives at `speed_mps` on an arc of `kappa_per_m` towards a robot standing `ahead_m` along
/// that arc (turned by `yaw_rad`), the guard between command and wheels, for 8 s; the smallest
/// clearance seen (NaN when the other robot stands within 0.1 m of the start).
fn drive_at_standing_robot(
    p: &GuardParams,
    speed_mps: f64,
    kappa_per_m: f64,
    ahead_m: f64,
    lateral_m: f64,
    yaw_rad: f64,
) -> f64 {
    let body = Body::smr();
    let fp = body.footprint;
    // Where the axle is after ahead_m along the arc, then shifted sideways.
    let th = kappa_per_m * ahead_m;
    let (x, y) = if kappa_per_m.abs() < 1e-9 {
        (ahead_m, 0.0)
    } else {
        (th.sin() / kappa_per_m, (1.0 - th.cos()) / kappa_per_m)
    };
    let other = Pose2::new(
        x - lateral_m * th.sin(),
        y + lateral_m * th.cos(),
        th + yaw_rad,
    );
    if fp.clearance(Pose2::default(), other) < 0.1 {
        // Placed on top of (or against) the robot: not a case of driving into it.
        return f64::NAN;
    }
    let mut robot = Plant::new(p, Pose2::default());
    let g = ScanGeometry::urg04lx();
    let mut mm = vec![0u32; g.count];
    let mut guard = Guard::new();
    let half_b = body.wheel_base_m / 2.0;
    let proposed = WheelCommand {
        left_mps: speed_mps * (1.0 - kappa_per_m * half_b),
        right_mps: speed_mps * (1.0 + kappa_per_m * half_b),
    };
    let mut cmd = WheelCommand::STOP;
    let mut worst = f64::INFINITY;
    for k in 0..800 {
        if k % 10 == 0 {
            let lidar = robot
                .pose
                .compose(Pose2::new(body.lidar_m.x, body.lidar_m.y, 0.0));
            scan_of(&g, lidar, &fp, other, &mut mm);
            let view = ScanView {
                geometry: &g,
                ranges_mm: &mm,
            };
            cmd = guard
                .check(k as f64 * STEP_S, &view, proposed, p, &body)
                .command;
        }
        robot.step(cmd);
        worst = worst.min(fp.clearance(robot.pose, other));
    }
    worst
}

#[test]
fn a_robot_standing_ahead_is_never_touched() {
    for p in [GuardParams::defaults(), thesis_lab_like()] {
        for speed in [0.1, 0.3, 0.5] {
            for ahead in [0.6, 0.8, 1.0, 1.5] {
                let c = drive_at_standing_robot(&p, speed, 0.0, ahead, 0.0, 0.0);
                assert!(c >= p.margin_m - 0.01, "{p:?} v={speed} ahead={ahead}: {c}");
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]

    /// Any bearing in the sweep: on an arc of either hand, the other robot anywhere across
    /// the swept lane and turned any way.
    #[test]
    fn a_robot_standing_anywhere_in_the_sweep_is_never_touched(
        speed in 0.05f64..0.6,
        kappa in -2.0f64..2.0,
        ahead in 0.5f64..1.6,
        lateral in -0.3f64..0.3,
        yaw in -3.1f64..3.1,
        lab in any::<bool>(),
    ) {
        let p = if lab { thesis_lab_like() } else { GuardParams::defaults() };
        let c = drive_at_standing_robot(&p, speed, kappa, ahead, lateral, yaw);
        prop_assume!(!c.is_nan());
        prop_assert!(c >= p.margin_m - 0.01, "clearance {}", c);
    }
}

#[test]
fn a_wall_beside_the_lane_does_not_slow_the_robot() {
    // A corridor 0.5 m wide: 0.11 m either side of the 0.28 m body, more than the margin.
    let g = ScanGeometry::urg04lx();
    let body = Body::smr();
    let mm: Vec<u32> = (0..g.count)
        .map(|i| {
            let a = g.angle_rad(i);
            let side = a.sin().abs();
            if side < 1e-3 {
                0
            } else {
                let r = 0.25 / side;
                if r <= 5.6 { (r * 1000.0) as u32 } else { 0 }
            }
        })
        .collect();
    let view = ScanView {
        geometry: &g,
        ranges_mm: &mm,
    };
    let proposed = WheelCommand {
        left_mps: 0.4,
        right_mps: 0.4,
    };
    for p in [GuardParams::defaults(), thesis_lab_like()] {
        let mut guard = Guard::new();
        for k in 0..50 {
            let out = guard.check(f64::from(k) * 0.1, &view, proposed, &p, &body);
            assert_eq!(out.command, proposed, "step {k}");
            assert_eq!(out.note, None);
        }
        assert_eq!(guard.interventions(), 0);
    }
}

#[test]
fn the_scan_path_does_not_allocate() {
    let g = ScanGeometry::urg04lx();
    let body = Body::smr();
    let p = thesis_lab_like();
    let other = Pose2::new(0.6, 0.05, 0.3);
    let mut mm = vec![0u32; g.count];
    scan_of(
        &g,
        Pose2::new(body.lidar_m.x, 0.0, 0.0),
        &body.footprint,
        other,
        &mut mm,
    );
    let view = ScanView {
        geometry: &g,
        ranges_mm: &mm,
    };
    let proposed = WheelCommand {
        left_mps: 0.45,
        right_mps: 0.5,
    };
    let mut guard = Guard::new();
    // The first check builds the model (no heap either: it is inline); count from there on.
    guard.check(0.0, &view, proposed, &p, &body);
    assert_no_alloc::reset_violation_count();
    let mut limited = 0;
    assert_no_alloc::assert_no_alloc(|| {
        for k in 1..100 {
            let out = guard.check(f64::from(k) * 0.1, &view, proposed, &p, &body);
            limited += usize::from(out.note.is_some());
            guard.commanded(f64::from(k) * 0.1 + 0.05, proposed, &body);
        }
    });
    let allocations = assert_no_alloc::violation_count();
    assert!(
        limited > 0,
        "the guard never had to limit: the test shows nothing"
    );
    assert_eq!(allocations, 0, "allocations on the scan path");
}

#[test]
fn an_intervention_is_counted_once_and_ramps_back() {
    let g = ScanGeometry::urg04lx();
    let body = Body::smr();
    let p = GuardParams::defaults();
    let mut mm = vec![0u32; g.count];
    // A robot whose rear is 0.2 m ahead of our front: 0.15 m of free run inside the margin,
    // more than enough from a standstill, too little at a steady 0.4 m/s.
    scan_of(
        &g,
        Pose2::new(body.lidar_m.x, 0.0, 0.0),
        &body.footprint,
        Pose2::new(0.45 + 0.12, 0.0, 0.0),
        &mut mm,
    );
    let blocked = mm.clone();
    let proposed = WheelCommand {
        left_mps: 0.4,
        right_mps: 0.4,
    };
    let mut guard = Guard::new();
    let mut t = 0.0;
    let mut check = |guard: &mut Guard, mm: &[u32]| {
        t += 0.1;
        guard.check(
            t,
            &ScanView {
                geometry: &g,
                ranges_mm: mm,
            },
            proposed,
            &p,
            &body,
        )
    };
    let clear = vec![0u32; g.count];
    for _ in 0..30 {
        assert_eq!(check(&mut guard, &clear).note, None);
    }
    let first = check(&mut guard, &blocked);
    let note = first.note.unwrap_or_else(|| panic!("nothing limited"));
    assert!(note.began && note.speed_after_mps < 0.4 && note.contact_in_s.is_some());
    let mut last = first;
    for _ in 0..5 {
        last = check(&mut guard, &blocked);
        assert!(last.note.is_some_and(|n| !n.began));
    }
    assert_eq!(guard.interventions(), 1);
    // The robot is taken away: the limit rises no faster than the ramp, back to the command.
    mm.fill(0);
    let mut speeds = vec![last.command.left_mps];
    let mut notes = Vec::new();
    for _ in 0..40 {
        let out = check(&mut guard, &mm);
        speeds.push(out.command.left_mps);
        notes.extend(out.note);
    }
    // Ramping back with nothing in reach, the note says so (no infinity: the server reads
    // every note, in a record or in the telemetry, from JSON).
    assert!(notes.iter().any(|n| n.free_m.is_none()), "{notes:?}");
    for n in notes.iter().chain(std::iter::once(&note)) {
        let json = serde_json::to_string(n).unwrap_or_default();
        let back: Option<GuardNote> = serde_json::from_str(&json).ok();
        assert_eq!(back.as_ref(), Some(n), "{json}");
    }
    let step_mps = p.ramp_mps2 * SCAN_PERIOD_S;
    assert!(
        speeds.windows(2).all(|w| w[1] - w[0] <= step_mps + 1e-9),
        "{speeds:?}"
    );
    assert_eq!(speeds.last().copied(), Some(0.4));
    assert_eq!(guard.limit_mps(), None);
    assert_eq!(guard.interventions(), 1);
}

#[test]
fn a_cap_keeps_the_curvature_and_passes_what_is_below_it() {
    let cmd = WheelCommand {
        left_mps: 0.2,
        right_mps: 0.4,
    };
    let c = capped(cmd, Some(0.15));
    assert!(
        ((c.left_mps + c.right_mps) / 2.0 - 0.15).abs() < 1e-12,
        "{c:?}"
    );
    assert!((c.right_mps / c.left_mps - 2.0).abs() < 1e-12, "{c:?}");
    assert_eq!(capped(cmd, Some(0.5)), cmd);
    assert_eq!(capped(cmd, None), cmd);
    assert_eq!(capped(cmd, Some(-0.1)), WheelCommand::STOP);
}
