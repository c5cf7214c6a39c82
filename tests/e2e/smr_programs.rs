//! Any SMR program runs against the simulator unchanged: C clients written to
//! docs/protocols.md with the robots' real addresses compiled in, run inside a network
//! namespace that holds those addresses (scripts/smr-netns.sh), against `convoy sim serve
//! --endpoints`. A leader's client queues a route (fwd, turn, drive with a stop condition)
//! with `log` and `control "savelog"`; a follower's reads poses and scans from the virtual
//! ulmsserver and drives with `motorcmds`. A strict follower, written as the lab's programs
//! are (beam i at characters 4i..4i+3 after the `<bin>` tag, the pose from `<pose
//! name="robot"`), follows a leader's program through the whole thesis route, and `convoy
//! analyze run` scores the `sim serve --out` directory. No packet goes to a robot address
//! outside the namespace. Skipped with a message only where CI is unset and no namespace can
//! be made.

use crate::common;

use std::path::Path;
use std::process::Command;

const ENDPOINTS: &str = "\
# The thesis's robots: 192.38.66.80 + robot number; the leader's mrc on 31004, a follower's on 31008.
smr11 = { host = \"192.38.66.91\", mrc = 31004, ulms = 24919 }
smr8 = { host = \"192.38.66.88\", mrc = 31008, ulms = 24919 }
";

fn netns_script() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/smr-netns.sh")
}

/// Whether a namespace can be made here; in CI it must.
fn namespace_available() -> bool {
    let ok = Command::new(netns_script())
        .arg("--check")
        .status()
        .is_ok_and(|s| s.success());
    if !ok && std::env::var_os("CI").is_some() {
        panic!("scripts/smr-netns.sh --check failed, and CI must run this test");
    }
    ok
}

/// A fresh directory for a test's programs and files, or none (with a message) where no
/// namespace can be made and CI is not set.
fn scratch_dir(name: &str) -> Option<std::path::PathBuf> {
    if !namespace_available() {
        eprintln!("SKIPPED: no network namespace can be made here (scripts/smr-netns.sh --check)");
        return None;
    }
    let dir = std::env::temp_dir().join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
    Some(dir)
}

fn compile(dir: &Path, source: &str, out: &str, defines: &[&str]) {
    let status = Command::new("cc")
        .args(["-Wall", "-Werror", "-O1", "-o"])
        .arg(dir.join(out))
        .args(defines)
        .arg(
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("tests/c")
                .join(source),
        )
        .arg("-lm")
        .status()
        .unwrap_or_else(|e| panic!("cc: {e} (scripts/install-test-deps.sh installs gcc)"));
    assert!(status.success(), "compiling {source}");
}

/// `KEY v1 v2 ...` from the clients' output.
fn figures(text: &str, key: &str) -> Vec<f64> {
    text.lines()
        .find_map(|l| l.strip_prefix(key))
        .map(|rest| {
            rest.split_whitespace()
                .filter_map(|w| w.parse().ok())
                .collect()
        })
        .unwrap_or_else(|| panic!("no `{key}` line in: {text}"))
}

#[test]
fn c_clients_drive_the_simulated_robots_at_their_real_addresses() {
    let Some(dir) = scratch_dir("convoy-smr-programs") else {
        return;
    };
    let log = dir.join("leader.log");
    compile(
        &dir,
        "smr_route.c",
        "route",
        &[
            "-DROBOT_HOST=\"192.38.66.91\"",
            "-DMRC_PORT=31004",
            &format!("-DLOG_FILE=\"{}\"", log.display()),
        ],
    );
    compile(
        &dir,
        "smr_follower.c",
        "follower",
        &[
            "-DROBOT_HOST=\"192.38.66.88\"",
            "-DMRC_PORT=31008",
            "-DULMS_PORT=24919",
        ],
    );
    let endpoints = dir.join("endpoints.toml");
    std::fs::write(&endpoints, ENDPOINTS).unwrap_or_else(|e| panic!("{e}"));
    // Inside the namespace: the simulator, then the leader's program, then the follower's.
    let inner = format!(
        "\"{convoy}\" sim serve --followers 1 --endpoints \"{ep}\" >/dev/null 2>\"{dir}/serve.err\" & S=$!; \
         timeout 90 \"{dir}/route\"; R=$?; timeout 30 \"{dir}/follower\"; F=$?; kill $S; wait $S; \
         exit $((R | F))",
        convoy = env!("CARGO_BIN_EXE_convoy"),
        ep = endpoints.display(),
        dir = dir.display(),
    );
    let text = in_namespace(&endpoints, &inner, &dir);

    // The leader drove fwd 0.5, turn 90, drive 0.3: it ends near (0.5, 0.3) facing +y.
    let end = figures(&text, "end ");
    let (x, y, th) = (end[0], end[1], end[2]);
    assert!((x - 0.5).abs() < 0.12 && (y - 0.3).abs() < 0.12, "{text}");
    assert!((th - std::f64::consts::FRAC_PI_2).abs() < 0.15, "{text}");
    // Its mrc logged $time $odox $odoy $odoth every 10 ms and saved them.
    let saved = std::fs::read_to_string(&log).unwrap_or_else(|e| panic!("{e}"));
    let rows: Vec<&str> = saved.lines().collect();
    assert!(rows.len() > 300, "{} rows", rows.len());
    assert!(rows.iter().all(|r| r.split_whitespace().count() == 4));

    // The follower saw 512 beams with its pose at zero, drove 2 s at 0.2 m/s and stopped.
    assert_eq!(figures(&text, "beams ")[0], 512.0, "{text}");
    let start = figures(&text, "start ");
    assert!(start.iter().all(|v| v.abs() < 1e-3), "{text}");
    let follower_end: Vec<f64> = text
        .lines()
        .filter(|l| l.starts_with("end "))
        .nth(1)
        .map(|l| {
            l[4..]
                .split_whitespace()
                .filter_map(|w| w.parse().ok())
                .collect()
        })
        .unwrap_or_else(|| panic!("no follower end in {text}"));
    assert!(
        (0.3..0.5).contains(&follower_end[0]) && follower_end[1].abs() < 0.02,
        "{text}"
    );
}

/// Runs `inner` (a shell command line) inside a namespace holding the robots' addresses;
/// panics with what it printed unless it succeeds. Returns its stdout.
fn in_namespace(endpoints: &Path, inner: &str, dir: &Path) -> String {
    let out = Command::new(netns_script())
        .arg(endpoints)
        .args(["--", "sh", "-c", inner])
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    let serve_err = std::fs::read_to_string(dir.join("serve.err")).unwrap_or_default();
    assert!(
        out.status.success(),
        "{text}\n{}\nsimulator: {serve_err}",
        String::from_utf8_lossy(&out.stderr)
    );
    text
}

fn cross_track(report: &serde_json::Value) -> [f64; 3] {
    let c = &report["followers"][0]["cross_track_m"];
    ["mean", "p95", "max"].map(|k| c[k].as_f64().unwrap_or(f64::NAN))
}

/// The leader's program queueing the thesis route, and the strict follower, built in `dir`.
fn build_leader_and_strict_follower(dir: &Path) {
    let route = dir.join("thesis.smr");
    std::fs::write(&route, convoy_proto::smrcl::THESIS_ROUTE).unwrap_or_else(|e| panic!("{e}"));
    compile(
        dir,
        "smr_queue.c",
        "leader",
        &[
            "-DROBOT_HOST=\"192.38.66.91\"",
            "-DMRC_PORT=31004",
            &format!("-DROUTE_FILE=\"{}\"", route.display()),
        ],
    );
    compile(
        dir,
        "smr_strict_follower.c",
        "follower",
        &[
            "-DROBOT_HOST=\"192.38.66.88\"",
            "-DMRC_PORT=31008",
            "-DULMS_PORT=24919",
        ],
    );
}

/// The strict follower of tests/c follows a leader's program through the whole thesis route,
/// seeing the leader in at least 90 % of its steps without a contact; `sim serve --out` keeps
/// the run and `convoy analyze run` scores it beside convoy's thesis preset on that route.
#[test]
fn a_strict_c_follower_follows_the_thesis_route_and_is_scored() {
    let Some(dir) = scratch_dir("convoy-smr-strict") else {
        return;
    };
    build_leader_and_strict_follower(&dir);
    let endpoints = dir.join("endpoints.toml");
    std::fs::write(&endpoints, ENDPOINTS).unwrap_or_else(|e| panic!("{e}"));
    let run_dir = dir.join("run");
    // The simulator keeping the run, the follower waiting for its odometry reset, the leader's
    // program queueing the route; when both programs end, Ctrl-C writes the run.
    let inner = format!(
        "\"{convoy}\" sim serve --followers 1 --endpoints \"{ep}\" --out \"{run}\" >/dev/null 2>\"{dir}/serve.err\" & S=$!; \
         timeout 300 \"{dir}/follower\" > \"{dir}/follower.out\" & F=$!; \
         timeout 300 \"{dir}/leader\"; R=$?; wait $F; FR=$?; kill -INT $S; wait $S; W=$?; \
         cat \"{dir}/follower.out\"; exit $((R | FR | W))",
        convoy = env!("CARGO_BIN_EXE_convoy"),
        ep = endpoints.display(),
        run = run_dir.display(),
        dir = dir.display(),
    );
    let text = in_namespace(&endpoints, &inner, &dir);
    println!("{text}");

    // The strict reader found every beam where the layout puts it, and the leader.
    assert_eq!(figures(&text, "layout size ")[0], 2048.0, "{text}");
    let steps = figures(&text, "steps ");
    let seen_share = steps[1] / steps[0];
    assert!(steps[0] > 400.0 && seen_share >= 0.9, "{text}");
    // The route is some 17 m; the follower ends behind the leader's end.
    assert_eq!(figures(&text, "queued ")[0], 18.0, "{text}");
    assert!(figures(&text, "driven ")[0] > 14.0, "{text}");
    let ends: Vec<Vec<f64>> = text
        .lines()
        .filter_map(|l| l.strip_prefix("end "))
        .map(|l| {
            l.split_whitespace()
                .filter_map(|w| w.parse().ok())
                .collect()
        })
        .collect();
    assert_eq!(ends.len(), 2, "{text}");

    // Scored from the run directory, as a student would: convoy analyze run DIR.
    let report = common::convoy_json(&["analyze", "run", &run_dir.to_string_lossy(), "--json"]);
    assert_eq!(report["collisions"], 0, "{report}");
    assert_eq!(
        report["contacts"].as_array().map(Vec::len),
        Some(0),
        "{report}"
    );
    let follower = &report["followers"][0];
    let clearance = follower["min_clearance_m"].as_f64().unwrap_or(0.0);
    assert!(clearance > 0.0, "{report}");
    let gap_min = follower["gap_m"]["min"].as_f64().unwrap_or(0.0);
    assert!(gap_min > 0.0, "{report}");
    assert!(
        run_dir
            .join("run.mcap")
            .metadata()
            .is_ok_and(|m| m.len() > 0),
        "no run.mcap"
    );
    let strict = cross_track(&report);
    assert!(strict[0] < 0.3, "{report}");

    // convoy's own follower, thesis preset, on the same route.
    let convoy = common::sim_json("thesis", 1, "thesis", &[]);
    let ours = cross_track(&convoy);
    println!(
        "cross-track mean/p95/max (m), position 1: strict C follower {:.3}/{:.3}/{:.3}, \
         convoy thesis preset {:.3}/{:.3}/{:.3}; seen {:.1} % of {} steps; smallest clearance \
         {clearance:.3} m, smallest gap {gap_min:.3} m; thesis metric mean {:.3} vs {:.3} m",
        strict[0],
        strict[1],
        strict[2],
        ours[0],
        ours[1],
        ours[2],
        seen_share * 100.0,
        steps[0],
        follower["thesis_metric_m"]["mean"]
            .as_f64()
            .unwrap_or(f64::NAN),
        convoy["followers"][0]["thesis_metric_m"]["mean"]
            .as_f64()
            .unwrap_or(f64::NAN),
    );
}
