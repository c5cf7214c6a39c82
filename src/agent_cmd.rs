//! `convoy agent`: one robot on its real links.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use convoy_agent::lidar::LidarSource;
use convoy_agent::runtime::{self, AgentConfig, Role};
use convoy_agent::uplink::UplinkConfig;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum RoleArg {
    Leader,
    Follower,
}

#[derive(Debug, Args)]
pub(crate) struct AgentArgs {
    #[arg(long)]
    robot: String,
    #[arg(long, value_enum, default_value = "follower")]
    role: RoleArg,
    /// Serial device of the URG, or `tcp:HOST:PORT`.
    #[arg(long, default_value = "/dev/ttyACM0")]
    lidar: String,
    /// mrc's SMR-CL port.
    #[arg(long, default_value = convoy_agent::mrc::DEFAULT_ADDR)]
    mrc: String,
    /// The leader's SMR-CL route (`thesis` for the thesis route).
    #[arg(long)]
    route: Option<String>,
    #[arg(long, default_value = "thesis")]
    preset: String,
    #[arg(long)]
    params: Option<PathBuf>,
    /// Write full_log.csv, control_log.csv and odometry.log here as the run goes.
    #[arg(long)]
    log_dir: Option<PathBuf>,
    /// Write the stats summary here as JSON when the agent stops.
    #[arg(long)]
    stats_json: Option<PathBuf>,
    /// The coordinator, `ws://HOST:PORT`: the agent registers, waits for runs and uploads logs.
    #[arg(long)]
    server: Option<String>,
    /// File holding this robot's agent token (`convoy server token add ROBOT`).
    #[arg(long)]
    token_file: Option<PathBuf>,
    /// Where unacknowledged log records wait on disk (default ./convoy-spool/ROBOT).
    #[arg(long)]
    spool_dir: Option<PathBuf>,
}

pub(crate) fn run(args: &AgentArgs) -> anyhow::Result<()> {
    let params = crate::sim_cmd::load_params(&args.preset, args.params.as_ref())?;
    let role = match args.role {
        RoleArg::Leader => Role::Leader,
        RoleArg::Follower => Role::Follower,
    };
    let route = match (&args.route, role) {
        (Some(r), _) if r == "thesis" => Some(convoy_proto::smrcl::THESIS_ROUTE.to_string()),
        (Some(file), _) => Some(
            std::fs::read_to_string(file)
                .with_context(|| format!("--route {file}: cannot read"))?,
        ),
        (None, Role::Leader) if args.server.is_none() => anyhow::bail!(
            "a leader needs --route FILE.smr (or `thesis`), or --server to get routes from"
        ),
        (None, Role::Leader) => None,
        (None, Role::Follower) => None,
    };
    let server = match &args.server {
        Some(url) => {
            let file = args
                .token_file
                .as_ref()
                .context("--server needs --token-file")?;
            let token = std::fs::read_to_string(file)
                .with_context(|| format!("--token-file {}: cannot read", file.display()))?;
            Some(UplinkConfig {
                url: url.clone(),
                token: token.trim().to_string(),
                robot: args.robot.clone(),
                role,
                lidar: serde_json::Value::Null,
                spool_dir: args
                    .spool_dir
                    .clone()
                    .unwrap_or_else(|| PathBuf::from("convoy-spool").join(&args.robot)),
            })
        }
        None => None,
    };
    let cfg = AgentConfig {
        robot: args.robot.clone(),
        role,
        lidar: (role == Role::Follower).then(|| LidarSource::parse(&args.lidar)),
        mrc_addr: args.mrc.clone(),
        route,
        params,
        log_dir: args.log_dir.clone(),
        keep_records: false,
        server,
    };
    let rt = crate::runtime()?;
    let report = rt.block_on(runtime::run(cfg, crate::shutdown_signal()))?;
    let stats = runtime::stats_json(&report);
    eprintln!("{stats}");
    if let Some(path) = &args.stats_json {
        std::fs::write(path, format!("{stats}\n"))
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
