//! `convoy demo` starts the server, the simulated robots and their agents: the dashboard page
//! is served, every robot registers, a run starts from the API, and SIGINT ends it cleanly.

use crate::common;

use common::demo::{get, one_demo, robots_where, start_demo, start_run, stop_demo};

#[test]
fn demo_serves_the_dashboard_and_runs_a_convoy() {
    let _one = one_demo();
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
    common::demo::stop_run(port, &id);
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

/// How many records of each stream one robot holds: as the agent spooled them (everything it
/// gave out), or as a download of the run holds them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Counts {
    steps: usize,
    odometry: usize,
    scans: usize,
}

impl Counts {
    fn total(self) -> usize {
        self.steps + self.odometry + self.scans
    }

    /// What `self` has that `got` lacks.
    fn short_of(self, got: Counts) -> usize {
        self.steps.saturating_sub(got.steps)
            + self.odometry.saturating_sub(got.odometry)
            + self.scans.saturating_sub(got.scans)
    }
}

/// Lines of the agent's spool of one stream of the run: every record it gave out.
fn spooled(data: &std::path::Path, robot: &str, run: &str, stream: &str) -> usize {
    let safe: String = run
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    let path = data
        .join("spool")
        .join(robot)
        .join(format!("{safe}.{stream}.jsonl"));
    std::fs::read(&path).map_or(0, |b| b.iter().filter(|&&c| c == b'\n').count())
}

/// One logs.zip as downloaded: its records state (header and run.json), and per robot the
/// steps of full_log.csv (their seqs in order, and how many are missing below the last), the
/// odometry.log lines and run.mcap's scans, steps and odometry.
struct Download {
    header: String,
    records: serde_json::Value,
    /// Per robot: its counts, and the seqs missing below the highest step in full_log.csv.
    counts: Vec<(String, Counts, usize)>,
}

fn download(port: u16, run: &str, order: &[&str], query: &str) -> Download {
    let path = format!("/api/runs/{run}/logs.zip{query}");
    let (st, head, body) = common::demo::exchange(port, &path, "demo-token", "GET", "");
    assert_eq!(st, 200, "{path}: {head}");
    let header = head
        .lines()
        .find_map(|l| {
            l.to_ascii_lowercase()
                .strip_prefix("x-convoy-records: ")
                .map(|v| v.trim().to_string())
        })
        .unwrap_or_else(|| panic!("no X-Convoy-Records in {head}"));
    let mut zip =
        zip::ZipArchive::new(std::io::Cursor::new(body)).unwrap_or_else(|e| panic!("{e}"));
    let mut file = |name: &str| {
        let mut text = Vec::new();
        std::io::Read::read_to_end(
            &mut zip.by_name(name).unwrap_or_else(|e| panic!("{name}: {e}")),
            &mut text,
        )
        .unwrap_or_else(|e| panic!("{name}: {e}"));
        text
    };
    let run_json: serde_json::Value =
        serde_json::from_slice(&file("run.json")).unwrap_or_else(|e| panic!("run.json: {e}"));
    let mcap =
        convoy_record::mcap_in::read(&file("run.mcap")).unwrap_or_else(|e| panic!("run.mcap: {e}"));
    let counts = order
        .iter()
        .map(|robot| {
            let full =
                String::from_utf8_lossy(&file(&format!("{robot}/full_log.csv"))).into_owned();
            let seqs: Vec<u64> = full
                .lines()
                .skip(1)
                .map(|l| {
                    l.rsplit(',')
                        .nth(1)
                        .and_then(|s| s.parse().ok())
                        .unwrap_or(u64::MAX)
                })
                .collect();
            // In seq order, each once; a hole (a batch refused and asked for again) is only
            // allowed while the record is not stated complete, and counts as short there.
            assert!(
                seqs.windows(2).all(|w| w[0] < w[1]),
                "{robot}/full_log.csv seqs out of order or repeated: {} rows",
                seqs.len()
            );
            let holes = seqs
                .last()
                .map_or(0, |&last| last as usize + 1 - seqs.len());
            let odo = file(&format!("{robot}/odometry.log"));
            let odometry = odo.iter().filter(|&&c| c == b'\n').count();
            let rec = mcap.robots.iter().find(|r| r.id == *robot);
            let (scans, steps, mcap_odo) = rec.map_or((0, 0, 0), |r| {
                (r.scans.len(), r.steps.len(), r.odometry.len())
            });
            assert_eq!(
                (steps, mcap_odo),
                (seqs.len(), odometry),
                "{robot}: run.mcap against the CSV logs"
            );
            (
                robot.to_string(),
                Counts {
                    steps: seqs.len(),
                    odometry,
                    scans,
                },
                holes,
            )
        })
        .collect();
    Download {
        header,
        records: run_json["records"].clone(),
        counts,
    }
}

/// The download against what the agents gave out: complete means every record of every
/// robot is in it, and a follower has one step per scan; arriving means at most `missing` are
/// not, among the robots that reported.
fn check_state(d: &Download, data: &std::path::Path, run: &str) {
    let state = d.records["state"].as_str().unwrap_or_default();
    assert!(
        d.header.starts_with(state),
        "header {} against run.json {}",
        d.header,
        d.records
    );
    let waiting: Vec<&str> = d.records["waiting_for"]
        .as_array()
        .map(|a| a.iter().filter_map(|v| v.as_str()).collect())
        .unwrap_or_default();
    let mut short = 0;
    for (robot, got, holes) in &d.counts {
        let gave = Counts {
            steps: spooled(data, robot, run, "step"),
            odometry: spooled(data, robot, run, "odometry"),
            scans: spooled(data, robot, run, "scan"),
        };
        println!(
            "{robot}: gave out {gave:?}, downloaded {got:?}, {holes} steps missing below the last"
        );
        if !waiting.contains(&robot.as_str()) {
            short += gave.short_of(*got);
        }
        if state == "complete" {
            assert_eq!(
                *holes, 0,
                "{robot}/full_log.csv has a hole, stated complete"
            );
            assert_eq!(*got, gave, "{robot}: stated complete");
            assert!(gave.total() > 0, "{robot} gave out nothing");
            if got.scans > 0 {
                assert_eq!(got.scans, got.steps, "{robot}: one step per scan");
            }
        }
    }
    let missing = d.records["missing"].as_u64().unwrap_or(0) as usize;
    assert!(
        short <= missing,
        "{short} records short, stated {}",
        d.records
    );
}

/// Whether run `id`'s events hold the convoy's safety stop (an e-stop from a robot), and the
/// events.
fn safety_stopped(port: u16, id: &str) -> (bool, String) {
    let (_, events) = get(
        port,
        &format!("/api/runs/{id}/events.jsonl"),
        "demo-token",
        "GET",
        "",
    );
    let stopped = events.lines().any(|l| {
        serde_json::from_str::<serde_json::Value>(l).is_ok_and(|e| {
            e["kind"] == "estop"
                && e["detail"]
                    .as_str()
                    .is_some_and(|d| d.starts_with("robot by"))
        })
    });
    (stopped, events)
}

#[test]
fn a_demo_at_four_times_real_time_records_a_run_whole_and_says_when_it_is() {
    let _one = one_demo();
    let dir = common::temp_dir("demo-records");
    let (demo, port, _) = common::demo::start_demo_with(&dir, &["--time-scale", "4"]);
    // Every robot online, its clock measured at four times the wall's.
    let ready = robots_where(port, 4, 60, |r| {
        r["online"] == true
            && r["clock_rate"]
                .as_f64()
                .is_some_and(|c| (c - 4.0).abs() < 0.4)
    });
    assert_eq!(
        ready,
        4,
        "{}",
        get(port, "/api/robots", "demo-token", "GET", "").1
    );
    let order = ["smr11", "smr8", "smr15", "smr6"];
    let id = start_run(
        port,
        r#"{"order": ["smr11", "smr8", "smr15", "smr6"], "route": "thesis", "preset": "v2"}"#,
    );
    let json = |path: &str| -> serde_json::Value {
        let (st, body) = get(port, path, "demo-token", "GET", "");
        assert_eq!(st, 200, "{path}: {body}");
        serde_json::from_str(&body).unwrap_or_else(|e| panic!("{path}: {e}: {body}"))
    };
    // About 20 s at four times real time; under scripts/stress-test.sh one was still running
    // at 240 s, its agents' spools draining: the deadline is generous.
    let until = std::time::Instant::now() + std::time::Duration::from_secs(600);
    let mut held = serde_json::Value::Null;
    let run = loop {
        let run = json(&format!("/api/runs/{id}"));
        if run["state"] != "running" && run["state"] != "created" {
            break run;
        }
        // Held by the convoy's own safety (a robot stopped: a LiDAR silent on a starved
        // machine, the robot ahead lost), it waits for an operator: one stops it here.
        let hold = json(&format!("/api/runs/{id}/hold"));
        if held.is_null() && !hold["held"].is_null() {
            held = hold["held"].clone();
            println!("held: {held}; stopped as an operator would");
            common::demo::stop_run(port, &id);
        }
        assert!(
            std::time::Instant::now() < until,
            "not finished in 600 s: {run}"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    // Finished; or, on a machine too busy for four times real time, stopped by the convoy's own
    // safety (a follower's guard predicting contact e-stops the convoy, and the run is aborted;
    // or a robot stopped and the convoy was held, and then stopped): the record must be whole
    // either way.
    if run["state"] != "finished" {
        let (stopped, events) = safety_stopped(port, &id);
        assert!(
            run["state"] == "aborted" && (stopped || !held.is_null()),
            "{run}\n{events}"
        );
        // The e-stop latches until an operator clears it (its alarm with it): one does.
        if stopped {
            let (st, body) = get(port, "/api/estop/clear", "demo-token", "POST", "");
            assert_eq!(st, 200, "{body}");
            println!("e-stopped by the convoy's safety; cleared as an operator would");
        }
    }
    // At the instant of the run's end: whatever it says, it is true.
    let at_once = download(port, &id, &order, "");
    println!(
        "at finished: {} ({})",
        at_once.header, at_once.records["text"]
    );
    let data = dir.join("data");
    // The agents' spools are whole once each has told the server its ends; `?wait` holds the
    // download until then.
    let waited = download(port, &id, &order, "?wait=30");
    println!(
        "with ?wait=30: {} ({})",
        waited.header, waited.records["text"]
    );
    assert_eq!(waited.records["state"], "complete", "{}", waited.records);
    check_state(&waited, &data, &id);
    check_state(&at_once, &data, &id);
    assert_eq!(
        json(&format!("/api/runs/{id}"))["records"]["state"],
        "complete"
    );
    // A wait that cannot be is refused with its reason.
    for bad in ["-1", "1e9", "soon"] {
        let path = format!("/api/runs/{id}/run.mcap?wait={bad}");
        let (st, body) = get(port, &path, "demo-token", "GET", "");
        assert!(
            st == 422 && body.contains("wait"),
            "?wait={bad}: {st} {body}"
        );
    }

    ceilings_followed_and_alarms_cleared(port, &id, &run);
    stop_demo(demo);
    let _ = std::fs::remove_dir_all(&dir);
}

/// After run `id` (as `run` shows it) of the 4x demo: few messages refused over the ceiling,
/// and every alarm raised during it cleared.
fn ceilings_followed_and_alarms_cleared(port: u16, id: &str, run: &serde_json::Value) {
    let json = |path: &str| -> serde_json::Value {
        let (st, body) = get(port, path, "demo-token", "GET", "");
        assert_eq!(st, 200, "{path}: {body}");
        serde_json::from_str(&body).unwrap_or_else(|e| panic!("{path}: {e}: {body}"))
    };
    // The ceilings follow the robots' clocks. A machine too busy for four times real time
    // stalls the uplinks, and the backlog comes at once: a message or two of it over the
    // ceiling is refused and asked for again (1-2 per robot measured with both cores busy).
    // A ceiling held at the wall's rate refused 124-198 messages per follower in this run and
    // its record was not whole after ?wait=30 (measured with set_clock_rate pinned to 1).
    let started_s = run["started_at"].as_f64().unwrap_or_default();
    let robots = json("/api/robots");
    let refused: Vec<(String, u64)> = robots
        .as_array()
        .map(|a| {
            a.iter()
                .map(|r| {
                    (
                        r["id"].as_str().unwrap_or_default().to_string(),
                        r["refused"].as_u64().unwrap_or(u64::MAX),
                    )
                })
                .collect()
        })
        .unwrap_or_default();
    println!(
        "run {id}: {:.1} s, messages refused {refused:?}",
        run["finished_at"].as_f64().unwrap_or_default() - started_s,
    );
    assert!(
        refused.iter().all(|(_, n)| *n <= 20),
        "refused throughout the run: {refused:?}"
    );
    // An alarm raised during the run (a spool growing while the machine was starved) is
    // cleared once the record is whole.
    let raised_during = |alarms: &serde_json::Value| -> Vec<serde_json::Value> {
        alarms
            .as_array()
            .map(|a| {
                a.iter()
                    .filter(|al| al["raised_s"].as_f64().is_some_and(|t| t >= started_s))
                    .cloned()
                    .collect()
            })
            .unwrap_or_default()
    };
    let raised = raised_during(&json("/api/alarms"));
    println!("alarms raised during it: {}", raised.len());
    let until = std::time::Instant::now() + std::time::Duration::from_secs(60);
    loop {
        let open: Vec<serde_json::Value> = raised_during(&json("/api/alarms"))
            .into_iter()
            .filter(|al| !al["cleared_s"].is_number())
            .collect();
        if open.is_empty() {
            break;
        }
        assert!(
            std::time::Instant::now() < until,
            "alarms still raised 60 s after the record was whole: {open:?}"
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
}

/// Runs started where the last one left the robots (no reset between, as in a lab): each
/// follower's steps are in its run's frame from the first (the odometry zeroed before the
/// first step, no jump back to zero a step in), and no follower e-stops the hall for it.
#[test]
fn a_run_started_where_the_last_one_stopped_starts_in_its_own_frame() {
    let _one = one_demo();
    let dir = common::temp_dir("demo-again");
    let (demo, port) = common::demo::four_online(&dir, "1");
    let body =
        r#"{"order": ["smr11", "smr8", "smr15", "smr6"], "route": "thesis", "preset": "v2"}"#;
    let speed = |r: &serde_json::Value| r["speed_mps"].as_f64().unwrap_or(0.0);
    for k in 0..3 {
        let id = start_run(port, body);
        // The last follower under way, then everyone stopped where they are.
        let moving = robots_where(port, 1, 60, |r| r["id"] == "smr6" && speed(r) > 0.1);
        assert_eq!(moving, 1, "run {k}: smr6 never drove");
        common::demo::stop_run(port, &id);
        let standing = robots_where(port, 4, 60, |r| speed(r).abs() < 0.01);
        assert_eq!(standing, 4, "run {k}: not every robot stopped");
        for robot in ["smr8", "smr15", "smr6"] {
            let path = format!("/api/runs/{id}/robots/{robot}/full_log.csv");
            let (st, csv) = get(port, &path, "demo-token", "GET", "");
            assert_eq!(st, 200, "{path}: {csv}");
            // Seq, x, y of each step (a step still on its way leaves a hole: no jump across it).
            let poses: Vec<(u64, f64, f64)> = csv
                .lines()
                .skip(1)
                .filter_map(|l| {
                    let f: Vec<&str> = l.split(',').collect();
                    let seq = f.get(f.len().checked_sub(2)?)?.parse().ok()?;
                    Some((seq, f.get(3)?.parse().ok()?, f.get(4)?.parse().ok()?))
                })
                .collect();
            let first = poses
                .first()
                .filter(|p| p.0 == 0)
                .map_or((f64::NAN, f64::NAN), |p| (p.1, p.2));
            let jump = poses
                .windows(2)
                .filter(|w| w[1].0 == w[0].0 + 1)
                .map(|w| (w[1].1 - w[0].1).hypot(w[1].2 - w[0].2))
                .fold(0.0f64, f64::max);
            println!(
                "run {k} {robot}: {} steps, first at {first:?}, largest step {jump:.3} m",
                poses.len()
            );
            assert!(
                first.0.hypot(first.1) < 0.02,
                "run {k} {robot}: first step at {first:?}"
            );
            assert!(jump < 0.05, "run {k} {robot}: a step of {jump:.3} m");
        }
        let (_, events) = safety_stopped(port, &id);
        assert!(!events.contains("\"kind\":\"estop\""), "run {k}: {events}");
    }
    stop_demo(demo);
    let _ = std::fs::remove_dir_all(&dir);
}
