//! Helpers shared by the end-to-end tests: run the real binary, parse its JSON, temp dirs.

#![allow(dead_code, unreachable_pub)]

pub mod demo;

use std::path::PathBuf;
use std::process::{Command, Output};

use serde_json::Value;

pub use convoy_lab::process::Killed;
pub use convoy_testkit::{temp_dir, until, wait_for};

pub fn convoy(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_convoy"))
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("running convoy {args:?}: {e}"))
}

/// Runs convoy, requires success and exactly one JSON object on stdout.
pub fn convoy_json(args: &[&str]) -> Value {
    let out = convoy(args);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "convoy {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<&str> = stdout.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "expected one JSON line, got {stdout}");
    serde_json::from_str(lines[0]).unwrap_or_else(|e| panic!("{e}: {stdout}"))
}

/// `convoy sim --route ROUTE --followers N --preset PRESET EXTRA... --json`.
pub fn sim_json(route: &str, followers: usize, preset: &str, extra: &[&str]) -> Value {
    let n = followers.to_string();
    let mut args = vec![
        "sim",
        "--route",
        route,
        "--followers",
        &n,
        "--preset",
        preset,
    ];
    args.extend_from_slice(extra);
    args.push("--json");
    convoy_json(&args)
}

/// What `convoy sim --route ROUTE --followers N --preset PRESET --json` reports, from the
/// library calls the command makes (the scene, the lockstep run, the report) without the
/// binary; `tweak` sets what the flags would (`--seed`, `--no-relay`, an occlusion, ...).
pub fn lockstep_report(
    route: &str,
    followers: usize,
    params: convoy_proto::FollowerParams,
    leader_speed_mps: f64,
    tweak: impl FnOnce(&mut convoy_sim::lockstep::SimConfig),
) -> Value {
    use convoy_sim::lockstep::{self, SimConfig};
    let scene = convoy_sim::scenario::scene(route, followers, leader_speed_mps, None)
        .unwrap_or_else(|e| panic!("{e}"));
    let mut cfg = SimConfig::new(scene.route, followers, params, scene.world);
    tweak(&mut cfg);
    let out = lockstep::run(&cfg, |_| {}).unwrap_or_else(|e| panic!("{e}"));
    let mut json =
        serde_json::to_value(convoy_analysis::report::compute(&out.run)).unwrap_or_default();
    if let Some(o) = json.as_object_mut() {
        let leader = out.leader_guard.iter().filter(|n| n.began).count();
        o.insert("leader_guard_interventions".into(), leader.into());
        o.insert("leader_held_by_guard_s".into(), out.leader_held_s.into());
    }
    json
}

pub fn f(v: &Value, path: &[&str]) -> f64 {
    let mut cur = v;
    for p in path {
        cur = &cur[*p];
    }
    cur.as_f64()
        .unwrap_or_else(|| panic!("{path:?} is not a number in {v}"))
}

/// A server on `data` (in this process, on a real TCP port and SQLite file) with a running
/// run `run` in which smr8 follows smr11, and smr8's agent token.
pub async fn server_with_run(
    data: &std::path::Path,
    options: convoy_server::ServerOptions,
    run: &str,
) -> (convoy_server::Shared, std::net::SocketAddr, String) {
    use convoy_server::model::{RunRow, RunState};
    // smr8 follows smr11, which never connects: the run stays running (a leader that
    // reconnects without driving its route ends its run, and a run whose robot is offline
    // for `offline_abort` is aborted), so what smr8 makes is the run's.
    let options = convoy_server::ServerOptions {
        offline_abort: std::time::Duration::from_secs(3600),
        ..options
    };
    let (state, _) =
        convoy_server::AppState::open_with(data, options).unwrap_or_else(|e| panic!("{e}"));
    let token = state
        .add_agent_token("smr8")
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    state
        .store()
        .insert_run(RunRow {
            id: run.into(),
            state: RunState::Running,
            order: vec!["smr11".into(), "smr8".into()],
            route: "thesis".into(),
            preset: convoy_proto::Preset::Thesis,
            created_at: 0.0,
            started_at: Some(0.0),
            finished_at: None,
        })
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let (listener, addr) = convoy_testkit::loopback().await;
    tokio::spawn(convoy_server::serve(
        listener,
        state.clone(),
        std::future::pending(),
    ));
    (state, addr, token)
}

/// smr8's real uplink to the server at `addr`, spooling in `spool`.
pub fn uplink(
    addr: std::net::SocketAddr,
    token: String,
    spool: PathBuf,
) -> convoy_agent::uplink::Uplink {
    let logs = convoy_agent::logs::Logs::open(None, true).unwrap_or_else(|e| panic!("{e}"));
    convoy_agent::uplink::Uplink::start(
        convoy_agent::uplink::UplinkConfig {
            url: format!("ws://{addr}"),
            also: Vec::new(),
            token,
            robot: "smr8".into(),
            role: convoy_proto::wire::Role::Follower,
            lidar: serde_json::json!({}),
            spool_dir: spool,
        },
        logs,
    )
    .unwrap_or_else(|e| panic!("{e}"))
}

/// A world with a leader and one follower on a straight line; the leader's mrc gets a slow
/// 8 m drive. The devices tests' robots.
pub async fn two_robots(time_scale: f64, name: &str) -> convoy_sim::devices::VirtualWorld {
    two_robots_via(time_scale, name, convoy_sim::devices::LidarVia::Pty).await
}

/// [`two_robots`] with the LiDARs reached as `via` says.
pub async fn two_robots_via(
    time_scale: f64,
    name: &str,
    via: convoy_sim::devices::LidarVia,
) -> convoy_sim::devices::VirtualWorld {
    use convoy_sim::devices::{DeviceConfig, VirtualWorld};
    use convoy_sim::engine::EngineConfig;
    use convoy_sim::scenario;
    let world = VirtualWorld::start(DeviceConfig {
        engine: EngineConfig {
            ids: scenario::robot_ids(1),
            starts: scenario::start_line(1),
            world: scenario::straight_world(1),
            lidar: convoy_sim::lidar::LidarSpec::default(),
            seed: 5,
            robots: vec![convoy_sim::dynamics::RobotSpec::default(); 3],
            record: false,
        },
        time_scale,
        link_dir: std::env::temp_dir().join(format!("convoy-test-{}-{name}", std::process::id())),
        lidar_via: via,
        binds: Vec::new(),
    })
    .await
    .unwrap_or_else(|e| panic!("virtual devices: {e}"));
    world.with_engine(|e| {
        if let Ok(st) = convoy_proto::smrcl::parse_statement("drive @v0.15 :($drivendist > 8)") {
            e.mrc[0].push(st);
        }
    });
    world
}

/// A log record's body: one follower step at `i` hundredths of a second.
pub fn step_body(i: u64) -> convoy_proto::wire::RecordBody {
    convoy_proto::wire::RecordBody::Step {
        step: convoy_proto::FollowerRecord {
            time_s: i as f64 * 0.01,
            distance_m: 0.5,
            ..convoy_proto::FollowerRecord::default()
        },
    }
}

/// `convoy sim` over the devices (with `devices_extra`) and in lockstep, both with `args`:
/// the devices run must complete without a collision, and each follower's mean cross-track
/// error be within 30 % of the lockstep run's. Returns the devices run's followers.
pub fn assert_devices_follow_as_lockstep(devices_extra: &[&str], args: &[&str]) -> Vec<Value> {
    let mut devices_args = vec!["sim", "--transport", "devices"];
    devices_args.extend(devices_extra);
    devices_args.extend(args);
    let devices = convoy_json(&devices_args);
    let mut lockstep_args = vec!["sim"];
    lockstep_args.extend(args);
    let lockstep = convoy_json(&lockstep_args);
    assert_eq!(devices["completed"], true, "{devices}");
    assert_eq!(devices["collisions"], 0, "{devices}");
    let followers = |v: &Value| v["followers"].as_array().cloned().unwrap_or_default();
    let (d, l) = (followers(&devices), followers(&lockstep));
    assert_eq!(d.len(), l.len(), "{devices}");
    for (a, b) in d.iter().zip(&l) {
        let (x, y) = (
            f(a, &["cross_track_m", "mean"]),
            f(b, &["cross_track_m", "mean"]),
        );
        assert!(
            (x - y).abs() <= 0.3 * y,
            "{}: cross-track {x:.4} m over the devices ({devices_extra:?}), {y:.4} m in lockstep",
            a["robot"]
        );
    }
    d
}

/// `convoy server` on `addr` with its data in `data` (and `CONVOY_TOKEN` if given), killed
/// when dropped.
/// Starts `cmd` (a `convoy server` with `--bind 127.0.0.1:0`) and waits for the address it
/// says it listens on: the kernel's choice, so no other test can be handed the same port in
/// between. Its stdout goes on being read (and dropped) so it never blocks on a full pipe.
pub fn spawn_listening(mut cmd: Command) -> (Killed, std::net::SocketAddr) {
    use std::io::BufRead;
    let mut child = cmd
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("{e}"));
    let stdout = child.stdout.take().unwrap_or_else(|| panic!("no stdout"));
    let child = Killed(child);
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stdout)
            .lines()
            .map_while(Result::ok)
        {
            if let Some(a) = line.strip_prefix("convoy server on http://") {
                let _ = tx.send(a.trim().to_string());
            }
        }
    });
    let addr = rx
        .recv_timeout(convoy_testkit::PATIENCE)
        .unwrap_or_else(|e| panic!("convoy server did not say where it listens: {e}"));
    let addr = addr.parse().unwrap_or_else(|e| panic!("{addr:?}: {e}"));
    (child, addr)
}

pub fn convoy_server(
    data: &std::path::Path,
    addr: std::net::SocketAddr,
    operator_token: Option<&str>,
) -> Killed {
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_convoy"));
    cmd.args(["server", "--bind", &addr.to_string(), "--data"])
        .arg(data)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
    if let Some(t) = operator_token {
        cmd.env("CONVOY_TOKEN", t);
    }
    Killed(cmd.spawn().unwrap_or_else(|e| panic!("{e}")))
}

/// Whether python3 can import `modules` (e.g. "mcap, mcap_protobuf"); without them a test
/// skips with the reason printed, only outside CI: in CI they are required (installed by
/// scripts/install-test-deps.sh).
pub fn python_has(modules: &str) -> bool {
    let ok = Command::new("python3")
        .args(["-c", &format!("import {modules}")])
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI: python3 with {modules} is required (scripts/install-test-deps.sh)"
        );
        eprintln!("SKIPPED: python3 with {modules} not found (scripts/install-test-deps.sh)");
    }
    ok
}
