//! A recording written as MCAP through the Foxglove SDK, every message in log-time order.

use std::io::{Seek, Write};

use convoy_proto::wire::{OdometryRecord, Telemetry};
use convoy_proto::{FollowerRecord, Pose2, ScanRecord, Vec2};
use foxglove::{Context, McapCompression, McapWriteOptions};

use crate::RecordError;
use crate::channels::{Channels, METADATA_NAME, metadata};
use crate::model::{
    ParamVersion, RecordedEvent, Recording, RobotRecording, TruePose, Versioned, seconds_to_ns,
};

/// The leader's path is drawn through points this far apart.
const PATH_SPACING_M: f64 = 0.05;
/// The leader has no steps: its telemetry is every this many odometry samples (10 Hz).
const LEADER_TELEMETRY_EVERY: usize = 10;
/// Each robot's `world -> base_link` transform goes with every this many poses (odometry or
/// ground truth, 100 Hz): 10 Hz, the scan rate, between which Foxglove interpolates. The
/// poses themselves are all on `/ROBOT/odometry` and `/ROBOT/ground_truth`.
const TF_EVERY: usize = 10;

/// One message to log, borrowed from the recording.
#[derive(Debug, Clone, Copy)]
enum Item<'a> {
    Scan(usize, &'a Versioned<ScanRecord>),
    Step(usize, &'a Versioned<FollowerRecord>),
    Odometry(usize, usize, &'a OdometryRecord),
    Truth(usize, usize, &'a TruePose),
    Params(&'a ParamVersion),
    Event(&'a RecordedEvent),
}

/// Every message of the recording with its log time, in log-time order.
fn items(rec: &Recording) -> Vec<(u64, Item<'_>)> {
    let mut out = Vec::new();
    for (k, r) in rec.robots.iter().enumerate() {
        out.extend(
            r.scans
                .iter()
                .map(|s| (r.log_time_ns(s.value.time_s), Item::Scan(k, s))),
        );
        out.extend(
            r.steps
                .iter()
                .map(|s| (r.log_time_ns(s.value.time_s), Item::Step(k, s))),
        );
        out.extend(
            r.odometry
                .iter()
                .enumerate()
                .map(|(i, o)| (r.log_time_ns(o.time_s), Item::Odometry(k, i, o))),
        );
        out.extend(
            r.ground_truth
                .iter()
                .enumerate()
                .map(|(i, g)| (r.log_time_ns(g.time_s), Item::Truth(k, i, g))),
        );
    }
    out.extend(
        rec.params
            .iter()
            .map(|p| (seconds_to_ns(p.time_s), Item::Params(p))),
    );
    out.extend(
        rec.events
            .iter()
            .map(|e| (seconds_to_ns(e.time_s), Item::Event(e))),
    );
    out.sort_by_key(|(t, _)| *t);
    out
}

/// The leader's path in the world, thinned to points `PATH_SPACING_M` apart.
fn leader_path(rec: &Recording) -> Vec<Pose2> {
    let mut path: Vec<Pose2> = Vec::new();
    if let Some(leader) = rec.robots.first() {
        let truth = !leader.ground_truth.is_empty();
        let poses: Vec<Pose2> = if truth {
            leader.ground_truth.iter().map(|g| g.pose).collect()
        } else {
            leader
                .odometry
                .iter()
                .map(|o| leader.world_from_odom.compose(o.pose))
                .collect()
        };
        for p in poses {
            if path
                .last()
                .is_none_or(|l| (p.position() - l.position()).norm() >= PATH_SPACING_M)
            {
                path.push(p);
            }
        }
    }
    path
}

/// What the dashboard would have shown of a follower at this step.
fn step_telemetry(log_s: f64, s: &Versioned<FollowerRecord>, speed_mps: f64) -> Telemetry {
    let r = &s.value;
    Telemetry {
        time_s: log_s,
        pose: Pose2::new(r.robot_x_m, r.robot_y_m, r.robot_heading_deg.to_radians()),
        speed_mps,
        speed_cmd_mps: Some(r.velocity_cmd_mps),
        relayed: false,
        distance_m: (r.distance_m >= 0.0).then_some(r.distance_m),
        cluster_size: r.cluster_size,
        state: r.state,
        param_version: s.param_version,
        scan_hz: 0.0,
        target_lidar_m: None,
        ahead_lidar_m: (r.cluster_size > 0).then_some(Vec2::new(r.centroid_x_m, r.centroid_y_m)),
        ..Telemetry::default()
    }
}

fn leader_telemetry(log_s: f64, o: &OdometryRecord) -> Telemetry {
    Telemetry {
        time_s: log_s,
        pose: o.pose,
        speed_mps: o.velocity_mps,
        ..Telemetry::default()
    }
}

/// Logs one item on the channels; `speed_mps` keeps each robot's last measured speed.
fn log_item(
    ch: &Channels,
    robots: &[RobotRecording],
    t: u64,
    item: Item<'_>,
    speed_mps: &mut [f64],
) {
    let log_s = t as f64 / 1e9;
    match item {
        Item::Scan(k, s) => ch.scan(k, t, s),
        Item::Step(k, s) => {
            ch.step(k, t, s);
            ch.telemetry(k, t, &step_telemetry(log_s, s, speed_mps[k]));
        }
        Item::Odometry(k, i, o) => {
            speed_mps[k] = o.velocity_mps;
            let r = &robots[k];
            // In a simulation the transforms follow the ground truth instead.
            ch.odometry_json(k, t, o);
            if r.ground_truth.is_empty() && i.is_multiple_of(TF_EVERY) {
                ch.transforms(k, t, r.world_from_odom.compose(o.pose));
            }
            if k == 0 && i.is_multiple_of(LEADER_TELEMETRY_EVERY) {
                ch.telemetry(k, t, &leader_telemetry(log_s, o));
            }
        }
        Item::Truth(k, i, g) => {
            ch.ground_truth(k, t, g);
            if i.is_multiple_of(TF_EVERY) {
                ch.transforms(k, t, g.pose);
            }
        }
        Item::Params(p) => ch.params(t, p),
        Item::Event(e) => ch.event(t, e),
    }
}

/// zstd chunks of 4 MiB at level 6 (`convoy bench record`, a simulated thesis run: 76.7 MB per
/// robot-hour, against 121.6 with zstd's default level in 1 MiB chunks and 173.5 with LZ4).
/// Foxglove and PyPI's mcap read both codecs.
fn write_options() -> McapWriteOptions {
    McapWriteOptions::new()
        .compression(Some(McapCompression::Zstd))
        .compression_level(6)
        .chunk_size(Some(4 * 1024 * 1024))
}

/// Writes the recording to `w` as MCAP and gives `w` back.
pub fn write<W: Write + Seek + Send + 'static>(rec: &Recording, w: W) -> Result<W, RecordError> {
    let ctx = Context::new();
    let options = write_options();
    let writer = ctx.mcap_writer_with_options(options).create(w)?;
    let ids: Vec<String> = rec.robots.iter().map(|r| r.id.clone()).collect();
    let ch = Channels::new(&ctx, &ids, rec.lidar_x_m)?;
    let info = serde_json::to_value(rec.info()).map_err(|e| RecordError::Format(e.to_string()))?;
    writer.write_metadata(METADATA_NAME, metadata(&info))?;
    let items = items(rec);
    let t0 = items.first().map_or(0, |(t, _)| *t);
    ch.scene(t0, &rec.footprint, &leader_path(rec));
    let mut speed_mps = vec![0.0; rec.robots.len()];
    for (t, item) in items {
        log_item(&ch, &rec.robots, t, item, &mut speed_mps);
    }
    drop(ch);
    Ok(writer.close()?)
}

/// Writes JSON series to `w` as MCAP, one channel per `(topic, messages)` with `T`'s schema,
/// each message at its log time (ns): e.g. recorded and replayed commands to plot together.
pub fn write_series<W, T>(w: W, series: &[(String, Vec<(u64, T)>)]) -> Result<W, RecordError>
where
    W: Write + Seek + Send + 'static,
    T: serde::Serialize + utoipa::ToSchema,
{
    let ctx = Context::new();
    let options = write_options();
    let writer = ctx.mcap_writer_with_options(options).create(w)?;
    let channels = series
        .iter()
        .map(|(topic, _)| crate::channels::json_channel::<T>(&ctx, topic, &[]))
        .collect::<Result<Vec<_>, _>>()?;
    let mut items: Vec<(u64, usize, &T)> = series
        .iter()
        .enumerate()
        .flat_map(|(c, (_, msgs))| msgs.iter().map(move |(t, m)| (*t, c, m)))
        .collect();
    items.sort_by_key(|(t, _, _)| *t);
    for (t, c, m) in items {
        crate::channels::log_json(&channels[c], t, m);
    }
    drop(channels);
    Ok(writer.close()?)
}
