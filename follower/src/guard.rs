//! The collision guard beneath every follower and the leader's route: from every beam of a
//! scan and the command about to be written, the largest forward speed after which the robot,
//! commanded to zero at the next scan, still stops at least the margin short of every return.
//!
//! Why it holds: the command chosen at a scan keeps the predicted motion (that command for one
//! scan period, then zero) clear of every return; zero at the next scan is that same motion,
//! so a clear choice exists there too, and so on. The prediction runs the robot's wheel model
//! (G(s) discretised by zero-order hold, its dead time, the command link's latency) on the
//! commands the guard let through, at mrc's 10 ms step, and sweeps the footprint grown by the
//! margin along the commanded arc. What it assumes: the returns stand still (a robot ahead
//! that stops is the case it is for), the wheels follow the model, and the scans come every
//! [`SCAN_PERIOD_S`]. It limits forward motion only; reversing and turning on the spot pass.

use convoy_proto::plant::WheelPlant;
use convoy_proto::{Footprint, GuardNote, GuardParams, ScanView, Vec2};

use crate::command::WheelCommand;

/// The prediction's step: mrc's sample period.
pub const STEP_S: f64 = 0.01;
/// The time between two scans: a command is held this long before the next can replace it.
pub const SCAN_PERIOD_S: f64 = 0.1;
/// Steps predicted (4 s: every stable model admitted by `WheelModel::check` with a dead time
/// and latency under 1 s each has long come to rest from walking speed).
const HORIZON: usize = 400;
/// The longest dead time plus latency the prediction holds, in steps.
const MAX_DELAY: usize = 200;
/// A command is held one scan period and one sample more (the sample at which the next
/// command lands).
const HOLD_STEPS: usize = 11;
/// Below this forward speed there is nothing to limit (m/s).
const MOVING_MPS: f64 = 1e-4;
/// Below this |curvature| the sweep is a straight line (1/m).
const STRAIGHT_PER_M: f64 = 1e-6;

/// What the guard knows of its own robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Body {
    pub footprint: Footprint,
    pub wheel_base_m: f64,
    /// The LiDAR in the robot frame (origin at the axle midpoint, x forward), and its yaw.
    pub lidar_m: Vec2,
    pub lidar_yaw_rad: f64,
    /// How far another robot's outline reaches beyond what a LiDAR sees of it (an SMR's body
    /// is 0.01 m wider each side than the rear plate that returns at the laser's height): the
    /// guard adds it to the margin, so the margin holds to the body, not to its returns.
    pub unseen_m: f64,
}

impl Body {
    /// The DTU SMR of `convoy_proto::robot`, its LiDAR where the drawings put it.
    pub fn smr() -> Self {
        let smr = convoy_proto::robot::SMR;
        Self {
            footprint: smr.footprint,
            wheel_base_m: smr.wheel_base_m,
            lidar_m: Vec2::new(smr.lidar_x_m, 0.0),
            lidar_yaw_rad: 0.0,
            unseen_m: (smr.footprint.half_width_m - smr.plate.half_width_m).max(0.0),
        }
    }
}

/// The commands a step's guard wrote, and what it did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Guarded {
    pub command: WheelCommand,
    /// Set when the guard limited the command (with `began` when this step started it).
    pub note: Option<GuardNote>,
}

/// The wheel model as the guard runs it, rebuilt when the parameters change.
#[derive(Debug, Clone)]
struct StopModel {
    key: [f64; 6],
    plant: WheelPlant,
    delay_steps: usize,
    /// Distance travelled after step j for a unit command held [`HOLD_STEPS`] from now.
    unit_m: [f64; HORIZON],
}

impl StopModel {
    fn key(p: &GuardParams) -> [f64; 6] {
        [
            p.wheel_num[0],
            p.wheel_num[1],
            p.wheel_den[0],
            p.wheel_den[1],
            p.dead_time_s,
            p.command_latency_s,
        ]
    }

    fn new(p: &GuardParams) -> Self {
        let plant = WheelPlant::from_model(&p.wheel(), STEP_S);
        let delay_steps = (((p.dead_time_s + p.command_latency_s) / STEP_S)
            .ceil()
            .max(0.0) as usize)
            .min(MAX_DELAY);
        let mut unit_m = [0.0; HORIZON];
        predict(
            &plant,
            [0.0; 2],
            |j| f64::from(u8::from(j >= delay_steps && j < delay_steps + HOLD_STEPS)),
            &mut unit_m,
        );
        Self {
            key: Self::key(p),
            plant,
            delay_steps,
            unit_m,
        }
    }
}

/// Runs the plant from state `x` with input `input(j)` at step j, writing the distance
/// travelled after each step (trapezoidal, as the simulator integrates the wheels).
fn predict(plant: &WheelPlant, mut x: [f64; 2], input: impl Fn(usize) -> f64, out: &mut [f64]) {
    let mut dist_m = 0.0;
    let mut y0 = plant.output(x);
    for (j, d) in out.iter_mut().enumerate() {
        x = step(plant, x, input(j));
        let y1 = plant.output(x);
        dist_m += 0.5 * (y0 + y1) * STEP_S;
        y0 = y1;
        *d = dist_m;
    }
}

fn step(plant: &WheelPlant, x: [f64; 2], u: f64) -> [f64; 2] {
    [
        plant.ad[0][0] * x[0] + plant.ad[0][1] * x[1] + plant.bd[0] * u,
        plant.ad[1][0] * x[0] + plant.ad[1][1] * x[1] + plant.bd[1] * u,
    ]
}

/// The guard of one robot: its model of the wheels' motion under the commands it let
/// through, and whether it is holding a limit.
#[derive(Debug, Clone)]
pub struct Guard {
    model: Option<StopModel>,
    /// The forward-speed plant's state (the mean of the two wheels').
    x: [f64; 2],
    /// Commands on their way to the wheels: `line[j]` reaches them j steps from now.
    line: [f64; MAX_DELAY],
    /// The forward speed commanded now, and its curvature.
    in_force_mps: f64,
    in_force_per_m: f64,
    /// Time of the model's state.
    time_s: Option<f64>,
    /// The distance ahead predicted with nothing new commanded (scratch, kept to stay off the heap).
    coast_m: [f64; HORIZON],
    /// While holding: the limit, and scans the proposed motion has been clear.
    limit_mps: Option<f64>,
    clear_for: u32,
    interventions: u64,
    /// This scan's returns (scratch, kept so that no step allocates once the first has).
    returns: Vec<Return>,
    /// Each beam's direction for the last geometry and mount seen (turned once, not per scan).
    directions: Directions,
}

/// One return of a scan in the robot frame, and its range.
#[derive(Debug, Clone, Copy)]
struct Return {
    p: Vec2,
    range_m: f64,
}

/// The cosine and sine of each beam's angle in the robot frame, for one geometry and mount.
#[derive(Debug, Clone, Default)]
struct Directions {
    key: Option<(u64, u64, usize, u64)>,
    cos_sin: Vec<(f64, f64)>,
}

impl Directions {
    /// The table for `scan`'s geometry and `yaw_rad`, built again only when they change.
    fn of(&mut self, scan: &ScanView<'_>, yaw_rad: f64) -> &[(f64, f64)] {
        let g = scan.geometry;
        let n = scan.len();
        let key = (
            g.angle_min_rad.to_bits(),
            g.angle_increment_rad.to_bits(),
            n,
            yaw_rad.to_bits(),
        );
        if self.key != Some(key) {
            self.cos_sin.clear();
            self.cos_sin.extend((0..n).map(|i| {
                let a = g.angle_rad(i) + yaw_rad;
                (a.cos(), a.sin())
            }));
            self.key = Some(key);
        }
        &self.cos_sin
    }
}

/// `scan`'s returns in the robot frame into `out` (the same points as
/// `lidar_m + Vec2::from_polar(r, angle + yaw)`, bit for bit).
fn returns_into(
    scan: &ScanView<'_>,
    body: &Body,
    directions: &mut Directions,
    out: &mut Vec<Return>,
) {
    out.clear();
    let table = directions.of(scan, body.lidar_yaw_rad);
    for (i, &(c, s)) in table.iter().enumerate() {
        if let Some(r) = scan.range_m(i) {
            out.push(Return {
                p: body.lidar_m + Vec2::new(r * c, r * s),
                range_m: r,
            });
        }
    }
}

impl Default for Guard {
    fn default() -> Self {
        Self::new()
    }
}

impl Guard {
    pub fn new() -> Self {
        Self {
            model: None,
            x: [0.0; 2],
            line: [0.0; MAX_DELAY],
            in_force_mps: 0.0,
            in_force_per_m: 0.0,
            time_s: None,
            coast_m: [0.0; HORIZON],
            limit_mps: None,
            clear_for: 0,
            interventions: 0,
            returns: Vec::new(),
            directions: Directions::default(),
        }
    }

    /// Interventions begun so far.
    pub fn interventions(&self) -> u64 {
        self.interventions
    }

    /// The forward speed the guard holds the robot to now, if it is holding one.
    pub fn limit_mps(&self) -> Option<f64> {
        self.limit_mps
    }

    /// A command written at `time_s` other than one [`Guard::check`] returned (a leader's
    /// route writes at 100 Hz between scans): the model follows it.
    pub fn commanded(&mut self, time_s: f64, cmd: WheelCommand, body: &Body) {
        self.advance(time_s);
        let (v, k) = speed_and_curvature(cmd, body.wheel_base_m);
        self.in_force_mps = v;
        self.in_force_per_m = k;
    }

    /// Limits `proposed` so that the robot stops short of every return of `scan` by the margin;
    /// the command to write.
    pub fn check(
        &mut self,
        time_s: f64,
        scan: &ScanView<'_>,
        proposed: WheelCommand,
        p: &GuardParams,
        body: &Body,
    ) -> Guarded {
        if self
            .model
            .as_ref()
            .is_none_or(|m| m.key != StopModel::key(p))
        {
            self.model = Some(StopModel::new(p));
        }
        self.advance(time_s);
        let (v, kappa) = speed_and_curvature(proposed, body.wheel_base_m);
        let was_holding = self.limit_mps.is_some();
        let decision = self.decide(scan, v, kappa, p, body);
        let out = match decision {
            Some(d) if d.allowed_mps < v => scale(proposed, d.allowed_mps / v),
            _ => proposed,
        };
        let began = decision.is_some_and(|d| d.allowed_mps < v) && !was_holding;
        let note = decision.filter(|d| d.allowed_mps < v).map(|d| GuardNote {
            time_s,
            nearest_x_m: d.nearest_m.x,
            nearest_y_m: d.nearest_m.y,
            free_m: d.free_m.is_finite().then_some(d.free_m),
            contact_in_s: d.contact_in_s,
            speed_before_mps: v,
            speed_after_mps: d.allowed_mps.max(0.0),
            began,
        });
        if began {
            self.interventions += 1;
        }
        let (v_out, k_out) = speed_and_curvature(out, body.wheel_base_m);
        self.in_force_mps = v_out;
        self.in_force_per_m = k_out;
        Guarded { command: out, note }
    }

    /// The model's state moved on to `time_s` under the command in force.
    fn advance(&mut self, time_s: f64) {
        let Some(model) = &self.model else {
            self.time_s = Some(time_s);
            return;
        };
        let steps = self.time_s.map_or(0, |t| {
            (((time_s - t) / STEP_S).round().max(0.0) as usize).min(HORIZON)
        });
        self.time_s = Some(time_s);
        let d = model.delay_steps;
        for _ in 0..steps {
            let u = if d == 0 {
                self.in_force_mps
            } else {
                let first = self.line[0];
                self.line.copy_within(1..d, 0);
                self.line[d - 1] = self.in_force_mps;
                first
            };
            self.x = step(&model.plant, self.x, u);
        }
    }

    /// The largest forward speed for the proposed arc, and the hold and ramp around it; None
    /// when nothing limits it.
    fn decide(
        &mut self,
        scan: &ScanView<'_>,
        v_mps: f64,
        kappa_per_m: f64,
        p: &GuardParams,
        body: &Body,
    ) -> Option<Decision> {
        let model = self.model.as_ref()?;
        let d = model.delay_steps;
        let line = self.line;
        predict(
            &model.plant,
            self.x,
            |j| if j < d { line[j] } else { 0.0 },
            &mut self.coast_m,
        );
        let coast_max_m = self.coast_m.iter().fold(0.0f64, |m, &v| m.max(v));
        let unit_max_m = model.unit_m.iter().fold(0.0f64, |m, &v| m.max(v));
        let reach_m = coast_max_m + v_mps.max(0.0) * unit_max_m;
        // The sweep along the proposed arc, and along the one under way, over this scan's
        // returns turned into the robot frame once.
        returns_into(scan, body, &mut self.directions, &mut self.returns);
        let returns = &self.returns;
        let (free_m, nearest_m) = [kappa_per_m, self.in_force_per_m]
            .into_iter()
            .map(|k| sweep(returns, body, p.margin_m + body.unseen_m, k, reach_m))
            .fold((f64::INFINITY, Vec2::default()), |a, b| {
                if b.0 < a.0 { b } else { a }
            });
        let allowed_mps = allowed_speed(&self.coast_m, &model.unit_m, free_m);
        let clear = allowed_mps >= v_mps;
        // When the proposed command would first come within the margin.
        let contact_in_s = (!clear)
            .then(|| {
                self.coast_m
                    .iter()
                    .zip(&model.unit_m)
                    .position(|(h, u)| h + v_mps * u > free_m)
                    .map(|j| (j + 1) as f64 * STEP_S)
            })
            .flatten();
        let limit = match self.limit_mps {
            None if clear || v_mps <= MOVING_MPS => None,
            None => {
                self.clear_for = 0;
                Some(allowed_mps.max(0.0))
            }
            Some(held) => {
                self.clear_for = if clear { self.clear_for + 1 } else { 0 };
                let raised = if self.clear_for >= p.clear_scans {
                    held + p.ramp_mps2 * SCAN_PERIOD_S
                } else {
                    held
                };
                let next = raised.min(allowed_mps.max(0.0));
                let released = self.clear_for >= p.clear_scans && next >= v_mps;
                (!released).then_some(next)
            }
        };
        self.limit_mps = limit;
        limit.map(|allowed_mps| Decision {
            allowed_mps,
            free_m,
            nearest_m,
            contact_in_s,
        })
    }
}

#[derive(Debug, Clone, Copy)]
struct Decision {
    allowed_mps: f64,
    free_m: f64,
    nearest_m: Vec2,
    contact_in_s: Option<f64>,
}

/// The largest command c with coast(j) + c unit(j) <= free at every step (negative when even
/// zero comes too close: the motion under way cannot be stopped in time).
fn allowed_speed(coast_m: &[f64], unit_m: &[f64], free_m: f64) -> f64 {
    let mut c = f64::INFINITY;
    for (&h, &u) in coast_m.iter().zip(unit_m) {
        if u > 1e-12 {
            c = c.min((free_m - h) / u);
        } else if h > free_m {
            c = c.min(-1.0);
        }
    }
    c
}

fn scale(cmd: WheelCommand, k: f64) -> WheelCommand {
    let k = k.clamp(0.0, 1.0);
    WheelCommand {
        left_mps: cmd.left_mps * k,
        right_mps: cmd.right_mps * k,
    }
}

/// Both wheels scaled down (the same curvature) to a forward speed of at most `cap_mps`: a
/// guard's limit applied to commands written between its scans (a leader's route).
pub fn capped(cmd: WheelCommand, cap_mps: Option<f64>) -> WheelCommand {
    let v = (cmd.left_mps + cmd.right_mps) / 2.0;
    match cap_mps {
        Some(cap) if v > cap => scale(cmd, cap.max(0.0) / v),
        _ => cmd,
    }
}

/// Forward speed of the axle midpoint and the arc's curvature.
fn speed_and_curvature(cmd: WheelCommand, wheel_base_m: f64) -> (f64, f64) {
    let v = (cmd.left_mps + cmd.right_mps) / 2.0;
    let kappa = if v.abs() > MOVING_MPS {
        (cmd.right_mps - cmd.left_mps) / (wheel_base_m * v)
    } else {
        0.0
    };
    (v, kappa)
}

/// The footprint grown by a margin, in the robot frame.
#[derive(Debug, Clone, Copy)]
struct Rect {
    x_lo: f64,
    x_hi: f64,
    y_lo: f64,
    y_hi: f64,
}

impl Rect {
    fn grown(f: &Footprint, margin_m: f64) -> Self {
        Self {
            x_lo: -f.rear_m - margin_m,
            x_hi: f.front_m + margin_m,
            y_lo: -f.half_width_m - margin_m,
            y_hi: f.half_width_m + margin_m,
        }
    }

    fn contains(&self, p: Vec2) -> bool {
        p.x >= self.x_lo && p.x <= self.x_hi && p.y >= self.y_lo && p.y <= self.y_hi
    }

    fn radius(&self) -> f64 {
        self.x_lo
            .abs()
            .max(self.x_hi.abs())
            .hypot(self.y_hi.max(-self.y_lo))
    }
}

/// How far (arc length of the axle midpoint) the grown footprint can move along an arc of
/// `kappa_per_m` before a return of `scan` is inside it, and that return (robot frame);
/// infinity past `reach_m`.
pub fn free_distance(
    scan: &ScanView<'_>,
    body: &Body,
    margin_m: f64,
    kappa_per_m: f64,
    reach_m: f64,
) -> (f64, Vec2) {
    let mut returns = Vec::with_capacity(scan.len());
    returns_into(scan, body, &mut Directions::default(), &mut returns);
    sweep(&returns, body, margin_m, kappa_per_m, reach_m)
}

/// [`free_distance`] over returns already in the robot frame.
fn sweep(
    returns: &[Return],
    body: &Body,
    margin_m: f64,
    kappa_per_m: f64,
    reach_m: f64,
) -> (f64, Vec2) {
    let rect = Rect::grown(&body.footprint, margin_m);
    let bare = Rect::grown(&body.footprint, 0.0);
    // A return further than this from the axle cannot be reached within reach_m.
    let far_m = rect.radius() + reach_m * (1.0 + rect.radius() * kappa_per_m.abs());
    // The return's distance from the axle is within the LiDAR's offset of its range: most
    // returns are decided by that alone (with a nanometre to spare for rounding, so that the
    // outcome is the distance's own), the rest by the distance itself.
    let mount_m = body.lidar_m.norm() + 1e-9;
    let mut best = (f64::INFINITY, Vec2::default());
    for &Return { p, range_m } in returns {
        if range_m - mount_m > far_m || (range_m + mount_m > far_m && p.norm() > far_m) {
            continue;
        }
        let s = if rect.contains(p) {
            // Already within the margin (a wall close beside): it stops the robot only if the
            // motion would bring the body itself onto it.
            if first_contact_m(p, &bare, kappa_per_m) <= reach_m {
                0.0
            } else {
                f64::INFINITY
            }
        } else {
            first_contact_m(p, &rect, kappa_per_m)
        };
        if s < best.0 {
            best = (s, p);
        }
    }
    if best.0 > reach_m {
        best.0 = f64::INFINITY;
    }
    best
}

/// Arc length at which point `p` (robot frame) enters `rect` as the robot moves forward along
/// an arc of curvature `kappa`: in the robot's frame the point turns about the instantaneous
/// centre (0, 1/kappa) by -kappa s, or slides back by s on a straight line.
fn first_contact_m(p: Vec2, rect: &Rect, kappa: f64) -> f64 {
    if rect.contains(p) {
        return 0.0;
    }
    if kappa.abs() < STRAIGHT_PER_M {
        let ahead = p.x > rect.x_hi && p.y >= rect.y_lo && p.y <= rect.y_hi;
        return if ahead {
            p.x - rect.x_hi
        } else {
            f64::INFINITY
        };
    }
    let c = Vec2::new(0.0, 1.0 / kappa);
    let rel = p - c;
    let rho = rel.norm();
    let a0 = rel.angle_rad();
    let dir = -kappa.signum();
    let mut best_rad = f64::INFINITY;
    let mut consider = |q: Vec2| {
        let turn = (dir * ((q - c).angle_rad() - a0)).rem_euclid(std::f64::consts::TAU);
        best_rad = best_rad.min(turn);
    };
    for x in [rect.x_lo, rect.x_hi] {
        let dx = x - c.x;
        if dx.abs() <= rho {
            let dy = (rho * rho - dx * dx).sqrt();
            for y in [c.y + dy, c.y - dy] {
                if y >= rect.y_lo && y <= rect.y_hi {
                    consider(Vec2::new(x, y));
                }
            }
        }
    }
    for y in [rect.y_lo, rect.y_hi] {
        let dy = y - c.y;
        if dy.abs() <= rho {
            let dx = (rho * rho - dy * dy).sqrt();
            for x in [c.x + dx, c.x - dx] {
                if x >= rect.x_lo && x <= rect.x_hi {
                    consider(Vec2::new(x, y));
                }
            }
        }
    }
    best_rad / kappa.abs()
}

#[cfg(test)]
mod tests;
