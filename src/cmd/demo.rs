//! `convoy demo`: the server, the simulated world (smr11 leading smr8, smr15, smr6 on the
//! thesis course) and one agent per robot, connected through the virtual devices and to the
//! server exactly as on real robots. Prints the dashboard URL and runs until interrupted.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::Args;
use convoy_lab::virtual_convoy::{AgentFiles, spawn_convoy_agents};
use convoy_proto::Preset;
use convoy_server::model::{LiveMsg, RunState};
use convoy_server::{AppState, Shared};
use convoy_sim::devices::{DeviceConfig, VirtualWorld};
use convoy_sim::engine::EngineConfig;
use convoy_sim::scenario;
use serde_json::json;
use tokio::sync::watch;

#[derive(Debug, Args)]
pub(crate) struct DemoArgs {
    #[arg(long, default_value_t = 8080)]
    port: u16,
    /// Server data (runs, logs, tokens, spools); default: the platform's data directory,
    /// `$XDG_DATA_HOME/convoy/demo` or `~/.local/share/convoy/demo`.
    #[arg(long, visible_alias = "data-dir")]
    data: Option<PathBuf>,
    /// Followers per convoy.
    #[arg(long, default_value_t = 3)]
    followers: usize,
    /// Convoys side by side in one hall, each on its own lane 8 m from the next, each with a
    /// run of its own ready to start (they run at once).
    #[arg(long, default_value_t = 1)]
    convoys: usize,
    /// Simulated seconds per wall-clock second.
    #[arg(long, default_value_t = 1.0)]
    time_scale: f64,
    /// Operator token (default: CONVOY_TOKEN, or the one stored in --data, or a new one).
    #[arg(long)]
    token: Option<String>,
    #[command(flatten)]
    foxglove: crate::cmd::server::FoxgloveArgs,
    /// Also serve `/metrics` without a token on this address (e.g. 127.0.0.1:9100).
    #[arg(long)]
    metrics_bind: Option<String>,
}

/// An agent token for each simulated robot.
async fn agent_tokens(state: &Shared, ids: &[String]) -> anyhow::Result<Vec<String>> {
    let mut tokens = Vec::with_capacity(ids.len());
    for r in ids {
        tokens.push(state.add_agent_token(r).await?);
    }
    Ok(tokens)
}

/// The demo's numbers, checked before anything starts.
fn check(args: &DemoArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        (1..=20).contains(&args.followers),
        "--followers must be in 1..=20"
    );
    anyhow::ensure!(
        (1..=scenario::MAX_CONVOYS).contains(&args.convoys)
            && args.convoys * (args.followers + 1) <= 51,
        "--convoys must be in 1..={} with at most 51 robots in all",
        scenario::MAX_CONVOYS
    );
    anyhow::ensure!(
        args.time_scale.is_finite() && (0.05..=20.0).contains(&args.time_scale),
        "--time-scale must be in [0.05, 20]"
    );
    Ok(())
}

pub(crate) fn run(args: &DemoArgs) -> anyhow::Result<()> {
    check(args)?;
    let token = args
        .token
        .clone()
        .or_else(|| std::env::var("CONVOY_TOKEN").ok());
    let data = match &args.data {
        Some(d) => d.clone(),
        None => default_data_dir()?,
    };
    let (ids, starts, hall) = scenario::lanes(args.convoys, args.followers);
    // The dashboard's "back to the start line" (refused by the server while a run goes).
    let (reset_tx, mut reset_rx) = tokio::sync::mpsc::channel::<()>(1);
    let options = convoy_server::ServerOptions {
        operator_token: token,
        world: Some(world_view(&hall, &ids, &starts)),
        sim_reset: Some(reset_tx),
        ..convoy_server::ServerOptions::default()
    };
    let (state, _) = AppState::open_with(&data, options).map_err(anyhow::Error::msg)?;
    let operator = state.tokens().operator().to_string();
    let rt = crate::runtime()?;
    rt.block_on(async {
        let agent_tokens = agent_tokens(&state, &ids).await?;
        let addr = std::net::SocketAddr::from(([127, 0, 0, 1], args.port));
        let listener = tokio::net::TcpListener::bind(addr)
            .await
            .with_context(|| format!("port {} is busy or not allowed; try --port", args.port))?;
        if let Some(bind) = &args.metrics_bind {
            crate::cmd::server::metrics_on(bind, &state).await?;
        }
        crate::cmd::server::foxglove_on(&state, &args.foxglove).await?;
        let server = tokio::spawn(convoy_server::serve(
            listener,
            state.clone(),
            crate::shutdown_signal(),
        ));
        let link_dir = std::env::temp_dir().join(format!("convoy-demo-{}", std::process::id()));
        let world = VirtualWorld::start(DeviceConfig {
            engine: EngineConfig {
                ids: ids.clone(),
                starts: starts.clone(),
                robots: vec![convoy_sim::dynamics::RobotSpec::default(); ids.len()],
                ..EngineConfig::start_line(args.followers, hall.clone())
            },
            time_scale: args.time_scale,
            link_dir: link_dir.clone(),
            lidar_via: convoy_sim::devices::LidarVia::Pty,
            binds: Vec::new(),
        })
        .await
        .context("starting the simulated robots")?;
        let (stop_tx, stop_rx) = watch::channel(false);
        let files = AgentFiles {
            dir: data.clone(),
            local_logs: true,
        };
        let params = Preset::V2.params();
        let agents = spawn_convoy_agents(
            &world,
            addr,
            &agent_tokens,
            &files,
            &params,
            &stop_rx,
            args.followers + 1,
        );
        for convoy in ids.chunks(args.followers + 1) {
            prepare_run(&state, addr, &operator, convoy).await;
        }
        println!(
            "convoy demo: {} robots in simulation ({}x real time)",
            ids.len(),
            args.time_scale
        );
        println!("data: {}", data.display());
        // In the fragment, which a browser never sends: the page signs in with it, trades it
        // for a session cookie and takes it out of the address bar.
        println!("dashboard: http://{addr}/#token={operator}");
        let truth = publish_truth(&state, &world, &ids);
        let resets = async {
            while reset_rx.recv().await.is_some() {
                world.with_engine(|e| e.reset_robots(&starts));
            }
        };
        tokio::select! {
            _ = server => {}
            () = truth => {}
            () = resets => {}
        }
        // Agents stop their robots first; then the simulated devices go.
        let _ = stop_tx.send(true);
        for a in agents {
            let _ = a.await;
        }
        drop(world);
        let _ = std::fs::remove_dir_all(&link_dir);
        Ok(())
    })
}

/// A run in the thesis order waits in the dashboard, ready to start (a demo started again on
/// the same data reuses the one it prepared last time).
async fn prepare_run(state: &Shared, addr: std::net::SocketAddr, operator: &str, ids: &[String]) {
    let online = async {
        while !ids.iter().all(|r| state.hub().is_online(r)) {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    };
    if tokio::time::timeout(Duration::from_secs(5), online)
        .await
        .is_err()
    {
        tracing::warn!("not every simulated robot came online within 5 s");
    }
    let prepared = state
        .store()
        .runs()
        .await
        .unwrap_or_default()
        .into_iter()
        .any(|r| {
            r.state == RunState::Created
                && r.order == ids
                && r.route == "thesis"
                && r.preset == Preset::V2
        });
    if !prepared {
        let body = json!({"order": ids, "route": "thesis", "preset": "v2"});
        let created =
            convoy_lab::http::request(addr, operator, "POST", "/api/runs", Some(body)).await;
        if !matches!(created, Ok((201, _))) {
            tracing::warn!(answer = ?created, "could not prepare a run");
        }
    }
}

/// The simulation's ground truth for the map, at 10 Hz, forever; each new contact (a robot
/// touching a wall or another robot) is logged.
async fn publish_truth(state: &Shared, world: &VirtualWorld, ids: &[String]) {
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    let mut contacts_seen = 0;
    loop {
        tick.tick().await;
        let poses = world.with_engine(|e| {
            ids.iter()
                .zip(&e.robots)
                .map(|(id, r)| (id.clone(), r.world_from_robot))
                .collect()
        });
        contacts_seen = convoy_lab::virtual_convoy::log_new_contacts(world, ids, contacts_seen);
        state.hub().publish(&LiveMsg::Truth { poses });
    }
}

/// `$XDG_DATA_HOME/convoy/demo`, else `$HOME/.local/share/convoy/demo`: never the checkout.
fn default_data_dir() -> anyhow::Result<PathBuf> {
    let base = std::env::var_os("XDG_DATA_HOME")
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local/share")))
        .ok_or_else(|| anyhow::anyhow!("neither XDG_DATA_HOME nor HOME is set; pass --data DIR"))?;
    Ok(base.join("convoy").join("demo"))
}

/// The simulated hall's walls and start poses, for route checks and the dashboard's map.
fn world_view(
    hall: &convoy_sim::world::World,
    ids: &[String],
    starts: &[convoy_proto::Pose2],
) -> convoy_server::model::WorldView {
    let walls = hall
        .walls
        .iter()
        .map(|w| [w.a.x, w.a.y, w.b.x, w.b.y])
        .collect();
    let starts = ids
        .iter()
        .zip(starts)
        .map(|(id, p)| (id.clone(), [p.x, p.y, p.heading_rad]))
        .collect();
    convoy_server::model::WorldView {
        walls,
        source: "simulation".into(),
        starts,
    }
}
