//! The virtual `ulmsserver`: the robot's scans resampled to the thesis's 512-beam layout and
//! pushed as ulmsserver's XML with the robot's odometry pose, to every client that sent
//! `scanpush cmd='scanget'` (once for a plain `scanget`), ten times a second.

use convoy_proto::ScanGeometry;

/// Which URG reading (index into the 682 of steps 44..725) each beam of `to` reads: the
/// nearest step, as the laser server's fixed layout picks from the sensor's finer one.
pub fn resample_indices(from: &ScanGeometry, to: &ScanGeometry) -> Vec<usize> {
    (0..to.count)
        .map(|i| {
            let angle = to.angle_min_rad + to.angle_increment_rad * i as f64;
            let k = ((angle - from.angle_min_rad) / from.angle_increment_rad).round();
            (k.max(0.0) as usize).min(from.count.saturating_sub(1))
        })
        .collect()
}

/// What a client line asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ask {
    /// Every scan from now on.
    Push,
    /// The next scan, once.
    Once,
    /// Nothing the virtual server knows.
    Other,
}

/// Reads one client line.
pub fn ask(line: &str) -> Ask {
    let line = line.trim();
    if line.starts_with("scanpush") && line.contains("scanget") {
        Ask::Push
    } else if line.starts_with("scanget") {
        Ask::Once
    } else {
        Ask::Other
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_512_beams_read_the_nearest_urg_steps() {
        let idx = resample_indices(&ScanGeometry::urg04lx(), &ScanGeometry::thesis_512());
        assert_eq!(idx.len(), 512);
        // -90 deg is step 384 - 256 = 128, index 84; straight ahead (beam 250, 0 deg) step 384.
        assert_eq!(idx[0], 84);
        assert_eq!(idx[250], 384 - 44);
        assert!(idx.windows(2).all(|w| w[1] >= w[0]));
    }

    #[test]
    fn push_and_once_are_told_apart() {
        assert_eq!(ask("scanpush cmd='scanget'"), Ask::Push);
        assert_eq!(ask("scanget"), Ask::Once);
        assert_eq!(ask("laser help"), Ask::Other);
    }
}
