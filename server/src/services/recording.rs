//! A run's recording from the store: its description (each robot's clock offset and start-line
//! alignment), versions and events, and its records either whole in memory (the analysis, the
//! replay's tracks) or read page by page and merged in log-time order (the downloads, written
//! while they are sent).

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use convoy_analysis::BodyDims;
use convoy_proto::wire::{OdometryRecord, RecordBody, Role, SeqRecord, StreamKind, TeleopRecord};
use convoy_proto::{FollowerRecord, Pose2, Vec2};
use convoy_record::model::{RobotInfo, RunInfo, seconds_to_ns};
use convoy_record::{ParamVersion, RecordedEvent, Recording, RobotRecording, Versioned};

use crate::model::RunRow;
use crate::services::runs;
use crate::services::runs::RunError;
use crate::state::Shared;
use crate::store::{Page, Store, StoreError};

/// The records of one stream whose body `pick` takes, with their seq and version.
fn versioned<T>(
    records: Vec<SeqRecord>,
    pick: impl Fn(RecordBody) -> Option<T>,
) -> Vec<Versioned<T>> {
    records
        .into_iter()
        .filter_map(|r| {
            Some(Versioned {
                seq: r.seq,
                param_version: r.param_version,
                value: pick(r.body)?,
            })
        })
        .collect()
}

/// A robot's stored steps of a run, in seq order.
pub(crate) async fn steps_of(
    s: &Shared,
    run: &str,
    robot: &str,
) -> Result<Vec<Versioned<FollowerRecord>>, RunError> {
    let records = s
        .store
        .records(run.to_string(), robot.to_string(), StreamKind::Step)
        .await?;
    Ok(versioned(records, |b| match b {
        RecordBody::Step { step } => Some(step),
        _ => None,
    }))
}

/// A robot's stored odometry of a run, in seq order.
pub(crate) async fn odometry_of(
    s: &Shared,
    run: &str,
    robot: &str,
) -> Result<Vec<OdometryRecord>, RunError> {
    let records = s
        .store
        .records(run.to_string(), robot.to_string(), StreamKind::Odometry)
        .await?;
    Ok(records
        .into_iter()
        .filter_map(|r| match r.body {
            RecordBody::Odometry { odometry } => Some(odometry),
            _ => None,
        })
        .collect())
}

/// What a run's recording says besides its records: the run and its robots (clock offsets,
/// roles, where each one's odometry lies in the world), its parameter versions and events.
#[derive(Debug, Clone)]
pub struct RunPlan {
    pub info: RunInfo,
    pub params: Vec<ParamVersion>,
    pub events: Vec<RecordedEvent>,
}

/// The first step of a robot's run that saw the robot ahead, read page by page until found.
async fn first_fix(s: &Shared, run: &str, robot: &str) -> Result<Option<Vec2>, RunError> {
    let mut page = Some(Page::first());
    while let Some(p) = page {
        let got = s
            .store
            .records_page(run.to_string(), robot.to_string(), StreamKind::Step, p)
            .await?;
        let fix = got.records.into_iter().find_map(|r| match r.body {
            RecordBody::Step { step } if step.cluster_size > 0 => {
                Some(Vec2::new(step.centroid_x_m, step.centroid_y_m))
            }
            _ => None,
        });
        if fix.is_some() {
            return Ok(fix);
        }
        page = got.next;
    }
    Ok(None)
}

/// The run's plan: each robot's clock offset, and its odometry placed on the start line (the
/// leader at the origin, each follower behind the robot ahead by its first fix).
pub async fn plan(s: &Shared, run: &RunRow) -> Result<RunPlan, RunError> {
    let body = BodyDims::default();
    let offsets: std::collections::HashMap<String, f64> = s
        .store
        .robots()
        .await?
        .into_iter()
        .filter_map(|r| Some((r.id, r.clock_offset_s?)))
        .collect();
    let mut robots = Vec::with_capacity(run.order.len());
    let mut start = Pose2::default();
    for (i, id) in run.order.iter().enumerate() {
        if i > 0
            && let Some(fix) = first_fix(s, &run.id, id).await?
        {
            // The robot ahead's rear edge as this follower first saw it.
            start = body.start_behind(start, fix);
        }
        robots.push(RobotInfo {
            id: id.clone(),
            role: Some(if i == 0 { Role::Leader } else { Role::Follower }),
            to_log_clock_s: -offsets.get(id).copied().unwrap_or(0.0),
            world_from_odom: start,
        });
    }
    let params = s
        .store
        .params_history(run.id.clone())
        .await?
        .into_iter()
        .map(|p| ParamVersion {
            version: p.version,
            robot: p.robot,
            time_s: p.created_at,
            params: p.params,
        })
        .collect();
    let events = s
        .store
        .events(Some(run.id.clone()))
        .await?
        .into_iter()
        .map(|e| RecordedEvent {
            time_s: e.t,
            robot: e.robot,
            kind: e.kind,
            detail: e.detail,
        })
        .collect();
    Ok(RunPlan {
        info: RunInfo {
            run: run.id.clone(),
            route: runs::route_text(&run.route).to_string(),
            footprint: body.footprint,
            lidar_x_m: body.lidar_x_m,
            robots,
        },
        params,
        events,
    })
}

/// The run's recording in memory without its raw scans (the bulk of it): steps and odometry.
pub async fn recording(s: &Shared, run: &RunRow) -> Result<Recording, RunError> {
    let plan = plan(s, run).await?;
    let mut rec = Recording::new(plan.info.run.clone(), plan.info.route.clone());
    rec.footprint = plan.info.footprint;
    rec.lidar_x_m = plan.info.lidar_x_m;
    for r in plan.info.robots {
        let steps = steps_of(s, &run.id, &r.id).await?;
        let odometry = odometry_of(s, &run.id, &r.id).await?;
        let records = s
            .store
            .records(run.id.clone(), r.id.clone(), StreamKind::Teleop)
            .await?;
        let teleop = versioned(records, |b| match b {
            RecordBody::Teleop { teleop } => Some(teleop),
            _ => None,
        });
        rec.robots.push(RobotRecording {
            id: r.id,
            role: r.role,
            to_log_clock_s: r.to_log_clock_s,
            world_from_odom: r.world_from_odom,
            scans: Vec::new(),
            steps,
            odometry,
            ground_truth: Vec::new(),
            teleop,
        });
    }
    rec.params = plan.params;
    rec.events = plan.events;
    Ok(rec)
}

/// One message of a run as the merge gives it.
#[derive(Debug, Clone, PartialEq)]
pub enum RunMessage {
    Scan(usize, Box<Versioned<convoy_proto::ScanRecord>>),
    Step(usize, Versioned<FollowerRecord>),
    Odometry(usize, OdometryRecord),
    Params(Box<ParamVersion>),
    Event(RecordedEvent),
    Teleop(usize, Versioned<TeleopRecord>),
}

impl RunMessage {
    /// The message as the MCAP writer logs it.
    pub fn item(&self) -> convoy_record::mcap_out::Item<'_> {
        use convoy_record::mcap_out::Item;
        match self {
            Self::Scan(k, s) => Item::Scan(*k, s),
            Self::Step(k, s) => Item::Step(*k, s),
            Self::Odometry(k, o) => Item::Odometry(*k, o),
            Self::Params(p) => Item::Params(p),
            Self::Event(e) => Item::Event(e),
            Self::Teleop(k, c) => Item::Teleop(*k, c),
        }
    }
}

/// One robot's stream of a run, read a page at a time.
#[derive(Debug)]
struct Cursor {
    robot: usize,
    robot_id: String,
    stream: StreamKind,
    to_log_clock_s: f64,
    page: std::vec::IntoIter<SeqRecord>,
    next: Option<Page>,
}

/// A source of the merge: a stream read from the store, or messages already in memory.
#[derive(Debug)]
enum Source {
    Stored(Cursor),
    Held(std::vec::IntoIter<(u64, RunMessage)>),
}

/// Every message of a run in log-time order, each stream read from the store a page at a
/// time: what a download writes from, in memory bounded by a page per stream. Blocking: it
/// runs on a blocking thread and waits there for each page on the runtime `rt`.
#[derive(Debug)]
pub struct RunMerge {
    store: Store,
    run: String,
    rt: tokio::runtime::Handle,
    sources: Vec<Source>,
    heads: Vec<Option<(u64, RunMessage)>>,
    order: BinaryHeap<Reverse<(u64, usize)>>,
    started: bool,
}

impl RunMerge {
    /// The merge of the run `plan` describes: each robot's scans, steps, odometry and operator
    /// commands, and the run's versions and events.
    pub fn new(store: Store, plan: &RunPlan, rt: tokio::runtime::Handle) -> Self {
        let mut sources = Vec::new();
        for (k, r) in plan.info.robots.iter().enumerate() {
            for stream in [
                StreamKind::Scan,
                StreamKind::Step,
                StreamKind::Odometry,
                StreamKind::Teleop,
            ] {
                sources.push(Source::Stored(Cursor {
                    robot: k,
                    robot_id: r.id.clone(),
                    stream,
                    to_log_clock_s: r.to_log_clock_s,
                    page: Vec::new().into_iter(),
                    next: Some(Page::first()),
                }));
            }
        }
        let mut held: Vec<(u64, RunMessage)> = plan
            .params
            .iter()
            .map(|p| {
                (
                    seconds_to_ns(p.time_s),
                    RunMessage::Params(Box::new(p.clone())),
                )
            })
            .chain(
                plan.events
                    .iter()
                    .map(|e| (seconds_to_ns(e.time_s), RunMessage::Event(e.clone()))),
            )
            .collect();
        held.sort_by_key(|(t, _)| *t);
        sources.push(Source::Held(held.into_iter()));
        let heads = sources.iter().map(|_| None).collect();
        Self {
            store,
            run: plan.info.run.clone(),
            rt,
            sources,
            heads,
            order: BinaryHeap::new(),
            started: false,
        }
    }

    /// The next message of source `i`, reading its next page if its page is spent.
    fn pull(&mut self, i: usize) -> Result<Option<(u64, RunMessage)>, StoreError> {
        let (store, run, rt) = (&self.store, &self.run, &self.rt);
        match &mut self.sources[i] {
            Source::Held(it) => Ok(it.next()),
            Source::Stored(c) => loop {
                if let Some(r) = c.page.next() {
                    if let Some(m) = message_of(c, r) {
                        return Ok(Some(m));
                    }
                    continue;
                }
                let Some(page) = c.next.take() else {
                    return Ok(None);
                };
                let got = rt.block_on(store.records_page(
                    run.clone(),
                    c.robot_id.clone(),
                    c.stream,
                    page,
                ))?;
                c.page = got.records.into_iter();
                c.next = got.next;
            },
        }
    }

    fn refill(&mut self, i: usize) -> Result<(), StoreError> {
        let head = self.pull(i)?;
        if let Some((t, _)) = &head {
            self.order.push(Reverse((*t, i)));
        }
        self.heads[i] = head;
        Ok(())
    }

    /// The next message in log-time order with its log time (ns), or None once all are given.
    pub fn next_message(&mut self) -> Result<Option<(u64, RunMessage)>, StoreError> {
        if !self.started {
            self.started = true;
            for i in 0..self.sources.len() {
                self.refill(i)?;
            }
        }
        let Some(Reverse((_, i))) = self.order.pop() else {
            return Ok(None);
        };
        let head = self.heads[i].take();
        self.refill(i)?;
        Ok(head)
    }
}

/// A stored record as a message of the merge, at its log time.
fn message_of(c: &Cursor, r: SeqRecord) -> Option<(u64, RunMessage)> {
    let at = |time_s: f64| seconds_to_ns(time_s + c.to_log_clock_s);
    let (seq, param_version, k) = (r.seq, r.param_version, c.robot);
    match r.body {
        RecordBody::Scan { scan } => Some((
            at(scan.time_s),
            RunMessage::Scan(
                k,
                Box::new(Versioned {
                    seq,
                    param_version,
                    value: *scan,
                }),
            ),
        )),
        RecordBody::Step { step } => Some((
            at(step.time_s),
            RunMessage::Step(
                k,
                Versioned {
                    seq,
                    param_version,
                    value: step,
                },
            ),
        )),
        RecordBody::Odometry { odometry } => {
            Some((at(odometry.time_s), RunMessage::Odometry(k, odometry)))
        }
        RecordBody::Teleop { teleop } => Some((
            at(teleop.robot_clock_s()),
            RunMessage::Teleop(
                k,
                Versioned {
                    seq,
                    param_version,
                    value: teleop,
                },
            ),
        )),
        RecordBody::Event { .. } => None,
    }
}
