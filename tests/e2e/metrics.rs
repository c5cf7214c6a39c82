//! `/metrics` during a `convoy demo` run, read by the reference Prometheus parser (PyPI's
//! `prometheus_client`, via scripts/metrics-parse.py): every robot's link age, scan rate,
//! dropped frames, spool depth and parameter version, the followers' scan-to-command
//! latency, the server's request latency by route, live clients and e-stops. A viewer's
//! token on the main address, none on `--metrics-bind`.

use crate::common;

use std::time::{Duration, Instant};

use common::demo::{get, start_demo_with, start_run, stop_demo};
use serde_json::Value;

const ROBOTS: [&str; 4] = ["smr11", "smr8", "smr15", "smr6"];
const FOLLOWERS: [&str; 3] = ["smr8", "smr15", "smr6"];

/// The exposition as the reference parser reads it (it fails on anything malformed).
fn parse(text: &str) -> Value {
    use std::io::Write;
    let mut child = std::process::Command::new("python3")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/scripts/metrics-parse.py"
        ))
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("python3: {e}"));
    if let Some(mut stdin) = child.stdin.take() {
        stdin
            .write_all(text.as_bytes())
            .unwrap_or_else(|e| panic!("{e}"));
    }
    let out = child.wait_with_output().unwrap_or_else(|e| panic!("{e}"));
    assert!(
        out.status.success(),
        "{}\n{text}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{e}"))
}

/// The samples of `family` (by sample name) with their `robot` label and value.
fn by_robot(m: &Value, family: &str, sample: &str) -> Vec<(String, f64)> {
    m[family]["samples"]
        .as_array()
        .into_iter()
        .flatten()
        .filter(|s| s["name"] == sample)
        .map(|s| {
            let robot = s["labels"]["robot"]
                .as_str()
                .unwrap_or_default()
                .to_string();
            (robot, s["value"].as_f64().unwrap_or(f64::NAN))
        })
        .collect()
}

fn value_of(series: &[(String, f64)], robot: &str) -> Option<f64> {
    series.iter().find(|(r, _)| r == robot).map(|(_, v)| *v)
}

/// Scrapes the metrics-only listener until every follower has steps timed and a scan rate.
fn scrape_until_driving(metrics_url: &str) -> Value {
    let port: u16 = metrics_url
        .trim_start_matches("http://127.0.0.1:")
        .trim_end_matches("/metrics")
        .parse()
        .unwrap_or_else(|e| panic!("{metrics_url}: {e}"));
    let until = Instant::now() + Duration::from_secs(60);
    loop {
        let (st, text) = get(port, "/metrics", "none", "GET", "");
        assert_eq!(st, 200, "the metrics listener needs no token: {text}");
        let m = parse(&text);
        let steps = by_robot(
            &m,
            "convoy_robot_scan_to_command_seconds",
            "convoy_robot_scan_to_command_seconds_count",
        );
        let rates = by_robot(&m, "convoy_robot_scan_rate_hz", "convoy_robot_scan_rate_hz");
        let driving = FOLLOWERS.iter().all(|f| {
            value_of(&steps, f).is_some_and(|n| n >= 20.0)
                && value_of(&rates, f).is_some_and(|hz| hz > 5.0)
        });
        if driving {
            return m;
        }
        assert!(
            Instant::now() < until,
            "followers never timed 20 steps: {m}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}

#[test]
fn metrics_hold_every_robots_series_during_a_demo_run() {
    if !common::python_has("prometheus_client") {
        return;
    }
    let dir = common::temp_dir("metrics");
    let (demo, port, before) = start_demo_with(
        &dir,
        &["--time-scale", "2", "--metrics-bind", "127.0.0.1:0"],
    );
    let metrics_url = before
        .iter()
        .find_map(|l| l.strip_prefix("metrics: "))
        .unwrap_or_else(|| panic!("no metrics address in {before:?}"))
        .to_string();
    // On the main address: a token is needed, and a viewer's will do.
    let (st, _) = get(port, "/metrics", "not-a-token", "GET", "");
    assert_eq!(st, 401);
    let id = start_run(
        port,
        r#"{"order": ["smr11", "smr8", "smr15", "smr6"], "preset": "v2"}"#,
    );
    let m = scrape_until_driving(&metrics_url);
    for (family, sample) in [
        (
            "convoy_robot_link_age_seconds",
            "convoy_robot_link_age_seconds",
        ),
        ("convoy_robot_online", "convoy_robot_online"),
        ("convoy_robot_scan_rate_hz", "convoy_robot_scan_rate_hz"),
        ("convoy_robot_dropped_frames", "convoy_robot_dropped_frames"),
        ("convoy_robot_spool_records", "convoy_robot_spool_records"),
        ("convoy_robot_param_version", "convoy_robot_param_version"),
    ] {
        assert_eq!(m[family]["type"], "gauge", "{family}");
        let series = by_robot(&m, family, sample);
        for r in ROBOTS {
            let v =
                value_of(&series, r).unwrap_or_else(|| panic!("{family} has no {r}: {series:?}"));
            assert!(v.is_finite() && v >= 0.0, "{family}{{robot={r}}} = {v}");
        }
    }
    let link = by_robot(
        &m,
        "convoy_robot_link_age_seconds",
        "convoy_robot_link_age_seconds",
    );
    assert!(
        link.iter().all(|(_, age)| *age < 5.0),
        "links alive: {link:?}"
    );
    let versions = by_robot(
        &m,
        "convoy_robot_param_version",
        "convoy_robot_param_version",
    );
    assert!(
        FOLLOWERS
            .iter()
            .all(|f| value_of(&versions, f) == Some(1.0)),
        "{versions:?}"
    );
    assert_eq!(
        m["convoy_robot_scan_to_command_seconds"]["type"],
        "histogram"
    );
    // The server's own: request latency by route (the pattern, not the path), live clients,
    // e-stops.
    let routes: Vec<String> = m["convoy_http_request_duration_seconds"]["samples"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|s| s["labels"]["route"].as_str().map(String::from))
        .collect();
    assert!(
        routes.iter().any(|r| r == "/api/runs/{id}/start"),
        "{routes:?}"
    );
    assert!(
        !routes.iter().any(|r| r.contains(&id)),
        "a run id is no label: {routes:?}"
    );
    assert!(
        m["convoy_live_clients"]["samples"][0]["value"]
            .as_f64()
            .is_some()
    );
    let (st, _) = get(port, "/api/estop", "demo-token", "POST", "");
    assert_eq!(st, 200);
    let (st, text) = get(port, "/metrics", "demo-token", "GET", "");
    assert_eq!(st, 200);
    let m = parse(&text);
    assert_eq!(
        m["convoy_estops"]["samples"][0]["value"].as_f64(),
        Some(1.0),
        "{}",
        m["convoy_estops"]
    );
    assert_eq!(
        m["convoy_estop_latched"]["samples"][0]["value"].as_f64(),
        Some(1.0)
    );
    stop_demo(demo);
    let _ = std::fs::remove_dir_all(&dir);
}
