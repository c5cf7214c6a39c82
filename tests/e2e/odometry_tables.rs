//! `convoy analyze odometry` on the thesis's own logs gives its Tables 5, 6 and 8 exactly as
//! printed (test A rows, 3 decimals) and Table 7 as its rules compute it; on our own run
//! directories it runs with either method.

use crate::common;

use serde_json::Value;

const FIXTURES: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/analysis/tests/fixtures/thesis-logs"
);

fn rows(args: &[&str]) -> Vec<Value> {
    let mut all = vec!["analyze", "odometry"];
    all.extend_from_slice(args);
    all.push("--json");
    common::convoy_json(&all)["rows"]
        .as_array()
        .cloned()
        .unwrap_or_default()
}

/// The row of `table` for `robot` as (mean, std, min, max, median, q1, q3).
fn figures(rows: &[Value], table: &str, robot: &str) -> [f64; 7] {
    let r = rows
        .iter()
        .find(|r| r["table"] == table && r["robot"] == robot)
        .unwrap_or_else(|| panic!("no {table} row for {robot}"));
    ["mean", "std", "min", "max", "median", "q1", "q3"].map(|k| r[k].as_f64().unwrap_or(f64::NAN))
}

#[test]
fn test_a_gives_tables_5_to_7_as_the_thesis_printed_them() {
    let dir = format!("{FIXTURES}/testA");
    let rows = rows(&[&dir, "--method", "thesis"]);
    // Table 5 (E^robot), test A rows.
    assert_eq!(
        figures(&rows, "robot", "smr8"),
        [1.341, 0.594, 0.357, 2.811, 1.257, 0.893, 1.834]
    );
    assert_eq!(
        figures(&rows, "robot", "smr15"),
        [2.396, 1.167, 0.227, 4.554, 2.475, 1.544, 3.316]
    );
    assert_eq!(
        figures(&rows, "robot", "smr6"),
        [1.566, 0.989, 0.262, 3.485, 1.275, 0.716, 2.187]
    );
    // Table 6 (E^centroid).
    assert_eq!(
        figures(&rows, "centroid", "smr8"),
        [1.075, 0.505, 0.0, 2.201, 1.039, 0.689, 1.448]
    );
    assert_eq!(
        figures(&rows, "centroid", "smr15"),
        [1.618, 1.189, 0.0, 3.571, 1.470, 0.476, 2.878]
    );
    assert_eq!(
        figures(&rows, "centroid", "smr6"),
        [1.334, 0.993, 0.0, 3.083, 1.323, 0.339, 2.124]
    );
    // Table 7 (E^{r->c}) as the rules compute it: as printed but SMR8's Q1 (printed 0.447).
    assert_eq!(
        figures(&rows, "robot_to_centroid", "smr8"),
        [0.514, 0.114, 0.184, 0.748, 0.539, 0.470, 0.585]
    );
    assert_eq!(
        figures(&rows, "robot_to_centroid", "smr15"),
        [0.493, 0.084, 0.270, 0.680, 0.505, 0.448, 0.555]
    );
    assert_eq!(
        figures(&rows, "robot_to_centroid", "smr6"),
        [0.470, 0.083, 0.269, 0.652, 0.469, 0.423, 0.531]
    );
}

#[test]
fn the_leader_program_on_every_robot_gives_table_8() {
    let dir = format!("{FIXTURES}/leader-program-on-all-robots");
    let rows = rows(&[&dir, "--order", "smr11,smr6,smr8,smr15"]);
    assert_eq!(rows.len(), 3);
    for (robot, want) in [
        ("smr6", [0.041, 0.032, 0.0, 0.118, 0.038]),
        ("smr8", [0.093, 0.049, 0.0, 0.184, 0.101]),
        ("smr15", [0.134, 0.091, 0.0, 0.322, 0.114]),
    ] {
        let f = figures(&rows, "leader_program", robot);
        assert_eq!(f[..5], want, "{robot}");
    }
}

#[test]
fn a_sim_run_directory_gives_both_methods() {
    let dir = common::temp_dir("odometry-sim");
    let out = dir.join("run").display().to_string();
    common::sim_json("thesis", 3, "thesis", &["--out", &out]);
    for method in ["thesis", "time"] {
        let rows = rows(&[&out, "--method", method]);
        assert_eq!(rows.len(), 9, "{method}: {rows:?}");
        for r in &rows {
            let mean = r["mean"].as_f64().unwrap_or(f64::NAN);
            assert!(
                mean.is_finite() && mean >= 0.0 && r["points"].as_u64() > Some(300),
                "{r}"
            );
        }
        // Matched by time, a follower's fix of the robot ahead is where that robot's own
        // odometry puts its rear edge, to within centimetres (the simulator's sensor noise).
        if method == "time" {
            for robot in ["smr8", "smr15", "smr6"] {
                assert!(figures(&rows, "centroid", robot)[4] < 0.05, "{rows:?}");
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_directory_without_logs_is_refused_with_a_reason() {
    let dir = common::temp_dir("odometry-empty");
    let out = common::convoy(&["analyze", "odometry", &dir.display().to_string()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no logs"));
    let _ = std::fs::remove_dir_all(&dir);
}
