//! The path a route would drive on an ideal robot: the SMR-CL interpreter on a unicycle with
//! wheels that follow their commands at once, from the leader's start (the origin, facing +x).
//! The dashboard draws it before a run starts; the real path differs by the wheels' lag.

use super::interpreter::{Interpreter, Sensors};
use super::program::Statement;
use crate::{Pose2, Vec2};

/// mrc's sample time.
const DT_S: f64 = 0.01;
/// A route still going after this long (a condition never met) is cut off here.
pub const MAX_PLAN_S: f64 = 600.0;
/// Points are kept this far apart.
const SPACING_M: f64 = 0.02;

/// The planned path of `program`: points every 2 cm, its length and how long it drives.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    pub points: Vec<Vec2>,
    /// Per point: the heading there and the route's statement running (1-based).
    pub headings_rad: Vec<f64>,
    pub statements: Vec<usize>,
    pub length_m: f64,
    pub duration_s: f64,
    /// The route ended by itself (not cut off at [`MAX_PLAN_S`]).
    pub complete: bool,
}

pub fn plan(program: Vec<Statement>, wheel_base_m: f64) -> Plan {
    let mut mrc = Interpreter::with_program(program, wheel_base_m);
    let mut pose = Pose2::default();
    let mut velocity_mps = 0.0;
    let mut points = vec![pose.position()];
    let mut headings_rad = vec![pose.heading_rad];
    let mut statements = vec![0];
    let mut length_m = 0.0;
    let mut t = 0.0;
    let mut last_moving_s = 0.0;
    while t < MAX_PLAN_S && !mrc.is_done() {
        let (l, r) = mrc.step(
            DT_S,
            Sensors {
                odom: pose,
                velocity_mps,
                time_s: t,
            },
        );
        velocity_mps = (l + r) / 2.0;
        let turn = (r - l) / wheel_base_m * DT_S;
        let heading = pose.heading_rad + turn / 2.0;
        let step = velocity_mps * DT_S;
        pose = Pose2::new(
            pose.x + step * heading.cos(),
            pose.y + step * heading.sin(),
            pose.heading_rad + turn,
        );
        length_m += step.abs();
        if step.abs() > 0.0 {
            last_moving_s = t;
        }
        if points
            .last()
            .is_some_and(|p| p.dist(pose.position()) >= SPACING_M)
        {
            points.push(pose.position());
            headings_rad.push(pose.heading_rad);
            statements.push(mrc.current_statement());
        }
        t += DT_S;
    }
    points.push(pose.position());
    headings_rad.push(pose.heading_rad);
    statements.push(mrc.current_statement());
    Plan {
        points,
        headings_rad,
        statements,
        length_m,
        duration_s: last_moving_s,
        complete: mrc.is_done(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_straight_then_a_left_turn() {
        let program = crate::smrcl::parse_program("fwd 1 @v0.2\nturn 90 @v0.2\nfwd 0.5 @v0.2\n")
            .unwrap_or_else(|e| panic!("{e}"));
        let p = plan(program, crate::robot::SMR.wheel_base_m);
        assert!(p.complete);
        let end = p.points.last().copied().unwrap_or_default();
        assert!(
            (end.x - 1.0).abs() < 0.05 && (end.y - 0.5).abs() < 0.05,
            "{end:?}"
        );
        assert!((p.length_m - 1.5).abs() < 0.05, "{}", p.length_m);
    }
}
