//! `convoy sim`: lockstep simulation with a JSON report and optional run logs.

pub(crate) mod serve;
pub(crate) mod shared;

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::Args;
use convoy_analysis::report;
use convoy_analysis::rundir::RunMeta;
use convoy_lab::virtual_convoy::{DevicesRun, Kill, KillReport};
use convoy_proto::profile::LabProfile;
use convoy_sim::lockstep::{self, SimConfig};
use convoy_sim::profile::Robots;
use convoy_sim::scenario;

use self::shared::{LidarViaArg, check_time_scale, contact_rows, link_dir, walls_m, write_run_dir};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum Transport {
    /// The follower core called directly every 100 ms of simulated time.
    Lockstep,
    /// Virtual URG-04LX on PTYs and virtual mrc on TCP, one real agent per robot.
    Devices,
}

#[derive(Debug, clap::Subcommand)]
pub(crate) enum SimSub {
    /// Run the simulated world behind virtual devices and print their endpoints.
    Serve(serve::ServeArgs),
}

#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub(crate) struct SimArgs {
    #[command(subcommand)]
    pub(crate) serve: Option<SimSub>,
    /// How the followers reach the world.
    #[arg(long, value_enum, default_value = "lockstep")]
    transport: Transport,
    /// With `--transport devices`: simulated seconds per wall-clock second.
    #[arg(long, default_value_t = 1.0)]
    time_scale: f64,
    /// With `--transport devices`: the followers read the URG on its pseudo-terminal (`pty`)
    /// or a virtual ulmsserver (`ulms`, 512 beams of 0.36 deg).
    #[arg(long, value_enum, default_value = "pty")]
    lidar_via: LidarViaArg,
    /// `thesis`, `straight`, `loop:LENGTH_M` (one lap of a closed loop in a hall, e.g.
    /// `loop:40`; `loop:auto` fits the line), or an SMR-CL file for the leader.
    #[arg(long, default_value = "thesis")]
    route: String,
    /// The walls around the route: `thesis` (doorway, corridor, walls near the legs) or `hall`
    /// (one far wall); by default the thesis world, and the hall for the straight route.
    #[arg(long, value_enum)]
    world: Option<WorldKind>,
    /// Followers behind the leader.
    #[arg(long, default_value_t = 3)]
    followers: usize,
    /// Parameter preset: thesis, thesis-text, thesis-unscaled, v2.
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
    /// Mean fraction of wheel travel lost to slip (ideal robots; a profile has its own).
    #[arg(long, default_value_t = 0.0)]
    wheel_slip: f64,
    /// Robot profiles: `thesis-lab` (the thesis's four robots, docs/lab-profile.md) or a
    /// profile JSON file; by default identical ideal robots.
    #[arg(long, value_name = "FILE.json|thesis-lab")]
    robots: Option<String>,
    /// Draw each robot's numbers around its profile, differently per seed (with --robots).
    #[arg(long)]
    robot_spread: bool,
    /// The convoy order, leader first, as robot names: `smr8,smr11,smr6,smr15`.
    #[arg(long, value_delimiter = ',')]
    order: Vec<String>,
    /// Keep the preset's v2 preview instead of taking it from each robot's profile.
    #[arg(long)]
    untuned: bool,
    /// Hold an obstacle between follower K and the robot ahead: `K@START_S[+DURATION_S]`,
    /// e.g. `2@30+1` hides follower 2's predecessor from 30 s for 1 s (lockstep only).
    #[arg(long)]
    occlude: Option<String>,
    /// LiDAR alone: do not relay each robot's speed to the follower behind it (lockstep; over
    /// devices the relay is the server's, and `sim` runs without one).
    #[arg(long)]
    no_relay: bool,
    /// With `--transport devices`: run ROBOT's agent as its own `convoy agent` process and
    /// SIGKILL it at T simulated seconds (`smr8@20`); the report's `killed` says how soon mrc
    /// stopped that robot. May be given more than once.
    #[arg(long, value_name = "ROBOT@T")]
    kill_agent: Vec<String>,
    /// Turn the collision guard off (every follower's and the leader's), for exact
    /// reproduction of the thesis program; the same as `"guard": null` in `--params`.
    #[arg(long)]
    no_guard: bool,
    /// Write per-robot logs and run.json here.
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    window: crate::cmd::analyze::ScoreWindow,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// The walls a simulated route runs between.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum WorldKind {
    Thesis,
    Hall,
}

fn run_lockstep(
    cfg: &SimConfig,
    args: &SimArgs,
) -> anyhow::Result<convoy_sim::lockstep::SimOutput> {
    let show_progress = !args.json;
    let tty = std::io::stderr().is_terminal();
    let mut last = Instant::now();
    lockstep::run(cfg, |p| {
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
    .with_context(|| format!("route {}", args.route))
}

/// The preset with the `--params` file applied over it.
pub(crate) use convoy_wiring::params_file::load_params;

pub(crate) fn run(args: &SimArgs) -> anyhow::Result<()> {
    if let Some(SimSub::Serve(s)) = &args.serve {
        return serve::serve(s);
    }
    let window = args.window.window()?;
    let mut cfg = sim_config(args)?;
    // A run directory gets run.mcap, with what every follower saw.
    cfg.record_inputs = args.out.is_some();
    let mut killed = Vec::new();
    let (out, agents) = match args.transport {
        Transport::Lockstep => (run_lockstep(&cfg, args)?, Vec::new()),
        Transport::Devices => {
            let (out, agents, k) = run_devices(&cfg, args)?;
            killed = k;
            (out, agents)
        }
    };

    let mut report = report::compute_in(&out.run, window)?;
    crate::cmd::analyze::warn_unscored(&report);
    for (f, a) in report.followers.iter_mut().zip(agents.iter().skip(1)) {
        f.latency_ms = a.latency_ms;
        f.dropped_frames = Some(a.dropped_frames);
    }
    let contacts = contact_rows(&out.run, &out.contacts);
    if let Some(dir) = &args.out {
        let meta = RunMeta {
            order: out.run.robots.iter().map(|r| r.id.clone()).collect(),
            route: args.route.clone(),
            preset: args.preset.clone(),
            seed: args.seed,
            summary: out.run.summary.clone(),
            walls_m: walls_m(&cfg.world),
            contacts: contacts.clone(),
            follower_logs: true,
        };
        write_run_dir(
            dir,
            &meta,
            &out,
            &convoy_sim::recording::recording(&cfg, &out),
        )?;
    }
    // Contacts go to stderr, so --json stays one object on stdout.
    for c in &contacts {
        eprintln!("{c}");
    }
    let name = |i: usize| out.run.robots.get(i).map_or("?", |r| r.id.as_str());
    for n in out.leader_guard.iter().filter(|n| n.began) {
        eprintln!(
            "guard at {:.1} s: {} held from {:.2} to {:.2} m/s, a return at ({:.2}, {:.2}) m",
            n.time_s,
            name(0),
            n.speed_before_mps,
            n.speed_after_mps,
            n.nearest_x_m,
            n.nearest_y_m
        );
    }
    if let Some(o) = report.standstill_overlaps.first() {
        eprintln!(
            "warning: {} followers do not fit this route: standing in line behind the leader, {} \
             and {} would overlap at ({:.2}, {:.2}) (overlapping pairs: {}); the route crosses \
             itself closer behind its end than the line is long",
            args.followers,
            name(o.ahead),
            name(o.behind),
            o.x_m,
            o.y_m,
            report.standstill_overlaps.len()
        );
    }
    if let Some(t) = out.leader_held_s {
        eprintln!(
            "the run ended at {t:.1} s: {}'s guard held it standing for {} s before something in its way",
            name(0),
            convoy_sim::lockstep::LEADER_HELD_S
        );
    }
    print_kills(&killed);
    if args.json {
        let mut json = serde_json::to_value(&report)?;
        if let Some(o) = json.as_object_mut() {
            let leader = out.leader_guard.iter().filter(|n| n.began).count();
            o.insert("leader_guard_interventions".into(), leader.into());
            o.insert("leader_held_by_guard_s".into(), out.leader_held_s.into());
        }
        if args.transport == Transport::Devices
            && let Some(o) = json.as_object_mut()
        {
            o.insert("killed".into(), serde_json::to_value(&killed)?);
        }
        println!("{json}");
    } else {
        print!("{}", report.table());
        if let Some(dir) = &args.out {
            println!("logs written to {}", dir.display());
        }
    }
    Ok(())
}

/// The robots `--robots`, `--robot-spread` and `--wheel-slip` describe.
fn robots(args: &SimArgs) -> anyhow::Result<Robots> {
    let Some(name) = &args.robots else {
        if args.robot_spread {
            bail!("--robot-spread needs --robots (a profile to spread around)");
        }
        return Ok(Robots::Ideal {
            wheel_slip: args.wheel_slip,
        });
    };
    if args.wheel_slip != 0.0 {
        bail!(
            "--wheel-slip is for the ideal robots; with --robots each profile has its encoder_slip"
        );
    }
    Ok(Robots::Lab {
        lab: Box::new(load_lab(name)?),
        spread: args.robot_spread,
    })
}

/// `thesis-lab` or a profile file.
pub(crate) fn load_lab(name: &str) -> anyhow::Result<LabProfile> {
    if name == "thesis-lab" {
        return Ok(LabProfile::thesis_lab());
    }
    let text = std::fs::read_to_string(name)
        .with_context(|| format!("--robots {name}: not `thesis-lab` or a readable profile file"))?;
    LabProfile::from_json(&text).with_context(|| format!("--robots {name}"))
}

/// `--order`: every name once, `followers + 1` of them.
fn order(args: &SimArgs) -> anyhow::Result<Vec<String>> {
    if args.order.is_empty() {
        return Ok(scenario::robot_ids(args.followers));
    }
    let names: Vec<String> = args.order.iter().map(|s| s.trim().to_string()).collect();
    if names.len() != args.followers + 1 {
        bail!(
            "--order names {} robots; {} followers and the leader are {}",
            names.len(),
            args.followers,
            args.followers + 1
        );
    }
    let mut seen = std::collections::BTreeSet::new();
    for n in &names {
        if n.is_empty() || !seen.insert(n.as_str()) {
            bail!("--order: {n:?} is empty or named twice");
        }
    }
    Ok(names)
}

/// The simulation the flags describe, checked.
fn sim_config(args: &SimArgs) -> anyhow::Result<SimConfig> {
    check_time_scale(args.time_scale)?;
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
    let mut params = load_params(&args.preset, args.params.as_ref())?;
    if args.no_guard {
        params.guard = None;
    }
    let world_kind = args.world.map(|w| match w {
        WorldKind::Thesis => scenario::WorldKind::Thesis,
        WorldKind::Hall => scenario::WorldKind::Hall,
    });
    let scenario::Scene { route, world, .. } =
        scenario::scene(&args.route, args.followers, args.leader_speed, world_kind)
            .map_err(|e| anyhow::anyhow!("--route {e}"))?;
    let margin_m = params.guard.map_or(0.0, |g| g.margin_m);
    let start = scenario::start_line(args.followers)[0];
    scenario::check_route_fits(&route, start, &world, margin_m)
        .map_err(|e| anyhow::anyhow!("--route {}: {e}", args.route))?;
    let mut cfg = SimConfig::new(route, args.followers, params, world);
    cfg.seed = args.seed;
    cfg.robots = robots(args)?;
    cfg.ids = order(args)?;
    cfg.tune_to_profile = !args.untuned;
    cfg.relay = !args.no_relay;
    if let Some(spec) = &args.occlude {
        if args.transport != Transport::Lockstep {
            bail!("--occlude works with --transport lockstep only");
        }
        cfg.occlusion = Some(parse_occlusion(spec, args.followers)?);
    }

    if args.lidar_via != LidarViaArg::Pty && args.transport != Transport::Devices {
        bail!("--lidar-via works with --transport devices only (lockstep has no devices)");
    }
    if !args.kill_agent.is_empty() && args.transport != Transport::Devices {
        bail!("--kill-agent works with --transport devices only");
    }
    Ok(cfg)
}

type DevicesResult = (
    convoy_sim::lockstep::SimOutput,
    Vec<convoy_agent::runtime::AgentReport>,
    Vec<KillReport>,
);

/// The convoy behind virtual devices, one real agent per robot.
fn run_devices(cfg: &SimConfig, args: &SimArgs) -> anyhow::Result<DevicesResult> {
    let rt = crate::runtime()?;
    let opts = DevicesRun {
        time_scale: args.time_scale,
        link_dir: link_dir(),
        log_dir: None,
        kills: args
            .kill_agent
            .iter()
            .map(|k| parse_kill(k))
            .collect::<anyhow::Result<_>>()?,
        agent_exe: std::env::current_exe().context("finding the convoy binary")?,
        lidar_via: args.lidar_via.into(),
    };
    let d = rt
        .block_on(convoy_lab::virtual_convoy::run(cfg, &opts))
        .context("devices run");
    let _ = std::fs::remove_dir_all(link_dir());
    let d = d?;
    Ok((d.sim, d.agents, d.killed))
}

/// One line on stderr per killed agent.
fn print_kills(killed: &[KillReport]) {
    for k in killed {
        match (k.at_s, k.stopped_after_s) {
            (Some(at), Some(after)) => eprintln!(
                "{}'s agent killed at {at:.2} s: wheels commanded to zero after {:.2} s, below 0.01 m/s after {after:.2} s",
                k.robot,
                k.zero_commanded_after_s.unwrap_or(f64::NAN)
            ),
            (Some(at), None) => eprintln!(
                "{}'s agent killed at {at:.2} s: the robot did NOT stop before the run ended",
                k.robot
            ),
            (None, _) => eprintln!("{}'s agent was not killed: the run ended first", k.robot),
        }
    }
}

/// `ROBOT@T`: the robot's id and the simulated second of the kill.
fn parse_kill(spec: &str) -> anyhow::Result<Kill> {
    let bad = || anyhow::anyhow!("--kill-agent {spec}: expected ROBOT@SECONDS, e.g. smr8@20");
    let (robot, at) = spec.split_once('@').ok_or_else(bad)?;
    let at_s: f64 = at.trim().parse().map_err(|_| bad())?;
    if robot.trim().is_empty() || !at_s.is_finite() || at_s < 0.0 {
        return Err(bad());
    }
    Ok(Kill {
        robot: robot.trim().to_string(),
        at_s,
    })
}

/// `K@START_S[+DURATION_S]` (duration 1 s when left out).
fn parse_occlusion(
    spec: &str,
    followers: usize,
) -> anyhow::Result<convoy_sim::lockstep::Occlusion> {
    let bad =
        || anyhow::anyhow!("--occlude {spec}: expected FOLLOWER@START_S[+DURATION_S], e.g. 1@30+1");
    let (k, rest) = spec.split_once('@').ok_or_else(bad)?;
    let (start, duration) = rest.split_once('+').unwrap_or((rest, "1"));
    let follower: usize = k.trim().parse().map_err(|_| bad())?;
    let start_s: f64 = start.trim().parse().map_err(|_| bad())?;
    let duration_s: f64 = duration.trim().parse().map_err(|_| bad())?;
    if follower == 0 || follower > followers {
        bail!("--occlude {spec}: follower {follower} is not one of 1..={followers}");
    }
    if !(start_s.is_finite()
        && start_s >= 0.0
        && duration_s.is_finite()
        && duration_s > 0.0
        && duration_s <= 60.0)
    {
        bail!("--occlude {spec}: start must be >= 0 s and duration in (0, 60] s");
    }
    Ok(convoy_sim::lockstep::Occlusion {
        follower,
        start_s,
        duration_s,
    })
}
