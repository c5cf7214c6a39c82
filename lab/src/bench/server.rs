//! The harness of `convoy bench server`: N load agents (a process of their own) and three
//! simulated robots with real agents against real `convoy server` processes; telemetry latency
//! to a live socket, CPU and memory from /proc, and e-stop latency to the wheels.
use std::net::SocketAddr;
use std::path::Path;
use std::time::{Duration, Instant};

use crate::process::Killed;
use crate::virtual_convoy::{AgentFiles, spawn_server_agents};
use anyhow::{Context, bail};
use convoy_proto::Preset;
use convoy_proto::clock::unix_now_s;
use convoy_proto::latency::LatencyRecorder;
use convoy_sim::devices::{DeviceConfig, VirtualWorld};
use convoy_sim::engine::EngineConfig;
use convoy_sim::scenario;
use futures_util::StreamExt;
use serde_json::{Value, json};
use tokio::sync::watch;
use tokio_tungstenite::tungstenite::Message;

const TOKEN: &str = "bench-operator";

/// Minimal HTTP/1.1 request on loopback with the bench's operator token.
async fn http(
    addr: SocketAddr,
    method: &str,
    path: &str,
    body: Option<Value>,
) -> anyhow::Result<(u16, Value)> {
    crate::http::request(addr, TOKEN, method, path, body).await
}

fn cpu_ticks(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let after = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = after.split_whitespace().collect();
    Some(f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?)
}

/// Resident memory of a process now, in MiB.
fn rss_mb(pid: u32) -> Option<f64> {
    Some(crate::process::status_kb(pid, "VmRSS:")? / 1024.0)
}

/// Agent tokens for `robots`, added over the admin API (the bench's token is the server's).
async fn add_tokens(addr: SocketAddr, robots: &[String]) -> anyhow::Result<Vec<String>> {
    let mut tokens = Vec::with_capacity(robots.len());
    for r in robots {
        let body = json!({"role": "agent", "name": r, "robot": r});
        let (status, v) = http(addr, "POST", "/api/tokens", Some(body)).await?;
        if status != 201 {
            bail!("adding a token for {r}: {status} {v}");
        }
        tokens.push(v["token"].as_str().unwrap_or_default().to_string());
    }
    Ok(tokens)
}

/// The load process: its questions and answers over stdin/stdout (see `convoy bench load`).
struct Load {
    child: Killed,
    stdin: std::process::ChildStdin,
    lines: std::sync::mpsc::Receiver<String>,
}

impl Load {
    fn start(exe: &Path, servers: &[SocketAddr], tokens: &Path, rate: f64) -> anyhow::Result<Self> {
        use std::process::Stdio;
        let list: Vec<String> = servers.iter().map(ToString::to_string).collect();
        let mut child = std::process::Command::new(exe)
            .args([
                "bench",
                "load",
                "--server",
                &list.join(","),
                "--rate",
                &rate.to_string(),
                "--tokens",
            ])
            .arg(tokens)
            .env("CONVOY_TOKEN", TOKEN)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .context("starting the load process")?;
        let stdin = child.stdin.take().context("load stdin")?;
        let stdout = child.stdout.take().context("load stdout")?;
        let (tx, lines) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            use std::io::BufRead;
            for line in std::io::BufReader::new(stdout)
                .lines()
                .map_while(Result::ok)
            {
                if tx.send(line).is_err() {
                    return;
                }
            }
        });
        Ok(Self {
            child: Killed(child),
            stdin,
            lines,
        })
    }

    fn pid(&self) -> u32 {
        self.child.0.id()
    }

    /// The next line it says, within `wait`.
    fn next(&self, wait: Duration) -> anyhow::Result<Value> {
        let line = self
            .lines
            .recv_timeout(wait)
            .context("the load process did not answer")?;
        Ok(serde_json::from_str(&line)?)
    }

    fn ask(&mut self, question: &str) -> anyhow::Result<Value> {
        use std::io::Write;
        writeln!(self.stdin, "{question}")?;
        self.stdin.flush()?;
        self.next(Duration::from_secs(45))
    }
}

/// Telemetry latency from the load agents to a live socket, what was lost, and the server's
/// and the load's CPU and the server's memory meanwhile.
struct TelemetryFigures {
    /// Frames of the agents on the viewer's own server.
    latencies: LatencyRecorder,
    /// With replicas: frames passed on from the other replica.
    relayed: LatencyRecorder,
    sent: u64,
    server_cpu_cores: Option<f64>,
    load_cpu_cores: Option<f64>,
    /// This process: the simulated robots, their agents and the viewer.
    bench_cpu_cores: Option<f64>,
    server_rss_mb: Option<f64>,
}

/// Cores used by `pid` since `ticks0`, over `wall_s`.
fn cores(pid: u32, ticks0: Option<u64>, wall_s: f64) -> Option<f64> {
    let ticks_per_s = 100.0; // USER_HZ on Linux
    ticks0
        .zip(cpu_ticks(pid))
        .map(|(a, b)| (b - a) as f64 / ticks_per_s / wall_s)
}

/// A live socket measures telemetry latency: agent send time to arrival here. Frames sent in
/// the window are counted against what the load says it sent then.
async fn measure_telemetry(
    addrs: &[SocketAddr],
    server_pids: &[u32],
    load: &mut Load,
    seconds: f64,
) -> anyhow::Result<TelemetryFigures> {
    let (window_tx, window_rx) = tokio::sync::oneshot::channel();
    let viewer = {
        let addrs = addrs.to_vec();
        std::thread::Builder::new()
            .name("bench-viewer".into())
            .spawn(move || watch_live(&addrs, seconds, window_tx))?
    };
    let Ok(window_start_s) = window_rx.await else {
        return match viewer.join() {
            Ok(Err(e)) => Err(e),
            _ => bail!("the bench's viewer ended before the window opened"),
        };
    };
    let server0: Vec<Option<u64>> = server_pids.iter().map(|p| cpu_ticks(*p)).collect();
    let load0 = cpu_ticks(load.pid());
    let bench0 = cpu_ticks(std::process::id());
    let started = Instant::now();
    let window_end_s = window_start_s + seconds;
    let mut rss_max: Option<f64> = None;
    let mut cpu = (None, None, None);
    // Frames sent in the window may arrive up to 2 s after it closes.
    while unix_now_s() < window_end_s + 2.0 {
        if cpu.0.is_none() && unix_now_s() >= window_end_s {
            let wall = started.elapsed().as_secs_f64();
            let servers: Option<Vec<f64>> = server_pids
                .iter()
                .zip(&server0)
                .map(|(p, t0)| cores(*p, *t0, wall))
                .collect();
            cpu = (
                servers.map(|c| c.iter().sum()),
                cores(load.pid(), load0, wall),
                cores(std::process::id(), bench0, wall),
            );
        }
        let rss: Option<f64> = server_pids.iter().map(|p| rss_mb(*p)).sum();
        if let Some(now) = rss {
            rss_max = Some(rss_max.map_or(now, |m| m.max(now)));
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    let (latencies, relayed) = tokio::task::spawn_blocking(move || viewer.join())
        .await?
        .map_err(|_| anyhow::anyhow!("the bench's viewer panicked"))??;
    let sent = load.ask(&format!("count {window_start_s} {window_end_s}"))?;
    Ok(TelemetryFigures {
        latencies,
        relayed,
        sent: sent["sent"].as_u64().unwrap_or(0),
        server_cpu_cores: cpu.0,
        load_cpu_cores: cpu.1,
        bench_cpu_cores: cpu.2,
        server_rss_mb: rss_max,
    })
}

/// What the viewer reads of a live frame (the rest is skipped unread).
#[derive(Debug, Default, serde::Deserialize)]
struct LiveFrame<'a> {
    #[serde(rename = "type", borrow, default)]
    kind: std::borrow::Cow<'a, str>,
    #[serde(borrow, default)]
    robot: Option<std::borrow::Cow<'a, str>>,
    #[serde(default)]
    telemetry: Option<SentAt>,
}

/// A telemetry frame's send time on the load agent's clock.
#[derive(Debug, serde::Deserialize)]
struct SentAt {
    time_s: f64,
}

/// The browser-like viewer, on a thread and runtime of its own (the bench's simulated robots
/// and their agents never hold up its clock): one live socket per replica, a second to settle,
/// then the window (its start sent on `window`), each load agent's telemetry frame timed from
/// its send to its arrival. Returns the frames of each agent's own replica and those passed on.
fn watch_live(
    addrs: &[SocketAddr],
    seconds: f64,
    window: tokio::sync::oneshot::Sender<f64>,
) -> anyhow::Result<(LatencyRecorder, LatencyRecorder)> {
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    rt.block_on(async move {
        // Load agent i is on replica i mod R: each socket shows its own replica's agents and
        // those the other replicas pass on.
        let mut feeds = Vec::new();
        for (n, addr) in addrs.iter().enumerate() {
            let mut req = format!("ws://{addr}/api/live/ws").into_client_request()?;
            req.headers_mut()
                .insert("authorization", format!("Bearer {TOKEN}").parse()?);
            let (live, _) = tokio_tungstenite::connect_async(req).await?;
            feeds.push(live.split().1.map(move |m| (n, m)));
        }
        let mut live = futures_util::stream::select_all(feeds);
        // A second for the load to settle after connecting before the window opens.
        tokio::time::sleep(Duration::from_secs(1)).await;
        let window_start_s = unix_now_s();
        let window_end_s = window_start_s + seconds;
        let _ = window.send(window_start_s);
        let (mut latencies, mut relayed) = (LatencyRecorder::new(), LatencyRecorder::new());
        while unix_now_s() < window_end_s + 2.0 {
            let Ok(Some((feed, Ok(Message::Text(t))))) =
                tokio::time::timeout(Duration::from_millis(200), live.next()).await
            else {
                continue;
            };
            let arrived_s = unix_now_s();
            let frame: LiveFrame<'_> = serde_json::from_str(&t).unwrap_or_default();
            let load_agent = (frame.kind == "telemetry")
                .then(|| frame.robot?.strip_prefix("load")?.parse::<usize>().ok())
                .flatten();
            if let Some(i) = load_agent
                && let Some(sent) = frame
                    .telemetry
                    .map(|t| t.time_s)
                    .filter(|t| (window_start_s..window_end_s).contains(t))
            {
                let ms = (arrived_s - sent) * 1000.0;
                if i % addrs.len() == feed {
                    latencies.record_ms(ms);
                } else {
                    relayed.record_ms(ms);
                }
            }
        }
        Ok((latencies, relayed))
    })
}

/// E-stop latencies of each press in turn, ms: POST to every simulated robot's wheel command
/// at zero, and POST to the last of the load agents having it. With ten presses the p99 is
/// the worst of them; the list says whether it was one or several.
struct EstopFigures {
    presses: Vec<Press>,
    /// To the last load agent on each replica (pressed on the first).
    by_replica_ms: Vec<LatencyRecorder>,
}

/// One press's times, ms.
struct Press {
    wheels_ms: f64,
    all_agents_ms: f64,
}

impl EstopFigures {
    fn summary(&self, of: impl Fn(&Press) -> f64) -> Value {
        let mut l = LatencyRecorder::new();
        for p in &self.presses {
            l.record_ms(of(p));
        }
        summary(&l)
    }
}

/// E-stops under the load, each on a freshly started run of the simulated robots.
async fn measure_estops(
    addr: SocketAddr,
    world: &VirtualWorld,
    ids: &[String],
    load: &mut Load,
    (n, agents, replicas): (usize, usize, usize),
) -> anyhow::Result<EstopFigures> {
    let mut f = EstopFigures {
        presses: Vec::with_capacity(n),
        by_replica_ms: (0..replicas).map(|_| LatencyRecorder::new()).collect(),
    };
    for k in 1..=n {
        eprint!("\re-stop {k}/{n}");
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
                bail!("the convoy did not move on run {k} (wheel commands {cmds:?})");
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        // Let the followers close up to their steady gap before stopping everyone again.
        tokio::time::sleep(Duration::from_secs(2)).await;
        let t0 = Instant::now();
        let t0_s = unix_now_s();
        // The robots stop before the server has logged the press: the wheels are watched while
        // the request is still being answered.
        let press = tokio::spawn(http(addr, "POST", "/api/estop", None));
        while !world.with_engine(|e| e.robots.iter().all(|r| r.command() == (0.0, 0.0))) {
            if t0.elapsed() > Duration::from_secs(5) {
                bail!("not every robot stopped within 5 s");
            }
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        let wheels_ms = t0.elapsed().as_secs_f64() * 1000.0;
        let (st, v) = press.await??;
        if st != 200 {
            bail!("the e-stop was refused: {st} {v}");
        }
        loop {
            let got = load.ask(&format!("estop {k}"))?;
            if got["got"].as_u64() == Some(agents as u64) {
                let last = got["last_s"].as_f64().unwrap_or(t0_s);
                f.presses.push(Press {
                    wheels_ms,
                    all_agents_ms: (last - t0_s) * 1000.0,
                });
                for (r, at) in f
                    .by_replica_ms
                    .iter_mut()
                    .zip(got["last_s_by_server"].as_array().into_iter().flatten())
                {
                    if let Some(at) = at.as_f64() {
                        r.record_ms((at - t0_s) * 1000.0);
                    }
                }
                break;
            }
            if t0.elapsed() > Duration::from_secs(5) {
                bail!(
                    "e-stop {k} reached {} of {agents} load agents in 5 s",
                    got["got"]
                );
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
        // The e-stop latches the hall: cleared (as an operator would) before the next run.
        let (st, v) = http(addr, "POST", "/api/estop/clear", None).await?;
        if st != 200 {
            bail!("clearing the e-stop: {v}");
        }
    }
    Ok(f)
}

/// Starts `convoy server` on a free port and waits until it listens.
async fn start_server(
    exe: &Path,
    data: &Path,
    postgres: Option<&str>,
) -> anyhow::Result<(Killed, SocketAddr)> {
    let addr = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?;
    let mut cmd = std::process::Command::new(exe);
    cmd.args(["server", "--bind", &addr.to_string(), "--data"])
        .arg(data);
    if let Some(url) = postgres {
        cmd.args(["--store", url]);
    }
    let server = Killed(
        cmd.env("CONVOY_TOKEN", TOKEN)
            .stdout(std::process::Stdio::null())
            .spawn()
            .context("starting convoy server")?,
    );
    let deadline = Instant::now() + Duration::from_secs(20);
    while tokio::net::TcpStream::connect(addr).await.is_err() {
        if Instant::now() > deadline {
            bail!("convoy server did not listen on {addr} within 20 s");
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    Ok((server, addr))
}

/// To a tenth of a millisecond.
fn round_ms(ms: f64) -> f64 {
    (ms * 10.0).round() / 10.0
}

fn summary(l: &LatencyRecorder) -> Value {
    let s = l.summary();
    json!({"n": l.len(), "p50": s.map(|e| e.p50), "p99": s.map(|e| e.p99), "max": s.map(|e| e.max)})
}

/// What `convoy bench server` measures.
#[derive(Debug, Clone)]
pub struct ServerBench {
    /// The `convoy` binary: it runs the servers and the load process.
    pub exe: std::path::PathBuf,
    /// Load-generating agents.
    pub agents: usize,
    /// Telemetry (and log records) per agent per second.
    pub rate: f64,
    /// How long the telemetry measurement runs (s).
    pub seconds: f64,
    /// E-stops to time under that load.
    pub estops: usize,
    /// The servers' PostgreSQL URL; without one, SQLite in `data`.
    pub postgres: Option<String>,
    /// Server processes on the one store, the load agents split between them in turn.
    pub replicas: usize,
}

/// Runs the bench in `dir` (the servers' data in `data`) and returns its figures.
pub async fn run(args: &ServerBench, dir: &Path, data: &Path) -> anyhow::Result<Value> {
    let exe = args.exe.as_path();
    if args.replicas == 0 {
        bail!("--replicas must be at least 1");
    }
    let mut servers = Vec::new();
    for _ in 0..args.replicas {
        servers.push(start_server(exe, data, args.postgres.as_deref()).await?);
    }
    let addrs: Vec<SocketAddr> = servers.iter().map(|(_, a)| *a).collect();
    let pids: Vec<u32> = servers.iter().map(|(c, _)| c.0.id()).collect();
    let addr = addrs[0];
    let ids = scenario::robot_ids(2);
    let load_ids: Vec<String> = (0..args.agents).map(|i| format!("load{i}")).collect();
    eprintln!("adding {} agent tokens", ids.len() + load_ids.len());
    let tokens = add_tokens(addr, &ids).await?;
    let load_tokens = add_tokens(addr, &load_ids).await?;
    let token_file = dir.join("load-tokens");
    let lines: Vec<String> = load_ids
        .iter()
        .zip(&load_tokens)
        .map(|(r, t)| format!("{r} {t}\n"))
        .collect();
    std::fs::write(&token_file, lines.concat())?;

    // Three simulated robots (a leader, two followers) with real agents, for the e-stop to the
    // wheels.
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

    eprintln!("starting {} load agents in their own process", args.agents);
    let mut load = Load::start(exe, &addrs, &token_file, args.rate)?;
    let ready = load.next(Duration::from_secs(180))?;
    if ready["ready"].as_u64() != Some(args.agents as u64) {
        bail!("the load process did not start: {ready}");
    }
    eprintln!(
        "{} load agents connected; measuring for {} s",
        args.agents, args.seconds
    );
    let telemetry = measure_telemetry(&addrs, &pids, &mut load, args.seconds).await?;
    let counts = (args.estops, args.agents, args.replicas);
    let estops = measure_estops(addr, &world, &ids, &mut load, counts).await?;
    eprintln!();
    let end = load.ask("end")?;
    let _ = stop_tx.send(true);
    for t in tasks {
        let _ = t.await;
    }
    drop(load);
    drop(servers);
    let received = telemetry.latencies.len() as u64;
    Ok(json!({
        "store": args.postgres.as_ref().map_or("sqlite", |_| "postgres"),
        "load_agents": args.agents,
        "rate_hz": args.rate,
        "seconds": args.seconds,
        "telemetry_sent": telemetry.sent,
        "telemetry_received": received,
        "telemetry_lost": telemetry.sent.saturating_sub(received),
        "telemetry_latency_ms": telemetry.latencies.summary(),
        "relayed_telemetry_latency_ms": (args.replicas > 1).then(|| telemetry.relayed.summary()),
        "relayed_telemetry_received": telemetry.relayed.len(),
        "records_sent": end["records_sent"],
        "records_acked": end["records_acked"],
        "server_cpu_cores": telemetry.server_cpu_cores,
        "server_rss_mb": telemetry.server_rss_mb,
        "load_cpu_cores": telemetry.load_cpu_cores,
        "bench_cpu_cores": telemetry.bench_cpu_cores,
        "estop_all_agents_ms": estops.summary(|p| p.all_agents_ms),
        "estop_wheels_ms": estops.summary(|p| p.wheels_ms),
        "estop_presses_ms": estops.presses.iter()
            .map(|p| json!({"wheels": round_ms(p.wheels_ms), "all_agents": round_ms(p.all_agents_ms)}))
            .collect::<Vec<_>>(),
        "replicas": args.replicas,
        "estop_by_replica_ms": estops.by_replica_ms.iter().map(summary).collect::<Vec<_>>(),
    }))
}
