//! `convoy sim serve`: the simulated world behind virtual devices for any program, its
//! endpoints printed, and with `--out` the run written as `convoy sim --out` writes one.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use convoy_sim::devices::{DeviceConfig, RobotBind, VirtualWorld};
use convoy_sim::engine::EngineConfig;
use convoy_sim::lidar::LidarSpec;
use convoy_sim::scenario;

use convoy_analysis::run::{BodyDims, RobotRun, RunData, RunSummary};
use convoy_analysis::rundir::RunMeta;
use convoy_sim::lockstep::SimOutput;

use super::shared::{
    LidarViaArg, check_time_scale, contact_rows, link_dir, walls_m, write_run_dir,
};

#[derive(Debug, Args)]
pub(crate) struct ServeArgs {
    /// Followers per convoy.
    #[arg(long, default_value_t = 3)]
    followers: usize,
    /// Convoys side by side in one hall, each on its own lane 8 m from the next (each the
    /// thesis world); its robots are named in order, lane 0 first.
    #[arg(long, default_value_t = 1)]
    convoys: usize,
    /// Simulated seconds per wall-clock second.
    #[arg(long, default_value_t = 1.0)]
    time_scale: f64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// How the robots' LiDARs are served: `pty` (the URG-04LX on a pseudo-terminal) or `ulms`
    /// (a virtual ulmsserver per robot on TCP).
    #[arg(long, value_enum, default_value = "pty")]
    lidar_via: LidarViaArg,
    /// A TOML file binding robots' devices where the real robots have them, e.g.
    /// `smr8 = { host = "127.0.8.1", mrc = 31008, ulms = 24919 }` (docs/smr-programs.md).
    #[arg(long)]
    endpoints: Option<PathBuf>,
    /// Print the endpoints as JSON lines (the default is a readable table).
    #[arg(long)]
    json: bool,
    /// When the world ends (Ctrl-C or `--seconds`), write the run here as `convoy sim --out`
    /// does: every robot's ground truth and odometry, the world, the contacts, run.mcap. Score
    /// it with `convoy analyze run DIR` (docs/smr-programs.md). One convoy only.
    #[arg(long)]
    out: Option<PathBuf>,
    /// End after this many simulated seconds (else at Ctrl-C).
    #[arg(long)]
    seconds: Option<f64>,
}

/// One robot's line of an endpoints file.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct EndpointLine {
    host: std::net::IpAddr,
    mrc: u16,
    ulms: Option<u16>,
}

/// An endpoints file: one `ROBOT = { host, mrc, ulms }` per robot, every robot one of `ids`.
fn read_endpoints(file: &std::path::Path, ids: &[String]) -> anyhow::Result<Vec<RobotBind>> {
    let text = std::fs::read_to_string(file)
        .with_context(|| format!("--endpoints {}: cannot read", file.display()))?;
    let lines: std::collections::BTreeMap<String, EndpointLine> =
        toml::from_str(&text).with_context(|| format!("--endpoints {}", file.display()))?;
    let mut binds = Vec::new();
    for (robot, l) in lines {
        if !ids.contains(&robot) {
            bail!(
                "--endpoints {}: {robot} is not one of the simulated robots ({})",
                file.display(),
                ids.join(", ")
            );
        }
        binds.push(RobotBind {
            robot,
            host: l.host,
            mrc: l.mrc,
            ulms: l.ulms,
        });
    }
    Ok(binds)
}

/// `convoy sim serve`.
pub(crate) fn serve(args: &ServeArgs) -> anyhow::Result<()> {
    check_time_scale(args.time_scale)?;
    if args.followers > 50 {
        bail!(
            "--followers {} is more than the 50 the simulator supports",
            args.followers
        );
    }
    if !(1..=scenario::MAX_CONVOYS).contains(&args.convoys) {
        bail!(
            "--convoys {} is outside 1..={}",
            args.convoys,
            scenario::MAX_CONVOYS
        );
    }
    if args.convoys * (args.followers + 1) > 51 {
        bail!(
            "{} convoys of {} robots are more than the 51 robots the simulator supports",
            args.convoys,
            args.followers + 1
        );
    }
    if args.out.is_some() && args.convoys > 1 {
        bail!("--out writes one convoy's run: give --convoys 1");
    }
    if let Some(s) = args.seconds
        && !(s.is_finite() && s > 0.0)
    {
        bail!("--seconds {s} is not a positive number of simulated seconds");
    }
    let (ids, starts, world) = scenario::lanes(args.convoys, args.followers);
    let binds = match &args.endpoints {
        Some(file) => read_endpoints(file, &ids)?,
        None => Vec::new(),
    };
    let rt = crate::runtime()?;
    rt.block_on(async {
        let world = VirtualWorld::start(DeviceConfig {
            engine: EngineConfig {
                ids: ids.clone(),
                starts,
                world,
                lidar: LidarSpec::default(),
                seed: args.seed,
                robots: vec![convoy_sim::dynamics::RobotSpec::default(); ids.len()],
                record: args.out.is_some(),
            },
            time_scale: args.time_scale,
            link_dir: link_dir(),
            lidar_via: args.lidar_via.into(),
            binds,
        })
        .await
        .context("starting the virtual devices")?;
        for (i, ep) in world.endpoints().iter().enumerate() {
            let lane = i / (args.followers + 1);
            if !args.json && args.convoys > 1 && i % (args.followers + 1) == 0 {
                println!("convoy {lane} (lane y = {:.0} m):", lane as f64 * scenario::LANE_SPACING_M);
            }
            let lidar = convoy_lab::virtual_convoy::lidar_source(ep).to_string();
            if args.json {
                println!("{}", serde_json::json!({"robot": ep.robot, "convoy": lane, "lidar": lidar, "mrc": ep.mrc.to_string(), "ulms": ep.ulms.map(|a| a.to_string())}));
            } else if ep.ulms.is_some() {
                println!("{:<6} lidar {lidar}  mrc {}", ep.robot, ep.mrc);
            } else {
                println!("{:<6} lidar {lidar} (-> {})  mrc {}", ep.robot, ep.pty.display(), ep.mrc);
            }
        }
        let _ = std::io::stdout().flush();
        let started = std::time::Instant::now();
        let contacts = async {
            let mut tick = tokio::time::interval(std::time::Duration::from_millis(100));
            let mut seen = 0;
            loop {
                tick.tick().await;
                seen = convoy_lab::virtual_convoy::log_new_contacts(&world, &ids, seen);
                if args.seconds.is_some_and(|s| world.time_s() >= s) {
                    return;
                }
            }
        };
        tokio::select! {
            () = crate::shutdown_signal() => {}
            () = contacts => {}
        }
        if let Some(dir) = &args.out {
            let written = write_out(&world, args, dir, started.elapsed().as_secs_f64());
            drop(world);
            let _ = std::fs::remove_dir(link_dir());
            written?;
            eprintln!("run written to {} (score it: convoy analyze run {0})", dir.display());
            return Ok(());
        }
        drop(world);
        let _ = std::fs::remove_dir(link_dir());
        Ok(())
    })
}

/// When the leader stopped for good: its last ground-truth sample more than 5 mm from where
/// it ended (none if it never moved).
fn leader_done_s(run: &RobotRun) -> Option<f64> {
    let end = run.ground_truth.last()?.pose.position();
    run.ground_truth
        .iter()
        .rev()
        .find(|s| s.pose.position().dist(end) > 0.005)
        .map(|s| s.t_s)
}

/// The world's run as `convoy sim --out` writes one, the robots driven by whatever programs
/// connected: their ground truth, odometry, contacts and the world; no follower logs.
fn write_out(
    world: &VirtualWorld,
    args: &ServeArgs,
    dir: &std::path::Path,
    wall_s: f64,
) -> anyhow::Result<()> {
    let ((runs, odometry), collisions, contacts, sim_seconds, leader_idle, walls) = world
        .with_engine(|e| {
            (
                e.take_record(),
                e.collisions,
                std::mem::take(&mut e.contacts),
                e.time_s(),
                e.mrc.first().is_some_and(|m| m.is_done()),
                walls_m(&e.world),
            )
        });
    let route_done_s = runs.first().and_then(leader_done_s);
    let run = RunData {
        robots: runs,
        summary: RunSummary {
            // What the programs are scored against: the thesis's desired distance.
            params: convoy_proto::Preset::Thesis.params(),
            body: BodyDims::default(),
            route_done_s,
            completed: route_done_s.is_some() && leader_idle,
            collisions,
            sim_seconds,
            wall_seconds: wall_s,
        },
    };
    let out = SimOutput {
        contacts,
        odometry,
        inputs: Vec::new(),
        leader_guard: Vec::new(),
        leader_held_s: None,
        run,
    };
    let meta = RunMeta {
        order: out.run.robots.iter().map(|r| r.id.clone()).collect(),
        route: "sim serve: the leader's own program".into(),
        preset: "none: programs of their own".into(),
        seed: args.seed,
        summary: out.run.summary.clone(),
        walls_m: walls,
        contacts: contact_rows(&out.run, &out.contacts),
        follower_logs: false,
    };
    let rec = convoy_sim::recording::recording_of(
        format!("sim-serve-seed{}", args.seed),
        String::new(),
        &out,
        Vec::new(),
    );
    write_run_dir(dir, &meta, &out, &rec)
}
