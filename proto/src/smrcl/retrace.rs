//! A path a robot drove (its odometry, from its start) turned back into a route: cut where it
//! starts or stops turning, each piece a `drive` or a `turnr` of its own heading change, no
//! tighter than the radius a follower follows.

use std::fmt::Write as _;

use super::waypoints::{MAX_WAYPOINTS, MIN_RADIUS_M};
use crate::geom::wrap_angle;
use crate::{Pose2, Vec2};

/// The path is read at points this far apart (m): odometry jitter below it is not a turn.
const SPACING_M: f64 = 0.04;
/// A stretch turning less than this per metre (rad/m, a radius over 10 m) drives straight.
const STRAIGHT_PER_M: f64 = 0.1;
/// Pieces shorter than this (m) join the piece before them.
const MIN_PIECE_M: f64 = 0.15;
/// A piece turning less than this (rad, about 1 deg) is a straight.
const MIN_TURN_RAD: f64 = 0.017;
/// A path shorter than this (m) is no route.
const MIN_LENGTH_M: f64 = 0.1;

/// The route retraced from a path.
#[derive(Debug, Clone, PartialEq)]
pub struct Retraced {
    pub program: String,
    /// The `drive` and `turnr` statements in it.
    pub statements: usize,
    /// The tightest turn the path made (m of radius), None if it drove straight: a route
    /// turns no tighter than [`MIN_RADIUS_M`], so a tighter turn is driven wider.
    pub tightest_m: Option<f64>,
}

/// Why a path cannot be retraced.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RetraceError {
    #[error("the leader drove {0:.2} m: too short to be a route")]
    TooShort(f64),
    #[error("the path turns {0} times: more than a route of {MAX_WAYPOINTS} pieces holds")]
    TooMany(usize),
    #[error("a point of the path is not a finite number")]
    NotFinite,
}

/// A stretch of the path: its length and the heading change along it (rad, left positive).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Piece {
    length_m: f64,
    turn_rad: f64,
}

impl Piece {
    fn straight(&self) -> bool {
        self.turn_rad.abs() < STRAIGHT_PER_M * self.length_m.max(SPACING_M)
    }
}

/// The path's points every [`SPACING_M`] along it (interpolated), from the first; the last
/// point too.
fn resample(path: &[Vec2]) -> Vec<Vec2> {
    let mut out: Vec<Vec2> = path.first().copied().into_iter().collect();
    // How far along the current chord the next point lies.
    let mut due_m = SPACING_M;
    for w in path.windows(2) {
        let (a, d) = (w[0], w[1] - w[0]);
        let len = d.norm();
        let mut at_m = due_m;
        while at_m <= len {
            out.push(a + d.scale(at_m / len));
            at_m += SPACING_M;
        }
        due_m = at_m - len;
    }
    if let (Some(&last), Some(&kept)) = (path.last(), out.last())
        && last.dist(kept) > 1e-9
    {
        out.push(last);
    }
    out
}

/// The path from a robot heading `start_heading_rad` cut into pieces that each turn one way
/// or drive straight, short pieces joined to the one before. Each point's heading change
/// counts with the half of each chord beside it, so an arc's piece has the arc's length.
fn pieces(points: &[Vec2], start_heading_rad: f64) -> Vec<Piece> {
    let mut heading = start_heading_rad;
    let mut before_m = 0.0;
    let mut steps = Vec::with_capacity(points.len());
    for w in points.windows(2) {
        let c = w[1] - w[0];
        let turn_rad = wrap_angle(c.angle_rad() - heading);
        // A chord backwards (the wheels settling back as the robot stops, or a reverse) is
        // no part of a forward route: left out, the heading kept.
        if turn_rad.abs() > std::f64::consts::FRAC_PI_2 {
            continue;
        }
        steps.push(Piece {
            length_m: (before_m + c.norm()) / 2.0,
            turn_rad,
        });
        heading = c.angle_rad();
        before_m = c.norm();
    }
    let last = Piece {
        length_m: before_m / 2.0,
        turn_rad: 0.0,
    };
    let mut out: Vec<Piece> = Vec::new();
    for step in steps.into_iter().chain(std::iter::once(last)) {
        let same = out.last().is_some_and(|p| {
            p.straight() == step.straight()
                && (p.straight() || p.turn_rad.signum() == step.turn_rad.signum())
        });
        match out.last_mut() {
            Some(p) if same || p.length_m < MIN_PIECE_M => {
                p.length_m += step.length_m;
                p.turn_rad += step.turn_rad;
            }
            _ => out.push(step),
        }
    }
    // A short last piece joins the one before it too.
    if out.len() > 1
        && out.last().is_some_and(|p| p.length_m < MIN_PIECE_M)
        && let Some(p) = out.pop()
        && let Some(q) = out.last_mut()
    {
        q.length_m += p.length_m;
        q.turn_rad += p.turn_rad;
    }
    out
}

/// The route a robot starting at `start` drove along `path` (its odometry points, the first
/// at the start), at `speed_mps`: each piece of it a `drive` of its length or a `turnr` of its
/// heading change, at the radius it drove (`min_radius_m` at the tightest, and never under
/// [`MIN_RADIUS_M`]).
pub fn retrace(
    start: Pose2,
    path: &[Vec2],
    speed_mps: f64,
    min_radius_m: f64,
) -> Result<Retraced, RetraceError> {
    if path.iter().any(|p| !(p.x.is_finite() && p.y.is_finite())) {
        return Err(RetraceError::NotFinite);
    }
    let length: f64 = path.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
    if length < MIN_LENGTH_M {
        return Err(RetraceError::TooShort(length));
    }
    let pieces = pieces(&resample(path), start.heading_rad);
    if pieces.len() > MAX_WAYPOINTS {
        return Err(RetraceError::TooMany(pieces.len()));
    }
    let radius_floor_m = min_radius_m.max(MIN_RADIUS_M);
    let mut program = String::from("ignoreobstacles\n");
    let mut tightest_m: Option<f64> = None;
    let mut statements = 0;
    for p in &pieces {
        if p.turn_rad.abs() < MIN_TURN_RAD {
            let _ = writeln!(
                program,
                "drive @v{speed_mps} :($drivendist > {:.3})",
                p.length_m
            );
        } else {
            let driven_m = p.length_m / p.turn_rad.abs();
            tightest_m = Some(tightest_m.map_or(driven_m, |t| t.min(driven_m)));
            let _ = writeln!(
                program,
                "turnr {:.3} {:.3} @v{speed_mps}",
                driven_m.max(radius_floor_m),
                p.turn_rad.to_degrees()
            );
        }
        statements += 1;
    }
    program.push_str("stop\n");
    Ok(Retraced {
        program,
        statements,
        tightest_m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::smrcl::{parse_program, plan};

    /// `path` from the origin heading along x: straight `a` m, an arc of `radius` m through
    /// `turn_rad`, straight `b` m, at 1 cm.
    fn drive(a: f64, radius: f64, turn_rad: f64, b: f64) -> Vec<Vec2> {
        let mut path = Vec::new();
        let steps = |m: f64| (m / 0.01).round() as u32;
        for k in 0..=steps(a) {
            path.push(Vec2::new(f64::from(k) * 0.01, 0.0));
        }
        let n = steps(radius * turn_rad.abs()).max(1);
        let side = turn_rad.signum();
        for k in 1..=n {
            let t = f64::from(k) / f64::from(n) * turn_rad.abs();
            path.push(Vec2::new(
                a + radius * t.sin(),
                side * radius * (1.0 - t.cos()),
            ));
        }
        let end = *path.last().unwrap_or(&Vec2::default());
        for k in 1..=steps(b) {
            let d = f64::from(k) * 0.01;
            path.push(end + Vec2::new(turn_rad.cos(), turn_rad.sin()).scale(d));
        }
        path
    }

    fn end_of(program: &str) -> (Vec2, f64) {
        let p = plan(parse_program(program).unwrap_or_default(), 0.26);
        assert!(p.complete, "{program}");
        (p.points.last().copied().unwrap_or_default(), p.length_m)
    }

    #[test]
    fn an_l_shaped_drive_is_retraced_as_two_straights_and_a_turn() {
        let path = drive(2.0, 0.5, std::f64::consts::FRAC_PI_2, 1.5);
        let r = retrace(Pose2::default(), &path, 0.3, 0.3).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(r.statements, 3, "{}", r.program);
        let (end, length) = end_of(&r.program);
        assert!((end - Vec2::new(2.5, 2.0)).norm() < 0.05, "ends at {end:?}");
        // The driven length: 2 + pi/4 + 1.5 = 4.29 m.
        assert!((length - 4.29).abs() < 0.1, "{length}");
    }

    #[test]
    fn a_u_turn_at_the_hand_limits_is_retraced_at_its_own_radius() {
        // 0.3 m/s at 1 rad/s: a 0.3 m radius, turning back 172 deg, then 2 m back.
        let path = drive(3.0, 0.3, 3.0, 2.0);
        let r = retrace(Pose2::default(), &path, 0.3, 0.3).unwrap_or_else(|e| panic!("{e}"));
        let tight = r.tightest_m.unwrap_or_default();
        println!("{}", r.program);
        assert!((tight - 0.3).abs() < 0.03, "{tight}: {}", r.program);
        let (end, _) = end_of(&r.program);
        let want = *path.last().unwrap_or(&Vec2::default());
        assert!(
            (end - want).norm() < 0.1,
            "ends at {end:?}, drove to {want:?}"
        );
    }

    #[test]
    fn the_wheels_settling_back_at_the_stop_are_no_turn() {
        let mut path = drive(2.0, 0.5, std::f64::consts::FRAC_PI_2, 1.0);
        // Stopped, the wheels overshoot back 6 cm (the plant is underdamped).
        let end = *path.last().unwrap_or(&Vec2::default());
        for k in 1..=6 {
            path.push(end - Vec2::new(0.0, 0.01 * f64::from(k)));
        }
        let r = retrace(Pose2::default(), &path, 0.3, 0.3).unwrap_or_else(|e| panic!("{e}"));
        let turned_deg: f64 = r
            .program
            .lines()
            .filter_map(|l| l.strip_prefix("turnr "))
            .filter_map(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
            .sum();
        assert!((turned_deg - 90.0).abs() < 2.0, "{}", r.program);
        let (at, _) = end_of(&r.program);
        assert!((at - end).norm() < 0.08, "ends at {at:?}, not {end:?}");
    }

    #[test]
    fn a_turn_tighter_than_a_follower_follows_is_driven_wider() {
        let path = drive(1.0, 0.15, std::f64::consts::FRAC_PI_2, 1.0);
        let r = retrace(Pose2::default(), &path, 0.3, 0.3).unwrap_or_else(|e| panic!("{e}"));
        assert!(r.program.contains("turnr 0.300 90"), "{}", r.program);
    }

    #[test]
    fn standing_still_is_no_route() {
        let path = vec![Vec2::new(0.0, 0.0), Vec2::new(0.01, 0.0)];
        assert!(matches!(
            retrace(Pose2::default(), &path, 0.3, 0.5),
            Err(RetraceError::TooShort(_))
        ));
        let bad = vec![Vec2::new(0.0, 0.0), Vec2::new(f64::NAN, 0.0)];
        assert_eq!(
            retrace(Pose2::default(), &bad, 0.3, 0.5),
            Err(RetraceError::NotFinite)
        );
    }
}
