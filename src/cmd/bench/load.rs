//! `convoy bench load`: the load agents of `convoy bench server` in a process of their own, so
//! the server's CPU and memory are measured apart from the load's. Driven over stdin/stdout,
//! one JSON object a line: it says `{"ready": N}` once every agent is connected with a run of
//! its own, then answers `count A B` (telemetry sent with a send time in [A, B)), `estop K`
//! (how many agents got their K-th e-stop and when the last did, of all and of each server's), and `end` (records sent
//! and acknowledged, then it exits).

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use convoy_lab::bench::load::Load;

#[derive(Debug, Args)]
pub(crate) struct BenchLoadArgs {
    /// Servers (replicas) to connect to: agent i to the (i mod K)-th.
    #[arg(long, value_delimiter = ',', required = true)]
    server: Vec<SocketAddr>,
    /// A file of `ROBOT TOKEN` lines: one load agent each.
    #[arg(long)]
    tokens: PathBuf,
    /// Telemetry (and step records) per agent per second.
    #[arg(long, default_value_t = 10.0)]
    rate: f64,
}

pub(crate) fn run(args: &BenchLoadArgs) -> anyhow::Result<()> {
    if !(args.rate > 0.0 && args.rate <= 100.0) {
        bail!("--rate must be in (0, 100]");
    }
    let text = std::fs::read_to_string(&args.tokens)
        .with_context(|| format!("reading {}", args.tokens.display()))?;
    let agents: Vec<(String, String)> = text
        .lines()
        .filter_map(|l| l.split_once(' '))
        .map(|(r, t)| (r.to_string(), t.trim().to_string()))
        .collect();
    let operator = std::env::var("CONVOY_TOKEN").context("CONVOY_TOKEN (an operator token)")?;
    let rt = crate::runtime()?;
    rt.block_on(convoy_lab::bench::load::run(Load {
        servers: args.server.clone(),
        agents,
        operator,
        rate: args.rate,
    }))
}
