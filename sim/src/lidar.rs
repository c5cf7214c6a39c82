//! The URG-04LX model: ray casting walls and other robots at the sensor's real geometry.

use convoy_proto::{Pose2, ScanGeometry, Vec2};

use crate::rng::Rng;
use crate::world::{Body, World, ray_segment};

/// Error codes the model reports (values below 20 mean "no return").
pub const NO_ECHO_CODE: u32 = 0;
pub const WEAK_ECHO_CODE: u32 = 1;

/// Sensor parameters; defaults are the URG-04LX of thesis.md section 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LidarSpec {
    pub geometry: ScanGeometry,
    /// Mounting position on the robot (x forward).
    pub mount_x_m: f64,
    pub range_min_mm: u32,
    pub range_max_mm: u32,
    pub noise_sd_mm: f64,
    /// Beams this close to grazing (cosine of incidence below this) return a weak echo.
    pub grazing_cos: f64,
}

impl Default for LidarSpec {
    fn default() -> Self {
        Self {
            geometry: ScanGeometry::urg04lx(),
            mount_x_m: 0.255,
            range_min_mm: 20,
            range_max_mm: 5600,
            noise_sd_mm: 10.0,
            grazing_cos: 0.05,
        }
    }
}

/// Casts one scan from robot `me` into `ranges_mm` (resized to the geometry's beam count);
/// other robots appear as `silhouette` (see [`Body::SMR_LIDAR_SILHOUETTE`]).
pub fn scan(
    spec: &LidarSpec,
    world: &World,
    robots: &[Pose2],
    silhouette: &Body,
    me: usize,
    rng: &mut Rng,
    ranges_mm: &mut Vec<u32>,
) {
    let Some(&pose) = robots.get(me) else {
        ranges_mm.clear();
        return;
    };
    let origin = pose.transform(Vec2::new(spec.mount_x_m, 0.0));
    let max_m = f64::from(spec.range_max_mm) / 1000.0;
    let reach = max_m + silhouette.bounding_radius();
    // Only bodies that can be reached, as world-frame edges.
    let mut edges: Vec<(Vec2, Vec2)> = Vec::with_capacity(4 * robots.len());
    for (i, other) in robots.iter().enumerate() {
        if i != me && other.position().dist(origin) < reach {
            let c = silhouette.corners(*other);
            for k in 0..4 {
                edges.push((c[k], c[(k + 1) % 4]));
            }
        }
    }
    ranges_mm.clear();
    for i in 0..spec.geometry.count {
        let dir = Vec2::from_polar(1.0, pose.heading_rad + spec.geometry.angle_rad(i));
        let mut best: Option<(f64, Vec2, Vec2)> = None;
        let walls = world.walls.iter().map(|w| (w.a, w.b));
        for (a, b) in walls.chain(edges.iter().copied()) {
            if let Some(t) = ray_segment(origin, dir, a, b)
                && best.is_none_or(|(bt, _, _)| t < bt)
            {
                best = Some((t, a, b));
            }
        }
        let value = match best {
            None => NO_ECHO_CODE,
            Some((t, a, b)) => {
                let face = b - a;
                let normal_cos = (dir.cross(face) / face.norm()).abs();
                let mm = t * 1000.0 + spec.noise_sd_mm * rng.normal();
                if normal_cos < spec.grazing_cos {
                    WEAK_ECHO_CODE
                } else if mm > f64::from(spec.range_max_mm) {
                    NO_ECHO_CODE
                } else if mm < f64::from(spec.range_min_mm) {
                    WEAK_ECHO_CODE
                } else {
                    mm.round() as u32
                }
            }
        };
        ranges_mm.push(value);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::Segment;

    #[test]
    fn sees_a_wall_and_a_robot() {
        let world = World { walls: vec![Segment::new(3.0, -10.0, 3.0, 10.0)] };
        let robots = [Pose2::new(0.0, 0.0, 0.0), Pose2::new(0.875, 0.0, 0.0)];
        let body = Body::SMR_LIDAR_SILHOUETTE;
        let spec = LidarSpec { noise_sd_mm: 0.0, ..LidarSpec::default() };
        let mut out = Vec::new();
        scan(&spec, &world, &robots, &body, 0, &mut Rng::new(1), &mut out);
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
