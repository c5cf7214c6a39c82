//! The thesis program's own follower logs (`full_logN.csv`, `control_logN.csv`, docs/thesis.md
//! section 7) replayed: the thesis preset's speed controller on the logged distances and its
//! steering on the logged angles, row by row against the logged u0, v_l and v_r.
//!
//! Not every row is a controller step. Which rows are is read from the controller history
//! the program logs after each step (u0 = u1 = u[k], u2 = u[k-1], the same for e): a step
//! shifts it on from the previous step. The other rows are the program's own: a lost target
//! (Distance -1, zeros, the history kept), a fallback frame logged a second time with the
//! wheels at zero and the history unchanged, an e-stop (history zeroed), a stop that holds u
//! at zero while e runs on, or a history that does not continue from the last step (taken
//! over from the log).

use std::collections::BTreeMap;

use convoy_analysis::fidelity::{LogError, paired_columns};
use convoy_follower::control::SpeedController;
use convoy_follower::steering::{filtered_curvature, wheel_speeds};
use convoy_proto::FollowerParams;
use serde::Serialize;

/// Match tolerance on u0, v_l and v_r: the logs keep 3 decimals.
pub const TOLERANCE_MPS: f64 = 0.01;
/// Half the last logged digit.
const HALF_DIGIT: f64 = 0.0005;

/// One row of the two logs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LogRow {
    /// Line in the files (the header is line 1).
    pub line: usize,
    pub time_s: f64,
    pub angle_deg: f64,
    pub distance_m: f64,
    pub cluster_size: f64,
    pub v_l: f64,
    pub v_r: f64,
    pub u: [f64; 3],
    pub e: [f64; 3],
}

/// Both logs of one follower, row by row.
pub fn read(full_csv: &str, control_csv: &str) -> Result<Vec<LogRow>, LogError> {
    let rows = paired_columns(
        full_csv,
        &["Time", "Angle", "Distance", "ClusterSize"],
        control_csv,
        &["v_l", "v_r", "u0", "u1", "u2", "e0", "e1", "e2"],
    )?;
    Ok(rows
        .iter()
        .enumerate()
        .map(|(i, (f, c))| LogRow {
            line: i + 2,
            time_s: f[0],
            angle_deg: f[1],
            distance_m: f[2],
            cluster_size: f[3],
            v_l: c[0],
            v_r: c[1],
            u: [c[2], c[3], c[4]],
            e: [c[5], c[6], c[7]],
        })
        .collect())
}

/// What a row is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RowKind {
    /// A controller step: the history shifted on from the previous step.
    Step,
    /// Distance -1: no target; zeros logged, the controller not run, its history kept.
    Lost,
    /// A fallback frame's second row: wheels at zero, the history as the last step left it.
    FallbackRepeat,
    /// Every u and e zero with a target in view: the e-stop zeroed the history.
    EstopZeroed,
    /// u held at zero (u0 = u1 = u2 = 0) while e runs on: the robot stopped, not controlled.
    HeldZero,
    /// A history that does not continue from the last step (a restart): taken from the log.
    Reseeded,
}

impl RowKind {
    pub fn reason(self) -> &'static str {
        match self {
            RowKind::Step => "controller step",
            RowKind::Lost => "target lost: zeros logged, the controller not run",
            RowKind::FallbackRepeat => {
                "fallback frame logged twice: the second row has the wheels at 0 and the history unchanged"
            }
            RowKind::EstopZeroed => "e-stop: wheels at 0 and the controller history zeroed",
            RowKind::HeldZero => "stopped: u held at 0 while e runs on (not a controller output)",
            RowKind::Reseeded => {
                "the history does not continue from the last step (a restart): state taken from the log"
            }
        }
    }
}

/// The logged (u0, e0) of the last row that set the controller's state.
type Last = Option<(f64, f64)>;

fn classify(r: &LogRow, last: Last) -> RowKind {
    let [u0, u1, u2] = r.u;
    let [e0, e1, e2] = r.e;
    if r.distance_m == -1.0 {
        return RowKind::Lost;
    }
    if r.u == [0.0; 3] && r.e == [0.0; 3] {
        return RowKind::EstopZeroed;
    }
    let continues = match last {
        Some((lu, le)) => u2 == lu && e2 == le,
        None => u2 == 0.0 && e2 == 0.0,
    };
    if u1 == u0 && e1 == e0 && continues {
        return RowKind::Step;
    }
    if last.is_some_and(|(lu, le)| u0 == lu && e0 == le) {
        return RowKind::FallbackRepeat;
    }
    if r.u == [0.0; 3] {
        return RowKind::HeldZero;
    }
    RowKind::Reseeded
}

/// A step whose recomputed command differs from the logged one by more than the tolerance.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Mismatch {
    pub line: usize,
    pub time_s: f64,
    pub logged: [f64; 3],
    pub recomputed: [f64; 3],
    pub reason: String,
}

/// One follower's replay.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ThesisReplay {
    pub name: String,
    pub rows: usize,
    /// Rows per kind (steps included).
    pub kinds: BTreeMap<RowKind, usize>,
    pub steps: usize,
    /// Steps whose recomputed u0, v_l, v_r are within the tolerance of the logged ones.
    pub u0_matched: usize,
    pub v_l_matched: usize,
    pub v_r_matched: usize,
    pub u0_share: f64,
    pub v_l_share: f64,
    pub v_r_share: f64,
    /// The largest |u0 difference| the logs' rounding alone can cause.
    pub rounding_bound_mps: f64,
    pub mismatches: Vec<Mismatch>,
    /// The first line of each kind of row that is not a step.
    pub first_non_step_lines: BTreeMap<RowKind, usize>,
}

/// How far 3-decimal rounding of e and u can move u0: half a digit through every gain.
fn rounding_bound_mps(p: &FollowerParams) -> f64 {
    let c = &p.controller;
    let gains: f64 =
        c.b.iter().map(|b| b.abs()).sum::<f64>() + c.a.iter().skip(1).map(|a| a.abs()).sum::<f64>();
    c.scale * gains * HALF_DIGIT
}

/// Why a step's command came out differently.
fn why(r: &LogRow, du: f64, bound: f64, p: &FollowerParams, kappa_per_m: f64) -> String {
    if du > TOLERANCE_MPS {
        if du <= bound + HALF_DIGIT {
            return format!(
                "rounding: the logged distances and history keep 3 decimals, which the controller's gains can turn into up to {bound:.4} m/s of u0 (here {du:.4})"
            );
        }
        return format!(
            "the controller's state differs from the program's by {du:.4} m/s (a history the log does not show)"
        );
    }
    if r.angle_deg.abs() > p.curvature_threshold_deg {
        let factor = 1.0 + (kappa_per_m * p.wheel_base_m / 2.0).abs();
        format!(
            "rounding: u0 within the tolerance, but the wheel split multiplies its rounding by {factor:.3} in this turn"
        )
    } else {
        "the curvature filter's state (not in the log) differs".to_string()
    }
}

/// Replays one follower's rows with `p` (the thesis preset).
pub fn replay(name: &str, rows: &[LogRow], p: &FollowerParams) -> ThesisReplay {
    let bound = rounding_bound_mps(p);
    let mut out = ThesisReplay {
        name: name.to_string(),
        rows: rows.len(),
        kinds: BTreeMap::new(),
        steps: 0,
        u0_matched: 0,
        v_l_matched: 0,
        v_r_matched: 0,
        u0_share: 0.0,
        v_l_share: 0.0,
        v_r_share: 0.0,
        rounding_bound_mps: bound,
        mismatches: Vec::new(),
        first_non_step_lines: BTreeMap::new(),
    };
    let mut controller = SpeedController::new();
    let mut kappa_per_m = 0.0;
    let mut last: Last = None;
    for r in rows {
        let kind = classify(r, last);
        *out.kinds.entry(kind).or_default() += 1;
        if kind != RowKind::Step {
            out.first_non_step_lines.entry(kind).or_insert(r.line);
        }
        match kind {
            RowKind::Lost | RowKind::FallbackRepeat => continue,
            RowKind::EstopZeroed => controller.reset(),
            RowKind::HeldZero => controller.seed([0.0, 0.0], [r.e[0], r.e[2]]),
            RowKind::Reseeded => controller.seed([r.u[0], r.u[2]], [r.e[0], r.e[2]]),
            RowKind::Step => {
                let u = controller.step(r.distance_m - p.desired_distance_m, &p.controller);
                kappa_per_m = filtered_curvature(r.angle_deg.to_radians(), kappa_per_m, p);
                let (v_l, v_r) = wheel_speeds(u, kappa_per_m, p.wheel_base_m);
                out.steps += 1;
                let within = |a: f64, b: f64| (a - b).abs() <= TOLERANCE_MPS;
                let ok = [within(u, r.u[0]), within(v_l, r.v_l), within(v_r, r.v_r)];
                out.u0_matched += usize::from(ok[0]);
                out.v_l_matched += usize::from(ok[1]);
                out.v_r_matched += usize::from(ok[2]);
                if ok.contains(&false) {
                    out.mismatches.push(Mismatch {
                        line: r.line,
                        time_s: r.time_s,
                        logged: [r.u[0], r.v_l, r.v_r],
                        recomputed: [u, v_l, v_r],
                        reason: why(r, (u - r.u[0]).abs(), bound, p, kappa_per_m),
                    });
                }
            }
        }
        last = Some((r.u[0], r.e[0]));
    }
    let share = |n: usize| {
        if out.steps == 0 {
            0.0
        } else {
            n as f64 / out.steps as f64
        }
    };
    out.u0_share = share(out.u0_matched);
    out.v_l_share = share(out.v_l_matched);
    out.v_r_share = share(out.v_r_matched);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(line: usize, distance_m: f64, u: [f64; 3], e: [f64; 3]) -> LogRow {
        LogRow {
            line,
            time_s: line as f64 * 0.1,
            angle_deg: 0.0,
            distance_m,
            cluster_size: 100.0,
            v_l: u[0],
            v_r: u[0],
            u,
            e,
        }
    }

    #[test]
    fn rows_are_told_apart_by_the_history_they_log() {
        let first = row(2, 0.385, [0.4, 0.4, 0.0], [0.135, 0.135, 0.0]);
        assert_eq!(classify(&first, None), RowKind::Step);
        let last = Some((0.4, 0.135));
        let next = row(3, 0.386, [0.0, 0.0, 0.4], [0.136, 0.136, 0.135]);
        assert_eq!(classify(&next, last), RowKind::Step);
        let again = row(4, 0.380, [0.4, 0.4, 0.0], [0.135, 0.135, 0.0]);
        assert_eq!(classify(&again, last), RowKind::FallbackRepeat);
        let lost = row(5, -1.0, [0.0; 3], [0.0; 3]);
        assert_eq!(classify(&lost, last), RowKind::Lost);
        let zeroed = row(6, 0.2, [0.0; 3], [0.0; 3]);
        assert_eq!(classify(&zeroed, last), RowKind::EstopZeroed);
        let held = row(7, 0.33, [0.0; 3], [0.083, 0.083, 0.120]);
        assert_eq!(classify(&held, last), RowKind::HeldZero);
        let restart = row(8, 0.33, [0.2, 0.2, 0.1], [0.08, 0.08, 0.07]);
        assert_eq!(classify(&restart, last), RowKind::Reseeded);
    }

    #[test]
    fn the_first_rows_of_test_a_are_the_thesis_controller() {
        // SMR8's first rows (analysis/tests/fixtures/thesis-logs/testA): 0.400 clamped, then
        // 0.000, 0.160, 0.106.
        let rows = [
            row(2, 0.385, [0.4, 0.4, 0.0], [0.135, 0.135, 0.0]),
            row(3, 0.386, [0.0, 0.0, 0.4], [0.136, 0.136, 0.135]),
            row(4, 0.385, [0.16, 0.16, 0.0], [0.135, 0.135, 0.136]),
            row(5, 0.386, [0.106, 0.106, 0.16], [0.136, 0.136, 0.135]),
        ];
        let r = replay("smr8", &rows, &FollowerParams::thesis());
        assert_eq!(r.steps, 4);
        assert_eq!(r.u0_matched, 4, "{:?}", r.mismatches);
        assert!(r.rounding_bound_mps > 0.009 && r.rounding_bound_mps < 0.011);
    }
}
