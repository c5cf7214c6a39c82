//! The URG-04LX model: ray casting walls and other robots at the sensor's real geometry.

use convoy_proto::geom::wrap_angle;
use convoy_proto::{Footprint, Pose2, ScanGeometry, Vec2};

use crate::dynamics::LidarUnit;
use crate::rng::Rng;
use crate::world::{World, ray_segment};

/// Error codes the model reports (values below 20 mean "no return").
pub const NO_ECHO_CODE: u32 = 0;
pub const WEAK_ECHO_CODE: u32 = 1;

/// Sensor parameters; defaults are the URG-04LX of docs/thesis.md section 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LidarSpec {
    pub geometry: ScanGeometry,
    /// Mounting position on the robot (x forward).
    pub mount_x_m: f64,
    pub range_min_mm: u32,
    pub range_max_mm: u32,
    /// Beams this close to grazing (cosine of incidence below this) return a weak echo.
    pub grazing_cos: f64,
}

impl Default for LidarSpec {
    fn default() -> Self {
        Self {
            geometry: ScanGeometry::urg04lx(),
            mount_x_m: convoy_proto::robot::SMR.lidar_x_m,
            range_min_mm: 20,
            range_max_mm: 5600,
            grazing_cos: 0.05,
        }
    }
}

/// Each beam's direction in the sensor's frame, computed once per geometry.
#[derive(Debug, Clone, PartialEq)]
pub struct BeamDirections(Vec<Vec2>);

impl BeamDirections {
    pub fn new(g: &ScanGeometry) -> Self {
        Self(
            (0..g.count)
                .map(|i| Vec2::from_polar(1.0, g.angle_rad(i)))
                .collect(),
        )
    }
}

/// Casts one scan from robot `me`'s LiDAR `unit` into `ranges_mm` (resized to the geometry's
/// beam count); other robots appear as `silhouette` (see [`crate::world::SMR_LIDAR_SILHOUETTE`]).
///
/// Each segment is rasterised over the beams whose directions it spans, so the cost grows
/// with the beams each segment covers rather than with beams times segments.
pub fn scan(
    (spec, unit, beams): (&LidarSpec, &LidarUnit, &BeamDirections),
    world: &World,
    robots: &[Pose2],
    silhouette: &Footprint,
    me: usize,
    rng: &mut Rng,
    ranges_mm: &mut Vec<u32>,
) {
    ranges_mm.clear();
    let Some(&pose) = robots.get(me) else {
        return;
    };
    let g = &spec.geometry;
    let origin = pose.transform(Vec2::new(spec.mount_x_m + unit.offset.x_m, unit.offset.y_m));
    // The direction the sensor calls zero.
    let heading = pose.heading_rad + unit.offset.yaw_deg.to_radians();
    let max_m = f64::from(spec.range_max_mm) / 1000.0;
    // Nearest hit per beam: (distance, |cos| between beam and face normal, a robot's plate).
    let mut hits = vec![(f64::INFINITY, 1.0f64, false); g.count];
    // Each beam's direction in the world: the sensor's table turned by the heading, once per
    // scan (one sine and cosine, not one per beam and segment).
    let (sin_h, cos_h) = heading.sin_cos();
    let dirs: Vec<Vec2> = beams
        .0
        .iter()
        .map(|u| Vec2::new(cos_h * u.x - sin_h * u.y, sin_h * u.x + cos_h * u.y))
        .collect();
    let mut cast = |a: Vec2, b: Vec2, plate: bool| {
        let face = b - a;
        let face_norm = face.norm();
        let rel_a = (a - origin).angle_rad() - heading;
        let span = wrap_angle((b - origin).angle_rad() - (a - origin).angle_rad());
        let first = wrap_angle(rel_a);
        let (lo, hi) = if span >= 0.0 {
            (first, first + span)
        } else {
            (first + span, first)
        };
        for shift in [-std::f64::consts::TAU, 0.0, std::f64::consts::TAU] {
            let i0 = ((lo + shift - g.angle_min_rad) / g.angle_increment_rad)
                .ceil()
                .max(0.0);
            let i1 = ((hi + shift - g.angle_min_rad) / g.angle_increment_rad)
                .floor()
                .min(g.count as f64 - 1.0);
            if i1 < i0 {
                continue;
            }
            let (i0, i1) = (i0 as usize, i1 as usize);
            for (hit, &dir) in hits[i0..=i1].iter_mut().zip(&dirs[i0..=i1]) {
                if let Some(t) = ray_segment(origin, dir, a, b)
                    && t < hit.0
                {
                    *hit = (t, (dir.cross(face) / face_norm).abs(), plate);
                }
            }
        }
    };
    for w in &world.walls {
        cast(w.a, w.b, false);
    }
    // Broad phase: only robots whose bounding circle is within range; of those, only the faces
    // turned towards the sensor (the corners run counter-clockwise, so a face is seen from
    // its right; a ray reaching a back face has crossed a nearer front face first).
    let reach = max_m + silhouette.bounding_radius();
    for (i, other) in robots.iter().enumerate() {
        let d = other.position() - origin;
        if i != me && d.dot(d) < reach * reach {
            let c = silhouette.corners(*other);
            for k in 0..4 {
                let (a, b) = (c[k], c[(k + 1) % 4]);
                if (b - a).cross(origin - a) < 0.0 {
                    cast(a, b, true);
                }
            }
        }
    }
    ranges_mm.extend(hits.iter().map(|&(t, normal_cos, plate)| {
        if !t.is_finite() {
            return NO_ECHO_CODE;
        }
        let mm = t * 1000.0 + unit.noise_sd_mm * rng.normal();
        // Error codes come from the room's dark and oblique surfaces, not the robots' white
        // plates; drawn only where the rate is set, so ideal robots see the same noise as before.
        let dropped = !plate && unit.error_code_rate > 0.0 && rng.uniform() < unit.error_code_rate;
        if normal_cos < spec.grazing_cos || dropped {
            WEAK_ECHO_CODE
        } else if mm > f64::from(spec.range_max_mm) {
            NO_ECHO_CODE
        } else if mm < f64::from(spec.range_min_mm) {
            WEAK_ECHO_CODE
        } else {
            // Nearest millimetre (mm >= range_min_mm > 0 here).
            (mm + 0.5) as u32
        }
    }));
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::{SMR_LIDAR_SILHOUETTE, Segment};

    const NOISELESS: LidarUnit = LidarUnit {
        offset: crate::dynamics::MountOffset {
            x_m: 0.0,
            y_m: 0.0,
            yaw_deg: 0.0,
        },
        noise_sd_mm: 0.0,
        error_code_rate: 0.0,
    };

    /// The straightforward version: every beam against every segment.
    fn brute_force(
        origin: Vec2,
        heading: f64,
        g: &ScanGeometry,
        segs: &[(Vec2, Vec2)],
    ) -> Vec<f64> {
        (0..g.count)
            .map(|i| {
                let dir = Vec2::from_polar(1.0, heading + g.angle_rad(i));
                segs.iter()
                    .filter_map(|(a, b)| ray_segment(origin, dir, *a, *b))
                    .fold(f64::INFINITY, f64::min)
            })
            .collect()
    }

    proptest::proptest! {
        #[test]
        fn rasterised_scan_equals_brute_force(heading in -3.2..3.2f64, walls in proptest::collection::vec((-4.0..4.0f64, -4.0..4.0f64, -4.0..4.0f64, -4.0..4.0f64), 1..12)) {
            let world = World { walls: walls.iter().map(|&(ax, ay, bx, by)| Segment::new(ax, ay, bx, by)).collect() };
            let spec = LidarSpec { grazing_cos: 0.0, range_max_mm: 100_000, ..LidarSpec::default() };
            let pose = Pose2::new(0.1, -0.2, heading);
            let mut out = Vec::new();
            scan((&spec, &NOISELESS, &BeamDirections::new(&spec.geometry)), &world, &[pose], &SMR_LIDAR_SILHOUETTE, 0, &mut Rng::new(1), &mut out);
            let origin = pose.transform(Vec2::new(spec.mount_x_m, 0.0));
            let segs: Vec<(Vec2, Vec2)> = world.walls.iter().map(|w| (w.a, w.b)).collect();
            let want = brute_force(origin, heading, &spec.geometry, &segs);
            let to_mm = |t: f64| match t * 1000.0 {
                _ if !t.is_finite() => NO_ECHO_CODE,
                mm if mm < 20.0 => WEAK_ECHO_CODE,
                mm => mm.round() as u32,
            };
            // Beams that pass exactly through a segment's end point may fall either side.
            let mismatches = out.iter().zip(&want).filter(|(got, want)| **got != to_mm(**want)).count();
            proptest::prop_assert!(mismatches <= 2 * walls.len(), "{} beams differ", mismatches);
        }
    }

    #[test]
    fn sees_a_wall_and_a_robot() {
        let world = World {
            walls: vec![Segment::new(3.0, -10.0, 3.0, 10.0)],
        };
        let robots = [Pose2::new(0.0, 0.0, 0.0), Pose2::new(0.875, 0.0, 0.0)];
        let body = SMR_LIDAR_SILHOUETTE;
        let spec = LidarSpec::default();
        let mut out = Vec::new();
        scan(
            (&spec, &NOISELESS, &BeamDirections::new(&spec.geometry)),
            &world,
            &robots,
            &body,
            0,
            &mut Rng::new(1),
            &mut out,
        );
        assert_eq!(out.len(), 682);
        let front = 384 - 44;
        // Robot rear edge at 0.875 - 0.12 = 0.755, LiDAR at 0.255: 0.5 m.
        assert_eq!(out[front], 500);
        // Beyond the robot's edge the wall at 3 - 0.255 m.
        let side = front + 60;
        let angle = spec.geometry.angle_rad(side);
        assert!((f64::from(out[side]) - 2745.0 / angle.cos()).abs() < 1.5);
        // Straight back there is nothing within range.
        assert_eq!(out[0], NO_ECHO_CODE);
    }
}
