//! 2-D vectors and poses (REP-103: x forward, y left, angles counter-clockwise).

use nalgebra::{Isometry2, Point2, Vector2};
use serde::{Deserialize, Serialize};

/// A point or vector in some frame; the frame is carried by the variable name.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Vec2 {
    pub x: f64,
    pub y: f64,
}

impl Vec2 {
    pub const fn new(x: f64, y: f64) -> Self {
        Self { x, y }
    }
    pub fn from_polar(range: f64, angle_rad: f64) -> Self {
        Self::new(range * angle_rad.cos(), range * angle_rad.sin())
    }
    pub fn norm(self) -> f64 {
        self.x.hypot(self.y)
    }
    pub fn angle_rad(self) -> f64 {
        self.y.atan2(self.x)
    }
    pub fn dot(self, o: Self) -> f64 {
        self.x * o.x + self.y * o.y
    }
    pub fn cross(self, o: Self) -> f64 {
        self.x * o.y - self.y * o.x
    }
    pub fn scale(self, k: f64) -> Self {
        Self::new(self.x * k, self.y * k)
    }
    pub fn rotate(self, angle_rad: f64) -> Self {
        let (s, c) = angle_rad.sin_cos();
        Self::new(c * self.x - s * self.y, s * self.x + c * self.y)
    }
    pub fn dist(self, o: Self) -> f64 {
        (self - o).norm()
    }
}

impl std::ops::Add for Vec2 {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Self::new(self.x + o.x, self.y + o.y)
    }
}

impl std::ops::Sub for Vec2 {
    type Output = Self;
    fn sub(self, o: Self) -> Self {
        Self::new(self.x - o.x, self.y - o.y)
    }
}

/// A planar pose: `parent_from_child`, position of the child origin and its heading.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Pose2 {
    pub x: f64,
    pub y: f64,
    pub heading_rad: f64,
}

impl Pose2 {
    pub const fn new(x: f64, y: f64, heading_rad: f64) -> Self {
        Self { x, y, heading_rad }
    }
    pub fn position(self) -> Vec2 {
        Vec2::new(self.x, self.y)
    }
    /// The same pose as a rigid transform, `parent_from_child`.
    pub fn isometry(self) -> Isometry2<f64> {
        Isometry2::new(Vector2::new(self.x, self.y), self.heading_rad)
    }
    /// `parent_from_child * point_in_child`.
    pub fn transform(self, point_in_child: Vec2) -> Vec2 {
        let p = self.isometry() * Point2::new(point_in_child.x, point_in_child.y);
        Vec2::new(p.x, p.y)
    }
    /// `child_from_parent * point_in_parent`.
    pub fn inverse_transform(self, point_in_parent: Vec2) -> Vec2 {
        let p = self
            .isometry()
            .inverse_transform_point(&Point2::new(point_in_parent.x, point_in_parent.y));
        Vec2::new(p.x, p.y)
    }
}

impl Pose2 {
    /// `parent_from_child * child_from_grandchild`: a pose given in this pose's frame, in the
    /// parent frame.
    pub fn compose(self, child: Pose2) -> Pose2 {
        (self.isometry() * child.isometry()).into()
    }
}

/// A rigid transform as a pose (heading in (-pi, pi]).
impl From<Isometry2<f64>> for Pose2 {
    fn from(iso: Isometry2<f64>) -> Self {
        Pose2::new(
            iso.translation.vector.x,
            iso.translation.vector.y,
            iso.rotation.angle(),
        )
    }
}

/// A robot's rectangular outline in its own frame: `rear_m` behind the origin (the wheel-axle
/// midpoint), `front_m` ahead of it, `half_width_m` to each side.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Footprint {
    pub rear_m: f64,
    pub front_m: f64,
    pub half_width_m: f64,
}

impl Footprint {
    /// Corners in the parent frame, counter-clockwise from rear right.
    pub fn corners(&self, parent_from_robot: Pose2) -> [Vec2; 4] {
        [
            Vec2::new(-self.rear_m, -self.half_width_m),
            Vec2::new(self.front_m, -self.half_width_m),
            Vec2::new(self.front_m, self.half_width_m),
            Vec2::new(-self.rear_m, self.half_width_m),
        ]
        .map(|c| parent_from_robot.transform(c))
    }

    /// Radius of the circle about the origin that holds the outline.
    pub fn bounding_radius(&self) -> f64 {
        self.front_m
            .abs()
            .max(self.rear_m.abs())
            .hypot(self.half_width_m)
    }

    /// Distance between two robots of this outline at `a` and `b` (0 when they overlap): for
    /// two convex outlines that do not overlap it is reached at a corner of one of them.
    pub fn clearance(&self, a: Pose2, b: Pose2) -> f64 {
        let (ca, cb) = (self.corners(a), self.corners(b));
        if quads_overlap(&ca, &cb) {
            return 0.0;
        }
        let ab = cb.iter().map(|&p| self.distance_to(a, p));
        let ba = ca.iter().map(|&p| self.distance_to(b, p));
        ab.chain(ba).fold(f64::INFINITY, f64::min)
    }

    /// Distance from a parent-frame point to the outline (0 inside).
    pub fn distance_to(&self, parent_from_robot: Pose2, point_in_parent: Vec2) -> f64 {
        let p = parent_from_robot.inverse_transform(point_in_parent);
        let dx = (-self.rear_m - p.x).max(p.x - self.front_m).max(0.0);
        let dy = (p.y.abs() - self.half_width_m).max(0.0);
        dx.hypot(dy)
    }
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(angle_rad: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut a = angle_rad % two_pi;
    if a <= -std::f64::consts::PI {
        a += two_pi;
    } else if a > std::f64::consts::PI {
        a -= two_pi;
    }
    a
}

/// Distance from `p` to the segment `a`-`b`, and the closest point on it.
pub fn point_segment_distance(p: Vec2, a: Vec2, b: Vec2) -> (f64, Vec2) {
    let ab = b - a;
    let len2 = ab.dot(ab);
    let t = if len2 > 0.0 {
        ((p - a).dot(ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let q = a + ab.scale(t);
    (p.dist(q), q)
}

/// Whether two convex quadrilaterals overlap (separating axis test).
pub fn quads_overlap(p: &[Vec2; 4], q: &[Vec2; 4]) -> bool {
    for poly in [p, q] {
        for i in 0..4 {
            let edge = poly[(i + 1) % 4] - poly[i];
            let axis = Vec2::new(-edge.y, edge.x);
            let proj = |pts: &[Vec2; 4]| {
                pts.iter().fold((f64::MAX, f64::MIN), |(lo, hi), v| {
                    let d = axis.dot(*v);
                    (lo.min(d), hi.max(d))
                })
            };
            let (a0, a1) = proj(p);
            let (b0, b1) = proj(q);
            if a1 < b0 || b1 < a0 {
                return false;
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn transform_round_trips(x in -10.0..10.0f64, y in -10.0..10.0f64, h in -4.0..4.0f64,
                                 px in -5.0..5.0f64, py in -5.0..5.0f64) {
            let pose = Pose2::new(x, y, h);
            let p = Vec2::new(px, py);
            let back = pose.inverse_transform(pose.transform(p));
            prop_assert!((back.x - px).abs() < 1e-9 && (back.y - py).abs() < 1e-9);
        }

        #[test]
        fn wrap_stays_in_range(a in -100.0..100.0f64) {
            let w = wrap_angle(a);
            prop_assert!(w > -std::f64::consts::PI - 1e-12 && w <= std::f64::consts::PI + 1e-12);
            prop_assert!(((w - a) / std::f64::consts::TAU).fract().abs() < 1e-9
                || (1.0 - ((w - a) / std::f64::consts::TAU).fract().abs()) < 1e-9);
        }

        #[test]
        fn segment_distance_is_no_more_than_endpoints(px in -5.0..5.0f64, py in -5.0..5.0f64,
                                                      ax in -5.0..5.0f64, ay in -5.0..5.0f64,
                                                      bx in -5.0..5.0f64, by in -5.0..5.0f64) {
            let p = Vec2::new(px, py);
            let (a, b) = (Vec2::new(ax, ay), Vec2::new(bx, by));
            let (d, q) = point_segment_distance(p, a, b);
            prop_assert!(d <= p.dist(a) + 1e-12 && d <= p.dist(b) + 1e-12);
            prop_assert!((q.dist(a) + q.dist(b) - a.dist(b)).abs() < 1e-9);
        }
    }
}
