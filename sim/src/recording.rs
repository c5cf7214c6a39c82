//! A lockstep run as a recording: each follower's inputs and records, every robot's odometry
//! and ground truth, on simulated time; each follower's parameters as version 1.

use convoy_proto::wire::{EventKind, OdometryRecord, Role};
use convoy_record::{ParamVersion, RecordedEvent, Recording, RobotRecording, TruePose, Versioned};

use crate::lockstep::{SimConfig, SimOutput};

fn numbered<T: Clone>(items: &[T]) -> Vec<Versioned<T>> {
    items
        .iter()
        .enumerate()
        .map(|(i, v)| Versioned {
            seq: i as u64,
            param_version: 1,
            value: v.clone(),
        })
        .collect()
}

/// The recording of `out`, the run `cfg` described (run `cfg` with `record_inputs` for the
/// followers' raw scans).
pub fn recording(cfg: &SimConfig, out: &SimOutput) -> Recording {
    let params = cfg
        .follower_params()
        .into_iter()
        .zip(cfg.ids.iter().skip(1))
        .map(|(params, id)| ParamVersion {
            version: 1,
            robot: Some(id.clone()),
            time_s: 0.0,
            params,
        })
        .collect();
    recording_of(
        format!("sim-seed{}", cfg.seed),
        cfg.route.clone(),
        out,
        params,
    )
}

/// The recording of `out`, named `name`, its leader's route `route` (empty when a program of
/// its own drove it), its followers' parameters `params` (none when they were not convoy's).
pub fn recording_of(
    name: String,
    route: String,
    out: &SimOutput,
    params: Vec<ParamVersion>,
) -> Recording {
    let mut rec = Recording::new(name, route);
    rec.footprint = out.run.summary.body.footprint;
    rec.lidar_x_m = out.run.summary.body.lidar_x_m;
    for (k, robot) in out.run.robots.iter().enumerate() {
        rec.robots.push(RobotRecording {
            id: robot.id.clone(),
            role: Some(if k == 0 { Role::Leader } else { Role::Follower }),
            to_log_clock_s: 0.0,
            world_from_odom: robot
                .ground_truth
                .first()
                .map(|g| g.pose)
                .unwrap_or_default(),
            scans: out.inputs.get(k).map(|s| numbered(s)).unwrap_or_default(),
            steps: numbered(&robot.records),
            odometry: out
                .odometry
                .get(k)
                .map(|o| {
                    o.iter()
                        .map(|s| OdometryRecord {
                            time_s: s.t_s,
                            pose: s.odom,
                            velocity_mps: s.velocity_mps,
                        })
                        .collect()
                })
                .unwrap_or_default(),
            ground_truth: robot
                .ground_truth
                .iter()
                .map(|g| TruePose {
                    time_s: g.t_s,
                    pose: g.pose,
                })
                .collect(),
            // A lockstep leader plays its route: nobody drives it by hand.
            teleop: Vec::new(),
        });
    }
    rec.params = params;
    rec.events = guard_events(out);
    rec
}

/// Every intervention of a guard (the followers' from their records, the leader's from the
/// run) as a `guard` event of that robot, in time order.
fn guard_events(out: &SimOutput) -> Vec<RecordedEvent> {
    let mut events: Vec<RecordedEvent> = out
        .run
        .robots
        .iter()
        .flat_map(|r| {
            r.records
                .iter()
                .filter_map(|rec| rec.guard.filter(|g| g.began))
                .map(|g| (r.id.clone(), g))
        })
        .chain(
            out.leader_guard
                .iter()
                .filter(|g| g.began)
                .filter_map(|g| Some((out.run.robots.first()?.id.clone(), *g))),
        )
        .map(|(robot, g)| RecordedEvent {
            time_s: g.time_s,
            robot: Some(robot),
            kind: EventKind::Guard,
            detail: g.describe(),
        })
        .collect();
    events.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
    events
}
