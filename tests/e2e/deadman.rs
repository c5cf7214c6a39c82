//! A robot stops when its agent dies: over the virtual devices, one robot's agent runs as its
//! own `convoy agent` process and gets SIGKILL 20 s into the run; mrc's queued zero (the
//! dead-man, docs/deadman.md) stops the robot. The leader and a follower in turn with the
//! default (thesis) preset, then the leader with v2, whose line stops short of it (the thesis's
//! follower does not always: docs/deadman.md). One convoy at a time (a test binary of its own,
//! so no other test's robots share the machine).

use crate::common;

use common::convoy_json;
use serde_json::Value;

/// The dead-man's hold (`convoy_proto::smrcl::DEADMAN_HOLD_S`), plus one 10 ms sample for mrc
/// to take the last command in and one to run the zero, plus the kill's own 10 ms.
const ZERO_WITHIN_S: f64 = 0.25 + 0.03;
/// From a zero command, the thesis's wheel G(s) takes 0.53 s (from 0.1 m/s) to 0.61 s (from
/// 0.5 m/s) to fall below 0.01 m/s (docs/deadman.md); the hold comes before that.
const STOPPED_WITHIN_S: f64 = ZERO_WITHIN_S + 0.62;

fn killed_run(spec: &str, preset: &[&str]) -> (Value, Value) {
    let mut args = vec![
        "sim",
        "--transport",
        "devices",
        "--followers",
        "3",
        "--kill-agent",
        spec,
        "--json",
    ];
    args.extend(preset);
    let report = convoy_json(&args);
    let killed = report["killed"].as_array().cloned().unwrap_or_default();
    assert_eq!(killed.len(), 1, "{report}");
    (report.clone(), killed[0].clone())
}

fn num(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

/// The kill happened at 20 s, mrc commanded zero within the hold, the wheels then stopped as
/// fast as they can and stayed stopped.
fn assert_stopped_by_mrc(spec: &str, report: &Value, k: &Value) {
    let at = num(k, "at_s");
    assert!((20.0..20.1).contains(&at), "{k}");
    let zero = num(k, "zero_commanded_after_s");
    let stopped = num(k, "stopped_after_s");
    assert!(zero > 0.0 && zero <= ZERO_WITHIN_S, "{spec}: {k}");
    assert!(
        stopped >= zero && stopped <= STOPPED_WITHIN_S,
        "{spec}: {k}"
    );
    // Stopped for good: what is left is the wheels' own undershoot, not driving.
    assert!(num(k, "max_speed_after_stop_mps") < 0.05, "{spec}: {k}");
    // The route is driven to its end, unless the leader's guard holds it before a robot that
    // stopped in its way (with smr8 dead, the thesis route comes back past smr6 behind it).
    assert!(
        report["completed"] == true || report["leader_held_by_guard_s"].is_number(),
        "{spec}: {report}"
    );
    assert_eq!(report["collisions"], 0, "{spec}: {report}");
}

/// The robots behind `robot` in the report's line.
fn behind(report: &Value, robot: &str) -> Vec<String> {
    let mut order = vec!["smr11".to_string()];
    order.extend(
        report["followers"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|x| x["robot"].as_str().map(String::from)),
    );
    order
        .iter()
        .skip_while(|r| *r != robot)
        .skip(1)
        .cloned()
        .collect()
}

#[test]
fn a_killed_agents_robot_is_stopped_by_mrc_and_the_line_behind_it_stops() {
    for (spec, robot) in [("smr11@20", "smr11"), ("smr8@20", "smr8")] {
        let (report, k) = killed_run(spec, &[]);
        assert_eq!(k["robot"], robot, "{k}");
        assert_stopped_by_mrc(spec, &report, &k);
    }
    // v2's line stops short of the dead leader: no contact, and every gap stays open.
    let (report, k) = killed_run("smr11@20", &["--preset", "v2"]);
    assert_stopped_by_mrc("smr11@20 (v2)", &report, &k);
    let line = behind(&report, "smr11");
    assert_eq!(line.len(), 3, "{report}");
    assert_eq!(k["contacts_after"], serde_json::json!([]), "{k}");
    assert_eq!(report["collisions"], 0, "{report}");
    for f in report["followers"].as_array().into_iter().flatten() {
        assert!(
            common::f(f, &["gap_m", "min"]) > 0.15,
            "{}: gap {}",
            f["robot"],
            f["gap_m"]
        );
    }
}
