//! A route drawn on `convoy demo`'s map: five waypoints refused while a segment passes the
//! hall's post (the message names it), accepted once a waypoint moves, saved under a name,
//! driven by the leader with three followers to its end without a contact, downloaded as .smr
//! and run in `convoy sim --route FILE.smr` on the same planned trace.

use serde_json::{Value, json};

use crate::common;
use common::demo::{get, one_demo, start_run, stop_demo};

fn post(port: u16, path: &str, body: &Value) -> (u16, Value) {
    let (st, text) = get(port, path, "demo-token", "POST", &body.to_string());
    (st, serde_json::from_str(&text).unwrap_or(Value::Null))
}

fn waypoints(p: &[[f64; 2]]) -> Value {
    p.iter().map(|[x, y]| json!({"x_m": x, "y_m": y})).collect()
}

/// Per point of `plan`, its distance to the nearest point of `path` (m).
fn distances(plan: &[[f64; 2]], path: &[[f64; 2]]) -> Vec<f64> {
    plan.iter()
        .map(|p| {
            path.iter()
                .map(|q| (p[0] - q[0]).hypot(p[1] - q[1]))
                .fold(f64::INFINITY, f64::min)
        })
        .collect()
}

#[test]
fn a_drawn_route_is_checked_saved_driven_and_simulated() {
    let _one = one_demo();
    let dir = common::temp_dir("drawn-route");
    let (demo, port) = common::demo::four_online(&dir, "2");
    // The fourth waypoint puts segment 4 across the post at (2.15-2.2, 1.0-1.05).
    let mut points = [[3.0, 0.0], [4.0, 0.8], [3.0, 1.4], [1.4, 0.7], [1.2, 3.0]];
    let draw = |p: &[[f64; 2]]| {
        post(
            port,
            "/api/routes/draw",
            &json!({"waypoints": waypoints(p), "leader": "smr11"}),
        )
    };
    let (st, refused) = draw(&points);
    let why = refused["refused"].as_str().unwrap_or_default();
    assert!(
        st == 200 && why.contains("segment 4 (waypoint 3 to waypoint 4)"),
        "{refused}"
    );
    points[3] = [1.4, 1.4];
    let (_, drawn) = draw(&points);
    assert_eq!(drawn["refused"], Value::Null, "{drawn}");
    let program = drawn["program"].as_str().unwrap_or_default().to_string();
    let save = json!({"name": "lab-s", "program": program, "leader": "smr11"});
    let (st, saved) = post(port, "/api/routes", &save);
    assert_eq!(st, 201, "{saved}");
    let (st, smr) = get(port, "/api/routes/lab-s/route.smr", "demo-token", "GET", "");
    assert!(st == 200 && smr == program, "{st}: {smr}");

    // The leader drives it with three followers behind, to the end.
    let body = json!({"order": ["smr11", "smr8", "smr15", "smr6"], "route": smr, "preset": "v2"});
    let run = start_run(port, &body.to_string());
    let until = std::time::Instant::now() + std::time::Duration::from_secs(240);
    let state = loop {
        let (_, r) = get(port, &format!("/api/runs/{run}"), "demo-token", "GET", "");
        let v: Value = serde_json::from_str(&r).unwrap_or_default();
        if v["state"] != "running" && v["state"] != "created" {
            break v["state"].clone();
        }
        assert!(std::time::Instant::now() < until, "still going: {v}");
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    assert_eq!(state, "finished", "see {}", dir.display());
    let contacts = common::demo::contacts(&dir);
    assert_eq!(
        contacts,
        0,
        "contacts in the simulated hall: see {}",
        dir.display()
    );

    // The downloaded file in the simulator: the leader drives the planned trace.
    let file = dir.join("lab-s.smr");
    std::fs::write(&file, &smr).unwrap_or_else(|e| panic!("{e}"));
    let out = dir.join("sim");
    let file_arg = file.to_string_lossy().into_owned();
    let out_arg = out.to_string_lossy().into_owned();
    let sim = common::convoy_json(&[
        "sim",
        "--route",
        &file_arg,
        "--followers",
        "3",
        "--out",
        &out_arg,
        "--json",
    ]);
    assert_eq!(
        (sim["completed"].clone(), sim["collisions"].clone()),
        (json!(true), json!(0)),
        "{sim}"
    );
    let odometry = std::fs::read_to_string(out.join("smr11/odometry.log")).unwrap_or_default();
    let path: Vec<[f64; 2]> = odometry
        .lines()
        .filter_map(|l| {
            let mut f = l.split_whitespace().map(|v| v.parse::<f64>().ok());
            Some([f.next()??, f.next()??])
        })
        .collect();
    let plan: Vec<[f64; 2]> = drawn["plan"]["points_m"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|p| Some([p[0].as_f64()?, p[1].as_f64()?]))
        .collect();
    let off = distances(&plan, &path);
    let worst = off.iter().copied().fold(0.0, f64::max);
    let end = off.last().copied().unwrap_or(f64::INFINITY);
    println!(
        "planned {} points, {:.2} m; the simulated leader's odometry passes within {worst:.3} m of \
         every one, {end:.3} m of the end",
        plan.len(),
        drawn["plan"]["length_m"].as_f64().unwrap_or_default()
    );
    // The plan is an ideal unicycle's; the simulated wheels lag (the thesis G(s): about
    // 2 zeta / omega_n = 0.28 s, 0.08 m at 0.3 m/s a corner, and this drawing's corners come
    // 0.3-0.4 m apart): 0.152 m at the worst corner measured. It ends where planned.
    assert!(
        plan.len() > 10 && worst < 0.2 && end < 0.05,
        "{worst} m off the plan, {end} m at its end"
    );
    stop_demo(demo);
    let _ = std::fs::remove_dir_all(&dir);
}
