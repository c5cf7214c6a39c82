//! `convoy doctor`: bring-up checks of one robot, one line per check with its figure; exit 0
//! only when every check passed.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use convoy_agent::doctor::{self, Check};
use convoy_agent::lidar::LidarSource;
use convoy_agent::runtime::Role;

use crate::cmd::agent::{RoleArg, read_file};

#[derive(Debug, Args)]
pub(crate) struct DoctorArgs {
    /// The agent's TOML file (deploy/agent.example.toml): checks its lidar, mrc and server.
    /// Flags win over it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// The LiDAR: serial device or `tcp:HOST:PORT`.
    #[arg(long)]
    lidar: Option<String>,
    /// mrc's SMR-CL port, HOST:PORT.
    #[arg(long)]
    mrc: Option<String>,
    /// The coordinator, `ws://HOST:PORT` (needs --token-file and the robot's id).
    #[arg(long)]
    server: Option<String>,
    #[arg(long)]
    token_file: Option<PathBuf>,
    /// This robot's id, for the server's token check.
    #[arg(long)]
    robot: Option<String>,
    #[arg(long, value_enum)]
    role: Option<RoleArg>,
    /// Print one JSON object: every check with ok and figure.
    #[arg(long)]
    json: bool,
}

/// What to check, from the flags over the file; with neither, the agent's defaults.
struct Targets {
    lidar: Option<LidarSource>,
    mrc: Option<String>,
    server: Option<(String, PathBuf, String, Role)>,
}

fn targets(args: &DoctorArgs) -> anyhow::Result<Targets> {
    let file = match &args.config {
        Some(p) => read_file(p)?,
        None => Default::default(),
    };
    let role = match args.role.or(file.role).unwrap_or(RoleArg::Follower) {
        RoleArg::Leader => Role::Leader,
        RoleArg::Follower => Role::Follower,
    };
    let mut lidar = args.lidar.clone().or(file.lidar);
    let mut mrc = args.mrc.clone().or(file.mrc);
    let server = args.server.clone().or(file.server);
    if lidar.is_none() && mrc.is_none() && server.is_none() {
        // Nothing named: what `convoy agent` would open.
        mrc = Some(convoy_agent::mrc::DEFAULT_ADDR.into());
        if role == Role::Follower {
            lidar = Some("/dev/ttyACM0".into());
        }
    }
    let server = match server {
        None => None,
        Some(url) => {
            let token_file = args
                .token_file
                .clone()
                .or(file.token_file)
                .context("--server needs --token-file")?;
            let robot = args
                .robot
                .clone()
                .or(file.robot)
                .context("--server needs the robot's id (--robot, or robot = in --config)")?;
            Some((url, token_file, robot, role))
        }
    };
    let lidar = lidar
        .map(|l| LidarSource::parse(&l))
        .transpose()
        .map_err(anyhow::Error::msg)?;
    Ok(Targets { lidar, mrc, server })
}

async fn checks(t: &Targets) -> Vec<Check> {
    let mut out = Vec::new();
    if let Some(l) = &t.lidar {
        out.extend(doctor::lidar_checks(l).await);
    }
    if let Some(m) = &t.mrc {
        out.extend(doctor::mrc_checks(m).await);
    }
    if let Some((url, token_file, robot, role)) = &t.server {
        match std::fs::read_to_string(token_file) {
            Ok(token) => {
                // Each replica of the server, when several are given.
                for url in url.split(',').map(str::trim).filter(|u| !u.is_empty()) {
                    out.extend(doctor::server_checks(url, token.trim(), robot, *role).await);
                }
            }
            Err(e) => out.push(Check {
                check: "server token file".into(),
                ok: false,
                figure: format!("{}: {e}", token_file.display()),
            }),
        }
    }
    out
}

pub(crate) fn run(args: &DoctorArgs) -> anyhow::Result<()> {
    let t = targets(args)?;
    let rt = crate::runtime()?;
    let results = rt.block_on(checks(&t));
    let failed = results.iter().filter(|c| !c.ok).count();
    if args.json {
        println!(
            "{}",
            serde_json::json!({"ok": failed == 0, "checks": results})
        );
    } else {
        for c in &results {
            let mark = if c.ok { "PASS" } else { "FAIL" };
            println!("{mark}  {:<26} {}", c.check, c.figure);
        }
    }
    if failed > 0 {
        anyhow::bail!("{failed} of {} checks failed", results.len());
    }
    Ok(())
}
