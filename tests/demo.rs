//! `convoy demo` starts the server, the simulated robots and their agents: the dashboard page
//! is served, every robot registers, a run starts from the API, and SIGINT ends it cleanly.

mod common;

use common::demo::{get, robots_where, start_demo, start_run, stop_demo};

#[test]
fn demo_serves_the_dashboard_and_runs_a_convoy() {
    let dir = common::temp_dir("demo");
    let (child, port) = start_demo(&dir);
    let (st, page) = get(port, "/", "", "GET", "");
    assert_eq!(st, 200);
    assert!(page.contains("E-STOP") && page.contains("/app.js"));
    let (st, js) = get(port, "/app.js", "", "GET", "");
    assert!(st == 200 && js.contains("/api/live/ws"));
    let online = robots_where(port, 4, 30, |r| r["online"] == true);
    assert_eq!(online, 4, "smr11, smr8, smr15 and smr6 register");
    let id = start_run(
        port,
        r#"{"order": ["smr11", "smr8", "smr15", "smr6"], "preset": "v2"}"#,
    );
    let moving = robots_where(port, 4, 30, |r| {
        r["speed_mps"].as_f64().unwrap_or(0.0) > 0.05
    });
    assert_eq!(moving, 4, "all four robots drive");
    // v2 followers get the robot ahead's speed relayed through the server, and use it.
    let relayed = robots_where(port, 3, 30, |r| r["relayed"] == true);
    assert_eq!(relayed, 3, "every follower feeds the relayed speed forward");

    // Back to the start line: refused while the run goes, done once it is stopped.
    let (st, body) = get(port, "/api/sim/reset", "demo-token", "POST", "");
    assert_eq!(st, 409, "{body}");
    let (st, _) = get(
        port,
        &format!("/api/runs/{id}/stop"),
        "demo-token",
        "POST",
        "",
    );
    assert_eq!(st, 200);
    let (st, body) = get(port, "/api/sim/reset", "demo-token", "POST", "");
    assert_eq!(st, 200, "{body}");
    // Odometry starts again at zero where each robot now stands.
    let home = robots_where(port, 4, 30, |r| {
        r["pose"]["x"].as_f64().is_some_and(|x| x.abs() < 0.01)
            && r["speed_mps"].as_f64().is_some_and(|s| s.abs() < 0.01)
    });
    assert_eq!(home, 4, "all four robots standing at their start");
    let (_, health) = get(port, "/api/health", "", "GET", "");
    assert!(health.contains("\"simulation\":true"), "{health}");

    stop_demo(child);
    let _ = std::fs::remove_dir_all(&dir);
}
