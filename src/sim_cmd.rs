//! `convoy sim`: lockstep simulation with a JSON report and optional run logs.

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::Args;
use convoy_analysis::report;
use convoy_analysis::rundir::{self, RunMeta};
use convoy_proto::{FollowerParams, Preset};
use convoy_sim::lockstep::{self, SimConfig};
use convoy_sim::scenario;

#[derive(Debug, Args)]
pub(crate) struct SimArgs {
    /// `thesis`, `straight`, or an SMR-CL file for the leader.
    #[arg(long, default_value = "thesis")]
    route: String,
    /// Followers behind the leader.
    #[arg(long, default_value_t = 3)]
    followers: usize,
    /// Parameter preset: thesis, thesis-text, thesis-unscaled.
    #[arg(long, default_value = "thesis")]
    preset: String,
    /// A JSON object of parameters applied over the preset.
    #[arg(long)]
    params: Option<PathBuf>,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Leader speed on the straight route, m/s.
    #[arg(long, default_value_t = 0.2)]
    leader_speed: f64,
    /// Mean fraction of wheel travel lost to slip.
    #[arg(long, default_value_t = 0.0)]
    wheel_slip: f64,
    /// Write per-robot logs and run.json here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// The preset with the `--params` file applied over it.
pub(crate) fn load_params(preset: &str, file: Option<&PathBuf>) -> anyhow::Result<FollowerParams> {
    let preset = Preset::from_name(preset)?;
    let overrides = match file {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            serde_json::from_str(&text)
                .with_context(|| format!("{} is not valid JSON", path.display()))?
        }
        None => serde_json::Value::Null,
    };
    FollowerParams::from_preset_and_overrides(preset, &overrides).context("invalid parameters")
}

pub(crate) fn run(args: &SimArgs) -> anyhow::Result<()> {
    if args.followers > 50 {
        bail!(
            "--followers {} is more than the 50 the simulator supports",
            args.followers
        );
    }
    if !(args.leader_speed > 0.0 && args.leader_speed <= 1.0) {
        bail!("--leader-speed {} is outside (0, 1] m/s", args.leader_speed);
    }
    if !(0.0..=0.5).contains(&args.wheel_slip) {
        bail!("--wheel-slip {} is outside [0, 0.5]", args.wheel_slip);
    }
    let params = load_params(&args.preset, args.params.as_ref())?;
    let (route, world) = match args.route.as_str() {
        "thesis" => (
            scenario::THESIS_ROUTE.to_string(),
            scenario::thesis_world(args.followers),
        ),
        "straight" => (
            scenario::straight_route(args.leader_speed),
            scenario::straight_world(args.followers),
        ),
        file => {
            let text = std::fs::read_to_string(file).with_context(|| {
                format!("--route {file}: not `thesis`, `straight` or a readable SMR-CL file")
            })?;
            (text, scenario::thesis_world(args.followers))
        }
    };
    let mut cfg = SimConfig::new(route, args.followers, params, world);
    cfg.seed = args.seed;
    cfg.wheel_slip = args.wheel_slip;

    let show_progress = !args.json;
    let tty = std::io::stderr().is_terminal();
    let mut last = Instant::now();
    let out = lockstep::run(&cfg, |p| {
        if show_progress && last.elapsed().as_secs_f64() > 0.5 {
            last = Instant::now();
            let end = if tty { "\r" } else { "\n" };
            eprint!(
                "simulated {:>6.1} s, leader at statement {}/{}{end}",
                p.sim_s, p.statement, p.statements
            );
            let _ = std::io::stderr().flush();
        }
    })
    .with_context(|| format!("route {}", args.route))?;

    let report = report::compute(&out.run);
    if let Some(dir) = &args.out {
        let meta = RunMeta {
            order: out.run.robots.iter().map(|r| r.id.clone()).collect(),
            route: args.route.clone(),
            preset: args.preset.clone(),
            seed: args.seed,
            summary: out.run.summary.clone(),
        };
        rundir::write(dir, &meta, &out.run, &out.odometry)?;
    }
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", report.table());
        if let Some(dir) = &args.out {
            println!("logs written to {}", dir.display());
        }
    }
    Ok(())
}
