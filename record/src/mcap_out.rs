//! A run written as MCAP through the Foxglove SDK, message by message ([`RunWriter`], to a
//! file or a stream that cannot seek) or from a whole recording in log-time order.

use std::io::{Seek, Write};

use convoy_proto::wire::{OdometryRecord, Telemetry, TeleopRecord};
use convoy_proto::{FollowerRecord, Footprint, Pose2, ScanRecord, Vec2};
use foxglove::{Context, McapCompression, McapWriteOptions, McapWriterHandle};
pub use mcap::write::NoSeek;

use crate::RecordError;
use crate::channels::{Channels, METADATA_NAME, metadata};
use crate::model::{
    ParamVersion, RecordedEvent, Recording, RunInfo, TruePose, Versioned, seconds_to_ns,
};

/// The leader's path is drawn through points this far apart.
const PATH_SPACING_M: f64 = 0.05;
/// The leader has no steps: its telemetry is every this many odometry samples (10 Hz).
const LEADER_TELEMETRY_EVERY: usize = 10;
/// Each robot's `world -> base_link` transform goes with every this many poses (odometry or
/// ground truth, 100 Hz): 10 Hz, the scan rate, between which Foxglove interpolates. The
/// poses themselves are all on `/ROBOT/odometry` and `/ROBOT/ground_truth`.
const TF_EVERY: usize = 10;

/// One message of a run to log, borrowed, with the index of its robot in convoy order.
#[derive(Debug, Clone, Copy)]
pub enum Item<'a> {
    Scan(usize, &'a Versioned<ScanRecord>),
    Step(usize, &'a Versioned<FollowerRecord>),
    Odometry(usize, &'a OdometryRecord),
    Truth(usize, &'a TruePose),
    Params(&'a ParamVersion),
    Event(&'a RecordedEvent),
    Teleop(usize, &'a Versioned<TeleopRecord>),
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
                .map(|o| (r.log_time_ns(o.time_s), Item::Odometry(k, o))),
        );
        out.extend(
            r.ground_truth
                .iter()
                .map(|g| (r.log_time_ns(g.time_s), Item::Truth(k, g))),
        );
        out.extend(
            r.teleop
                .iter()
                .map(|c| (r.teleop_log_time_ns(&c.value), Item::Teleop(k, c))),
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

/// The leader's path in the world, thinned to points `PATH_SPACING_M` apart as its poses come.
#[derive(Debug, Clone, Default)]
struct PathThinner {
    points: Vec<Pose2>,
}

impl PathThinner {
    /// Takes the pose if it is `PATH_SPACING_M` from the last one kept.
    fn push(&mut self, p: Pose2) {
        if self
            .points
            .last()
            .is_none_or(|l| (p.position() - l.position()).norm() >= PATH_SPACING_M)
        {
            self.points.push(p);
        }
    }

    fn points(&self) -> &[Pose2] {
        &self.points
    }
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

/// Odometry samples and true poses go fifty to a message, in columns: half a second at 100 Hz
/// (`convoy bench record`: run.mcap 55.5 MB per robot-hour, against 61.3 with ten to a message
/// as a list of samples).
pub const SAMPLES_PER_MESSAGE: usize = 50;

/// Samples gathered for one message, and the last one's log time.
#[derive(Debug, Clone)]
struct Batch<T> {
    samples: Vec<T>,
    last_ns: u64,
}

impl<T> Default for Batch<T> {
    fn default() -> Self {
        Self {
            samples: Vec::with_capacity(SAMPLES_PER_MESSAGE),
            last_ns: 0,
        }
    }
}

impl<T> Batch<T> {
    /// Adds a sample; the batch's samples and time once it is full.
    fn push(&mut self, t: u64, sample: T) -> Option<(u64, &[T])> {
        if self.samples.len() >= SAMPLES_PER_MESSAGE {
            self.samples.clear();
        }
        self.samples.push(sample);
        self.last_ns = t;
        (self.samples.len() >= SAMPLES_PER_MESSAGE).then_some((t, &self.samples))
    }

    /// What is left of a batch not full yet.
    fn rest(&self) -> Option<(u64, &[T])> {
        (!self.samples.is_empty() && self.samples.len() < SAMPLES_PER_MESSAGE)
            .then_some((self.last_ns, &self.samples))
    }
}

/// What the writer keeps of one robot between its messages.
#[derive(Debug, Clone)]
struct RobotState {
    world_from_odom: Pose2,
    /// The transforms follow the ground truth (a simulation), else the odometry.
    has_truth: bool,
    /// The last measured speed, for the telemetry of its next step.
    speed_mps: f64,
    odometry_n: usize,
    truth_n: usize,
    odometry: Batch<OdometryRecord>,
    truth: Batch<TruePose>,
}

/// A run's MCAP written message by message, as its records come (from a recording, or page by
/// page from a store): every channel of [`Channels`], the metadata record, and the scene
/// (footprints and the leader's path, from the leader's poses as they pass) when it finishes,
/// stamped at the first message's time.
pub struct RunWriter<W: Write + Seek + Send + 'static> {
    writer: McapWriterHandle<W>,
    ch: Channels,
    robots: Vec<RobotState>,
    footprint: Footprint,
    leader_path: PathThinner,
    first_ns: Option<u64>,
}

impl<W: Write + Seek + Send + 'static> std::fmt::Debug for RunWriter<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RunWriter")
            .field("robots", &self.robots.len())
            .field("first_ns", &self.first_ns)
            .finish_non_exhaustive()
    }
}

impl<W: Write + Seek + Send + 'static> RunWriter<W> {
    /// A writer of the run `info` describes to `w`, which can seek; `has_truth[k]` says robot
    /// `k` has ground truth to place it by.
    pub fn new(w: W, info: &RunInfo, has_truth: &[bool]) -> Result<Self, RecordError> {
        Self::with_options(w, write_options(), info, has_truth)
    }

    fn with_options(
        w: W,
        options: McapWriteOptions,
        info: &RunInfo,
        has_truth: &[bool],
    ) -> Result<Self, RecordError> {
        let ctx = Context::new();
        let writer = ctx.mcap_writer_with_options(options).create(w)?;
        let ids: Vec<String> = info.robots.iter().map(|r| r.id.clone()).collect();
        let ch = Channels::new(&ctx, &ids, info.lidar_x_m, true)?;
        let meta = serde_json::to_value(info).map_err(|e| RecordError::Format(e.to_string()))?;
        writer.write_metadata(METADATA_NAME, metadata(&meta))?;
        let robots = info
            .robots
            .iter()
            .enumerate()
            .map(|(k, r)| RobotState {
                world_from_odom: r.world_from_odom,
                has_truth: has_truth.get(k).copied().unwrap_or(false),
                speed_mps: 0.0,
                odometry_n: 0,
                truth_n: 0,
                odometry: Batch::default(),
                truth: Batch::default(),
            })
            .collect();
        Ok(Self {
            writer,
            ch,
            robots,
            footprint: info.footprint,
            leader_path: PathThinner::default(),
            first_ns: None,
        })
    }

    /// Logs one message at log time `t` (ns); an item of a robot the run does not have is left
    /// out.
    pub fn log(&mut self, t: u64, item: Item<'_>) {
        self.first_ns.get_or_insert(t);
        let log_s = t as f64 / 1e9;
        let ch = &self.ch;
        match item {
            Item::Scan(k, s) => ch.scan(k, t, s),
            Item::Step(k, s) => {
                let Some(r) = self.robots.get(k) else { return };
                ch.step(k, t, s);
                ch.telemetry(k, t, &step_telemetry(log_s, s, r.speed_mps));
            }
            Item::Odometry(k, o) => {
                let Some(r) = self.robots.get_mut(k) else {
                    return;
                };
                r.speed_mps = o.velocity_mps;
                let i = r.odometry_n;
                r.odometry_n += 1;
                if let Some((at, samples)) = r.odometry.push(t, *o) {
                    ch.odometry(k, at, samples);
                }
                // In a simulation the transforms and the path follow the ground truth instead.
                if !r.has_truth {
                    let world = r.world_from_odom.compose(o.pose);
                    if i.is_multiple_of(TF_EVERY) {
                        ch.transforms(k, t, world);
                    }
                    if k == 0 {
                        self.leader_path.push(world);
                    }
                }
                if k == 0 && i.is_multiple_of(LEADER_TELEMETRY_EVERY) {
                    ch.telemetry(k, t, &leader_telemetry(log_s, o));
                }
            }
            Item::Truth(k, g) => {
                let Some(r) = self.robots.get_mut(k) else {
                    return;
                };
                let i = r.truth_n;
                r.truth_n += 1;
                if let Some((at, samples)) = r.truth.push(t, *g) {
                    ch.ground_truth(k, at, samples);
                }
                if i.is_multiple_of(TF_EVERY) {
                    ch.transforms(k, t, g.pose);
                }
                if k == 0 {
                    self.leader_path.push(g.pose);
                }
            }
            Item::Params(p) => ch.params(t, p),
            Item::Event(e) => ch.event(t, e),
            Item::Teleop(k, c) => ch.teleop(k, t, c),
        }
    }

    /// Logs the batches not full yet and the scene, writes the summary and gives `w` back.
    pub fn finish(self) -> Result<W, RecordError> {
        for (k, r) in self.robots.iter().enumerate() {
            if let Some((at, samples)) = r.odometry.rest() {
                self.ch.odometry(k, at, samples);
            }
            if let Some((at, samples)) = r.truth.rest() {
                self.ch.ground_truth(k, at, samples);
            }
        }
        let t0 = self.first_ns.unwrap_or(0);
        self.ch
            .scene(t0, &self.footprint, self.leader_path.points());
        drop(self.ch);
        Ok(self.writer.close()?)
    }
}

impl<W: Write + Send + 'static> RunWriter<NoSeek<W>> {
    /// A writer to a stream that cannot seek (a download as it is sent): each chunk is built
    /// in memory, then written once.
    pub fn streaming(w: W, info: &RunInfo, has_truth: &[bool]) -> Result<Self, RecordError> {
        Self::with_options(
            NoSeek::new(w),
            write_options().disable_seeking(true),
            info,
            has_truth,
        )
    }
}

/// zstd chunks of 4 MiB at level 9 (`convoy bench record`, a simulated thesis run with odometry
/// and ground truth ten samples to a message as lists: 61.3 MB per robot-hour, 63.7 at level
/// 6, and 76.7 at level 6 with a message per sample; level 12 compresses the chunks 3 % more at
/// a third of the speed). Foxglove and PyPI's mcap read zstd and LZ4 alike.
fn write_options() -> McapWriteOptions {
    McapWriteOptions::new()
        .compression(Some(McapCompression::Zstd))
        .compression_level(9)
        .chunk_size(Some(4 * 1024 * 1024))
}

/// Writes the recording to `w` as MCAP, every message in log-time order, and gives `w` back.
pub fn write<W: Write + Seek + Send + 'static>(rec: &Recording, w: W) -> Result<W, RecordError> {
    let has_truth: Vec<bool> = rec
        .robots
        .iter()
        .map(|r| !r.ground_truth.is_empty())
        .collect();
    let mut out = RunWriter::new(w, &rec.info(), &has_truth)?;
    for (t, item) in items(rec) {
        out.log(t, item);
    }
    out.finish()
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
