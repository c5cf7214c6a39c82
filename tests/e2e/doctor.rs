//! `convoy doctor`, run as a lab engineer would: against `convoy sim serve`'s virtual URG and
//! mrc every check passes (exit 0); against a closed mrc port the mrc line fails naming the
//! port (exit 1); against `convoy server` the robot's token passes and another robot's fails.

use crate::common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Output, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use serde_json::Value;

fn doctor(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_convoy"))
        .arg("doctor")
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("{e}"))
}

/// `convoy sim serve --followers 1 --json` (and `extra`) and its two robots' endpoints.
fn sim_serve(extra: &[&str]) -> (common::Killed, Vec<Value>) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_convoy"))
        .args(["sim", "serve", "--followers", "1", "--json"])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("{e}"));
    let stdout = child.stdout.take().unwrap_or_else(|| panic!("no stdout"));
    let guard = common::Killed(child);
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                return;
            }
        }
    });
    let mut endpoints = Vec::new();
    while endpoints.len() < 2 {
        let line = rx
            .recv_timeout(Duration::from_secs(30))
            .unwrap_or_else(|e| panic!("sim serve printed no endpoints: {e}"));
        endpoints.push(serde_json::from_str(&line).unwrap_or_else(|e| panic!("{line}: {e}")));
    }
    (guard, endpoints)
}

#[test]
fn every_check_passes_against_the_simulator_and_a_closed_mrc_port_fails() {
    let (_serve, endpoints) = sim_serve(&[]);
    let follower = &endpoints[1];
    let lidar = follower["lidar"].as_str().unwrap_or_default();
    let mrc = follower["mrc"].as_str().unwrap_or_default();
    let out = doctor(&["--lidar", lidar, "--mrc", mrc, "--json"]);
    let report: Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stdout)));
    assert!(out.status.success(), "{report}");
    assert_eq!(report["ok"], true, "{report}");
    let checks = report["checks"].as_array().cloned().unwrap_or_default();
    let names: Vec<&str> = checks.iter().filter_map(|c| c["check"].as_str()).collect();
    for want in [
        "lidar opens",
        "lidar speaks SCIP 2.0",
        "lidar is a URG-04LX",
        "lidar scan rate",
        "lidar error codes",
        "mrc connects",
        "mrc eval",
        "mrc odometry stream",
        "mrc accepts motorcmds 0 0",
        "mrc dead-man in force",
    ] {
        assert!(names.contains(&want), "{want} missing: {report}");
    }
    assert!(checks.iter().all(|c| c["ok"] == true), "{report}");

    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap_or_else(|e| panic!("{e}"));
    let closed = format!("127.0.0.1:{port}");
    let out = doctor(&["--mrc", &closed]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{text}");
    let line = text
        .lines()
        .find(|l| l.contains("mrc connects"))
        .unwrap_or_else(|| panic!("no mrc line: {text}"));
    assert!(
        line.starts_with("FAIL") && line.contains(&port.to_string()),
        "{line}"
    );
}

/// The share of error codes `convoy doctor --lidar SOURCE` reports, from its check's line.
fn error_code_share(source: &str) -> (f64, Value) {
    let out = doctor(&["--lidar", source, "--json"]);
    let report: Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stdout)));
    let checks = report["checks"].as_array().cloned().unwrap_or_default();
    let detail = checks
        .iter()
        .find(|c| c["check"] == "lidar error codes")
        .and_then(|c| c["figure"].as_str())
        .unwrap_or_else(|| panic!("no error-code check: {report}"))
        .to_string();
    let share = detail
        .split_whitespace()
        .next()
        .and_then(|w| w.parse().ok())
        .unwrap_or_else(|| panic!("{detail}"));
    (share, report)
}

/// The same scans in HEX and in BIN: the same share of error codes (the beams ulmsserver
/// flags invalid), within 1 %.
#[test]
fn doctor_reads_ulmsserver_alike_in_hex_and_bin() {
    let (_serve, endpoints) = sim_serve(&["--lidar-via", "ulms"]);
    let lidar = endpoints[1]["lidar"]
        .as_str()
        .unwrap_or_default()
        .to_string();
    assert!(lidar.starts_with("ulms:"), "{lidar}");
    let (hex, hex_report) = error_code_share(&lidar);
    let (bin, bin_report) = error_code_share(&format!("{lidar}?codec=BIN"));
    println!("error codes: HEX {hex:.1} %, BIN {bin:.1} %");
    assert!(hex > 1.0, "no beam read as an error code: {hex_report}");
    assert!(
        (hex - bin).abs() <= 1.0,
        "HEX {hex_report}\nBIN {bin_report}"
    );
    let pushes = |r: &Value| r.to_string().contains("codec BIN");
    assert!(pushes(&bin_report) && !pushes(&hex_report), "{bin_report}");
}

#[test]
fn the_server_check_accepts_the_robots_token_and_refuses_another_robot() {
    let dir = common::temp_dir("doctor-server");
    let data = dir.join("data");
    let add = Command::new(env!("CARGO_BIN_EXE_convoy"))
        .args([
            "server", "token", "add", "smr8", "--agent", "smr8", "--data",
        ])
        .arg(&data)
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(add.status.success(), "{add:?}");
    let token_file = dir.join("smr8.token");
    std::fs::write(&token_file, String::from_utf8_lossy(&add.stdout).trim())
        .unwrap_or_else(|e| panic!("{e}"));
    let addr = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .unwrap_or_else(|e| panic!("{e}"));
    let _server = common::convoy_server(&data, addr, None);
    let url = format!("ws://{addr}");
    let tf = token_file.to_string_lossy().to_string();
    // The server takes a moment to listen: the doctor's own reachability check says when.
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    let out = loop {
        let out = doctor(&["--server", &url, "--token-file", &tf, "--robot", "smr8"]);
        let text = String::from_utf8_lossy(&out.stdout).to_string();
        if out.status.success() || !text.contains("FAIL  server reachable") {
            break out;
        }
        assert!(std::time::Instant::now() < deadline, "{text}");
        std::thread::sleep(Duration::from_millis(100));
    };
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    assert!(text.contains("PASS  clock offset"), "{text}");
    let other = doctor(&["--server", &url, "--token-file", &tf, "--robot", "smr11"]);
    let text = String::from_utf8_lossy(&other.stdout);
    assert_eq!(other.status.code(), Some(1), "{text}");
    assert!(
        text.contains("FAIL  server accepts the token") && text.contains("smr8, not smr11"),
        "{text}"
    );
}
