//! Polylines: nearest-point distance (cross-track error) and resampling over sample index.

use convoy_proto::geom::point_segment_distance;
use convoy_proto::{Pose2, Vec2};

/// A path as a polyline, with a coarse grid of segment bounding boxes for fast queries.
#[derive(Debug, Clone)]
pub struct Polyline {
    points: Vec<Vec2>,
    /// Arc length at each point.
    cum_m: Vec<f64>,
    /// Segments grouped in chunks, each with its bounding box.
    chunks: Vec<(Vec2, Vec2, usize, usize)>,
}

const CHUNK: usize = 32;

impl Polyline {
    /// From points in order; consecutive points closer than `min_spacing_m` are dropped.
    pub fn new(points: impl IntoIterator<Item = Vec2>, min_spacing_m: f64) -> Self {
        let mut kept: Vec<Vec2> = Vec::new();
        for p in points {
            if kept.last().is_none_or(|l| l.dist(p) >= min_spacing_m) {
                kept.push(p);
            }
        }
        let mut chunks = Vec::new();
        let segs = kept.len().saturating_sub(1);
        let mut start = 0;
        while start < segs {
            let end = (start + CHUNK).min(segs);
            let (mut lo, mut hi) = (kept[start], kept[start]);
            for p in &kept[start..=end] {
                lo = Vec2::new(lo.x.min(p.x), lo.y.min(p.y));
                hi = Vec2::new(hi.x.max(p.x), hi.y.max(p.y));
            }
            chunks.push((lo, hi, start, end));
            start = end;
        }
        let mut cum_m = Vec::with_capacity(kept.len());
        let mut acc = 0.0;
        for (i, p) in kept.iter().enumerate() {
            if i > 0 {
                acc += p.dist(kept[i - 1]);
            }
            cum_m.push(acc);
        }
        Self {
            points: kept,
            cum_m,
            chunks,
        }
    }

    /// Total length.
    pub fn length_m(&self) -> f64 {
        self.cum_m.last().copied().unwrap_or(0.0)
    }

    /// Arc positions of a track that moves along the path: each point is matched within
    /// `-back_m..+ahead_m` of the previous match, so a path that crosses itself is not
    /// mistaken for its other leg.
    pub fn arc_positions_along(&self, track: &[Vec2], back_m: f64, ahead_m: f64) -> Vec<f64> {
        let mut out = Vec::with_capacity(track.len());
        let mut last: Option<f64> = None;
        for p in track {
            let (s, _) = match last {
                None => self.arc_near(*p, 0, self.points.len().saturating_sub(1)),
                Some(prev) => {
                    let lo = self
                        .cum_m
                        .partition_point(|c| *c < prev - back_m)
                        .saturating_sub(1);
                    let hi = self
                        .cum_m
                        .partition_point(|c| *c <= prev + ahead_m)
                        .min(self.points.len().saturating_sub(1));
                    self.arc_near(*p, lo, hi)
                }
            };
            last = Some(s);
            out.push(s);
        }
        out
    }

    /// Nearest point among segments `lo..hi`: (arc length, distance).
    fn arc_near(&self, p: Vec2, lo: usize, hi: usize) -> (f64, f64) {
        if self.points.len() < 2 {
            return (
                0.0,
                self.points.first().map_or(f64::INFINITY, |q| q.dist(p)),
            );
        }
        let mut best = (0.0, f64::INFINITY);
        for i in lo..hi.max(lo + 1).min(self.points.len() - 1) {
            let (d, q) = point_segment_distance(p, self.points[i], self.points[i + 1]);
            if d < best.1 {
                best = (self.cum_m[i] + q.dist(self.points[i]), d);
            }
        }
        best
    }

    /// The point at arc length `s_m` (straight on beyond either end), heading along the path
    /// there (the chord 5 cm either side).
    pub fn pose_at_arc(&self, s_m: f64) -> Option<Pose2> {
        let n = self.points.len();
        if n < 2 {
            return self.points.first().map(|p| Pose2::new(p.x, p.y, 0.0));
        }
        let at = |s: f64| -> Vec2 {
            let k = self.cum_m.partition_point(|c| *c <= s).clamp(1, n - 1);
            let (a, b) = (self.points[k - 1], self.points[k]);
            let len = self.cum_m[k] - self.cum_m[k - 1];
            let t = if len > 0.0 {
                (s - self.cum_m[k - 1]) / len
            } else {
                0.0
            };
            a + (b - a).scale(t)
        };
        let p = at(s_m);
        let chord = at(s_m + 0.05) - at(s_m - 0.05);
        Some(Pose2::new(p.x, p.y, chord.angle_rad()))
    }

    /// Distance from `p` to the nearest point of the polyline.
    pub fn distance(&self, p: Vec2) -> f64 {
        match self.points.as_slice() {
            [] => f64::INFINITY,
            [only] => p.dist(*only),
            _ => {
                let mut best = f64::INFINITY;
                for &(lo, hi, s, e) in &self.chunks {
                    let dx = (lo.x - p.x).max(p.x - hi.x).max(0.0);
                    let dy = (lo.y - p.y).max(p.y - hi.y).max(0.0);
                    if dx.hypot(dy) >= best {
                        continue;
                    }
                    for i in s..e {
                        let (d, _) = point_segment_distance(p, self.points[i], self.points[i + 1]);
                        best = best.min(d);
                    }
                }
                best
            }
        }
    }
}

/// Resamples a track to `n` points uniformly over its sample index (docs/thesis.md section 8, step 2),
/// interpolating linearly between neighbouring samples.
pub fn resample_by_index(track: &[Vec2], n: usize) -> Vec<Vec2> {
    match track.len() {
        0 => Vec::new(),
        1 => vec![track[0]; n],
        len => (0..n)
            .map(|i| {
                let pos = if n > 1 {
                    i as f64 * (len - 1) as f64 / (n - 1) as f64
                } else {
                    0.0
                };
                let lo = (pos.floor() as usize).min(len - 1);
                let hi = (lo + 1).min(len - 1);
                let f = pos - lo as f64;
                track[lo] + (track[hi] - track[lo]).scale(f)
            })
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn chunked_distance_equals_brute_force(pts in proptest::collection::vec((-5.0..5.0f64, -5.0..5.0f64), 2..200),
                                              px in -6.0..6.0f64, py in -6.0..6.0f64) {
            let points: Vec<Vec2> = pts.iter().map(|&(x, y)| Vec2::new(x, y)).collect();
            let line = Polyline::new(points.clone(), 0.0);
            let p = Vec2::new(px, py);
            let brute = points.windows(2).map(|w| point_segment_distance(p, w[0], w[1]).0).fold(f64::INFINITY, f64::min);
            prop_assert!((line.distance(p) - brute).abs() < 1e-12);
        }

        #[test]
        fn arc_positions_follow_a_loop(n in 20usize..200) {
            // A circle traversed twice: the second lap must not be matched to the first.
            let path: Vec<Vec2> = (0..=2 * n).map(|i| Vec2::from_polar(1.0, i as f64 * std::f64::consts::TAU / n as f64)).collect();
            let line = Polyline::new(path.clone(), 0.0);
            let s = line.arc_positions_along(&path, 0.2, 0.5);
            for w in s.windows(2) {
                prop_assert!(w[1] >= w[0] - 1e-9);
            }
            prop_assert!((s[s.len() - 1] - line.length_m()).abs() < 1e-6);
        }

        #[test]
        fn resampling_keeps_ends(pts in proptest::collection::vec((-5.0..5.0f64, -5.0..5.0f64), 2..50), n in 2usize..600) {
            let track: Vec<Vec2> = pts.iter().map(|&(x, y)| Vec2::new(x, y)).collect();
            let r = resample_by_index(&track, n);
            prop_assert_eq!(r.len(), n);
            prop_assert_eq!(r[0], track[0]);
            prop_assert!(r[n - 1].dist(track[track.len() - 1]) < 1e-9);
        }
    }
}
