//! Preset v2 against the thesis preset in lockstep, through the library calls `convoy sim` makes: on the leader's path, exact spacing on a
//! straight, errors that shrink down a short line, a ten-robot line with and without the relayed
//! speed, and a hidden predecessor survived.

use crate::common;

use common::{f, lockstep_report};
use convoy_proto::{FollowerParams, Preset};
use convoy_sim::lockstep::Occlusion;

fn v2() -> FollowerParams {
    Preset::V2.params()
}

fn cross_track(r: &serde_json::Value) -> Vec<f64> {
    r["followers"]
        .as_array()
        .map(|a| a.iter().map(|x| f(x, &["cross_track_m", "mean"])).collect())
        .unwrap_or_default()
}

#[test]
fn v2_stays_on_the_leaders_path_where_the_thesis_cuts_corners() {
    let run = |p: Preset| lockstep_report("thesis", 3, p.params(), 0.3, |c| c.seed = 4);
    let (thesis, v2) = (run(Preset::Thesis), run(Preset::V2));
    assert_eq!(v2["completed"], true);
    assert_eq!(v2["collisions"], 0);
    let (ct_thesis, ct_v2) = (cross_track(&thesis), cross_track(&v2));
    assert_eq!(ct_v2.len(), 3);
    for (k, ct) in ct_v2.iter().enumerate() {
        assert!(*ct <= 0.03, "position {}: v2 cross-track {ct}", k + 1);
    }
    assert!(
        ct_v2[2] <= 0.25 * ct_thesis[2],
        "{ct_v2:?} vs {ct_thesis:?}"
    );
    // String stability as the field defines it: nothing behind the first follower peaks
    // above it. (The consecutive ratio, `string_gain`, compares peaks of 12-15 mm behind a
    // first follower's 79 mm and sits at 0.83-1.09 over seeds 1-5 by noise alone; it is
    // reported, not held to 1.)
    let gain = f(&v2, &["string_gain_vs_first"]);
    assert!(gain <= 0.5, "string_gain_vs_first {gain}");
    assert!(f(&v2, &["string_gain"]).is_finite());
    for x in v2["followers"].as_array().into_iter().flatten() {
        assert_eq!(x["lost_frames"], 0);
        assert!(f(x, &["spacing_error_m", "rms"]) > 0.0);
    }
}

#[test]
fn v2_holds_the_time_headway_gap_on_a_straight() {
    for speed in [0.2, 0.4] {
        let r = lockstep_report("straight", 2, v2(), speed, |_| {});
        assert_eq!(r["completed"], true);
        for x in r["followers"].as_array().into_iter().flatten() {
            let e = f(x, &["spacing_error_m", "steady_mean"]);
            assert!(e.abs() <= 0.01, "{speed} m/s: steady spacing error {e}");
        }
    }
}

fn peaks(r: &serde_json::Value) -> Vec<f64> {
    r["followers"]
        .as_array()
        .map(|a| {
            a.iter()
                .map(|x| f(x, &["spacing_error_m", "max"]))
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn ten_followers_finish_the_route_and_the_relayed_speed_shrinks_their_spacing_errors() {
    // The relay's own effect, without the guard: with ten the route brings followers 6-10
    // past robots of the line where it crosses itself, and their guards each hold them once
    // (0.2 m of spacing error, measured 2026-12-24), which says nothing of the relay.
    let run = |relay: bool| {
        let mut p = v2();
        p.guard = None;
        lockstep_report("thesis", 10, p, 0.3, |c| c.relay = relay)
    };
    let (relayed, lidar) = (run(true), run(false));
    for r in [&relayed, &lidar] {
        assert_eq!(
            r["standstill_overlaps"],
            serde_json::json!([]),
            "ten fit the route"
        );
        assert_eq!(r["completed"], true);
        assert_eq!(r["collisions"], 0);
        for x in r["followers"].as_array().into_iter().flatten() {
            assert_eq!(x["lost_frames"], 0, "{x}");
        }
        let ct = cross_track(r);
        assert_eq!(ct.len(), 10);
        assert!(ct[9] <= 0.05, "last position: cross-track {}", ct[9]);
    }
    // Behind the first follower (which gets the leader's measured speed either way), the
    // relayed commands leave a fraction of the LiDAR-only spacing error.
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let (with, without) = (peaks(&relayed), peaks(&lidar));
    assert!(
        mean(&with[1..]) <= 0.5 * mean(&without[1..]),
        "{with:?} vs {without:?}"
    );
}

#[test]
fn twenty_followers_are_told_they_do_not_fit_the_thesis_route() {
    let r = lockstep_report("thesis", 20, v2(), 0.3, |_| {});
    // Standing behind the leader at the standstill gap, the first follower would stand where
    // the twentieth does (the last leg crosses the up leg 14.8 m of path before the end).
    let pairs: Vec<(u64, u64)> = r["standstill_overlaps"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|o| {
            (
                o["ahead"].as_u64().unwrap_or(0),
                o["behind"].as_u64().unwrap_or(0),
            )
        })
        .collect();
    assert!(pairs.contains(&(1, 20)), "{pairs:?}");
}

#[test]
fn a_hidden_predecessor_slows_the_follower_which_then_resumes() {
    let r = lockstep_report("thesis", 2, v2(), 0.3, |c| {
        c.occlusion = Some(Occlusion {
            follower: 1,
            start_s: 20.0,
            duration_s: 1.0,
        });
    });
    assert_eq!(r["completed"], true);
    assert_eq!(r["collisions"], 0);
    let first = &r["followers"][0];
    // It noticed (stopped for the board or coasted without a fix), never lost the track,
    // and still followed the path.
    let noticed =
        first["estops"].as_u64().unwrap_or(0) + first["fallback_frames"].as_u64().unwrap_or(0);
    assert!(noticed > 0, "{first}");
    assert_eq!(first["lost_frames"], 0);
    assert!(f(first, &["cross_track_m", "mean"]) < 0.03);
}

#[test]
fn occlusion_specs_are_checked() {
    let out = common::convoy(&[
        "sim",
        "--followers",
        "2",
        "--preset",
        "v2",
        "--occlude",
        "5@1",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("follower 5 is not one of 1..=2"), "{err}");
    let out = common::convoy(&["sim", "--followers", "2", "--occlude", "x"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("expected FOLLOWER@START_S"));
}
