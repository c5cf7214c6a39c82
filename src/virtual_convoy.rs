//! A whole convoy over the virtual devices: one real agent per robot, in this process,
//! talking to the world only through the PTYs and TCP ports.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use convoy_agent::runtime::{self, AgentConfig, AgentError, AgentReport};
use convoy_analysis::{BodyDims, RunData, RunSummary};
use tokio::sync::watch;

use convoy_agent::lidar::LidarSource;
use convoy_agent::runtime::Role;
use convoy_proto::FollowerParams;
use convoy_sim::devices::{DeviceConfig, Endpoint, VirtualWorld};
use convoy_sim::lockstep::{Settle, SimConfig, SimOutput};

/// Why a devices run failed.
#[derive(Debug, thiserror::Error)]
pub enum DevicesError {
    #[error("virtual devices: {0}")]
    Io(#[from] std::io::Error),
    #[error("{robot}: {source}")]
    Agent { robot: String, source: AgentError },
    #[error("route: {0}")]
    Route(String),
}

/// The lockstep output plus what each agent measured.
#[derive(Debug)]
pub struct DevicesOutput {
    pub sim: SimOutput,
    pub agents: Vec<AgentReport>,
}

/// Runs `cfg` behind virtual devices at `time_scale`, with per-robot logs under `log_dir`.
pub async fn run(
    cfg: &SimConfig,
    time_scale: f64,
    link_dir: PathBuf,
    log_dir: Option<PathBuf>,
) -> Result<DevicesOutput, DevicesError> {
    let started = Instant::now();
    convoy_proto::smrcl::parse_program(&cfg.route)
        .map_err(|e| DevicesError::Route(e.to_string()))?;
    let world = VirtualWorld::start(DeviceConfig {
        engine: cfg.engine_config(),
        time_scale,
        link_dir,
    })
    .await?;
    let (stop_tx, stop_rx) = watch::channel(false);
    let mut handles = Vec::new();
    for (i, ep) in world.endpoints().iter().enumerate() {
        let agent = AgentConfig {
            route: (i == 0).then(|| cfg.route.clone()),
            log_dir: log_dir.as_ref().map(|d| d.join(&ep.robot)),
            keep_records: true,
            ..agent_config(ep, i == 0, cfg.params.clone())
        };
        let mut stop = stop_rx.clone();
        handles.push(tokio::spawn(async move {
            let robot = agent.robot.clone();
            runtime::run(agent, async move {
                let _ = stop.changed().await;
            })
            .await
            .map_err(|source| DevicesError::Agent { robot, source })
        }));
    }

    // The route ends when the leader's mrc queue is empty; the run when everyone is still.
    let mut route_done_s = None;
    let mut settle = Settle::default();
    let mut completed = false;
    loop {
        tokio::time::sleep(Duration::from_millis(20)).await;
        let (t, still) = world.with_engine(|e| (e.time_s(), e.all_still()));
        // The leader's agent returns once its route is done (or it failed).
        let leader_done = handles.first().is_some_and(|h| h.is_finished());
        if handles.iter().skip(1).any(|h| h.is_finished()) {
            break; // A follower failed; its error is reported below.
        }
        if leader_done && route_done_s.is_none() {
            route_done_s = Some(t);
        }
        if route_done_s.is_some() && settle.settled(still, t, cfg.settle_s) {
            completed = true;
            break;
        }
        if t > cfg.max_sim_s {
            break;
        }
    }
    let _ = stop_tx.send(true);
    let mut agents = Vec::new();
    for h in handles {
        match h.await {
            Ok(r) => agents.push(r?),
            Err(e) => return Err(DevicesError::Io(std::io::Error::other(e))),
        }
    }
    let epoch = world.epoch_s();
    let (mut runs, odometry, collisions, contacts, sim_seconds) = world.with_engine(|e| {
        (
            std::mem::take(&mut e.runs),
            std::mem::take(&mut e.odometry),
            e.collisions,
            std::mem::take(&mut e.contacts),
            e.time_s(),
        )
    });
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
        },
        agents,
    })
}

/// An agent for this robot reaching the world as on a real robot: a follower reads the LiDAR's
/// pseudo-terminal, the leader has none; both talk to this robot's mrc. No server, logs or
/// route; set those on the result.
pub fn agent_config(ep: &Endpoint, leader: bool, params: FollowerParams) -> AgentConfig {
    AgentConfig {
        robot: ep.robot.clone(),
        role: if leader { Role::Leader } else { Role::Follower },
        lidar: (!leader).then(|| LidarSource::Serial(ep.lidar.clone())),
        mrc_addr: ep.mrc.to_string(),
        route: None,
        params,
        log_dir: None,
        keep_records: false,
        server: None,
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
    let mut agents = Vec::new();
    for (i, (ep, token)) in world.endpoints().iter().zip(tokens).enumerate() {
        let leader = i == 0;
        let cfg = AgentConfig {
            log_dir: files
                .local_logs
                .then(|| files.dir.join("agents").join(&ep.robot)),
            server: Some(convoy_agent::uplink::UplinkConfig {
                url: format!("ws://{addr}"),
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
