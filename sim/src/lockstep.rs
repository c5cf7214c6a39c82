//! The lockstep runner: the world steps at mrc's 100 Hz and every 100 ms of simulated time
//! each follower's core is called directly with a fresh scan and its odometry.

use std::time::Instant;

use convoy_agent::Follower;
use convoy_analysis::rundir::OdoSample;
use convoy_analysis::{BodyDims, PoseSample, RobotRun, RunData, RunSummary};
use convoy_proto::{FollowerParams, Footprint, Pose2, ScanView};

use crate::dynamics::{Robot, RobotSpec};
use crate::lidar::{LidarSpec, scan};
use crate::rng::Rng;
use crate::smrcl::{Interpreter, ParseError, Sensors, parse_program};
use crate::world::{SMR_LIDAR_SILHOUETTE, World, quads_overlap, segment_hits_quad};

/// mrc's sample period.
pub const DT_S: f64 = 0.01;
/// Samples per LiDAR scan (100 ms).
pub const SAMPLES_PER_SCAN: u64 = 10;

/// Everything that defines a lockstep run.
#[derive(Debug, Clone)]
pub struct SimConfig {
    pub route: String,
    pub followers: usize,
    pub params: FollowerParams,
    pub seed: u64,
    pub world: World,
    pub lidar: LidarSpec,
    /// Mean fraction of wheel travel lost to slip (each wheel of each robot drawn around it).
    pub wheel_slip: f64,
    /// Give up after this much simulated time.
    pub max_sim_s: f64,
    /// The run is over once every robot has been still this long after the route ended.
    pub settle_s: f64,
}

impl SimConfig {
    pub fn new(route: String, followers: usize, params: FollowerParams, world: World) -> Self {
        Self {
            route,
            followers,
            params,
            seed: 1,
            world,
            lidar: LidarSpec::default(),
            wheel_slip: 0.0,
            max_sim_s: 600.0,
            settle_s: 2.0,
        }
    }
}

/// What a lockstep run produced.
#[derive(Debug, Clone)]
pub struct SimOutput {
    pub run: RunData,
    /// Per robot, mrc-style odometry samples at 100 Hz.
    pub odometry: Vec<Vec<OdoSample>>,
}

/// Progress of a run, for long runs' progress lines.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    pub sim_s: f64,
    pub statement: usize,
    pub statements: usize,
}

/// Runs the convoy; `progress` is called about once per simulated second.
pub fn run(cfg: &SimConfig, mut progress: impl FnMut(Progress)) -> Result<SimOutput, ParseError> {
    let started = Instant::now();
    let program = parse_program(&cfg.route)?;
    let ids = crate::scenario::robot_ids(cfg.followers);
    let starts = crate::scenario::start_line(cfg.followers);
    let body = Footprint::SMR;

    let mut robots: Vec<Robot> = starts
        .iter()
        .enumerate()
        .map(|(i, start)| {
            let mut rng = Rng::derive(cfg.seed, 1000 + i as u64);
            let slip =
                |rng: &mut Rng| (cfg.wheel_slip * (1.0 + 0.2 * rng.normal())).clamp(0.0, 0.5);
            let spec = RobotSpec {
                slip_left: slip(&mut rng),
                slip_right: slip(&mut rng),
                ..RobotSpec::default()
            };
            Robot::new(spec, *start, DT_S)
        })
        .collect();
    let mut leader = Interpreter::new(program, robots[0].spec.odometry_wheel_base_m);
    let mut followers: Vec<Follower> = (0..cfg.followers).map(|_| Follower::new()).collect();
    let mut lidar_rngs: Vec<Rng> = (0..=cfg.followers)
        .map(|i| Rng::derive(cfg.seed, i as u64))
        .collect();

    let mut runs: Vec<RobotRun> = ids
        .iter()
        .map(|id| RobotRun {
            id: id.clone(),
            ..RobotRun::default()
        })
        .collect();
    let mut odometry: Vec<Vec<OdoSample>> = vec![Vec::new(); robots.len()];
    let mut ranges_mm: Vec<u32> = Vec::with_capacity(cfg.lidar.geometry.count);
    let mut poses: Vec<Pose2> = Vec::with_capacity(robots.len());
    let mut touching = vec![false; robots.len() * (robots.len() + 1)];
    let mut collisions = 0u32;
    let mut route_done_s = None;
    let mut still_since: Option<f64> = None;
    let mut completed = false;

    let max_ticks = (cfg.max_sim_s / DT_S).ceil() as u64;
    let mut tick = 0u64;
    while tick <= max_ticks {
        let t = tick as f64 * DT_S;
        for (r, log) in robots.iter().zip(runs.iter_mut()) {
            log.ground_truth.push(PoseSample {
                t_s: t,
                pose: r.world_from_robot,
            });
        }
        for (r, odo) in robots.iter().zip(odometry.iter_mut()) {
            odo.push(OdoSample {
                t_s: t,
                odom: r.odom,
                velocity_mps: r.odo_velocity_mps,
            });
        }

        // Leader: the route, sample by sample.
        let s = Sensors {
            odom: robots[0].odom,
            velocity_mps: robots[0].odo_velocity_mps,
            time_s: t,
        };
        let (l, r) = leader.step(DT_S, s);
        robots[0].set_command(l, r);
        if leader.is_done() && route_done_s.is_none() {
            route_done_s = Some(t);
        }

        // Followers: one control step per scan.
        if tick.is_multiple_of(SAMPLES_PER_SCAN) {
            poses.clear();
            poses.extend(robots.iter().map(|r| r.world_from_robot));
            for k in 0..cfg.followers {
                let me = k + 1;
                scan(
                    &cfg.lidar,
                    &cfg.world,
                    &poses,
                    &SMR_LIDAR_SILHOUETTE,
                    me,
                    &mut lidar_rngs[me],
                    &mut ranges_mm,
                );
                let view = ScanView {
                    geometry: &cfg.lidar.geometry,
                    ranges_mm: &ranges_mm,
                };
                let (cmd, rec) = followers[k].step(t, &view, robots[me].odom, &cfg.params);
                robots[me].set_command(cmd.left_mps, cmd.right_mps);
                runs[me].records.push(rec);
            }
            collisions += count_new_contacts(&cfg.world, &robots, &body, &mut touching);
            if tick.is_multiple_of(100) {
                progress(Progress {
                    sim_s: t,
                    statement: leader.current_statement(),
                    statements: leader.len(),
                });
            }
        }

        for r in &mut robots {
            r.step();
        }

        if route_done_s.is_some() {
            let moving = robots.iter().any(|r| r.ground_speed_mps().abs() > 0.005);
            match (moving, still_since) {
                (true, _) => still_since = None,
                (false, None) => still_since = Some(t),
                (false, Some(since)) if t - since >= cfg.settle_s => {
                    completed = true;
                    break;
                }
                _ => {}
            }
        }
        tick += 1;
    }
    let sim_seconds = tick.min(max_ticks) as f64 * DT_S;
    let lidar_x_m = cfg.lidar.mount_x_m;
    let run = RunData {
        robots: runs,
        summary: RunSummary {
            params: cfg.params.clone(),
            body: BodyDims {
                footprint: body,
                lidar_x_m,
            },
            route_done_s,
            completed,
            collisions,
            sim_seconds,
            wall_seconds: started.elapsed().as_secs_f64(),
        },
    };
    Ok(SimOutput { run, odometry })
}

/// Counts contacts that began since the last check (robot-robot and robot-wall).
fn count_new_contacts(
    world: &World,
    robots: &[Robot],
    body: &Footprint,
    touching: &mut [bool],
) -> u32 {
    let n = robots.len();
    let corners: Vec<_> = robots
        .iter()
        .map(|r| body.corners(r.world_from_robot))
        .collect();
    let reach = 2.0 * body.bounding_radius();
    let mut new = 0;
    for i in 0..n {
        for j in (i + 1)..n {
            let close = robots[i]
                .world_from_robot
                .position()
                .dist(robots[j].world_from_robot.position())
                < reach;
            let now = close && quads_overlap(&corners[i], &corners[j]);
            let slot = &mut touching[i * n + j];
            new += u32::from(now && !*slot);
            *slot = now;
        }
        let now = world
            .walls
            .iter()
            .any(|w| segment_hits_quad(w, &corners[i]));
        let slot = &mut touching[n * n + i];
        new += u32::from(now && !*slot);
        *slot = now;
    }
    new
}
