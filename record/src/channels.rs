//! The convoy's Foxglove channels on one SDK context: a recording's MCAP writer and the live
//! WebSocket server log through the same channels, so both show the same topics and schemas.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use convoy_proto::wire::{OdometryRecord, Telemetry, TeleopRecord};
use convoy_proto::{FollowerRecord, Footprint, Pose2, ScanRecord, Vec2};
use foxglove::schemas::{
    Color, CubePrimitive, FrameTransform, LaserScan, LinePrimitive, Point3, Pose, Quaternion,
    SceneEntity, SceneUpdate, SpherePrimitive, Timestamp, Vector3,
};
use foxglove::{Channel, ChannelBuilder, Context, PartialMetadata, RawChannel, Schema};
use serde::Serialize;
use serde_json::Value;
use utoipa::ToSchema;

use crate::model::{
    OdometryColumns, ParamVersion, RecordedEvent, ScanInput, TruePose, TruthColumns, Versioned,
};
use crate::schema::json_schema;

/// The frame every robot lives in.
pub const WORLD_FRAME: &str = "world";

/// `ROBOT/base_link`.
pub fn base_frame(robot: &str) -> String {
    format!("{robot}/base_link")
}

/// `ROBOT/laser`.
pub fn laser_frame(robot: &str) -> String {
    format!("{robot}/laser")
}

/// One robot's channels.
#[derive(Debug)]
struct RobotChannels {
    id: String,
    scan: Channel<LaserScan>,
    target: Channel<SceneUpdate>,
    /// Only where there is a ground truth (a simulation).
    ground_truth: Option<Arc<RawChannel>>,
    input: Arc<RawChannel>,
    record: Arc<RawChannel>,
    odometry: Arc<RawChannel>,
    telemetry: Arc<RawChannel>,
    /// The operator's commands (a hand-driven leader's).
    teleop: Arc<RawChannel>,
    /// When the LiDAR mount (`base_link -> laser`, which never moves) was last logged; it is
    /// logged once a second, not with every pose.
    mount_at_ns: AtomicU64,
}

/// The LiDAR mount's transform is logged this often (and first with the first pose).
const MOUNT_EVERY_NS: u64 = 1_000_000_000;

/// Every channel of a convoy, robots in convoy order (the live server adds them as they come).
#[derive(Debug)]
pub struct Channels {
    ctx: Arc<Context>,
    robots: Vec<RobotChannels>,
    tf: Channel<FrameTransform>,
    scene: Channel<SceneUpdate>,
    params: Arc<RawChannel>,
    events: Arc<RawChannel>,
    lidar_x_m: f64,
    /// Whether robots get a ground-truth channel.
    truth: bool,
}

/// A JSON channel whose schema is `T`'s, with `extra` integer fields (seq, param_version).
pub(crate) fn json_channel<T: ToSchema>(
    ctx: &Arc<Context>,
    topic: &str,
    extra: &[&str],
) -> Result<Arc<RawChannel>, foxglove::FoxgloveError> {
    let mut schema = json_schema::<T>();
    if let Some(props) = schema.get_mut("properties").and_then(Value::as_object_mut) {
        for name in extra {
            props.insert((*name).into(), serde_json::json!({"type": "integer"}));
        }
    }
    let data = serde_json::to_vec(&schema).unwrap_or_default();
    ChannelBuilder::new(topic)
        .context(ctx)
        .message_encoding("json")
        .schema(Schema::new(T::name(), "jsonschema", data))
        .build_raw()
}

fn meta(log_ns: u64) -> PartialMetadata {
    PartialMetadata {
        log_time: Some(log_ns),
    }
}

fn stamp(log_ns: u64) -> Option<Timestamp> {
    let sec = u32::try_from(log_ns / 1_000_000_000).unwrap_or(u32::MAX);
    Some(Timestamp::new(sec, (log_ns % 1_000_000_000) as u32))
}

pub(crate) fn log_json(channel: &RawChannel, log_ns: u64, value: &impl Serialize) {
    if let Ok(bytes) = serde_json::to_vec(value) {
        channel.log_with_meta(&bytes, meta(log_ns));
    }
}

fn yaw(heading_rad: f64) -> Option<Quaternion> {
    let h = heading_rad / 2.0;
    Some(Quaternion {
        x: 0.0,
        y: 0.0,
        z: h.sin(),
        w: h.cos(),
    })
}

fn vec3(x: f64, y: f64, z: f64) -> Option<Vector3> {
    Some(Vector3 { x, y, z })
}

fn pose(p: Pose2, z: f64) -> Option<Pose> {
    Some(Pose {
        position: vec3(p.x, p.y, z),
        orientation: yaw(p.heading_rad),
    })
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Option<Color> {
    Some(Color { r, g, b, a })
}

impl Channels {
    /// The channels of a convoy of `robots` (convoy order) on `ctx`, with each robot's ground
    /// truth if `truth` (a simulation's: a real hall has none, and its live feed offers none).
    pub fn new(
        ctx: &Arc<Context>,
        robots: &[String],
        lidar_x_m: f64,
        truth: bool,
    ) -> Result<Self, foxglove::FoxgloveError> {
        let mut channels = Self {
            ctx: ctx.clone(),
            robots: Vec::new(),
            tf: ChannelBuilder::new("/tf").context(ctx).build(),
            scene: ChannelBuilder::new("/scene").context(ctx).build(),
            params: json_channel::<ParamVersion>(ctx, "/params", &[])?,
            events: json_channel::<RecordedEvent>(ctx, "/events", &[])?,
            lidar_x_m,
            truth,
        };
        for id in robots {
            channels.index(id)?;
        }
        Ok(channels)
    }

    /// Robot `id`'s index, its channels made if it has none yet.
    pub fn index(&mut self, id: &str) -> Result<usize, foxglove::FoxgloveError> {
        if let Some(k) = self.robots.iter().position(|r| r.id == id) {
            return Ok(k);
        }
        let ctx = &self.ctx;
        let topic = |name: &str| format!("/{id}/{name}");
        self.robots.push(RobotChannels {
            id: id.to_string(),
            scan: ChannelBuilder::new(topic("scan")).context(ctx).build(),
            target: ChannelBuilder::new(topic("target")).context(ctx).build(),
            ground_truth: self
                .truth
                .then(|| json_channel::<TruthColumns>(ctx, &topic("ground_truth"), &[]))
                .transpose()?,
            input: json_channel::<ScanInput>(ctx, &topic("input"), &["seq", "param_version"])?,
            record: json_channel::<FollowerRecord>(
                ctx,
                &topic("record"),
                &["seq", "param_version"],
            )?,
            odometry: json_channel::<OdometryColumns>(ctx, &topic("odometry"), &[])?,
            telemetry: json_channel::<Telemetry>(ctx, &topic("telemetry"), &[])?,
            teleop: json_channel::<TeleopRecord>(ctx, &topic("teleop"), &["seq", "param_version"])?,
            mount_at_ns: AtomicU64::new(u64::MAX),
        });
        Ok(self.robots.len() - 1)
    }

    fn robot(&self, k: usize) -> Option<&RobotChannels> {
        self.robots.get(k)
    }

    /// Robot `k`'s scan as a LaserScan in `ROBOT/laser` (every range exact, in metres; error
    /// codes NaN), and the rest of its inputs as JSON (with the error codes): read back whole
    /// by `mcap_in`. The ranges are written once: they are most of a recording's bytes.
    pub fn scan(&self, k: usize, log_ns: u64, scan: &Versioned<ScanRecord>) {
        let Some(r) = self.robot(k) else { return };
        let g = scan.value.geometry;
        let (input, ranges) = ScanInput::split(&scan.value);
        let last = ranges.len().saturating_sub(1) as f64;
        r.scan.log_with_meta(
            &LaserScan {
                timestamp: stamp(log_ns),
                frame_id: laser_frame(&r.id),
                pose: pose(Pose2::default(), 0.0),
                start_angle: g.angle_min_rad,
                end_angle: g.angle_min_rad + g.angle_increment_rad * last,
                ranges,
                intensities: Vec::new(),
            },
            meta(log_ns),
        );
        let input = Versioned {
            seq: scan.seq,
            param_version: scan.param_version,
            value: input,
        };
        log_json(&r.input, log_ns, &input);
    }

    /// Robot `k`'s step: its record as JSON and the point it steered to in `ROBOT/laser`.
    pub fn step(&self, k: usize, log_ns: u64, step: &Versioned<FollowerRecord>) {
        let Some(r) = self.robot(k) else { return };
        log_json(&r.record, log_ns, step);
        let s = &step.value;
        let target = (s.distance_m >= 0.0).then(|| {
            let a = s.angle_deg.to_radians();
            Vec2::new(s.distance_m * a.cos(), s.distance_m * a.sin())
        });
        let spheres = target
            .map(|t| SpherePrimitive {
                pose: pose(Pose2::new(t.x, t.y, 0.0), 0.1),
                size: vec3(0.08, 0.08, 0.08),
                color: color(1.0, 0.55, 0.0, 0.9),
            })
            .into_iter()
            .collect();
        r.target.log_with_meta(
            &SceneUpdate {
                deletions: Vec::new(),
                entities: vec![SceneEntity {
                    timestamp: stamp(log_ns),
                    frame_id: laser_frame(&r.id),
                    id: format!("{}/target", r.id),
                    spheres,
                    ..SceneEntity::default()
                }],
            },
            meta(log_ns),
        );
    }

    /// An operator's command to robot `k`, with who sent it.
    pub fn teleop(&self, k: usize, log_ns: u64, command: &Versioned<TeleopRecord>) {
        if let Some(r) = self.robot(k) {
            log_json(&r.teleop, log_ns, command);
        }
    }

    /// Robot `k`'s consecutive odometry samples in one message, at the last one's log time
    /// (its transforms go on `/tf`, [`Self::transforms`]).
    pub fn odometry(&self, k: usize, log_ns: u64, samples: &[OdometryRecord]) {
        if let Some(r) = self.robot(k) {
            log_json(&r.odometry, log_ns, &OdometryColumns::from_samples(samples));
        }
    }

    /// `world -> ROBOT/base_link` at `world_pose`, and the LiDAR mount once a second.
    pub fn transforms(&self, k: usize, log_ns: u64, world_pose: Pose2) {
        let Some(r) = self.robot(k) else { return };
        let base = base_frame(&r.id);
        self.tf.log_with_meta(
            &FrameTransform {
                timestamp: stamp(log_ns),
                parent_frame_id: WORLD_FRAME.into(),
                child_frame_id: base.clone(),
                translation: vec3(world_pose.x, world_pose.y, 0.0),
                rotation: yaw(world_pose.heading_rad),
            },
            meta(log_ns),
        );
        let last = r.mount_at_ns.load(Ordering::Relaxed);
        if last == u64::MAX || log_ns.saturating_sub(last) >= MOUNT_EVERY_NS || log_ns < last {
            r.mount_at_ns.store(log_ns, Ordering::Relaxed);
            self.tf.log_with_meta(
                &FrameTransform {
                    timestamp: stamp(log_ns),
                    parent_frame_id: base,
                    child_frame_id: laser_frame(&r.id),
                    translation: vec3(self.lidar_x_m, 0.0, 0.2),
                    rotation: yaw(0.0),
                },
                meta(log_ns),
            );
        }
    }

    /// Robot `k`'s state as the dashboard sees it.
    pub fn telemetry(&self, k: usize, log_ns: u64, t: &Telemetry) {
        if let Some(r) = self.robot(k) {
            log_json(&r.telemetry, log_ns, t);
        }
    }

    /// Robot `k`'s consecutive true poses (simulation only, in `world`) in one message, at the
    /// last one's log time.
    pub fn ground_truth(&self, k: usize, log_ns: u64, samples: &[TruePose]) {
        if let Some(truth) = self.robot(k).and_then(|r| r.ground_truth.as_ref()) {
            log_json(truth, log_ns, &TruthColumns::from_samples(samples));
        }
    }

    pub fn params(&self, log_ns: u64, p: &ParamVersion) {
        log_json(&self.params, log_ns, p);
    }

    pub fn event(&self, log_ns: u64, e: &RecordedEvent) {
        log_json(&self.events, log_ns, e);
    }

    /// The scene that does not move with time: each robot's footprint (a cube locked to its
    /// base_link) and the leader's path in `world`.
    pub fn scene(&self, log_ns: u64, footprint: &Footprint, leader_path: &[Pose2]) {
        let mut entities: Vec<SceneEntity> = self
            .robots
            .iter()
            .enumerate()
            .map(|(k, r)| {
                let length = footprint.front_m + footprint.rear_m;
                let centre_x = (footprint.front_m - footprint.rear_m) / 2.0;
                let shade = if k == 0 { 0.85 } else { 0.35 };
                SceneEntity {
                    timestamp: stamp(log_ns),
                    frame_id: base_frame(&r.id),
                    id: format!("{}/footprint", r.id),
                    frame_locked: true,
                    cubes: vec![CubePrimitive {
                        pose: pose(Pose2::new(centre_x, 0.0, 0.0), 0.1),
                        size: vec3(length, 2.0 * footprint.half_width_m, 0.2),
                        color: color(shade, 0.45, 0.9 - shade / 2.0, 0.7),
                    }],
                    ..SceneEntity::default()
                }
            })
            .collect();
        entities.push(SceneEntity {
            timestamp: stamp(log_ns),
            frame_id: WORLD_FRAME.into(),
            id: "leader_path".into(),
            lines: vec![LinePrimitive {
                pose: pose(Pose2::default(), 0.0),
                thickness: 0.02,
                points: leader_path
                    .iter()
                    .map(|p| Point3 {
                        x: p.x,
                        y: p.y,
                        z: 0.0,
                    })
                    .collect(),
                color: color(0.2, 0.6, 1.0, 0.9),
                ..LinePrimitive::default()
            }],
            ..SceneEntity::default()
        });
        self.scene.log_with_meta(
            &SceneUpdate {
                deletions: Vec::new(),
                entities,
            },
            meta(log_ns),
        );
    }
}

/// The MCAP metadata record that names the run and its robots (`convoy` -> `run`: JSON).
pub const METADATA_NAME: &str = "convoy";

/// What the metadata record holds besides the run id.
pub fn metadata(info: &Value) -> BTreeMap<String, String> {
    BTreeMap::from([("run".to_string(), info.to_string())])
}
