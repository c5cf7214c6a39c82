//! The simulated convoy reproduces the thesis's measurements (docs/thesis.md sections 3 and 8).

use crate::common;

use common::{convoy, convoy_json, f, lockstep_report, sim_json, temp_dir};
use convoy_proto::Preset;

/// Mean e[0] the thesis measured behind a 0.2 m/s leader (section 6.1.2).
const THESIS_E0_M: f64 = 0.2217;

/// What `convoy sim --json` reports of one follower behind a leader on the 20 m straight.
fn straight(preset: Preset, speed_mps: f64) -> serde_json::Value {
    lockstep_report("straight", 1, preset.params(), speed_mps, |_| {})
}

#[test]
fn straight_line_steady_error_matches_the_thesis_and_scales_with_speed() {
    let slow = straight(Preset::Thesis, 0.2);
    let e_slow = f(&slow["followers"][0], &["e0_m", "steady_mean"]);
    assert!(
        (e_slow - THESIS_E0_M).abs() <= 0.15 * THESIS_E0_M,
        "steady e0 {e_slow} vs {THESIS_E0_M}"
    );

    let fast = straight(Preset::Thesis, 0.3);
    let e_fast = f(&fast["followers"][0], &["e0_m", "steady_mean"]);
    let ratio = e_fast / e_slow;
    // No integral action: the error is proportional to the speed, 0.3 / 0.2 = 1.5.
    assert!(
        (1.35..=1.65).contains(&ratio),
        "e0 {e_fast} / {e_slow} = {ratio}"
    );
    for r in [&slow, &fast] {
        assert_eq!(r["completed"], true);
        assert_eq!(r["collisions"], 0);
    }
}

#[test]
fn unscaled_controller_oscillates_between_the_clamps() {
    let r = straight(Preset::ThesisUnscaled, 0.2);
    let sat = f(&r["followers"][0], &["saturated_fraction"]);
    assert!(sat >= 0.5, "saturated_fraction {sat}");
    let scaled = straight(Preset::Thesis, 0.2);
    let sat_scaled = f(&scaled["followers"][0], &["saturated_fraction"]);
    assert!(
        sat_scaled < 0.2,
        "the scaled controller should rarely saturate, got {sat_scaled}"
    );
}

#[test]
fn thesis_route_with_three_followers_and_logs_that_analyze_back() {
    let dir = temp_dir("thesis-route");
    let out = dir.join("run");
    let out_s = out.to_str().unwrap_or_default();
    let r = sim_json("thesis", 3, "thesis", &["--seed", "1", "--out", out_s]);
    assert_eq!(r["completed"], true, "{r}");
    assert_eq!(r["collisions"], 0, "{r}");
    let followers = r["followers"].as_array().cloned().unwrap_or_default();
    let robots: Vec<&str> = followers
        .iter()
        .filter_map(|x| x["robot"].as_str())
        .collect();
    assert_eq!(robots, ["smr8", "smr15", "smr6"]);

    // Cross-track error grows with convoy position, as in the real convoy (thesis Table 10).
    let cross: Vec<f64> = followers
        .iter()
        .map(|x| f(x, &["cross_track_m", "mean"]))
        .collect();
    assert!(
        cross.windows(2).all(|w| w[1] > w[0]),
        "cross-track means {cross:?}"
    );
    let metric: Vec<f64> = followers
        .iter()
        .map(|x| f(x, &["thesis_metric_m", "mean"]))
        .collect();
    assert!(
        metric.windows(2).all(|w| w[1] > w[0]),
        "thesis metric means {metric:?}"
    );

    // Every follower ends behind the robot ahead of it.
    let last_pose = |robot: &str| -> (f64, f64, f64) {
        let text =
            std::fs::read_to_string(out.join(robot).join("ground_truth.csv")).unwrap_or_default();
        let last = text.lines().last().unwrap_or_default().to_string();
        let v: Vec<f64> = last.split(',').filter_map(|c| c.parse().ok()).collect();
        assert_eq!(v.len(), 4, "{robot}: {last}");
        (v[1], v[2], v[3])
    };
    let order = ["smr11", "smr8", "smr15", "smr6"];
    for w in order.windows(2) {
        let (ax, ay, ah) = last_pose(w[0]);
        let (fx, fy, _) = last_pose(w[1]);
        let along = (fx - ax) * ah.cos() + (fy - ay) * ah.sin();
        assert!(
            along < -0.3,
            "{} ends {along:.2} m along {}'s heading",
            w[1],
            w[0]
        );
    }

    // Thesis-format logs exist with the thesis's columns first.
    for robot in &order[1..] {
        let full =
            std::fs::read_to_string(out.join(robot).join("full_log.csv")).unwrap_or_default();
        assert!(full.starts_with("Time,Angle,Distance,Robot_X,Robot_Y,Robot_Heading_deg,Centroid_X,Centroid_Y,ClusterSize,Velocity_cmd"));
        let control =
            std::fs::read_to_string(out.join(robot).join("control_log.csv")).unwrap_or_default();
        assert!(control.starts_with("Time,v_l,v_r,u0,u1,u2,e0,e1,e2\n"));
        assert!(full.lines().count() > 500);
    }
    let odo = std::fs::read_to_string(out.join("smr11").join("odometry.log")).unwrap_or_default();
    assert_eq!(
        odo.lines().next().map(|l| l.split_whitespace().count()),
        Some(5)
    );

    // `analyze run` gives the same report from the files.
    let again = convoy_json(&["analyze", "run", out_s, "--json"]);
    assert_eq!(again["completed"], r["completed"]);
    for (a, b) in followers
        .iter()
        .zip(again["followers"].as_array().cloned().unwrap_or_default())
    {
        for key in [
            ["cross_track_m", "mean"],
            ["thesis_metric_m", "mean"],
            ["gap_m", "mean"],
            ["e0_m", "mean"],
            ["e0_m", "steady_mean"],
        ] {
            let (x, y) = (f(a, &key), f(&b, &key));
            assert!((x - y).abs() < 2e-3, "{key:?}: sim {x} vs analyze {y}");
        }
        assert_eq!(a["fallback_frames"], b["fallback_frames"]);
        assert_eq!(a["lost_frames"], b["lost_frames"]);
        assert_eq!(a["saturated_fraction"], b["saturated_fraction"]);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn same_seed_same_run() {
    let run = || lockstep_report("straight", 2, Preset::Thesis.params(), 0.2, |c| c.seed = 7);
    let (mut a, mut b) = (run(), run());
    a["wall_seconds"] = 0.into();
    b["wall_seconds"] = 0.into();
    assert_eq!(a, b);
}

#[test]
fn bad_input_is_refused_with_a_clear_message() {
    let dir = temp_dir("bad-input");
    let params = dir.join("p.json");
    std::fs::write(&params, r#"{"controller": {"a": [1.0, -5.0, 6.0]}}"#).unwrap_or_default();
    let cases: Vec<(Vec<String>, &str)> = vec![
        (vec!["--preset".into(), "nope".into()], "unknown preset"),
        (
            vec!["--params".into(), params.display().to_string()],
            "controller.a",
        ),
        (
            vec![
                "--route".into(),
                dir.join("missing.smr").display().to_string(),
            ],
            "readable SMR-CL file",
        ),
        (vec!["--followers".into(), "500".into()], "followers"),
    ];
    for (extra, needle) in cases {
        let mut args = vec!["sim".to_string(), "--json".to_string()];
        args.extend(extra);
        let argv: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = convoy(&argv);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{argv:?} succeeded");
        assert!(err.contains(needle), "{argv:?}: {err}");
        assert!(out.stdout.is_empty(), "{argv:?} printed to stdout");
    }
    let bad_route = dir.join("bad.smr");
    std::fs::write(&bad_route, "drive @v0.3 :($drivendist > 1)\nteleport 3\n").unwrap_or_default();
    let out = convoy(&["sim", "--route", bad_route.to_str().unwrap_or_default()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("line 2"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_scoring_window_scores_that_section_alone() {
    let dir = temp_dir("score-window");
    let out = dir.join("run");
    let out_s = out.to_str().unwrap_or_default();
    let whole = sim_json("thesis", 3, "thesis", &["--seed", "2", "--out", out_s]);
    let window = ["--score-from", "4", "--score-to", "15"];
    let part = sim_json(
        "thesis",
        3,
        "thesis",
        &[&["--seed", "2"][..], &window].concat(),
    );
    // The same run scored afterwards from its directory gives the same figures.
    let again = convoy_json(&[&["analyze", "run", out_s, "--json"][..], &window].concat());
    for k in 0..3 {
        let (w, p, a) = (
            &whole["followers"][k],
            &part["followers"][k],
            &again["followers"][k],
        );
        let ct = |v: &serde_json::Value, q: &str| f(v, &["cross_track_m", q]);
        // (The directory keeps the logs to the precision they are written with.)
        assert!((ct(p, "mean") - ct(a, "mean")).abs() < 1e-5, "{p} vs {a}");
        // The section's samples are some of the run's: its worst is no worse.
        assert!(ct(p, "max") <= ct(w, "max") + 1e-12, "{p} vs {w}");
        assert!(ct(p, "mean") > 0.0 && (ct(p, "mean") - ct(w, "mean")).abs() > 1e-6);
        assert!(p["lost_frames"].as_u64() <= w["lost_frames"].as_u64());
    }
    for (bad, needle) in [
        (
            ["--score-from", "15", "--score-to", "4"],
            "the end must come after the start",
        ),
        (
            ["--score-from", "200", "--score-to", "300"],
            "beyond the leader's path",
        ),
    ] {
        let o = convoy(&[&["analyze", "run", out_s, "--json"][..], &bad].concat());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(needle), "{err}");
    }
}
