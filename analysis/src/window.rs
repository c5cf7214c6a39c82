//! A scoring window in arc length along the leader's path (`--score-from M --score-to M`):
//! each robot's time span inside it, so any figure of the report can be given on a section of
//! the route (the stretch the thesis filmed, say) rather than the whole run.

use convoy_proto::Vec2;

use crate::RunData;
use crate::path::Polyline;

/// Metres of the leader's path from where it started.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArcWindow {
    pub from_m: f64,
    pub to_m: f64,
}

/// Why a window was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("scoring window {from_m} to {to_m} m: {why}")]
pub struct WindowError {
    pub from_m: f64,
    pub to_m: f64,
    pub why: String,
}

impl ArcWindow {
    /// From `from_m` to `to_m` metres of the leader's path (finite, `0 <= from < to`).
    pub fn new(from_m: f64, to_m: f64) -> Result<Self, WindowError> {
        let err = |why: &str| WindowError {
            from_m,
            to_m,
            why: why.to_string(),
        };
        if !(from_m.is_finite() && to_m.is_finite()) {
            return Err(err("both ends must be finite numbers"));
        }
        if from_m < 0.0 {
            return Err(err("the start must not be before the leader's start (0 m)"));
        }
        if to_m <= from_m {
            return Err(err("the end must come after the start"));
        }
        Ok(Self { from_m, to_m })
    }
}

/// How far the leader drove along its own path, from its start to where it ended (m).
pub fn leader_travel_m(run: &RunData, path: &Polyline) -> f64 {
    let Some(leader) = run.robots.first() else {
        return 0.0;
    };
    let track: Vec<Vec2> = leader
        .ground_truth
        .iter()
        .map(|s| s.pose.position())
        .collect();
    let arcs = path.arc_positions_along(&track, 0.3, 1.0);
    match (arcs.first(), arcs.last()) {
        (Some(a), Some(b)) => b - a,
        _ => 0.0,
    }
}

/// A time span, seconds; empty when `from_s > to_s`.
pub type Span = (f64, f64);

/// Each robot's time inside the window: from its first ground-truth sample at or past the
/// window's start to its last at or before the window's end (the path matched along, so a
/// route that crosses itself is not mistaken for its other leg). Empty for a robot that never
/// reached the window; a window that begins beyond the leader's path is refused.
pub fn spans(run: &RunData, path: &Polyline, w: ArcWindow) -> Result<Vec<Span>, WindowError> {
    let arcs: Vec<Vec<f64>> = run
        .robots
        .iter()
        .map(|r| {
            let track: Vec<Vec2> = r.ground_truth.iter().map(|s| s.pose.position()).collect();
            path.arc_positions_along(&track, 0.3, 1.0)
        })
        .collect();
    // The path begins behind the start line: arc length counts from the leader's start.
    let origin_m = arcs.first().and_then(|a| a.first()).copied().unwrap_or(0.0);
    let leader_m = arcs.first().and_then(|a| a.last()).copied().unwrap_or(0.0) - origin_m;
    if w.from_m >= leader_m {
        return Err(WindowError {
            from_m: w.from_m,
            to_m: w.to_m,
            why: format!("it begins beyond the leader's path ({leader_m:.2} m long)"),
        });
    }
    Ok(run
        .robots
        .iter()
        .zip(&arcs)
        .map(|(r, a)| {
            let s = |k: usize| a[k] - origin_m;
            let Some(first) = (0..a.len()).find(|&k| s(k) >= w.from_m) else {
                return (f64::INFINITY, f64::NEG_INFINITY);
            };
            let last = (first..a.len()).rev().find(|&k| s(k) <= w.to_m);
            match last {
                Some(l) => (r.ground_truth[first].t_s, r.ground_truth[l].t_s),
                None => (f64::INFINITY, f64::NEG_INFINITY),
            }
        })
        .collect())
}

/// The run with each follower's records cut to its span (the ground truth is kept whole: the
/// gap to the robot ahead is read from it at the follower's times).
pub fn cut(run: &RunData, spans: &[Span]) -> RunData {
    let mut out = run.clone();
    for (r, &(from_s, to_s)) in out.robots.iter_mut().zip(spans) {
        r.records.retain(|x| x.time_s >= from_s && x.time_s <= to_s);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_are_checked() {
        assert!(ArcWindow::new(2.0, 10.0).is_ok());
        for (a, b) in [
            (5.0, 5.0),
            (6.0, 5.0),
            (-1.0, 5.0),
            (f64::NAN, 5.0),
            (0.0, f64::INFINITY),
        ] {
            let e = ArcWindow::new(a, b).unwrap_err();
            assert!(e.to_string().starts_with("scoring window"), "{e}");
        }
    }
}
