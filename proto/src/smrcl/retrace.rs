//! A path a robot drove (its odometry, from its start) turned back into a route: simplified to
//! waypoints within a tolerance (Douglas-Peucker), then drawn as straights and `turnr` arcs
//! ([`super::waypoints::draw`]); the tolerance grows until the drawing can be driven.

use super::waypoints::{DrawError, Drawn, MAX_WAYPOINTS, draw};
use crate::{Pose2, Vec2};

/// The tolerances tried, finest first (m): a waypoint is kept where the path strays farther
/// than this from the straight line between its neighbours.
pub const TOLERANCES_M: [f64; 6] = [0.03, 0.05, 0.1, 0.2, 0.4, 0.8];

/// A path shorter than this (m) is no route.
const MIN_LENGTH_M: f64 = 0.1;

/// The route retraced from a path, and the tolerance it took.
#[derive(Debug, Clone, PartialEq)]
pub struct Retraced {
    pub drawn: Drawn,
    pub waypoints: Vec<Vec2>,
    pub tolerance_m: f64,
}

/// Why a path cannot be retraced.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RetraceError {
    #[error("the leader drove {0:.2} m: too short to be a route")]
    TooShort(f64),
    #[error("the path cannot be drawn at any tolerance up to 0.8 m: {0}")]
    Undrawable(DrawError),
}

/// The points of `path` that Douglas-Peucker keeps within `tolerance_m` (ends included).
fn simplify(path: &[Vec2], tolerance_m: f64) -> Vec<Vec2> {
    let mut keep = vec![false; path.len()];
    if let (Some(f), Some(l)) = (keep.first_mut(), path.len().checked_sub(1)) {
        *f = true;
        keep[l] = true;
    }
    let mut spans = vec![(0, path.len().saturating_sub(1))];
    while let Some((a, b)) = spans.pop() {
        if b <= a + 1 {
            continue;
        }
        let (p, q) = (path[a], path[b]);
        let d = q - p;
        let len = d.norm();
        let off = |v: Vec2| {
            if len < 1e-12 {
                (v - p).norm()
            } else {
                (d.x * (v.y - p.y) - d.y * (v.x - p.x)).abs() / len
            }
        };
        let (i, far) = (a + 1..b)
            .map(|i| (i, off(path[i])))
            .fold((a, 0.0), |best, c| if c.1 > best.1 { c } else { best });
        if far > tolerance_m {
            keep[i] = true;
            spans.push((a, i));
            spans.push((i, b));
        }
    }
    path.iter()
        .zip(keep)
        .filter_map(|(v, k)| k.then_some(*v))
        .collect()
}

/// The route a robot starting at `start` drove along `path` (its odometry points, the first
/// at the start), at `speed_mps` with turns of `radius_m`.
pub fn retrace(
    start: Pose2,
    path: &[Vec2],
    speed_mps: f64,
    radius_m: f64,
) -> Result<Retraced, RetraceError> {
    let length: f64 = path.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
    if length < MIN_LENGTH_M {
        return Err(RetraceError::TooShort(length));
    }
    let mut last = DrawError::Empty;
    for tolerance_m in TOLERANCES_M {
        let mut waypoints = simplify(path, tolerance_m);
        // The start is where the robot stands, not a waypoint to go to.
        waypoints.remove(0);
        if waypoints.len() > MAX_WAYPOINTS {
            last = DrawError::TooMany(waypoints.len());
            continue;
        }
        match draw(start, &waypoints, speed_mps, radius_m) {
            Ok(drawn) => {
                return Ok(Retraced {
                    drawn,
                    waypoints,
                    tolerance_m,
                });
            }
            Err(e) => last = e,
        }
    }
    Err(RetraceError::Undrawable(last))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_l_shaped_drive_is_retraced_as_two_straights_and_a_turn() {
        // 2 m ahead, a quarter circle of 0.5 m to the left, 1.5 m on: as odometry at 1 cm.
        let mut path = Vec::new();
        for k in 0..=200 {
            path.push(Vec2::new(f64::from(k) * 0.01, 0.0));
        }
        for k in 1..=50 {
            let a = f64::from(k) / 50.0 * std::f64::consts::FRAC_PI_2;
            path.push(Vec2::new(2.0 + 0.5 * a.sin(), 0.5 - 0.5 * a.cos()));
        }
        for k in 1..=150 {
            path.push(Vec2::new(2.5, 0.5 + f64::from(k) * 0.01));
        }
        let r = retrace(Pose2::default(), &path, 0.3, 0.5).unwrap_or_else(|e| panic!("{e}"));
        assert!(r.drawn.program.contains("turnr 0.5"), "{}", r.drawn.program);
        let plan = crate::smrcl::plan(
            crate::smrcl::parse_program(&r.drawn.program).unwrap_or_default(),
            0.26,
        );
        let end = plan.points.last().copied().unwrap_or_default();
        assert!((end - Vec2::new(2.5, 2.0)).norm() < 0.05, "ends at {end:?}");
        // The driven length: 2 + pi/4 + 1.5 = 4.29 m.
        assert!((plan.length_m - 4.29).abs() < 0.1, "{}", plan.length_m);
    }

    #[test]
    fn standing_still_is_no_route() {
        let path = vec![Vec2::new(0.0, 0.0), Vec2::new(0.01, 0.0)];
        assert!(matches!(
            retrace(Pose2::default(), &path, 0.3, 0.5),
            Err(RetraceError::TooShort(_))
        ));
    }
}
