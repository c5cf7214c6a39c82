//! `convoy bench sim`: the lockstep engine's speed in robot-seconds simulated per wall second,
//! on one core, and how its cost per robot-second grows with the number of robots.

use anyhow::bail;
use clap::Args;
use convoy_proto::Preset;
use convoy_sim::lockstep::{self, SimConfig};
use convoy_sim::scenario;

#[derive(Debug, Args)]
pub(crate) struct BenchSimArgs {
    /// Robot counts to measure (the leader included), e.g. `4,21`.
    #[arg(long, value_delimiter = ',', default_value = "4,21")]
    robots: Vec<usize>,
    /// Runs per count; the fastest is reported (the least disturbed by other load).
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// One robot count's figures.
#[derive(Debug, serde::Serialize)]
struct Figure {
    robots: usize,
    sim_seconds: f64,
    wall_seconds: f64,
    robot_seconds_per_wall_second: f64,
    wall_us_per_robot_second: f64,
}

pub(crate) fn run(args: &BenchSimArgs) -> anyhow::Result<()> {
    if args.robots.is_empty() || args.robots.iter().any(|&n| !(2..=51).contains(&n)) {
        bail!("--robots: each count must be in 2..=51 (a leader and 1 to 50 followers)");
    }
    if !(1..=50).contains(&args.repeats) {
        bail!("--repeats {} is outside 1..=50", args.repeats);
    }
    // Every count drives the same loop, long enough for the longest line.
    let most = args.robots.iter().copied().max().unwrap_or(2);
    let length_m = scenario::loop_length_for(most - 1);
    let route = scenario::loop_route(length_m).map_err(anyhow::Error::msg)?;
    let mut figures = Vec::new();
    for &n in &args.robots {
        let cfg = SimConfig::new(
            route.clone(),
            n - 1,
            Preset::V2.params(),
            scenario::loop_world(n - 1, length_m),
        );
        let mut best: Option<(f64, f64)> = None;
        for _ in 0..args.repeats {
            let out = lockstep::run(&cfg, |_| {})?;
            let s = &out.run.summary;
            if best.is_none_or(|(w, _)| s.wall_seconds < w) {
                best = Some((s.wall_seconds, s.sim_seconds));
            }
        }
        let (wall, sim) = best.unwrap_or((f64::NAN, f64::NAN));
        let robot_s = n as f64 * sim;
        let f = Figure {
            robots: n,
            sim_seconds: sim,
            wall_seconds: wall,
            robot_seconds_per_wall_second: robot_s / wall,
            wall_us_per_robot_second: wall / robot_s * 1e6,
        };
        if !args.json {
            eprintln!(
                "{n:>3} robots: {sim:.1} s simulated in {wall:.3} s: {:.0} robot-seconds per wall second ({:.1} us per robot-second)",
                f.robot_seconds_per_wall_second, f.wall_us_per_robot_second
            );
        }
        figures.push(f);
    }
    let first = figures
        .first()
        .map_or(f64::NAN, |f| f.wall_us_per_robot_second);
    let ratios: Vec<f64> = figures
        .iter()
        .map(|f| f.wall_us_per_robot_second / first)
        .collect();
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "route_m": length_m,
                "preset": "v2",
                "threads": 1,
                "figures": figures,
                "cost_per_robot_second_vs_first": ratios,
            })
        );
    } else {
        for (f, r) in figures.iter().zip(&ratios).skip(1) {
            println!(
                "cost per robot-second at {} robots: {r:.2}x that at {}",
                f.robots,
                figures.first().map_or(0, |f| f.robots)
            );
        }
    }
    Ok(())
}
