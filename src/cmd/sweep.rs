//! `convoy sweep orderings`: all orderings of the robots (the leader included) over several
//! seeds on every core, ranked by the worst follower's cross-track error.

use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use convoy_sim::lockstep::SimConfig;
use convoy_sim::profile::Robots;
use convoy_sim::scenario;
use convoy_sim::sweep;

#[derive(Debug, Subcommand)]
pub(crate) enum SweepCmd {
    /// Every ordering of the four robots, ranked; the thesis's order's rank (thesis §9.6).
    Orderings(OrderingsArgs),
}

#[derive(Debug, Args)]
pub(crate) struct OrderingsArgs {
    /// Robot profiles: `thesis-lab` or a profile file.
    #[arg(long, default_value = "thesis-lab")]
    robots: String,
    /// The robots to order, leader first in the thesis's order.
    #[arg(long, value_delimiter = ',', default_value = "smr11,smr8,smr15,smr6")]
    ids: Vec<String>,
    /// Seeds 1..=K per ordering.
    #[arg(long, default_value_t = 3)]
    seeds: u64,
    #[arg(long, default_value = "thesis")]
    preset: String,
    /// Worker threads (0: every core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Run the sweep on one thread first, and report the speedup of the parallel run over it.
    #[arg(long)]
    speedup: bool,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

pub(crate) fn run(cmd: &SweepCmd) -> anyhow::Result<()> {
    let SweepCmd::Orderings(args) = cmd;
    if !(1..=100).contains(&args.seeds) {
        bail!("--seeds {} is outside 1..=100", args.seeds);
    }
    if !(2..=6).contains(&args.ids.len()) {
        bail!("--ids: 2 to 6 robots ({} orderings at most)", 720);
    }
    let followers = args.ids.len() - 1;
    let mut base = SimConfig::new(
        scenario::THESIS_ROUTE.to_string(),
        followers,
        convoy_wiring::params_file::load_params(&args.preset, None)?,
        scenario::thesis_world(followers),
    );
    base.ids = args.ids.clone();
    base.robots = Robots::Lab {
        lab: Box::new(crate::cmd::sim::load_lab(&args.robots)?),
        spread: false,
    };
    let one_core_s = if args.speedup {
        let t = Instant::now();
        sweep::orderings(&base, args.seeds, 1).context("one-thread pool")?;
        Some(t.elapsed().as_secs_f64())
    } else {
        None
    };
    let started = Instant::now();
    let ranked = sweep::orderings(&base, args.seeds, args.threads).context("thread pool")?;
    let wall_s = started.elapsed().as_secs_f64();
    let threads = if args.threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        args.threads
    };
    let thesis_rank = ranked
        .iter()
        .position(|r| r.order == args.ids)
        .map(|i| i + 1);
    let speedup = one_core_s.map(|one| one / wall_s);
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "preset": args.preset,
                "robots": args.robots,
                "seeds": args.seeds,
                "threads": threads,
                "wall_seconds": wall_s,
                "one_thread_wall_seconds": one_core_s,
                "speedup": speedup,
                "thesis_order_rank": thesis_rank,
                "ranking": ranked,
            })
        );
        return Ok(());
    }
    println!(
        "rank  order                       worst cross-track mean (m)  by position (m)            collisions  completed"
    );
    for (i, r) in ranked.iter().enumerate() {
        let by_pos: Vec<String> = r
            .cross_track_by_position_m
            .iter()
            .map(|m| format!("{m:.3}"))
            .collect();
        let mark = if r.order == args.ids {
            "  <- the thesis's order"
        } else {
            ""
        };
        println!(
            "{:>4}  {:<26}  {:>8.4}                    {:<26} {:>5}       {}/{}{mark}",
            i + 1,
            r.order.join(","),
            r.mean_worst_cross_track_m,
            by_pos.join(" "),
            r.collisions,
            r.completed,
            r.seeds
        );
    }
    println!(
        "{} orderings x {} seeds in {wall_s:.2} s on {threads} threads{}",
        ranked.len(),
        args.seeds,
        match (one_core_s, speedup) {
            (Some(one), Some(x)) => format!(" (one thread: {one:.2} s, speedup {x:.2})"),
            _ => String::new(),
        }
    );
    Ok(())
}
