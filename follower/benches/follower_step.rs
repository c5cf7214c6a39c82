//! One follower step (thesis and v2) on a 682-beam URG-04LX scan (target: well under the
//! 100 ms scan period; the thesis step under 20 us).

use std::hint::black_box;

use convoy_follower::Follower;
use convoy_proto::{Pose2, Preset, ScanGeometry, ScanView};
use criterion::{Criterion, criterion_group, criterion_main};

/// A realistic scene: a robot 0.5 m ahead, a wall at 0.7 m on the right, clutter beyond range.
fn scene(g: &ScanGeometry) -> Vec<u32> {
    (0..g.count)
        .map(|i| {
            let a = g.angle_rad(i);
            if a.abs() < 0.27 {
                500 + (i % 7) as u32
            } else if a < -0.6 {
                (700.0 / (-a).sin()).min(5600.0) as u32
            } else if i % 11 == 0 {
                3
            } else {
                2500 + (i % 13) as u32
            }
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let g = ScanGeometry::urg04lx();
    let mm = scene(&g);
    for (name, preset) in [
        ("follower_step_682_beams", Preset::Thesis),
        ("follower_step_v2_682_beams", Preset::V2),
    ] {
        let params = preset.params();
        let mut follower = Follower::new();
        let mut t = 0.0;
        c.bench_function(name, |b| {
            b.iter(|| {
                t += 0.1;
                let scan = ScanView {
                    geometry: &g,
                    ranges_mm: black_box(&mm),
                };
                black_box(follower.step(t, &scan, Pose2::default(), &params, None))
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
