//! `convoy bench server`: a load generator speaking the agent protocol against a real
//! `convoy server` process, plus three simulated robots with real agents for e-stop timing.
//! It prints figures; it asserts nothing.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Args;
use convoy_agent::runtime::Role;
use convoy_proto::clock::unix_now_s;
use convoy_proto::latency::LatencyRecorder;
use convoy_proto::wire::{AgentMsg, RecordBody, SeqRecord, ServerMsg, StreamKind, Telemetry};
use convoy_proto::{FollowerRecord, Preset};
use convoy_sim::devices::{DeviceConfig, VirtualWorld};
use convoy_sim::engine::EngineConfig;
use convoy_sim::scenario;
use convoy_wiring::virtual_convoy::{AgentFiles, spawn_server_agents};
use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio::sync::watch;
use tokio_tungstenite::tungstenite::Message;

#[derive(Debug, Args)]
pub(crate) struct BenchServerArgs {
    /// Load-generating agents.
    #[arg(long, default_value_t = 50)]
    agents: usize,
    /// Telemetry (and log records) per agent per second.
    #[arg(long, default_value_t = 10.0)]
    rate: f64,
    /// How long the telemetry measurement runs.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// E-stops to time under that load.
    #[arg(long, default_value_t = 10)]
    estops: usize,
    #[arg(long)]
    json: bool,
}

const TOKEN: &str = "bench-operator";

/// Minimal HTTP/1.1 request on loopback with the bench's operator token.
async fn http(
    addr: SocketAddr,
    method: &str,
    path: &str,
    body: Option<Value>,
) -> anyhow::Result<(u16, Value)> {
    convoy_wiring::http::request(addr, TOKEN, method, path, body).await
}

fn cpu_ticks(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let after = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = after.split_whitespace().collect();
    Some(f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?)
}

struct Server(std::process::Child);

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn add_tokens(exe: &Path, data: &Path, robots: &[String]) -> anyhow::Result<Vec<String>> {
    robots
        .iter()
        .map(|r| {
            let out = std::process::Command::new(exe)
                .args(["server", "token", "add", r, "--agent", r, "--data"])
                .arg(data)
                .output()?;
            Ok(String::from_utf8_lossy(&out.stdout).trim().to_string())
        })
        .collect()
}

/// A run of the load agent's own (created, never started), for its records: the server takes
/// records only from robots in the run. Retried while the server has not seen it online yet.
async fn own_run(addr: SocketAddr, robot: &str) -> anyhow::Result<String> {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let body = json!({"order": [robot], "route": "thesis"});
        let (status, v) = http(addr, "POST", "/api/runs", Some(body)).await?;
        if status == 201 {
            return v["id"].as_str().map(String::from).context("run id");
        }
        if Instant::now() > deadline {
            bail!("cannot create a run for {robot}: {status} {v}");
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// One load agent: telemetry and a step record per tick; answers pings; counts e-stops.
async fn load_agent(
    addr: SocketAddr,
    robot: String,
    token: String,
    rate: f64,
    stop: watch::Receiver<bool>,
) -> anyhow::Result<()> {
    let url = format!("ws://{addr}/api/agents/ws?token={token}");
    let (ws, _) = tokio_tungstenite::connect_async_with_config(url, None, true).await?;
    let (mut sink, mut stream) = ws.split();
    let send = |m: &AgentMsg| Message::Text(serde_json::to_string(m).unwrap_or_default().into());
    sink.send(send(&AgentMsg::Hello {
        robot: robot.clone(),
        role: Role::Follower,
        version: "bench".into(),
        lidar: Value::Null,
        run: None,
    }))
    .await?;
    let run = own_run(addr, &robot).await?;
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / rate));
    let mut seq = 0u64;
    loop {
        tokio::select! {
            _ = tick.tick() => {
                if *stop.borrow() {
                    return Ok(());
                }
                let t = Telemetry { time_s: unix_now_s(), speed_mps: 0.2, ..Telemetry::default() };
                sink.send(send(&AgentMsg::Telemetry { telemetry: t })).await?;
                let rec = SeqRecord { seq, param_version: 1, body: RecordBody::Step { step: FollowerRecord { time_s: t.time_s, ..FollowerRecord::default() } } };
                seq += 1;
                sink.send(send(&AgentMsg::Records { run: run.clone(), stream: StreamKind::Step, records: vec![rec] })).await?;
            }
            msg = stream.next() => {
                let Some(Ok(Message::Text(t))) = msg else { return Ok(()) };
                if let Ok(ServerMsg::Ping { id, .. }) = serde_json::from_str(&t) {
                    sink.send(send(&AgentMsg::Pong { id, agent_time_s: unix_now_s() })).await?;
                }
            }
        }
    }
}

pub(crate) fn run(args: &BenchServerArgs) -> anyhow::Result<()> {
    if args.agents == 0 || !(args.rate > 0.0 && args.rate <= 100.0) {
        bail!("--agents must be at least 1 and --rate in (0, 100]");
    }
    let exe = std::env::current_exe()?;
    let dir = std::env::temp_dir().join(format!("convoy-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let data = dir.join("server");
    std::fs::create_dir_all(&data)?;
    let rt = crate::runtime()?;
    let result = rt.block_on(bench(args, &exe, &dir, &data));
    let _ = std::fs::remove_dir_all(&dir);
    let figures = result?;
    if args.json {
        println!("{figures}");
    } else {
        println!("{}", serde_json::to_string_pretty(&figures)?);
    }
    Ok(())
}

/// Telemetry latency from the load agents to a live socket, and the server's CPU meanwhile.
struct TelemetryFigures {
    latencies: LatencyRecorder,
    cpu_cores: Option<f64>,
    expected: f64,
}

/// A live socket measures telemetry latency: agent send time to arrival here.
async fn measure_telemetry(
    addr: SocketAddr,
    pid: u32,
    args: &BenchServerArgs,
) -> anyhow::Result<TelemetryFigures> {
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let mut req = format!("ws://{addr}/api/live/ws").into_client_request()?;
    req.headers_mut()
        .insert("authorization", format!("Bearer {TOKEN}").parse()?);
    let (live, _) = tokio_tungstenite::connect_async(req).await?;
    let (_, mut live) = live.split();
    // A second for the load to connect and settle before the window opens.
    tokio::time::sleep(Duration::from_secs(1)).await;
    let cpu0 = cpu_ticks(pid);
    let started = Instant::now();
    // Telemetry that queued on the socket before the window opened is not counted.
    let window_start_s = unix_now_s();
    let mut latencies = LatencyRecorder::new();
    while started.elapsed().as_secs_f64() < args.seconds {
        let Ok(Some(Ok(Message::Text(t)))) =
            tokio::time::timeout(Duration::from_secs(1), live.next()).await
        else {
            continue;
        };
        let v: Value = serde_json::from_str(&t).unwrap_or(Value::Null);
        let from_load =
            v["type"] == "telemetry" && v["robot"].as_str().is_some_and(|r| r.starts_with("load"));
        if from_load
            && let Some(sent) = v["telemetry"]["time_s"]
                .as_f64()
                .filter(|t| *t >= window_start_s)
        {
            latencies.record_ms((unix_now_s() - sent) * 1000.0);
        }
    }
    let wall = started.elapsed().as_secs_f64();
    let ticks_per_s = 100.0; // USER_HZ on Linux
    let cpu_cores = cpu0
        .zip(cpu_ticks(pid))
        .map(|(a, b)| (b - a) as f64 / ticks_per_s / wall);
    Ok(TelemetryFigures {
        latencies,
        cpu_cores,
        expected: args.agents as f64 * args.rate * wall,
    })
}

/// E-stops under the load, each on a freshly started run: POST to every wheel command at zero.
async fn measure_estops(
    addr: SocketAddr,
    world: &VirtualWorld,
    ids: &[String],
    n: usize,
) -> anyhow::Result<LatencyRecorder> {
    let mut estop_ms = LatencyRecorder::new();
    for k in 0..n {
        eprint!("\re-stop {}/{}", k + 1, n);
        let (st, created) = http(
            addr,
            "POST",
            "/api/runs",
            Some(json!({"order": ids, "route": "drive @v0.15 :($drivendist > 50)\nstop\n"})),
        )
        .await?;
        if st != 201 {
            bail!("creating a run: {created}");
        }
        let id = created["id"].as_str().unwrap_or_default().to_string();
        http(addr, "POST", &format!("/api/runs/{id}/start"), None).await?;
        let until = Instant::now() + Duration::from_secs(20);
        while !world.with_engine(|e| e.robots.iter().all(|r| r.command().0 > 0.02)) {
            if Instant::now() > until {
                let cmds =
                    world.with_engine(|e| e.robots.iter().map(|r| r.command()).collect::<Vec<_>>());
                bail!(
                    "the convoy did not move on run {} (wheel commands {cmds:?})",
                    k + 1
                );
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        // Let the followers close up to their steady gap before stopping everyone again.
        tokio::time::sleep(Duration::from_secs(2)).await;
        let t0 = Instant::now();
        http(addr, "POST", "/api/estop", None).await?;
        while !world.with_engine(|e| e.robots.iter().all(|r| r.command() == (0.0, 0.0))) {
            if t0.elapsed() > Duration::from_secs(5) {
                bail!("not every robot stopped within 5 s");
            }
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        estop_ms.record_ms(t0.elapsed().as_secs_f64() * 1000.0);
        tokio::time::sleep(Duration::from_millis(300)).await;
        // The e-stop latches the hall: cleared (as an operator would) before the next run.
        let (st, v) = http(addr, "POST", "/api/estop/clear", None).await?;
        if st != 200 {
            bail!("clearing the e-stop: {v}");
        }
    }
    Ok(estop_ms)
}

async fn bench(
    args: &BenchServerArgs,
    exe: &Path,
    dir: &Path,
    data: &PathBuf,
) -> anyhow::Result<Value> {
    let ids = scenario::robot_ids(2);
    let load_ids: Vec<String> = (0..args.agents).map(|i| format!("load{i}")).collect();
    let all: Vec<String> = ids.iter().chain(&load_ids).cloned().collect();
    let tokens = add_tokens(exe, data, &all)?;
    let addr = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?;
    let server = Server(
        std::process::Command::new(exe)
            .args(["server", "--bind", &addr.to_string(), "--data"])
            .arg(data)
            .env("CONVOY_TOKEN", TOKEN)
            .stdout(std::process::Stdio::null())
            .spawn()
            .context("starting convoy server")?,
    );
    for _ in 0..500 {
        if tokio::net::TcpStream::connect(addr).await.is_ok() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }

    // Three simulated robots with real agents, for the e-stop.
    let world = VirtualWorld::start(DeviceConfig {
        engine: EngineConfig::start_line(2, scenario::straight_world(2)),
        time_scale: 1.0,
        link_dir: dir.join("links"),
        lidar_via: convoy_sim::devices::LidarVia::Pty,
        binds: Vec::new(),
    })
    .await?;
    let (stop_tx, stop_rx) = watch::channel(false);
    let files = AgentFiles {
        dir: dir.to_path_buf(),
        local_logs: false,
    };
    let params = Preset::Thesis.params();
    let tasks = spawn_server_agents(&world, addr, &tokens, &files, &params, &stop_rx);

    // The load.
    let mut load = Vec::new();
    for (i, r) in load_ids.iter().enumerate() {
        load.push(tokio::spawn(load_agent(
            addr,
            r.clone(),
            tokens[ids.len() + i].clone(),
            args.rate,
            stop_rx.clone(),
        )));
    }

    let telemetry = measure_telemetry(addr, server.0.id(), args).await?;

    let estop_ms = measure_estops(addr, &world, &ids, args.estops).await?;
    eprintln!();
    let _ = stop_tx.send(true);
    for t in tasks {
        let _ = t.await;
    }
    for l in load {
        l.abort();
    }
    drop(server);
    let estop = estop_ms.summary();
    Ok(json!({
        "load_agents": args.agents,
        "rate_hz": args.rate,
        "telemetry_expected": telemetry.expected.round(),
        "telemetry_received": telemetry.latencies.len(),
        "telemetry_latency_ms": telemetry.latencies.summary(),
        "server_cpu_cores": telemetry.cpu_cores,
        "estop_ms": {"n": estop_ms.len(), "p50": estop.map(|e| e.p50), "p99": estop.map(|e| e.p99), "max": estop.map(|e| e.max)},
    }))
}
