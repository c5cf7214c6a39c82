//! `convoy replay --thesis-log` over test A's real follower logs (the thesis's own program,
//! analysis/tests/fixtures/thesis-logs/testA): the thesis preset's controller gives the logged
//! u0 within 0.01 m/s in at least 99.5 % of the controller's steps of every file, and every
//! row that is not a step is accounted for with its reason.

use crate::common;

const TEST_A: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/analysis/tests/fixtures/thesis-logs/testA"
);

#[test]
fn the_thesis_controller_reproduces_test_a_step_by_step() {
    let out = common::convoy_json(&["replay", "--thesis-log", TEST_A, "--json"]);
    let followers = out["followers"].as_array().cloned().unwrap_or_default();
    let names: Vec<&str> = followers
        .iter()
        .filter_map(|f| f["name"].as_str())
        .collect();
    assert_eq!(names, ["smr15", "smr6", "smr8"], "{out}");
    for f in &followers {
        let rows = f["rows"].as_u64().unwrap_or(0);
        let steps = f["steps"].as_u64().unwrap_or(0);
        let kinds = f["kinds"].as_object().cloned().unwrap_or_default();
        let accounted: u64 = kinds.values().filter_map(serde_json::Value::as_u64).sum();
        assert_eq!(accounted, rows, "every row has a kind: {f}");
        assert_eq!(kinds.get("step").and_then(|v| v.as_u64()), Some(steps));
        assert!(steps > 650, "{f}");
        let u0 = f["u0_share"].as_f64().unwrap_or(0.0);
        assert!(u0 >= 0.995, "{}: u0 matches in {u0}", f["name"]);
        for share in ["v_l_share", "v_r_share"] {
            assert!(f[share].as_f64().unwrap_or(0.0) >= 0.99, "{f}");
        }
        // Every step that does not match is listed, with its reason.
        let mismatches = f["mismatches"].as_array().cloned().unwrap_or_default();
        let matched_all = f["v_l_matched"]
            .as_u64()
            .unwrap_or(0)
            .min(f["v_r_matched"].as_u64().unwrap_or(0));
        assert!(mismatches.len() as u64 >= steps - matched_all, "{f}");
        assert!(
            mismatches
                .iter()
                .all(|m| m["reason"].as_str().is_some_and(|r| !r.is_empty()))
        );
    }
    // SMR8 lost the robot ahead and e-stopped at the end; both kinds are found.
    let smr8 = &followers[2];
    assert!(smr8["kinds"]["lost"].as_u64().unwrap_or(0) > 0, "{smr8}");
    assert!(
        smr8["kinds"]["fallback_repeat"].as_u64().unwrap_or(0) > 0,
        "{smr8}"
    );
}

#[test]
fn a_directory_without_logs_is_refused_with_a_reason() {
    let dir = common::temp_dir("thesis-replay-empty");
    let out = common::convoy(&["replay", "--thesis-log", &dir.display().to_string()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no full_logN.csv"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
