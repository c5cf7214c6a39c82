//! The 2-D world: walls as segments, robots as oriented rectangles, ray casting and collisions.

use convoy_proto::{Footprint, Vec2};

/// What another robot's LiDAR sees of an SMR: its rear plate ([`convoy_proto::robot::SMR`]).
pub const SMR_LIDAR_SILHOUETTE: Footprint = convoy_proto::robot::SMR.plate;

/// A wall face between two points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    pub a: Vec2,
    pub b: Vec2,
}

impl Segment {
    pub const fn new(ax: f64, ay: f64, bx: f64, by: f64) -> Self {
        Self {
            a: Vec2::new(ax, ay),
            b: Vec2::new(bx, by),
        }
    }
}

/// The four faces of an axis-aligned box, for walls with thickness.
pub fn wall_box(x0: f64, y0: f64, x1: f64, y1: f64) -> [Segment; 4] {
    [
        Segment::new(x0, y0, x1, y0),
        Segment::new(x1, y0, x1, y1),
        Segment::new(x1, y1, x0, y1),
        Segment::new(x0, y1, x0, y0),
    ]
}

/// Distance along a ray from `origin` in unit direction `dir` to a segment, if it hits.
pub fn ray_segment(origin: Vec2, dir: Vec2, a: Vec2, b: Vec2) -> Option<f64> {
    let ab = b - a;
    let denom = dir.cross(ab);
    if denom.abs() < 1e-12 {
        return None;
    }
    let ao = a - origin;
    let t = ao.cross(ab) / denom;
    let u = ao.cross(dir) / denom;
    (t > 0.0 && (0.0..=1.0).contains(&u)).then_some(t)
}

pub use convoy_proto::geom::quads_overlap;

/// Whether a segment crosses a convex quadrilateral's boundary or lies inside it.
pub fn segment_hits_quad(s: &Segment, q: &[Vec2; 4]) -> bool {
    let inside = |p: Vec2| (0..4).all(|i| (q[(i + 1) % 4] - q[i]).cross(p - q[i]) >= 0.0);
    if inside(s.a) || inside(s.b) {
        return true;
    }
    (0..4).any(|i| segments_intersect(s.a, s.b, q[i], q[(i + 1) % 4]))
}

fn segments_intersect(p1: Vec2, p2: Vec2, q1: Vec2, q2: Vec2) -> bool {
    let d1 = (q2 - q1).cross(p1 - q1);
    let d2 = (q2 - q1).cross(p2 - q1);
    let d3 = (p2 - p1).cross(q1 - p1);
    let d4 = (p2 - p1).cross(q2 - p1);
    d1 * d2 < 0.0 && d3 * d4 < 0.0
}

/// The static part of the world.
#[derive(Debug, Clone, Default)]
pub struct World {
    pub walls: Vec<Segment>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use convoy_proto::Pose2;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn ray_hits_where_it_should(ox in -1.0..1.0f64, oy in -1.0..1.0f64, ang in -3.1..3.1f64, d in 0.2..4.0f64) {
            // A long segment perpendicular to the ray at distance d.
            let origin = Vec2::new(ox, oy);
            let dir = Vec2::from_polar(1.0, ang);
            let centre = origin + dir.scale(d);
            let side = Vec2::new(-dir.y, dir.x);
            let t = ray_segment(origin, dir, centre - side, centre + side);
            prop_assert!(t.is_some_and(|t| (t - d).abs() < 1e-9));
            // Behind the origin: no hit.
            let back = origin - dir.scale(d);
            prop_assert!(ray_segment(origin, dir, back - side, back + side).is_none());
        }

        #[test]
        fn body_distance_zero_inside_positive_outside(x in -0.5..0.5f64, y in -0.5..0.5f64, h in -3.0..3.0f64) {
            let pose = Pose2::new(1.0, -2.0, h);
            let b = convoy_proto::robot::SMR.footprint;
            let p_in_robot = Vec2::new(x, y);
            let inside = x >= -b.rear_m && x <= b.front_m && y.abs() <= b.half_width_m;
            let d = b.distance_to(pose, pose.transform(p_in_robot));
            prop_assert_eq!(d == 0.0, inside);
        }

        #[test]
        fn overlap_is_symmetric(dx in -1.0..1.0f64, dy in -1.0..1.0f64, h in -3.0..3.0f64) {
            let a = convoy_proto::robot::SMR.footprint.corners(Pose2::new(0.0, 0.0, 0.0));
            let b = convoy_proto::robot::SMR.footprint.corners(Pose2::new(dx, dy, h));
            prop_assert_eq!(quads_overlap(&a, &b), quads_overlap(&b, &a));
            if dx.hypot(dy) > 2.0 * convoy_proto::robot::SMR.footprint.bounding_radius() {
                prop_assert!(!quads_overlap(&a, &b));
            }
        }
    }

    #[test]
    fn touching_bodies_overlap() {
        let a = convoy_proto::robot::SMR
            .footprint
            .corners(Pose2::new(0.0, 0.0, 0.0));
        let b = convoy_proto::robot::SMR
            .footprint
            .corners(Pose2::new(0.3, 0.0, 0.0));
        assert!(quads_overlap(&a, &b));
        let c = convoy_proto::robot::SMR
            .footprint
            .corners(Pose2::new(0.4, 0.0, 0.0));
        assert!(!quads_overlap(&a, &c));
        assert!(segment_hits_quad(&Segment::new(0.1, -1.0, 0.1, 1.0), &a));
        assert!(!segment_hits_quad(&Segment::new(0.3, -1.0, 0.3, 1.0), &a));
    }
}
