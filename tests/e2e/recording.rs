//! run.mcap as an independent reader sees it (PyPI's `mcap` and `mcap-protobuf-support`, via
//! scripts/mcap-summary.py): every channel decodes, each follower's scans and records are the
//! run's, the schemas are Foxglove's; and `convoy replay` of the same run reproduces every
//! command with the recorded parameters. For a `convoy sim --out` run and a `convoy demo` run
//! (real agents through the server).

use crate::common;

use std::path::Path;
use std::time::{Duration, Instant};

use common::demo::{get, request, start_demo, stop_demo};
use serde_json::Value;

const FOLLOWERS: [&str; 3] = ["smr8", "smr15", "smr6"];

/// Python with the mcap readers, or None (only outside CI) with the reason printed.
fn python_readers() -> Option<()> {
    common::python_has("mcap, mcap_protobuf").then_some(())
}

/// scripts/mcap-summary.py's view of the file.
fn summary(mcap: &Path) -> Value {
    let out = std::process::Command::new("python3")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/scripts/mcap-summary.py"
        ))
        .arg(mcap)
        .output()
        .unwrap_or_else(|e| panic!("python3: {e}"));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{e}"))
}

/// Every channel decoded, the Foxglove schemas where they belong, and per robot the counts.
fn check_channels(s: &Value, robots: &[&str]) {
    let topics = s["topics"].as_object().unwrap_or_else(|| panic!("{s}"));
    for (topic, t) in topics {
        assert_eq!(t["messages"], t["decoded"], "{topic}");
        assert!(t["messages"].as_u64().unwrap_or(0) > 0, "{topic}");
    }
    assert_eq!(s["topics"]["/tf"]["schema"], "foxglove.FrameTransform");
    assert_eq!(s["topics"]["/scene"]["schema"], "foxglove.SceneUpdate");
    assert_eq!(s["topics"]["/params"]["schema_encoding"], "jsonschema");
    for r in robots {
        let t = |name: &str| &s["topics"][format!("/{r}/{name}")];
        assert_eq!(t("scan")["schema"], "foxglove.LaserScan", "{r}");
        assert_eq!(t("scan")["first"]["frame_id"], format!("{r}/laser"));
        assert_eq!(t("target")["schema"], "foxglove.SceneUpdate", "{r}");
        for json in ["input", "record", "odometry", "telemetry"] {
            assert_eq!(t(json)["message_encoding"], "json", "{r} {json}");
            assert_eq!(t(json)["schema_encoding"], "jsonschema", "{r} {json}");
        }
    }
    assert!(s["metadata"]["convoy"]["run"].is_string());
}

fn count(s: &Value, topic: &str) -> u64 {
    s["topics"][topic]["messages"].as_u64().unwrap_or(0)
}

/// The samples of a topic: its messages, or on a batched one (odometry) the samples in them.
fn samples(s: &Value, topic: &str) -> u64 {
    s["topics"][topic]["samples"].as_u64().unwrap_or(0)
}

fn data_rows(csv: &str) -> u64 {
    csv.lines().skip(1).filter(|l| !l.trim().is_empty()).count() as u64
}

/// `convoy replay FILE --json [extra]`.
fn replay(mcap: &Path, extra: &[&str]) -> Value {
    let path = mcap.display().to_string();
    let mut args = vec!["replay", path.as_str(), "--json"];
    args.extend_from_slice(extra);
    common::convoy_json(&args)
}

/// With the recorded parameters every command comes out the same; with thesis's not.
fn check_replay(mcap: &Path, scans: &[(String, u64)]) {
    let same = replay(mcap, &[]);
    let robots = same["robots"]
        .as_array()
        .unwrap_or_else(|| panic!("{same}"));
    assert_eq!(robots.len(), scans.len(), "{same}");
    for (r, (id, n)) in robots.iter().zip(scans) {
        assert_eq!(r["robot"], id.as_str());
        assert_eq!(r["scans"].as_u64(), Some(*n), "{r}");
        assert_eq!(r["compared"].as_u64(), Some(*n), "{r}");
        assert_eq!(r["missing_params"], 0, "{r}");
        assert_eq!(r["max_abs_diff_mps"].as_f64(), Some(0.0), "{r}");
        assert_eq!(r["differing"], 0, "{r}");
    }
    let other = replay(mcap, &["--preset", "thesis"]);
    let differing: u64 = other["robots"].as_array().map_or(0, |a| {
        a.iter().filter_map(|r| r["differing"].as_u64()).sum()
    });
    assert!(differing > 0, "{other}");
}

#[test]
fn a_sim_runs_mcap_reads_back_whole_and_replays_exactly() {
    let Some(()) = python_readers() else { return };
    let dir = common::temp_dir("recording-sim");
    let out = dir.join("run");
    let out_s = out.display().to_string();
    common::sim_json("thesis", 3, "v2", &["--out", &out_s]);
    let mcap = out.join("run.mcap");
    let s = summary(&mcap);
    check_channels(&s, &FOLLOWERS);
    let mut scans = Vec::new();
    for r in FOLLOWERS {
        let full = std::fs::read_to_string(out.join(r).join("full_log.csv")).unwrap_or_default();
        let steps = data_rows(&full);
        assert!(steps > 500, "{r}: {steps} steps");
        assert_eq!(count(&s, &format!("/{r}/scan")), steps, "{r}");
        assert_eq!(count(&s, &format!("/{r}/input")), steps, "{r}");
        assert_eq!(count(&s, &format!("/{r}/record")), steps, "{r}");
        assert!(count(&s, &format!("/{r}/ground_truth")) > 0, "{r}");
        scans.push((r.to_string(), steps));
    }
    for r in ["smr11", "smr8", "smr15", "smr6"] {
        let odo = std::fs::read_to_string(out.join(r).join("odometry.log")).unwrap_or_default();
        assert_eq!(
            samples(&s, &format!("/{r}/odometry")),
            odo.lines().count() as u64,
            "{r}"
        );
    }
    check_replay(&mcap, &scans);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Starts a short v2 run on the demo and waits until it has finished; its id.
fn finished_demo_run(port: u16) -> String {
    let body = serde_json::json!({
        "order": ["smr11", "smr8", "smr15", "smr6"],
        "preset": "v2",
        "route": "drive @v0.3 :($drivendist > 2)\nstop\n",
    });
    let online = common::demo::robots_where(port, 4, 30, |r| r["online"] == true);
    assert_eq!(online, 4);
    let id = common::demo::start_run(port, &body.to_string());
    let until = Instant::now() + Duration::from_secs(60);
    loop {
        let (_, run) = get(port, &format!("/api/runs/{id}"), "demo-token", "GET", "");
        let state = serde_json::from_str::<Value>(&run).unwrap_or_default()["state"].clone();
        if state == "finished" {
            return id;
        }
        assert!(Instant::now() < until, "the run did not finish: {run}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Whether every agent's spool of the run is acknowledged to its last record: everything the
/// robots recorded is stored.
fn spools_acknowledged(data: &Path, run: &str) -> bool {
    let Ok(robots) = std::fs::read_dir(data.join("spool")) else {
        return false;
    };
    let mut spools = 0;
    for robot in robots.flatten() {
        for stream in ["step", "scan", "odometry"] {
            let jsonl = robot.path().join(format!("{run}.{stream}.jsonl"));
            let Ok(text) = std::fs::read_to_string(&jsonl) else {
                continue;
            };
            spools += 1;
            let last = text
                .lines()
                .last()
                .and_then(|l| serde_json::from_str::<Value>(l).ok())
                .and_then(|v| v["seq"].as_u64());
            let acked = std::fs::read_to_string(jsonl.with_extension("acked"))
                .ok()
                .and_then(|a| a.trim().parse::<u64>().ok());
            if last.is_none() || last != acked {
                return false;
            }
        }
    }
    // The leader's odometry, and each follower's three streams.
    spools == 1 + 3 * FOLLOWERS.len()
}

#[test]
fn a_demo_runs_mcap_holds_what_the_server_stored_and_replays_exactly() {
    let Some(()) = python_readers() else { return };
    let dir = common::temp_dir("recording-demo");
    let (demo, port) = start_demo(&dir);
    let id = finished_demo_run(port);
    let until = Instant::now() + Duration::from_secs(30);
    while !spools_acknowledged(&dir.join("data"), &id) {
        assert!(
            Instant::now() < until,
            "records still unacknowledged after 30 s"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let (st, bytes) = request(
        port,
        &format!("/api/runs/{id}/run.mcap"),
        "demo-token",
        "GET",
        "",
    );
    assert_eq!(st, 200);
    let mcap = dir.join("run.mcap");
    std::fs::write(&mcap, &bytes).unwrap_or_else(|e| panic!("{e}"));
    let s = summary(&mcap);
    check_channels(&s, &FOLLOWERS);
    assert_eq!(s["topics"]["/events"]["schema_encoding"], "jsonschema");
    let mut scans = Vec::new();
    for r in FOLLOWERS {
        let (_, full) = get(
            port,
            &format!("/api/runs/{id}/robots/{r}/full_log.csv"),
            "demo-token",
            "GET",
            "",
        );
        let steps = data_rows(&full);
        assert!(steps > 20, "{r}: {steps} steps");
        // One scan record per step the agent took, as stored.
        assert_eq!(count(&s, &format!("/{r}/scan")), steps, "{r}");
        assert_eq!(count(&s, &format!("/{r}/input")), steps, "{r}");
        assert_eq!(count(&s, &format!("/{r}/record")), steps, "{r}");
        scans.push((r.to_string(), steps));
    }
    for r in ["smr11", "smr8", "smr15", "smr6"] {
        let (_, odo) = get(
            port,
            &format!("/api/runs/{id}/robots/{r}/odometry.log"),
            "demo-token",
            "GET",
            "",
        );
        assert_eq!(
            samples(&s, &format!("/{r}/odometry")),
            odo.lines().count() as u64,
            "{r}"
        );
    }
    // logs.zip carries the same recording.
    let (st, zip) = request(
        port,
        &format!("/api/runs/{id}/logs.zip"),
        "demo-token",
        "GET",
        "",
    );
    assert_eq!(st, 200);
    let mut archive =
        zip::ZipArchive::new(std::io::Cursor::new(zip)).unwrap_or_else(|e| panic!("{e}"));
    let mut inner = Vec::new();
    std::io::copy(
        &mut archive
            .by_name("run.mcap")
            .unwrap_or_else(|e| panic!("{e}")),
        &mut inner,
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let zipped = dir.join("zipped.mcap");
    std::fs::write(&zipped, &inner).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(summary(&zipped)["topics"], s["topics"]);
    // The thesis's odometry tables from the zip as downloaded.
    let zip_path = dir.join("logs.zip");
    std::fs::write(&zip_path, archive.into_inner().into_inner()).unwrap_or_else(|e| panic!("{e}"));
    let zip_s = zip_path.display().to_string();
    let tables = common::convoy_json(&["analyze", "odometry", &zip_s, "--json"]);
    assert_eq!(tables["rows"].as_array().map(Vec::len), Some(9), "{tables}");
    stop_demo(demo);
    check_replay(&mcap, &scans);
    let _ = std::fs::remove_dir_all(&dir);
}

/// `convoy bench download` on a short run: the store read page by page (the odometry spans
/// several pages), run.mcap and logs.zip streamed by `convoy server` in its own process, each
/// download holding every stored record, counted per robot and stream.
#[test]
fn a_streamed_download_holds_every_stored_record() {
    let v = common::convoy_json(&["bench", "download", "--hours", "0.01", "--json"]);
    let stored = v["records"].as_u64().unwrap_or(0);
    // 36 s of four robots: three followers' scans and steps at 10 Hz, everyone's odometry.
    assert!(stored > 15_000, "{v}");
    for file in ["run.mcap", "logs.zip"] {
        assert_eq!(v[file]["every_record"], true, "{file}: {v}");
        assert_eq!(v[file]["records"], "complete", "{file}: {v}");
        assert!(
            v[file]["bytes"].as_u64().unwrap_or(0) > 100_000,
            "{file}: {v}"
        );
    }
}
