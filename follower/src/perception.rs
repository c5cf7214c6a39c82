//! Finding the robot ahead in one scan (docs/thesis.md section 4): range window, clusters, selection.

use convoy_proto::{FollowerParams, Projection, ScanView, Selection, Vec2};

/// One group of consecutive beams inside the range window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cluster {
    pub first_index: usize,
    pub count: u32,
    /// Mean of the beams' angles and ranges.
    pub centroid_angle_rad: f64,
    pub centroid_range_m: f64,
    /// The closest beam, P_d.
    pub closest_in_lidar: Vec2,
    /// The point the follower steers on (centroid or M'), LiDAR frame.
    pub target_in_lidar: Vec2,
}

impl Cluster {
    pub fn target_angle_rad(&self) -> f64 {
        self.target_in_lidar.angle_rad()
    }
    pub fn target_range_m(&self) -> f64 {
        self.target_in_lidar.norm()
    }
}

/// Clustering with a reusable buffer, so a step allocates nothing once warmed up.
#[derive(Debug, Clone, Default)]
pub struct Perception {
    clusters: Vec<Cluster>,
}

#[derive(Default)]
struct Acc {
    first: usize,
    count: u32,
    sum_angle: f64,
    sum_range: f64,
    closest_range: f64,
    closest_angle: f64,
}

impl Perception {
    pub fn new() -> Self {
        Self {
            clusters: Vec::with_capacity(64),
        }
    }

    /// Clusters of the last call to [`Perception::find_clusters`].
    pub fn clusters(&self) -> &[Cluster] {
        &self.clusters
    }

    /// Steps 1-5: range window, grouping, minimum size, centroid and projection.
    pub fn find_clusters(&mut self, scan: &ScanView<'_>, p: &FollowerParams) -> &[Cluster] {
        self.clusters.clear();
        let mut acc: Option<Acc> = None;
        for i in 0..scan.len() {
            let kept = scan
                .range_m(i)
                .filter(|r| *r > p.range_min_m && *r <= p.range_max_m);
            match (kept, acc.as_mut()) {
                (Some(r), Some(a)) => {
                    let angle = scan.geometry.angle_rad(i);
                    a.count += 1;
                    a.sum_angle += angle;
                    a.sum_range += r;
                    if r < a.closest_range {
                        a.closest_range = r;
                        a.closest_angle = angle;
                    }
                }
                (Some(r), None) => {
                    let angle = scan.geometry.angle_rad(i);
                    acc = Some(Acc {
                        first: i,
                        count: 1,
                        sum_angle: angle,
                        sum_range: r,
                        closest_range: r,
                        closest_angle: angle,
                    });
                }
                (None, _) => {
                    if let Some(a) = acc.take() {
                        self.close(a, p);
                    }
                }
            }
        }
        if let Some(a) = acc.take() {
            self.close(a, p);
        }
        &self.clusters
    }

    fn close(&mut self, a: Acc, p: &FollowerParams) {
        if a.count < p.cluster_min {
            return;
        }
        let n = f64::from(a.count);
        let angle = a.sum_angle / n;
        let range = a.sum_range / n;
        let centroid = Vec2::from_polar(range, angle);
        let closest = Vec2::from_polar(a.closest_range, a.closest_angle);
        let target = match p.projection {
            Projection::Centroid => centroid,
            Projection::MPrime => centroid.scale(1.5) - closest.scale(0.5),
        };
        self.clusters.push(Cluster {
            first_index: a.first,
            count: a.count,
            centroid_angle_rad: angle,
            centroid_range_m: range,
            closest_in_lidar: closest,
            target_in_lidar: target,
        });
    }

    /// Step 6: the cluster to follow, given the search angle `phi_rad`.
    pub fn select(
        &self,
        phi_rad: f64,
        beam_spacing_rad: f64,
        p: &FollowerParams,
    ) -> Option<&Cluster> {
        let window = p.search_window_deg.to_radians();
        let candidates = self.clusters.iter().filter(|c| {
            c.count <= p.cluster_max && (c.target_angle_rad() - phi_rad).abs() <= window
        });
        let cost = |c: &Cluster| match p.selection {
            Selection::NearestAngle => (c.target_angle_rad() - phi_rad).abs(),
            Selection::Score => {
                let range = c.target_range_m();
                let expected = expected_beams(range, beam_spacing_rad, p.target_half_width_m);
                range
                    + p.score_weight_angle * (c.target_angle_rad() - phi_rad).abs()
                    + p.score_weight_count * (f64::from(c.count) - expected).abs()
            }
        };
        candidates.min_by(|a, b| cost(a).total_cmp(&cost(b)))
    }
}

/// N_expected(d) = 2 atan(half_width / d) / beam spacing.
pub fn expected_beams(range_m: f64, beam_spacing_rad: f64, half_width_m: f64) -> f64 {
    2.0 * (half_width_m / range_m.max(1e-3)).atan() / beam_spacing_rad
}

/// Step 9: anything within the e-stop window straight ahead.
pub fn estop_triggered(scan: &ScanView<'_>, p: &FollowerParams) -> bool {
    let half = p.estop_half_angle_deg.to_radians();
    (0..scan.len()).any(|i| {
        scan.geometry.angle_rad(i).abs() <= half
            && scan
                .range_m(i)
                .is_some_and(|r| r > p.estop_range_min_m && r < p.estop_range_max_m)
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use convoy_proto::ScanGeometry;
    use convoy_proto::params::Preset;

    /// The real 0.36 deg scan of thesis Fig. 10-13 (the fixture's README says where it comes from;
    /// angle in the laser server's frame, which starts at -120 deg).
    const REAL_SCAN: &str = include_str!("../tests/fixtures/lidar_polar.csv");

    pub(crate) fn real_scan() -> (ScanGeometry, Vec<u32>) {
        let rows: Vec<(f64, f64)> = REAL_SCAN
            .lines()
            .skip(1)
            .filter_map(|l| {
                let (a, r) = l.split_once(',')?;
                Some((a.trim().parse().ok()?, r.trim().parse().ok()?))
            })
            .collect();
        let geometry = ScanGeometry {
            angle_min_rad: rows[0].0.to_radians(),
            angle_increment_rad: 0.36f64.to_radians(),
            count: rows.len(),
        };
        let mm = rows
            .iter()
            .map(|(_, r)| (r * 1000.0).round() as u32)
            .collect();
        (geometry, mm)
    }

    #[test]
    fn real_scan_finds_the_robot_ahead_and_nothing_else() {
        let (geometry, mm) = real_scan();
        let scan = ScanView {
            geometry: &geometry,
            ranges_mm: &mm,
        };
        // The thesis presets; v2 segments and fits plates instead (pathfollow's tests).
        for preset in Preset::ALL.into_iter().filter(|p| p.params().v2.is_none()) {
            let p = preset.params();
            let mut perception = Perception::new();
            let clusters = perception.find_clusters(&scan, &p).to_vec();
            let robots: Vec<_> = clusters
                .iter()
                .filter(|c| c.count <= p.cluster_max)
                .collect();
            assert_eq!(robots.len(), 1, "{}: {clusters:?}", preset.name());
            let c = perception
                .select(0.0, geometry.angle_increment_rad, &p)
                .expect("the robot ahead");
            // The robot stands about 0.5 m ahead, in the middle of the beams at -47..-17 deg of that frame.
            assert!((c.centroid_range_m - 0.51).abs() < 0.03, "{c:?}");
            assert!(
                (c.centroid_angle_rad.to_degrees() + 32.2).abs() < 2.0,
                "{c:?}"
            );
            assert!((60..=100).contains(&c.count), "{c:?}");
        }
    }

    #[test]
    fn error_codes_are_not_ranges() {
        let g = ScanGeometry::urg04lx();
        let mut mm = vec![0u32; g.count];
        // A block of error codes 1..19 where a robot would be.
        for (i, v) in mm.iter_mut().enumerate().skip(300).take(80) {
            *v = (i % 19) as u32 + 1;
        }
        let scan = ScanView {
            geometry: &g,
            ranges_mm: &mm,
        };
        let p = Preset::Thesis.params();
        assert!(Perception::new().find_clusters(&scan, &p).is_empty());
        assert!(!estop_triggered(&scan, &p));
    }

    #[test]
    fn selection_prefers_the_robot_sized_cluster_near_phi() {
        let g = ScanGeometry::urg04lx();
        let p = Preset::Thesis.params();
        let mut mm = vec![4000u32; g.count];
        let front = 384 - 44;
        // A robot 0.5 m dead ahead (about 89 beams) and a 30-beam post at 0.6 m, 40 deg left.
        for v in &mut mm[front - 44..front + 45] {
            *v = 500;
        }
        let left = front + 114;
        for v in &mut mm[left..left + 30] {
            *v = 600;
        }
        let scan = ScanView {
            geometry: &g,
            ranges_mm: &mm,
        };
        let mut perception = Perception::new();
        assert_eq!(perception.find_clusters(&scan, &p).len(), 2);
        let c = perception.select(0.0, g.angle_increment_rad, &p).unwrap();
        assert_eq!(c.count, 89);
        // The text's nearest-angle rule picks the post when phi points at it.
        let text = Preset::ThesisText.params();
        perception.find_clusters(&scan, &text);
        let c = perception
            .select(40f64.to_radians(), g.angle_increment_rad, &text)
            .unwrap();
        assert_eq!(c.count, 30);
    }

    #[test]
    fn m_prime_moves_away_from_the_closest_point() {
        let g = ScanGeometry::urg04lx();
        let mut mm = vec![0u32; g.count];
        let front = 384 - 44;
        // A slanted edge: ranges growing to the left.
        for (k, v) in mm[front - 30..front + 30].iter_mut().enumerate() {
            *v = 450 + 3 * k as u32;
        }
        let scan = ScanView {
            geometry: &g,
            ranges_mm: &mm,
        };
        let mut perception = Perception::new();
        let c = perception.find_clusters(&scan, &Preset::ThesisText.params())[0];
        let centroid = Vec2::from_polar(c.centroid_range_m, c.centroid_angle_rad);
        let away = c.target_in_lidar - centroid;
        let toward_closest = c.closest_in_lidar - centroid;
        assert!(away.dot(toward_closest) < 0.0);
        assert!((away.norm() - 0.5 * toward_closest.norm()).abs() < 1e-12);
    }
}
