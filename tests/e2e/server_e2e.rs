//! The coordinator with real agents on the virtual devices: a run started over REST, a
//! parameter push acknowledged by every agent, the server and one agent killed and restarted
//! mid-run without losing or duplicating a record (the convoy stopping together when the agent
//! dies, and resumed by an operator once it is back), and e-stop latency measured.

use crate::common;

use std::time::{Duration, Instant};

use common::{until, wait_for};

use convoy_agent::lidar::LidarSource;
use convoy_agent::runtime::{self, AgentConfig, AgentReport, Role};
use convoy_agent::uplink::UplinkConfig;
use convoy_proto::Preset;
use convoy_sim::devices::{DeviceConfig, VirtualWorld};
use convoy_sim::engine::EngineConfig;
use convoy_sim::lidar::LidarSpec;
use convoy_sim::scenario;
use serde_json::{Value, json};
use tokio::sync::watch;
use tokio::task::JoinHandle;

const TOKEN: &str = "e2e-operator";

/// A tiny HTTP/1.1 client for the tests (the server speaks plain HTTP on loopback).
async fn http(
    addr: std::net::SocketAddr,
    method: &str,
    path: &str,
    body: Option<Value>,
) -> (u16, Vec<u8>) {
    convoy_lab::http::request_bytes(addr, TOKEN, method, path, body)
        .await
        .unwrap_or_else(|e| panic!("{method} {path}: {e}"))
}

async fn json_http(
    addr: std::net::SocketAddr,
    method: &str,
    path: &str,
    body: Option<Value>,
) -> (u16, Value) {
    let (st, b) = http(addr, method, path, body).await;
    (st, serde_json::from_slice(&b).unwrap_or(Value::Null))
}

struct Agent {
    stop: watch::Sender<bool>,
    task: JoinHandle<Result<AgentReport, runtime::AgentError>>,
}

/// A `convoy agent` process, killed with SIGKILL when dropped.
struct AgentProcess(std::process::Child);

impl Drop for AgentProcess {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn spawn_agent_process(
    world: &VirtualWorld,
    i: usize,
    addr: std::net::SocketAddr,
    token: &str,
    dir: &std::path::Path,
) -> AgentProcess {
    let ep = &world.endpoints()[i];
    let token_file = dir.join(format!("{}.token", ep.robot));
    std::fs::create_dir_all(dir).unwrap_or_else(|e| panic!("{e}"));
    std::fs::write(&token_file, token).unwrap_or_else(|e| panic!("{e}"));
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_convoy"))
        .args([
            "agent", "--robot", &ep.robot, "--role", "follower", "--lidar",
        ])
        .arg(&ep.lidar)
        .args([
            "--mrc",
            &ep.mrc.to_string(),
            "--server",
            &format!("ws://{addr}"),
            "--token-file",
        ])
        .arg(&token_file)
        .arg("--spool-dir")
        .arg(dir.join("spool").join(&ep.robot))
        .arg("--log-dir")
        .arg(dir.join("logs").join(&ep.robot))
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("agent: {e}"));
    AgentProcess(child)
}

fn spawn_agent(
    world: &VirtualWorld,
    i: usize,
    addr: std::net::SocketAddr,
    token: &str,
    dir: &std::path::Path,
) -> Agent {
    let ep = &world.endpoints()[i];
    let role = if i == 0 { Role::Leader } else { Role::Follower };
    let cfg = AgentConfig {
        robot: ep.robot.clone(),
        role,
        lidar: (i > 0).then(|| LidarSource::Serial(ep.lidar.clone())),
        mrc_addr: ep.mrc.to_string(),
        route: None,
        params: Preset::Thesis.params(),
        log_dir: Some(dir.join("logs").join(&ep.robot)),
        keep_records: false,
        server: Some(UplinkConfig {
            url: format!("ws://{addr}"),
            also: Vec::new(),
            token: token.to_string(),
            robot: ep.robot.clone(),
            role: if i == 0 { Role::Leader } else { Role::Follower },
            lidar: Value::Null,
            spool_dir: dir.join("spool").join(&ep.robot),
        }),
    };
    let (stop, mut rx) = watch::channel(false);
    let task = tokio::spawn(runtime::run(cfg, async move {
        let _ = rx.changed().await;
    }));
    Agent { stop, task }
}

/// A real `convoy server` process (killed with SIGKILL when dropped).
struct ServerProcess(std::process::Child);

impl Drop for ServerProcess {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

async fn start_server(data: &std::path::Path, addr: std::net::SocketAddr) -> ServerProcess {
    // Its log, one JSON object a line, appended across restarts (checked at the end).
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(server_log(data))
        .unwrap_or_else(|e| panic!("server log: {e}"));
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_convoy"))
        .args([
            "--log-format",
            "json",
            "server",
            "--bind",
            &addr.to_string(),
            "--data",
        ])
        .arg(data)
        .env("CONVOY_TOKEN", TOKEN)
        .env("RUST_LOG", "info")
        .stdout(std::process::Stdio::null())
        .stderr(log)
        .spawn()
        .unwrap_or_else(|e| panic!("server: {e}"));
    let up = until(Duration::from_secs(60), || async move {
        tokio::net::TcpStream::connect(addr).await.is_ok()
    })
    .await;
    assert!(up, "server did not start");
    ServerProcess(child)
}

fn server_log(data: &std::path::Path) -> std::path::PathBuf {
    data.with_extension("log")
}

/// The server's log: every line one JSON object, the parameter push and the e-stops in the
/// audit trail with who did them, and no token anywhere.
fn check_server_log(data: &std::path::Path, tokens: &[String]) {
    let text = std::fs::read_to_string(server_log(data)).unwrap_or_default();
    let lines: Vec<Value> = text
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}")))
        .collect();
    assert!(lines.iter().all(Value::is_object));
    let audit = |action: &str| {
        lines
            .iter()
            .filter(|v| v["message"] == "audit" && v["action"] == action)
            .cloned()
            .collect::<Vec<_>>()
    };
    let push = audit("push parameters");
    let push = push
        .first()
        .unwrap_or_else(|| panic!("no parameter push in {} log lines", lines.len()));
    assert!(
        push["detail"]
            .as_str()
            .is_some_and(|d| d.starts_with("version 2 to all robots")),
        "{push}"
    );
    assert_eq!(push["by"], "server-token", "{push}");
    assert_eq!(audit("e-stop").len(), 5, "every e-stop is audited");
    assert_eq!(audit("clear e-stop").len(), 5, "every clearing is audited");
    for t in tokens.iter().map(String::as_str).chain([TOKEN]) {
        assert!(!text.contains(t), "a token is in the server's log");
    }
}

fn free_addr() -> std::net::SocketAddr {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap_or_else(|e| panic!("{e}"));
    l.local_addr().unwrap_or_else(|e| panic!("{e}"))
}

async fn all_online(addr: std::net::SocketAddr, ids: &[String]) -> bool {
    until(Duration::from_secs(30), || async move {
        let (_, robots) = json_http(addr, "GET", "/api/robots", None).await;
        let online = robots
            .as_array()
            .map(|a| {
                a.iter()
                    .filter(|r| r["online"] == true)
                    .filter_map(|r| r["id"].as_str().map(String::from))
                    .collect::<Vec<_>>()
            })
            .unwrap_or_default();
        ids.iter().all(|i| online.contains(i))
    })
    .await
}

fn data_rows(csv: &str) -> Vec<String> {
    // The thesis columns and ours, without the server's seq and param_version.
    csv.lines()
        .skip(1)
        .map(|l| l.rsplitn(3, ',').nth(2).unwrap_or("").to_string())
        .collect()
}

/// Whether `robot` is listed online by the server.
fn moving(w: &VirtualWorld) -> bool {
    w.with_engine(|e| e.robots.iter().all(|r| r.command().0 > 0.02))
}

fn all_stopped(w: &VirtualWorld) -> bool {
    w.with_engine(|e| e.robots.iter().all(|r| r.command() == (0.0, 0.0)))
}

/// Server, three simulated robots, two agents in this process and one agent process.
struct Lab {
    dir: std::path::PathBuf,
    data: std::path::PathBuf,
    ids: Vec<String>,
    tokens: Vec<String>,
    addr: std::net::SocketAddr,
    world: VirtualWorld,
}

async fn lab() -> (Lab, ServerProcess) {
    let dir = std::env::temp_dir().join(format!("convoy-e2e-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let data = dir.join("server");
    let ids = scenario::robot_ids(3);
    let tokens: Vec<String> = ids
        .iter()
        .map(|r| {
            let out = std::process::Command::new(env!("CARGO_BIN_EXE_convoy"))
                .args(["server", "token", "add", r, "--agent", r, "--data"])
                .arg(&data)
                .output();
            out.map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
                .unwrap_or_default()
        })
        .collect();
    assert!(tokens.iter().all(|t| t.len() == 32), "{tokens:?}");
    let addr = free_addr();
    let server = start_server(&data, addr).await;
    let world = VirtualWorld::start(DeviceConfig {
        engine: EngineConfig {
            ids: ids.clone(),
            starts: scenario::start_line(3),
            world: scenario::straight_world(3),
            lidar: LidarSpec::default(),
            seed: 2,
            robots: vec![convoy_sim::dynamics::RobotSpec::default(); 4],
            record: false,
        },
        time_scale: 2.0,
        link_dir: dir.join("links"),
        lidar_via: convoy_sim::devices::LidarVia::Pty,
        binds: Vec::new(),
    })
    .await
    .unwrap_or_else(|e| panic!("{e}"));
    let lab = Lab {
        dir,
        data,
        ids,
        tokens,
        addr,
        world,
    };
    (lab, server)
}

/// After a robot's agent died: every other robot of the run at zero by its own odometry (the
/// world's time then), and the run held with that robot and the cause.
async fn stop_together_after_kill(lab: &Lab, run: &str) -> f64 {
    let others = [0, 1, 3];
    let mut stopped_s = None;
    let standing = wait_for(Duration::from_secs(10), || {
        let (t, still) = lab.world.with_engine(|e| {
            let still = others
                .iter()
                .all(|&i| e.robots[i].odo_velocity_mps.abs() < 1e-9);
            (e.time_s(), still)
        });
        if still {
            stopped_s = Some(t);
        }
        still
    })
    .await;
    assert!(standing, "the others kept driving after smr15's agent died");
    let (st, hold) = json_http(lab.addr, "GET", &format!("/api/runs/{run}/hold"), None).await;
    assert_eq!(st, 200, "{hold}");
    assert_eq!(hold["held"]["robot"], "smr15", "{hold}");
    assert!(
        hold["held"]["cause"]
            .as_str()
            .is_some_and(|c| c.contains("agent was lost")),
        "{hold}"
    );
    let (_, r) = json_http(lab.addr, "GET", &format!("/api/runs/{run}"), None).await;
    assert_eq!(r["state"], "running", "held, not ended: {r}");
    stopped_s.unwrap_or(f64::INFINITY)
}

/// The held run, its robot back: still standing until an operator resumes it, then driving.
async fn resume_held_run(lab: &Lab, run: &str) {
    assert!(
        lab.world
            .with_engine(|e| e.robots.iter().all(|r| r.command() == (0.0, 0.0))),
        "a robot drove before the run was resumed"
    );
    let (st, body) = json_http(lab.addr, "POST", &format!("/api/runs/{run}/resume"), None).await;
    assert_eq!(st, 200, "{body}");
    assert_eq!(body["held"]["robot"], "smr15", "{body}");
    assert!(
        wait_for(Duration::from_secs(20), || moving(&lab.world)).await,
        "the convoy did not drive again after the resume"
    );
    let (st, again) = json_http(lab.addr, "POST", &format!("/api/runs/{run}/resume"), None).await;
    assert_eq!(st, 409, "resuming a run that is not held: {again}");
}

/// Creates and starts a run; its id once every robot moves.
async fn start_moving_run(lab: &Lab, body: Value) -> String {
    let (st, created) = json_http(lab.addr, "POST", "/api/runs", Some(body)).await;
    assert_eq!(st, 201, "{created}");
    let run = created["id"].as_str().unwrap_or_default().to_string();
    let (st, _) = json_http(lab.addr, "POST", &format!("/api/runs/{run}/start"), None).await;
    assert_eq!(st, 200);
    let moved = wait_for(Duration::from_secs(20), || moving(&lab.world)).await;
    if !moved {
        let (_, hold) = json_http(lab.addr, "GET", &format!("/api/runs/{run}/hold"), None).await;
        let (_, robots) = json_http(lab.addr, "GET", "/api/robots", None).await;
        let commands = lab
            .world
            .with_engine(|e| e.robots.iter().map(|r| r.command()).collect::<Vec<_>>());
        panic!("the convoy did not move: commands {commands:?}, hold {hold}, robots {robots}");
    }
    run
}

/// A parameter push reaches every agent, which acknowledges it.
async fn push_is_acknowledged_by_all(addr: std::net::SocketAddr, run: &str) {
    let (st, v) = json_http(
        addr,
        "PUT",
        &format!("/api/runs/{run}/params"),
        Some(json!({"lookahead_m": 1.0})),
    )
    .await;
    assert_eq!((st, v["version"].clone()), (200, json!(2)), "{v}");
    let all = json!({"smr11": true, "smr8": true, "smr15": true, "smr6": true});
    let acked = until(Duration::from_secs(10), || async {
        let (_, p) = json_http(addr, "GET", &format!("/api/runs/{run}/params"), None).await;
        p["history"][1]["acked"] == all
    })
    .await;
    assert!(acked, "not every agent acknowledged version 2");
}

/// Rows of a robot's downloaded full_log.csv.
async fn server_rows(addr: std::net::SocketAddr, run: &str, robot: &str) -> String {
    let (st, csv) = http(
        addr,
        "GET",
        &format!("/api/runs/{run}/robots/{robot}/full_log.csv"),
        None,
    )
    .await;
    assert_eq!(st, 200);
    String::from_utf8_lossy(&csv).to_string()
}

fn local_rows(lab: &Lab, robot: &str) -> Vec<String> {
    let local = std::fs::read_to_string(lab.dir.join("logs").join(robot).join("full_log.csv"))
        .unwrap_or_default();
    local.lines().skip(1).map(String::from).collect()
}

/// Every follower's downloaded log holds each seq once and matches its own log row for row;
/// records after the push carry its version.
async fn logs_match(lab: &Lab, run: &str) {
    for robot in &lab.ids[1..] {
        let csv = server_rows(lab.addr, run, robot).await;
        let seqs: Vec<u64> = csv
            .lines()
            .skip(1)
            .filter_map(|l| l.rsplit(',').nth(1)?.parse().ok())
            .collect();
        assert!(seqs.len() > 50, "{robot}: {} records", seqs.len());
        assert_eq!(
            seqs,
            (0..seqs.len() as u64).collect::<Vec<_>>(),
            "{robot}: every seq exactly once"
        );
        let server_rows = data_rows(&csv);
        let local_rows = local_rows(lab, robot);
        assert_eq!(server_rows.len(), local_rows.len(), "{robot}: row counts");
        assert_eq!(
            server_rows, local_rows,
            "{robot}: the downloaded CSV matches the agent's own log"
        );
        let versions: Vec<u32> = csv
            .lines()
            .skip(1)
            .filter_map(|l| l.rsplit(',').next()?.parse().ok())
            .collect();
        assert!(
            versions.first() == Some(&1) && versions.last() == Some(&2),
            "{robot}: {:?}",
            (versions.first(), versions.last())
        );
    }
    let (_, odo) = http(
        lab.addr,
        "GET",
        &format!("/api/runs/{run}/robots/smr11/odometry.log"),
        None,
    )
    .await;
    assert!(String::from_utf8_lossy(&odo).lines().count() > 500);
    let (st, zip) = http(lab.addr, "GET", &format!("/api/runs/{run}/logs.zip"), None).await;
    assert_eq!(st, 200);
    assert!(zip.starts_with(b"PK"));
    replays_exactly(lab, run).await;
}

/// Across the server's restart, smr15's agent restart and the parameter push, the replay of
/// run.mcap with the recorded parameters gives every recorded command again.
async fn replays_exactly(lab: &Lab, run: &str) {
    let (st, mcap) = http(lab.addr, "GET", &format!("/api/runs/{run}/run.mcap"), None).await;
    assert_eq!(st, 200);
    let path = lab.dir.join("run.mcap");
    std::fs::write(&path, mcap).unwrap_or_else(|e| panic!("{e}"));
    let file = path.display().to_string();
    let out = common::convoy_json(&["replay", &file, "--json"]);
    let robots = out["robots"].as_array().cloned().unwrap_or_default();
    assert_eq!(robots.len(), lab.ids.len() - 1, "{out}");
    for r in robots {
        assert!(r["scans"].as_u64().unwrap_or(0) > 50, "{r}");
        assert_eq!(r["compared"], r["scans"], "{r}");
        assert_eq!(r["max_abs_diff_mps"].as_f64(), Some(0.0), "{r}");
    }
}

/// E-stop latency: POST to every wheel command at zero, over several runs.
async fn estop_latencies_ms(lab: &Lab) -> Vec<f64> {
    let route = "drive @v0.15 :($drivendist > 50)\nstop\n";
    let mut latencies_ms = Vec::new();
    for _ in 0..5 {
        let id = start_moving_run(lab, json!({"order": lab.ids, "route": route})).await;
        let t0 = Instant::now();
        let (st, _) = json_http(lab.addr, "POST", "/api/estop", None).await;
        assert_eq!(st, 200);
        let stopped = wait_for(Duration::from_secs(2), || all_stopped(&lab.world)).await;
        assert!(stopped, "not every robot stopped");
        latencies_ms.push(t0.elapsed().as_secs_f64() * 1000.0);
        let (_, r) = json_http(lab.addr, "GET", &format!("/api/runs/{id}"), None).await;
        assert_eq!(r["state"], "aborted");
        // Still before the next run: every robot reports standing.
        let standing = until(Duration::from_secs(5), || async {
            let (_, robots) = json_http(lab.addr, "GET", "/api/robots", None).await;
            robots.as_array().is_some_and(|a| {
                a.iter()
                    .all(|r| r["speed_mps"].as_f64().is_some_and(|v| v.abs() < 0.01))
            })
        })
        .await;
        assert!(standing, "robots still moving after the e-stop");
        // The latch holds the hall: every robot has confirmed its wheels at zero, a start is
        // refused, and an operator's clear lets the next run start.
        let confirmed = until(Duration::from_secs(5), || async {
            let (_, v) = json_http(lab.addr, "GET", "/api/estop", None).await;
            v["latch"]["robots"].as_object().is_some_and(|r| {
                r.len() == lab.ids.len() && r.values().all(|c| c["stopped_s"].is_number())
            })
        })
        .await;
        assert!(confirmed, "not every robot confirmed the e-stop");
        let (st, _) = json_http(
            lab.addr,
            "POST",
            "/api/runs",
            Some(json!({"order": lab.ids})),
        )
        .await;
        assert_eq!(st, 201, "a run may be prepared while e-stopped");
        let (st, _) = json_http(lab.addr, "POST", "/api/estop/clear", None).await;
        assert_eq!(st, 200);
    }
    latencies_ms
}

/// A leader that loses the server for 2 s stops its route; the convoy halts behind it.
async fn leader_stops_without_the_server(lab: &Lab, server: ServerProcess) {
    let route = "drive @v0.15 :($drivendist > 50)\nstop\n";
    start_moving_run(lab, json!({"order": lab.ids, "route": route})).await;
    drop(server);
    let killed = Instant::now();
    let leader_stopped = wait_for(Duration::from_secs(10), || {
        lab.world
            .with_engine(|e| e.robots[0].command() == (0.0, 0.0))
    })
    .await;
    let after = killed.elapsed().as_secs_f64();
    assert!(leader_stopped, "the leader kept driving without the server");
    // Not before the 2 s it waits for the server (less a margin for when the kill landed).
    assert!(after >= 1.5, "stopped {after:.2} s after the server died");
    eprintln!("leader stopped {after:.2} s after the server died");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn run_from_the_server_with_restarts_and_estop() {
    let (lab, server) = lab().await;
    // smr11, smr8 and smr6 run in this process; smr15 (the second follower) is a separate
    // `convoy agent` process.
    let agents: Vec<Agent> = [0, 1, 3]
        .into_iter()
        .map(|i| spawn_agent(&lab.world, i, lab.addr, &lab.tokens[i], &lab.dir))
        .collect();
    let victim = spawn_agent_process(&lab.world, 2, lab.addr, &lab.tokens[2], &lab.dir);
    assert!(
        all_online(lab.addr, &lab.ids).await,
        "agents did not register"
    );

    let route = "drive @v0.2 :($drivendist > 4)\nstop\n";
    let body = json!({"order": lab.ids, "route": route, "preset": "thesis"});
    let run = start_moving_run(&lab, body).await;
    push_is_acknowledged_by_all(lab.addr, &run).await;

    // Kill the server process (SIGKILL) and start it again on the same port and data.
    drop(server);
    let gone = until(Duration::from_secs(5), || async {
        tokio::net::TcpStream::connect(lab.addr).await.is_err()
    })
    .await;
    assert!(gone, "the server still answers after SIGKILL");
    let server = start_server(&lab.data, lab.addr).await;
    assert!(
        all_online(lab.addr, &lab.ids).await,
        "agents did not come back"
    );

    // Kill the second follower's agent process (SIGKILL): the convoy stops together.
    assert!(wait_for(Duration::from_secs(10), || moving(&lab.world)).await);
    let killed_s = lab.world.time_s();
    drop(victim);
    let stopped_s = stop_together_after_kill(&lab, &run).await;
    eprintln!(
        "smr15's agent killed: smr11, smr8 and smr6 at zero by their own odometry {:.2} s later (simulated)",
        stopped_s - killed_s
    );
    assert!(
        stopped_s - killed_s <= 1.5,
        "the others stood only {:.2} s after the kill",
        stopped_s - killed_s
    );
    // Start it again with the same spool and logs: the run stays held until an operator
    // resumes it; then the robots drive again.
    let victim = spawn_agent_process(&lab.world, 2, lab.addr, &lab.tokens[2], &lab.dir);
    assert!(
        all_online(lab.addr, &lab.ids).await,
        "smr15 did not come back"
    );
    resume_held_run(&lab, &run).await;

    // The run finishes by itself: route done and everyone still.
    let finished = until(Duration::from_secs(60), || async {
        let (_, r) = json_http(lab.addr, "GET", &format!("/api/runs/{run}"), None).await;
        r["state"] == "finished"
    })
    .await;
    assert!(finished, "the run did not finish");
    // Stopping the agents drains their uplinks (their logs close).
    for a in agents {
        let _ = a.stop.send(true);
        let _ = a.task.await;
    }
    // SIGTERM lets the agent process drain its uplink and close its logs.
    let _ = std::process::Command::new("kill")
        .args(["-TERM", &victim.0.id().to_string()])
        .status();
    let mut victim = victim;
    let exited = wait_for(Duration::from_secs(10), || {
        victim.0.try_wait().ok().flatten().is_some()
    })
    .await;
    assert!(exited, "the agent process did not exit on SIGTERM");
    logs_match(&lab, &run).await;

    // E-stop latency and the leader's stop without the server, with fresh agents.
    let agents: Vec<Agent> = (0..4)
        .map(|i| {
            spawn_agent(
                &lab.world,
                i,
                lab.addr,
                &lab.tokens[i],
                &lab.dir.join("second"),
            )
        })
        .collect();
    assert!(
        all_online(lab.addr, &lab.ids).await,
        "agents did not register again"
    );
    let mut latencies_ms = estop_latencies_ms(&lab).await;
    leader_stops_without_the_server(&lab, server).await;
    let server = start_server(&lab.data, lab.addr).await;
    latencies_ms.sort_by(f64::total_cmp);
    eprintln!("e-stop POST to all wheel commands at zero: {latencies_ms:.1?} ms");
    for a in agents {
        let _ = a.stop.send(true);
        let _ = a.task.await;
    }
    drop(server);
    check_server_log(&lab.data, &lab.tokens);
    drop(lab.world);
    let _ = std::fs::remove_dir_all(&lab.dir);
}
