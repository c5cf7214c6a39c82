//! Scan geometry from the sensor's own description, and one scan's raw ranges.

use serde::{Deserialize, Serialize};

/// Readings below this many millimetres are URG error codes ("no return"), never ranges.
pub const ERROR_CODE_LIMIT_MM: u32 = 20;

/// Where each beam of a scan points, in the LiDAR frame (0 rad straight ahead, counter-clockwise).
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScanGeometry {
    /// Angle of the first beam of the scan.
    pub angle_min_rad: f64,
    /// Angle between neighbouring beams.
    pub angle_increment_rad: f64,
    /// Number of beams.
    pub count: usize,
}

impl ScanGeometry {
    /// From a SCIP `PP` reply: beams `amin..=amax`, step angle `(s - afrt) * 2 pi / ares`.
    pub fn from_pp(amin: u32, amax: u32, afrt: u32, ares: u32) -> Self {
        let inc = std::f64::consts::TAU / f64::from(ares.max(1));
        Self {
            angle_min_rad: (f64::from(amin) - f64::from(afrt)) * inc,
            angle_increment_rad: inc,
            count: (amax.saturating_sub(amin) + 1) as usize,
        }
    }

    /// The URG-04LX as its PP reply describes it: steps 44..725, front 384, 1024 per revolution.
    pub fn urg04lx() -> Self {
        Self::from_pp(44, 725, 384, 1024)
    }

    /// The thesis's 512-beam layout: theta_i = i * 0.36 - 90 deg.
    pub fn thesis_512() -> Self {
        Self {
            angle_min_rad: (-90.0f64).to_radians(),
            angle_increment_rad: 0.36f64.to_radians(),
            count: 512,
        }
    }

    pub fn angle_rad(&self, index: usize) -> f64 {
        self.angle_min_rad + self.angle_increment_rad * index as f64
    }
}

/// One scan: raw readings in millimetres (values below 20 are error codes) and their geometry.
#[derive(Debug, Clone, Copy)]
pub struct ScanView<'a> {
    pub geometry: &'a ScanGeometry,
    pub ranges_mm: &'a [u32],
}

impl ScanView<'_> {
    /// Range of beam `i` in metres, or `None` for an error code.
    pub fn range_m(&self, i: usize) -> Option<f64> {
        let mm = *self.ranges_mm.get(i)?;
        (mm >= ERROR_CODE_LIMIT_MM).then(|| f64::from(mm) / 1000.0)
    }

    /// Beams actually present (the shorter of the data and the geometry).
    pub fn len(&self) -> usize {
        self.ranges_mm.len().min(self.geometry.count)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urg_geometry_matches_pp() {
        let g = ScanGeometry::urg04lx();
        assert_eq!(g.count, 682);
        assert!((g.angle_rad(384 - 44)).abs() < 1e-12);
        assert!((g.angle_rad(0).to_degrees() + 119.53).abs() < 0.01);
        let t = ScanGeometry::thesis_512();
        assert!((t.angle_rad(250).to_degrees()).abs() < 1e-9);
    }
}
