//! `convoy agent`: one robot on its real links, set up by flags or a TOML file
//! (`--config`, the flags win), the token always from a file.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;
use convoy_agent::lidar::LidarSource;
use convoy_agent::runtime::{self, AgentConfig, Role};
use convoy_agent::uplink::UplinkConfig;
use serde::Deserialize;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Deserialize)]
#[serde(rename_all = "lowercase")]
pub(crate) enum RoleArg {
    Leader,
    Follower,
}

#[derive(Debug, Args)]
pub(crate) struct AgentArgs {
    /// A TOML file with any of the settings below (deploy/agent.example.toml); a flag given
    /// here wins over the file. Relative paths in the file are relative to it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// This robot's id, as the server knows it (e.g. smr8).
    #[arg(long)]
    robot: Option<String>,
    /// follower (default) or leader.
    #[arg(long, value_enum)]
    role: Option<RoleArg>,
    /// Serial device of the URG, `tcp:HOST:PORT` or `ulms:HOST:PORT` (a follower's default
    /// /dev/ttyACM0; a leader's feeds its collision guard, and without one it drives unguarded).
    #[arg(long)]
    lidar: Option<String>,
    /// mrc's SMR-CL port (default 127.0.0.1:31001).
    #[arg(long)]
    mrc: Option<String>,
    /// The leader's SMR-CL route (`thesis` for the thesis route).
    #[arg(long)]
    route: Option<String>,
    /// Parameter preset (default thesis).
    #[arg(long)]
    preset: Option<String>,
    #[arg(long)]
    params: Option<PathBuf>,
    /// Write full_log.csv, control_log.csv and odometry.log here as the run goes.
    #[arg(long)]
    log_dir: Option<PathBuf>,
    /// Write the stats summary here as JSON when the agent stops.
    #[arg(long)]
    stats_json: Option<PathBuf>,
    /// The coordinator, `ws://HOST:PORT`: the agent registers, waits for runs and uploads logs.
    /// Replicas of one server comma-separated (`ws://a:8080,ws://b:8080`): when one fails
    /// the next is tried at once.
    #[arg(long)]
    server: Option<String>,
    /// File holding this robot's agent token (`convoy server token add ROBOT --agent ROBOT`);
    /// never the token itself on the command line, where `ps` would show it.
    #[arg(long)]
    token_file: Option<PathBuf>,
    /// Where unacknowledged log records wait on disk (default ./convoy-spool/ROBOT).
    #[arg(long)]
    spool_dir: Option<PathBuf>,
}

/// The settings a config file may hold: the flags' names, with `_` for `-`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct AgentFile {
    pub(crate) robot: Option<String>,
    pub(crate) role: Option<RoleArg>,
    pub(crate) lidar: Option<String>,
    pub(crate) mrc: Option<String>,
    route: Option<String>,
    preset: Option<String>,
    params: Option<PathBuf>,
    log_dir: Option<PathBuf>,
    stats_json: Option<PathBuf>,
    pub(crate) server: Option<String>,
    pub(crate) token_file: Option<PathBuf>,
    spool_dir: Option<PathBuf>,
}

/// Every setting, the flags over the file over the defaults.
#[derive(Debug)]
struct Settings {
    robot: String,
    role: Role,
    /// As given (a follower without one reads /dev/ttyACM0; a leader without one is unguarded).
    lidar: Option<String>,
    mrc: String,
    route: Option<String>,
    preset: String,
    params: Option<PathBuf>,
    log_dir: Option<PathBuf>,
    stats_json: Option<PathBuf>,
    server: Option<String>,
    token_file: Option<PathBuf>,
    spool_dir: Option<PathBuf>,
}

/// The file's settings, its relative paths made relative to it.
pub(crate) fn read_file(path: &Path) -> anyhow::Result<AgentFile> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("--config {}: cannot read", path.display()))?;
    let mut f: AgentFile =
        toml::from_str(&text).with_context(|| format!("--config {}", path.display()))?;
    // Paths in the file are relative to the file.
    let base = path.parent().unwrap_or(Path::new("."));
    for p in [
        &mut f.params,
        &mut f.log_dir,
        &mut f.stats_json,
        &mut f.token_file,
        &mut f.spool_dir,
    ]
    .into_iter()
    .flatten()
    {
        if p.is_relative() {
            *p = base.join(&*p);
        }
    }
    if let Some(r) = &mut f.route
        && r != "thesis"
        && Path::new(r).is_relative()
    {
        *r = base.join(&*r).display().to_string();
    }
    Ok(f)
}

fn settings(args: &AgentArgs) -> anyhow::Result<Settings> {
    let file = match &args.config {
        Some(path) => read_file(path)?,
        None => AgentFile::default(),
    };
    let robot = args
        .robot
        .clone()
        .or(file.robot)
        .context("which robot is this? give --robot ID (or robot = \"ID\" in --config)")?;
    let role = match args.role.or(file.role).unwrap_or(RoleArg::Follower) {
        RoleArg::Leader => Role::Leader,
        RoleArg::Follower => Role::Follower,
    };
    Ok(Settings {
        robot,
        role,
        lidar: args.lidar.clone().or(file.lidar),
        mrc: args
            .mrc
            .clone()
            .or(file.mrc)
            .unwrap_or_else(|| convoy_agent::mrc::DEFAULT_ADDR.into()),
        route: args.route.clone().or(file.route),
        preset: args
            .preset
            .clone()
            .or(file.preset)
            .unwrap_or_else(|| "thesis".into()),
        params: args.params.clone().or(file.params),
        log_dir: args.log_dir.clone().or(file.log_dir),
        stats_json: args.stats_json.clone().or(file.stats_json),
        server: args.server.clone().or(file.server),
        token_file: args.token_file.clone().or(file.token_file),
        spool_dir: args.spool_dir.clone().or(file.spool_dir),
    })
}

fn uplink(s: &Settings) -> anyhow::Result<Option<UplinkConfig>> {
    let Some(url) = &s.server else {
        return Ok(None);
    };
    let file = s
        .token_file
        .as_ref()
        .context("--server needs --token-file (the token is never given on the command line)")?;
    let token = std::fs::read_to_string(file)
        .with_context(|| format!("--token-file {}: cannot read", file.display()))?;
    // Replicas of one server: `ws://a:8080,ws://b:8080`, tried in turn.
    let mut urls = url
        .split(',')
        .map(str::trim)
        .filter(|u| !u.is_empty())
        .map(String::from);
    let first = urls
        .next()
        .context("--server: give ws://HOST:PORT (or several, comma-separated)")?;
    Ok(Some(UplinkConfig {
        url: first,
        also: urls.collect(),
        token: token.trim().to_string(),
        robot: s.robot.clone(),
        role: s.role,
        lidar: serde_json::Value::Null,
        spool_dir: s
            .spool_dir
            .clone()
            .unwrap_or_else(|| PathBuf::from("convoy-spool").join(&s.robot)),
    }))
}

pub(crate) fn run(args: &AgentArgs) -> anyhow::Result<()> {
    let s = settings(args)?;
    let params = convoy_wiring::params_file::load_params(&s.preset, s.params.as_ref())?;
    let route = match (&s.route, s.role) {
        (Some(r), _) if r == "thesis" => Some(convoy_proto::smrcl::THESIS_ROUTE.to_string()),
        (Some(file), _) => Some(
            std::fs::read_to_string(file)
                .with_context(|| format!("--route {file}: cannot read"))?,
        ),
        (None, Role::Leader) if s.server.is_none() => anyhow::bail!(
            "a leader needs --route FILE.smr (or `thesis`), or --server to get routes from"
        ),
        (None, Role::Leader) | (None, Role::Follower) => None,
    };
    let cfg = AgentConfig {
        robot: s.robot.clone(),
        role: s.role,
        // A follower needs its LiDAR; a leader's, when given, feeds its collision guard.
        lidar: match (s.role, &s.lidar) {
            (_, Some(l)) => Some(LidarSource::parse(l).map_err(anyhow::Error::msg)?),
            (Role::Follower, None) => Some(LidarSource::Serial("/dev/ttyACM0".into())),
            (Role::Leader, None) => None,
        },
        mrc_addr: s.mrc.clone(),
        route,
        params,
        log_dir: s.log_dir.clone(),
        keep_records: false,
        server: uplink(&s)?,
    };
    let rt = crate::runtime()?;
    let report = rt.block_on(runtime::run(cfg, crate::shutdown_signal()))?;
    let stats = runtime::stats_json(&report);
    eprintln!("{stats}");
    if let Some(path) = &s.stats_json {
        std::fs::write(path, format!("{stats}\n"))
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
