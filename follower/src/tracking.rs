//! The robot ahead as a track: its rear plate fitted in a scan, and a constant-velocity Kalman filter.

use convoy_proto::{ScanView, Vec2};
use nalgebra::{Matrix2, Matrix2x4, Matrix4, Vector2, Vector4};

/// A straight plate fitted to one cluster's beams (LiDAR frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlateFit {
    /// The middle of the plate's visible extent.
    pub center_lidar_m: Vec2,
    /// Unit normal pointing away from the LiDAR (the robot ahead's heading, if it is its rear plate).
    pub normal_lidar: Vec2,
    /// Visible length along the plate.
    pub extent_m: f64,
    /// RMS distance of the beams from the fitted line.
    pub residual_m: f64,
}

/// Runs of consecutive beams with ranges in `(min, max]` and no jump larger than `jump_m`
/// between neighbours, as (first index, count): objects, split from what is behind them.
pub fn segments(
    scan: &ScanView<'_>,
    min_m: f64,
    max_m: f64,
    jump_m: f64,
    out: &mut Vec<(usize, usize)>,
) {
    out.clear();
    let mut run: Option<(usize, usize, f64)> = None; // (first, count, last range)
    for i in 0..scan.len() {
        let r = scan.range_m(i).filter(|r| *r > min_m && *r <= max_m);
        run = match (run, r) {
            (Some((first, count, last)), Some(r)) if (r - last).abs() <= jump_m => {
                Some((first, count + 1, r))
            }
            (prev, r) => {
                if let Some((first, count, _)) = prev {
                    out.push((first, count));
                }
                r.map(|r| (i, 1, r))
            }
        };
    }
    if let Some((first, count, _)) = run {
        out.push((first, count));
    }
}

/// Each beam's direction for one scan geometry, so a scan's points need no trigonometry.
#[derive(Debug, Clone, Default)]
pub struct BeamTable {
    key: (u64, u64, usize, u64),
    unit: Vec<Vec2>,
}

impl BeamTable {
    fn for_geometry(&mut self, g: &convoy_proto::ScanGeometry, yaw_rad: f64) -> &[Vec2] {
        let key = (
            g.angle_min_rad.to_bits(),
            g.angle_increment_rad.to_bits(),
            g.count,
            yaw_rad.to_bits(),
        );
        if key != self.key || self.unit.len() != g.count {
            self.key = key;
            self.unit = (0..g.count)
                .map(|i| Vec2::from_polar(1.0, g.angle_rad(i) + yaw_rad))
                .collect();
        }
        &self.unit
    }
}

/// Every beam's end point in the LiDAR frame (None for an error code), computed once a scan;
/// `yaw_rad` is how far the sensor's zero direction is turned from the robot's forward
/// (its mounting calibration), so the points come out aligned with the robot.
pub fn scan_points(
    scan: &ScanView<'_>,
    table: &mut BeamTable,
    yaw_rad: f64,
    out: &mut Vec<Option<Vec2>>,
) {
    let unit = table.for_geometry(scan.geometry, yaw_rad);
    out.clear();
    out.extend((0..scan.len()).map(|i| Some(unit.get(i)?.scale(scan.range_m(i)?))));
}

/// Total-least-squares line through one segment's beam end points (error codes skipped).
pub fn fit_plate(beams: &[Option<Vec2>]) -> Option<PlateFit> {
    let points = beams.iter().flatten().copied();
    let (mut n, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for p in points.clone() {
        n += 1.0;
        sx += p.x;
        sy += p.y;
    }
    if n < 3.0 {
        return None;
    }
    let mean = Vec2::new(sx / n, sy / n);
    let (mut cxx, mut cxy, mut cyy) = (0.0, 0.0, 0.0);
    for p in points.clone() {
        let d = p - mean;
        cxx += d.x * d.x;
        cxy += d.x * d.y;
        cyy += d.y * d.y;
    }
    // Direction of the largest spread.
    let angle = 0.5 * (2.0 * cxy).atan2(cxx - cyy);
    let along = Vec2::from_polar(1.0, angle);
    let mut normal = Vec2::new(-along.y, along.x);
    let (mut lo, mut hi, mut ss) = (f64::INFINITY, f64::NEG_INFINITY, 0.0);
    for p in points {
        let d = p - mean;
        let t = d.dot(along);
        lo = lo.min(t);
        hi = hi.max(t);
        ss += d.dot(normal).powi(2);
    }
    let center = mean + along.scale((lo + hi) / 2.0);
    if normal.dot(center) < 0.0 {
        normal = normal.scale(-1.0);
    }
    Some(PlateFit {
        center_lidar_m: center,
        normal_lidar: normal,
        extent_m: hi - lo,
        residual_m: (ss / n).sqrt(),
    })
}

/// Constant-velocity Kalman filter on a position in the plane: state (x, y, vx, vy).
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    /// State: position (x, y) and velocity (vx, vy) in the odometry frame.
    x: Vector4<f64>,
    /// Its covariance.
    p: Matrix4<f64>,
    time_s: f64,
}

/// The measurement picks the position out of the state.
fn h() -> Matrix2x4<f64> {
    Matrix2x4::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0)
}

impl Track {
    pub fn new(position: Vec2, time_s: f64, position_sd_m: f64) -> Self {
        let var = position_sd_m * position_sd_m;
        // Unknown speed: up to about 0.5 m/s.
        let p = Matrix4::from_diagonal(&Vector4::new(var, var, 0.25, 0.25));
        Self {
            x: Vector4::new(position.x, position.y, 0.0, 0.0),
            p,
            time_s,
        }
    }

    pub fn position(&self) -> Vec2 {
        Vec2::new(self.x[0], self.x[1])
    }

    pub fn velocity(&self) -> Vec2 {
        Vec2::new(self.x[2], self.x[3])
    }

    /// The position predicted at `time_s`, without changing the filter.
    pub fn predicted(&self, time_s: f64) -> Vec2 {
        let dt = (time_s - self.time_s).max(0.0);
        self.position() + self.velocity().scale(dt)
    }

    /// Moves the state to `time_s` under white acceleration of density `accel_noise` (m/s^2):
    /// x = F x, P = F P F^T + Q with F = [[I, dt I], [0, I]].
    pub fn predict(&mut self, time_s: f64, accel_noise: f64) {
        let dt = (time_s - self.time_s).max(0.0);
        self.time_s = time_s;
        if dt == 0.0 {
            return;
        }
        let mut f = Matrix4::identity();
        f[(0, 2)] = dt;
        f[(1, 3)] = dt;
        let q = accel_noise * accel_noise;
        let (q11, q12, q22) = (q * dt.powi(4) / 4.0, q * dt.powi(3) / 2.0, q * dt * dt);
        let mut noise = Matrix4::zeros();
        for k in 0..2 {
            noise[(k, k)] = q11;
            noise[(k, k + 2)] = q12;
            noise[(k + 2, k)] = q12;
            noise[(k + 2, k + 2)] = q22;
        }
        self.x = f * self.x;
        self.p = f * self.p * f.transpose() + noise;
    }

    /// Fuses a position measurement with standard deviation `sd_m`:
    /// S = H P H^T + R, K = P H^T S^-1, x += K (z - H x), P = (I - K H) P.
    pub fn update(&mut self, z: Vec2, sd_m: f64) {
        let h = h();
        let s = h * self.p * h.transpose() + Matrix2::identity() * (sd_m * sd_m);
        if s.determinant().abs() < 1e-18 {
            return;
        }
        let Some(s_inv) = s.try_inverse() else {
            return;
        };
        let k = self.p * h.transpose() * s_inv;
        let innovation = Vector2::new(z.x, z.y) - h * self.x;
        self.x += k * innovation;
        self.p = (Matrix4::identity() - k * h) * self.p;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use convoy_proto::ScanGeometry;

    /// Beams hitting a plate of `width` centred at `center`, facing along `normal_deg`.
    fn plate_scan(g: &ScanGeometry, center: Vec2, normal_deg: f64, width: f64) -> Vec<u32> {
        let n = Vec2::from_polar(1.0, normal_deg.to_radians());
        let along = Vec2::new(-n.y, n.x);
        (0..g.count)
            .map(|i| {
                let d = Vec2::from_polar(1.0, g.angle_rad(i));
                let denom = d.dot(n);
                if denom <= 1e-9 {
                    return 0;
                }
                let t = center.dot(n) / denom;
                let hit = d.scale(t);
                if (hit - center).dot(along).abs() <= width / 2.0 {
                    (t * 1000.0).round() as u32
                } else {
                    0
                }
            })
            .collect()
    }

    #[test]
    fn a_turned_plate_gives_its_centre_and_normal() {
        let g = ScanGeometry::urg04lx();
        for (c, deg) in [
            (Vec2::new(0.5, 0.0), 0.0),
            (Vec2::new(0.6, 0.2), 30.0),
            (Vec2::new(0.4, -0.3), -45.0),
        ] {
            let mm = plate_scan(&g, c, deg, 0.26);
            let scan = ScanView {
                geometry: &g,
                ranges_mm: &mm,
            };
            let first = mm.iter().position(|r| *r > 0).unwrap_or(0);
            let count = mm.iter().filter(|r| **r > 0).count();
            let mut points = Vec::new();
            scan_points(&scan, &mut BeamTable::default(), 0.0, &mut points);
            let fit = fit_plate(&points[first..first + count]).unwrap_or_else(|| panic!("no fit"));
            assert!(fit.center_lidar_m.dist(c) < 0.004, "{c:?} {deg}: {fit:?}");
            assert!(
                (fit.normal_lidar.angle_rad().to_degrees() - deg).abs() < 1.5,
                "{fit:?}"
            );
            assert!((fit.extent_m - 0.26).abs() < 0.01);
        }
    }

    #[test]
    fn segments_split_at_range_jumps_and_gaps() {
        let g = ScanGeometry::urg04lx();
        let mut mm = vec![0u32; g.count];
        mm[100..130].fill(500);
        mm[130..160].fill(1200);
        mm[200..210].fill(800);
        mm[210] = 0;
        mm[211..220].fill(800);
        let scan = ScanView {
            geometry: &g,
            ranges_mm: &mm,
        };
        let mut out = Vec::new();
        segments(&scan, 0.1, 1.5, 0.06, &mut out);
        assert_eq!(out, vec![(100, 30), (130, 30), (200, 10), (211, 9)]);
    }

    #[test]
    fn the_filter_learns_a_constant_velocity() {
        let mut t = Track::new(Vec2::new(0.0, 0.0), 0.0, 0.01);
        for k in 1..=50 {
            let time = f64::from(k) * 0.1;
            t.predict(time, 0.5);
            t.update(Vec2::new(0.3 * time, 0.1 * time), 0.005);
        }
        assert!(
            (t.velocity().x - 0.3).abs() < 0.01 && (t.velocity().y - 0.1).abs() < 0.01,
            "{:?}",
            t.x
        );
        assert!(t.predicted(5.5).dist(Vec2::new(1.65, 0.55)) < 0.01);
    }
}
