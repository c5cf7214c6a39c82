//! A whole convoy over the virtual devices: one real agent per robot, in this process or (to be
//! killed) as its own `convoy agent` process, talking to the world only through the PTYs and
//! TCP ports.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use convoy_agent::runtime::{self, AgentConfig, AgentError, AgentReport};
use convoy_analysis::{BodyDims, RunData, RunSummary};
use tokio::sync::watch;

use convoy_agent::lidar::LidarSource;
use convoy_agent::runtime::Role;
use convoy_proto::FollowerParams;
use convoy_sim::devices::{DeviceConfig, Endpoint, LidarVia, VirtualWorld};
use convoy_sim::lockstep::{Settle, SimConfig, SimOutput};

use crate::process::Killed;

/// Why a devices run failed.
#[derive(Debug, thiserror::Error)]
pub enum DevicesError {
    #[error("virtual devices: {0}")]
    Io(#[from] std::io::Error),
    #[error("{robot}: {source}")]
    Agent { robot: String, source: AgentError },
    #[error("{robot}'s agent process: {detail}")]
    Process { robot: String, detail: String },
    #[error("route: {0}")]
    Route(String),
    #[error("--kill-agent {0}: no such robot in this convoy")]
    UnknownRobot(String),
}

/// Kill this robot's agent (its own `convoy agent` process) with SIGKILL at this simulated time.
#[derive(Debug, Clone, PartialEq)]
pub struct Kill {
    pub robot: String,
    pub at_s: f64,
}

/// How a devices run goes.
#[derive(Debug, Clone)]
pub struct DevicesRun {
    /// Simulated seconds per wall-clock second.
    pub time_scale: f64,
    pub link_dir: PathBuf,
    /// Per-robot logs here.
    pub log_dir: Option<PathBuf>,
    pub kills: Vec<Kill>,
    /// The `convoy` binary that runs a killed robot's agent.
    pub agent_exe: PathBuf,
    /// The followers read the URG on its pseudo-terminal, or a virtual ulmsserver.
    pub lidar_via: LidarVia,
}

/// What became of a killed agent's robot (simulated seconds).
#[derive(Debug, Clone, serde::Serialize)]
pub struct KillReport {
    pub robot: String,
    /// When the SIGKILL went; none if the run ended first.
    pub at_s: Option<f64>,
    /// From the kill until mrc commanded both wheels to zero (the dead-man firing).
    pub zero_commanded_after_s: Option<f64>,
    /// From the kill until both wheels were below 0.01 m/s.
    pub stopped_after_s: Option<f64>,
    /// The fastest either wheel turned after that (m/s).
    pub max_speed_after_stop_mps: Option<f64>,
    /// Robots (or `wall`) that touched it from the kill on, each with the time.
    pub contacts_after: Vec<(String, f64)>,
}

/// The lockstep output plus what each agent measured.
#[derive(Debug)]
pub struct DevicesOutput {
    pub sim: SimOutput,
    pub agents: Vec<AgentReport>,
    pub killed: Vec<KillReport>,
}

/// One robot's agent: a task in this process, or a `convoy agent` process to be killed.
enum AgentRun {
    Task(tokio::task::JoinHandle<Result<AgentReport, DevicesError>>),
    Process {
        robot: String,
        child: Killed,
        kill_at_s: f64,
        watch: Option<usize>,
        killed_at_s: Option<f64>,
    },
}

impl AgentRun {
    /// The agent ended on its own (not killed by the run).
    fn ended(&mut self) -> bool {
        match self {
            AgentRun::Task(h) => h.is_finished(),
            AgentRun::Process {
                child, killed_at_s, ..
            } => killed_at_s.is_some() || child.exited(),
        }
    }
}

/// The parameters robot `id` runs with: its follower's tuned ones, or the preset's.
fn params_of(cfg: &SimConfig, id: &str) -> convoy_proto::FollowerParams {
    let k = cfg.ids.iter().position(|x| x == id);
    k.and_then(|k| k.checked_sub(1))
        .and_then(|k| cfg.follower_params().get(k).cloned())
        .unwrap_or_else(|| cfg.params.clone())
}

/// Starts robot `ep`'s agent as its own `convoy agent` process, its route and parameters in
/// files under `dir`.
fn spawn_agent_process(
    opts: &DevicesRun,
    ep: &Endpoint,
    leader: bool,
    cfg: &SimConfig,
    dir: &std::path::Path,
) -> Result<Killed, DevicesError> {
    let process = |detail: String| DevicesError::Process {
        robot: ep.robot.clone(),
        detail,
    };
    std::fs::create_dir_all(dir)?;
    let params = dir.join(format!("{}-params.json", ep.robot));
    let json =
        serde_json::to_string(&params_of(cfg, &ep.robot)).map_err(|e| process(e.to_string()))?;
    std::fs::write(&params, json)?;
    let mut cmd = std::process::Command::new(&opts.agent_exe);
    cmd.arg("agent")
        .args(["--robot", &ep.robot])
        .args(["--role", if leader { "leader" } else { "follower" }])
        .args(["--mrc", &ep.mrc.to_string()])
        .arg("--params")
        .arg(&params);
    if leader {
        let route = dir.join(format!("{}-route.smr", ep.robot));
        std::fs::write(&route, &cfg.route)?;
        cmd.arg("--route").arg(&route);
    }
    cmd.arg("--lidar").arg(lidar_source(ep).to_string());
    if let Some(d) = &opts.log_dir {
        cmd.arg("--log-dir").arg(d.join(&ep.robot));
    }
    cmd.stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null());
    let child = cmd
        .spawn()
        .map_err(|e| process(format!("{}: {e}", opts.agent_exe.display())))?;
    Ok(Killed(child))
}

/// Runs `cfg` behind virtual devices as `opts` says.
pub async fn run(cfg: &SimConfig, opts: &DevicesRun) -> Result<DevicesOutput, DevicesError> {
    let started = Instant::now();
    convoy_proto::smrcl::parse_program(&cfg.route)
        .map_err(|e| DevicesError::Route(e.to_string()))?;
    let world = VirtualWorld::start(DeviceConfig {
        engine: cfg.engine_config(),
        time_scale: opts.time_scale,
        link_dir: opts.link_dir.clone(),
        lidar_via: opts.lidar_via,
        binds: Vec::new(),
    })
    .await?;
    for k in &opts.kills {
        if !world.endpoints().iter().any(|e| e.robot == k.robot) {
            return Err(DevicesError::UnknownRobot(k.robot.clone()));
        }
    }
    let (stop_tx, stop_rx) = watch::channel(false);
    let mut handles = start_agents(&world, cfg, opts, &stop_rx)?;
    let watched = watch_run(&world, cfg, &mut handles).await;
    let _ = stop_tx.send(true);
    let (mut agents, mut killed) = finish_agents(&world, handles).await?;
    let (route_done_s, completed, stalled_s) = watched?;
    let epoch = world.epoch_s();
    let ((mut runs, odometry), collisions, contacts, sim_seconds) = world.with_engine(|e| {
        (
            e.take_record(),
            e.collisions,
            std::mem::take(&mut e.contacts),
            e.time_s(),
        )
    });
    note_contacts_after_kills(&mut killed, &runs, &contacts);
    for (run, agent) in runs.iter_mut().zip(agents.iter_mut()) {
        run.records = std::mem::take(&mut agent.records);
        for r in &mut run.records {
            r.time_s -= epoch;
        }
    }
    let run = RunData {
        robots: runs,
        summary: RunSummary {
            params: cfg.params.clone(),
            body: BodyDims {
                footprint: convoy_proto::robot::SMR.footprint,
                lidar_x_m: cfg.lidar.mount_x_m,
            },
            route_done_s,
            completed,
            collisions,
            sim_seconds,
            wall_seconds: started.elapsed().as_secs_f64(),
        },
    };
    Ok(DevicesOutput {
        sim: SimOutput {
            run,
            odometry,
            contacts,
            // The agents send their inputs to a server; here there is none.
            inputs: Vec::new(),
            // The leader's agent reports its guard in its own log and events.
            leader_guard: Vec::new(),
            leader_held_s: stalled_s,
        },
        agents,
        killed,
    })
}

/// One agent per robot, the leader first: in this process, or as a process for a robot to be
/// killed.
fn start_agents(
    world: &VirtualWorld,
    cfg: &SimConfig,
    opts: &DevicesRun,
    stop_rx: &watch::Receiver<bool>,
) -> Result<Vec<AgentRun>, DevicesError> {
    let mut handles = Vec::new();
    for (i, ep) in world.endpoints().iter().enumerate() {
        if let Some(k) = opts.kills.iter().find(|k| k.robot == ep.robot) {
            let child = spawn_agent_process(opts, ep, i == 0, cfg, &opts.link_dir)?;
            handles.push(AgentRun::Process {
                robot: ep.robot.clone(),
                child,
                kill_at_s: k.at_s,
                watch: None,
                killed_at_s: None,
            });
            continue;
        }
        let agent = AgentConfig {
            route: (i == 0).then(|| cfg.route.clone()),
            log_dir: opts.log_dir.as_ref().map(|d| d.join(&ep.robot)),
            keep_records: true,
            ..agent_config(ep, i == 0, params_of(cfg, &ep.robot))
        };
        let mut stop = stop_rx.clone();
        handles.push(AgentRun::Task(tokio::spawn(async move {
            let robot = agent.robot.clone();
            runtime::run(agent, async move {
                let _ = stop.changed().await;
            })
            .await
            .map_err(|source| DevicesError::Agent { robot, source })
        })));
    }
    Ok(handles)
}

/// Kills the agents whose time has come (robot `i`'s, timing how its robot stops); an error
/// if a follower's agent process ended by itself.
fn kill_due(world: &VirtualWorld, handles: &mut [AgentRun], t_s: f64) -> Result<(), DevicesError> {
    for (i, h) in handles.iter_mut().enumerate() {
        let AgentRun::Process {
            child,
            kill_at_s,
            watch,
            killed_at_s,
            robot,
        } = h
        else {
            continue;
        };
        if killed_at_s.is_some() {
            continue;
        }
        if t_s >= *kill_at_s {
            let at = world.time_s();
            *watch = Some(world.watch_stop(i));
            let _ = child.0.kill();
            *killed_at_s = Some(at);
            tracing::warn!(robot = %robot, at_s = at, "agent killed (SIGKILL)");
        } else if child.exited() && i > 0 {
            return Err(DevicesError::Process {
                robot: robot.clone(),
                detail: "exited before it was killed".into(),
            });
        }
    }
    Ok(())
}

/// A convoy standing this long (simulated seconds) with its route unfinished ends the run.
pub const STALLED_S: f64 = 10.0;

/// Watches the run until it settles after the route (or fails, or runs out of time, or stalls):
/// when the route ended, whether the run completed, and when it was found stalled.
async fn watch_run(
    world: &VirtualWorld,
    cfg: &SimConfig,
    handles: &mut [AgentRun],
) -> Result<(Option<f64>, bool, Option<f64>), DevicesError> {
    let mut route_done_s = None;
    let mut settle = Settle::default();
    let mut stalled = Settle::default();
    let mut moved = false;
    loop {
        tokio::time::sleep(Duration::from_millis(20)).await;
        let (t, still) = world.with_engine(|e| (e.time_s(), e.all_still()));
        moved |= !still;
        // Standing still with the route unfinished: something holds the convoy (a guard
        // before a robot that will not move again); nobody here would resume it.
        if moved && route_done_s.is_none() && stalled.settled(still, t, STALLED_S) {
            tracing::warn!(
                at_s = t,
                "the convoy has stood still for {STALLED_S} s with the leader's route unfinished; the run ends here"
            );
            return Ok((route_done_s, false, Some(t)));
        }
        kill_due(world, handles, t)?;
        // The leader's agent returns once its route is done (or it failed, or was killed).
        let leader_done = handles.first_mut().is_some_and(AgentRun::ended);
        if handles
            .iter_mut()
            .skip(1)
            .any(|h| matches!(h, AgentRun::Task(t) if t.is_finished()))
        {
            return Ok((route_done_s, false, None)); // A follower failed; its error is reported later.
        }
        if leader_done && route_done_s.is_none() {
            route_done_s = Some(t);
        }
        if route_done_s.is_some() && settle.settled(still, t, cfg.settle_s) {
            return Ok((route_done_s, true, None));
        }
        if t > cfg.max_sim_s {
            return Ok((route_done_s, false, None));
        }
    }
}

/// Every agent's report (an empty one for a killed agent) and what became of the killed
/// agents' robots.
async fn finish_agents(
    world: &VirtualWorld,
    handles: Vec<AgentRun>,
) -> Result<(Vec<AgentReport>, Vec<KillReport>), DevicesError> {
    let mut agents = Vec::new();
    let mut killed = Vec::new();
    for h in handles {
        match h {
            AgentRun::Task(h) => match h.await {
                Ok(r) => agents.push(r?),
                Err(e) => return Err(DevicesError::Io(std::io::Error::other(e))),
            },
            AgentRun::Process {
                robot,
                watch,
                killed_at_s,
                child,
                ..
            } => {
                drop(child);
                let w = watch.and_then(|k| world.stop_watch(k));
                killed.push(KillReport {
                    robot: robot.clone(),
                    at_s: killed_at_s,
                    zero_commanded_after_s: w
                        .and_then(|w| w.zero_commanded_s.map(|z| z - w.from_s)),
                    stopped_after_s: w.and_then(|w| w.stopped_s.map(|z| z - w.from_s)),
                    max_speed_after_stop_mps: w
                        .filter(|w| w.stopped_s.is_some())
                        .map(|w| w.max_after_stop_mps),
                    contacts_after: Vec::new(),
                });
                agents.push(AgentReport {
                    robot,
                    ..AgentReport::default()
                });
            }
        }
    }
    Ok((agents, killed))
}

/// Who touched each killed agent's robot from the kill on.
fn note_contacts_after_kills(
    killed: &mut [KillReport],
    runs: &[convoy_analysis::RobotRun],
    contacts: &[convoy_sim::engine::Contact],
) {
    let name = |i: usize| {
        runs.get(i)
            .map_or_else(|| "?".to_string(), |r| r.id.clone())
    };
    for k in killed {
        let Some(at) = k.at_s else { continue };
        let me = runs.iter().position(|r| r.id == k.robot);
        for c in contacts.iter().filter(|c| c.time_s >= at) {
            let other = match (Some(c.a) == me, c.b) {
                (true, Some(b)) => name(b),
                (true, None) => "wall".into(),
                (false, Some(b)) if Some(b) == me => name(c.a),
                _ => continue,
            };
            k.contacts_after.push((other, c.time_s));
        }
    }
}

/// An agent for this robot reaching the world as on a real robot: each reads its LiDAR (the
/// leader's for its guard) and talks to this robot's mrc. No server, logs or
/// route; set those on the result.
pub fn agent_config(ep: &Endpoint, leader: bool, params: FollowerParams) -> AgentConfig {
    AgentConfig {
        robot: ep.robot.clone(),
        role: if leader { Role::Leader } else { Role::Follower },
        // Every SMR has its URG: the leader's feeds its collision guard.
        lidar: Some(lidar_source(ep)),
        mrc_addr: ep.mrc.to_string(),
        route: None,
        params,
        log_dir: None,
        keep_records: false,
        server: None,
    }
}

/// The robot's LiDAR as its agent reaches it: the virtual ulmsserver if the world runs one,
/// else the URG's pseudo-terminal.
pub fn lidar_source(ep: &Endpoint) -> LidarSource {
    match ep.ulms {
        Some(addr) => LidarSource::Ulms(addr.to_string(), convoy_proto::ulms::Codec::Hex),
        None => LidarSource::Serial(ep.lidar.clone()),
    }
}

/// Where a server-linked convoy's agents keep their files: `spool/ROBOT` (and `agents/ROBOT`
/// for the local logs when `local_logs`).
#[derive(Debug, Clone)]
pub struct AgentFiles {
    pub dir: std::path::PathBuf,
    pub local_logs: bool,
}

/// One real agent per robot of `world`, linked to the server at `addr` with its token, the
/// leader first; they run until `stop` turns true.
pub fn spawn_server_agents(
    world: &VirtualWorld,
    addr: std::net::SocketAddr,
    tokens: &[String],
    files: &AgentFiles,
    params: &FollowerParams,
    stop: &watch::Receiver<bool>,
) -> Vec<tokio::task::JoinHandle<()>> {
    spawn_convoy_agents(world, addr, tokens, files, params, stop, usize::MAX)
}

/// [`spawn_server_agents`] for convoys of `convoy_len` robots side by side: the first robot
/// of each is its leader.
pub fn spawn_convoy_agents(
    world: &VirtualWorld,
    addr: std::net::SocketAddr,
    tokens: &[String],
    files: &AgentFiles,
    params: &FollowerParams,
    stop: &watch::Receiver<bool>,
    convoy_len: usize,
) -> Vec<tokio::task::JoinHandle<()>> {
    let mut agents = Vec::new();
    for (i, (ep, token)) in world.endpoints().iter().zip(tokens).enumerate() {
        let leader = i % convoy_len.max(1) == 0;
        let cfg = AgentConfig {
            log_dir: files
                .local_logs
                .then(|| files.dir.join("agents").join(&ep.robot)),
            server: Some(convoy_agent::uplink::UplinkConfig {
                url: format!("ws://{addr}"),
                also: Vec::new(),
                token: token.clone(),
                robot: ep.robot.clone(),
                role: if leader { Role::Leader } else { Role::Follower },
                lidar: serde_json::Value::Null,
                spool_dir: files.dir.join("spool").join(&ep.robot),
            }),
            ..agent_config(ep, leader, params.clone())
        };
        let mut rx = stop.clone();
        agents.push(tokio::spawn(async move {
            let robot = cfg.robot.clone();
            if let Err(e) = runtime::run(cfg, async move {
                let _ = rx.changed().await;
            })
            .await
            {
                tracing::error!(robot = %robot, error = %e, "agent stopped");
            }
        }));
    }
    agents
}

/// Logs every contact in the simulated hall (a robot touching a wall or another robot) that
/// began after the first `seen` of them; the new count.
pub fn log_new_contacts(world: &VirtualWorld, ids: &[String], seen: usize) -> usize {
    let (new, total) = world.with_engine(|e| {
        (
            e.contacts[seen.min(e.contacts.len())..].to_vec(),
            e.contacts.len(),
        )
    });
    for c in &new {
        let name = |i: usize| ids.get(i).map_or("?", String::as_str);
        let with = c.b.map_or("a wall", name);
        tracing::warn!(
            robot = name(c.a),
            with,
            time_s = c.time_s,
            "collision in the simulated hall"
        );
    }
    total
}
