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

use crate::sim_cmd::{LidarViaArg, check_time_scale, link_dir};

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
                record: false,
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
            let lidar = convoy_wiring::virtual_convoy::lidar_source(ep).to_string();
            if args.json {
                println!("{}", serde_json::json!({"robot": ep.robot, "convoy": lane, "lidar": lidar, "mrc": ep.mrc.to_string(), "ulms": ep.ulms.map(|a| a.to_string())}));
            } else if ep.ulms.is_some() {
                println!("{:<6} lidar {lidar}  mrc {}", ep.robot, ep.mrc);
            } else {
                println!("{:<6} lidar {lidar} (-> {})  mrc {}", ep.robot, ep.pty.display(), ep.mrc);
            }
        }
        let _ = std::io::stdout().flush();
        let contacts = async {
            let mut tick = tokio::time::interval(std::time::Duration::from_millis(100));
            let mut seen = 0;
            loop {
                tick.tick().await;
                seen = convoy_wiring::virtual_convoy::log_new_contacts(&world, &ids, seen);
            }
        };
        tokio::select! {
            () = crate::shutdown_signal() => {}
            () = contacts => {}
        }
        drop(world);
        let _ = std::fs::remove_dir(link_dir());
        Ok(())
    })
}

