//! A robot stops when its agent dies: over the virtual devices, one robot's agent runs as its
//! own `convoy agent` process and gets SIGKILL 20 s into the run; mrc's queued zero (the
//! dead-man, docs/deadman.md) stops the robot, and the robots behind it stop without touching
//! it. The leader and a follower in turn, one convoy at a time (a test binary of its own, so no
//! other test's robots share the machine).

mod common;

use common::convoy_json;
use serde_json::Value;

/// The dead-man's hold (`convoy_proto::smrcl::DEADMAN_HOLD_S`) plus one 10 ms sample.
const ZERO_WITHIN_S: f64 = 0.25 + 0.011;
/// From a zero command, the thesis's wheel G(s) takes 0.53 s (from 0.1 m/s) to 0.61 s (from
/// 0.5 m/s) to fall below 0.01 m/s (docs/deadman.md); the hold comes before that.
const STOPPED_WITHIN_S: f64 = 0.25 + 0.011 + 0.62;

fn killed_run(spec: &str) -> (Value, Value) {
    let report = convoy_json(&[
        "sim",
        "--transport",
        "devices",
        "--followers",
        "3",
        "--kill-agent",
        spec,
        "--json",
    ]);
    let killed = report["killed"].as_array().cloned().unwrap_or_default();
    assert_eq!(killed.len(), 1, "{report}");
    (report.clone(), killed[0].clone())
}

fn num(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

#[test]
fn a_killed_agents_robot_is_stopped_by_mrc_and_the_line_behind_it_stops() {
    for (spec, robot) in [("smr11@20", "smr11"), ("smr8@20", "smr8")] {
        let (report, k) = killed_run(spec);
        assert_eq!(k["robot"], robot, "{k}");
        let at = num(&k, "at_s");
        assert!((20.0..20.1).contains(&at), "{k}");
        let zero = num(&k, "zero_commanded_after_s");
        let stopped = num(&k, "stopped_after_s");
        assert!(zero > 0.0 && zero <= ZERO_WITHIN_S, "{spec}: {k}");
        assert!(
            stopped >= zero && stopped <= STOPPED_WITHIN_S,
            "{spec}: {k}"
        );
        // Stopped for good: what is left is the wheels' own undershoot, not driving.
        assert!(num(&k, "max_speed_after_stop_mps") < 0.05, "{spec}: {k}");
        // The robots behind it stop short of it; the run then settles.
        let mut order = vec!["smr11".to_string()];
        order.extend(
            report["followers"]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(|x| x["robot"].as_str().map(String::from)),
        );
        let behind: Vec<String> = order
            .iter()
            .skip_while(|r| *r != robot)
            .skip(1)
            .cloned()
            .collect();
        assert!(!behind.is_empty(), "{report}");
        let touched: Vec<String> = k["contacts_after"]
            .as_array()
            .map(|c| {
                c.iter()
                    .filter_map(|x| x[0].as_str().map(String::from))
                    .collect()
            })
            .unwrap_or_default();
        assert!(
            touched.iter().all(|t| !behind.contains(t)),
            "{spec}: robots behind {robot} touched it: {touched:?}"
        );
        assert_eq!(report["completed"], true, "{spec}: {report}");
    }
}
