//! The run report: per follower cross-track, thesis metric, gap, e0, saturation and states.

use convoy_proto::geom::{Footprint, quads_overlap};
use convoy_proto::{FollowerState, Pose2, Vec2};
use serde::{Deserialize, Serialize};

use crate::path::{Polyline, resample_by_index};
use crate::run::RunData;
use crate::stats::{self, Summary, summarize};
use crate::window::Span;

/// Samples per track in the thesis metric (docs/thesis.md section 8).
pub const THESIS_RESAMPLE_POINTS: usize = 500;
/// Ground truth is scored at this interval.
pub const SCORE_INTERVAL_S: f64 = 0.1;

#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct CrossTrack {
    pub mean: f64,
    pub p95: f64,
    pub max: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Gap {
    pub mean: f64,
    pub min: f64,
    pub max: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ErrorE0 {
    pub mean: f64,
    pub steady_mean: f64,
}

/// Gap minus the gap the spacing policy asks for (`d0 + h v`, own ground-truth speed).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct SpacingError {
    pub mean: f64,
    /// Over the second half of the leader's route (cruising, before the final stop).
    pub steady_mean: f64,
    pub rms: f64,
    /// Largest |error| while the leader drives its route.
    pub max: f64,
}

/// One follower's scores.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FollowerReport {
    pub robot: String,
    pub position: usize,
    pub cross_track_m: CrossTrack,
    pub thesis_metric_m: Summary,
    pub gap_m: Gap,
    pub e0_m: ErrorE0,
    #[serde(default)]
    pub spacing_error_m: SpacingError,
    pub saturated_fraction: f64,
    pub fallback_frames: u32,
    pub lost_frames: u32,
    pub estops: u32,
    /// Interventions of the collision guard (steps that began one).
    #[serde(default)]
    pub guard_interventions: u32,
    /// Smallest footprint-to-footprint distance to any other robot, by ground truth at scan
    /// rate (0 in contact); none without ground truth.
    #[serde(default)]
    pub min_clearance_m: Option<f64>,
    /// Over real links only: scan received to `motorcmds` written.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub latency_ms: Option<LatencyMs>,
    /// Over real links only: SCIP frames dropped (checksum or framing).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dropped_frames: Option<u64>,
    /// With a scoring window only: the ground-truth samples scored inside it (0: the robot
    /// never reached it, and its figures there are empty).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window_samples: Option<u32>,
}

pub use convoy_proto::latency::LatencyMs;

/// The whole report (`convoy sim --json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunReport {
    pub completed: bool,
    pub collisions: u32,
    pub sim_seconds: f64,
    pub wall_seconds: f64,
    /// Largest ratio of consecutive followers' peak spacing errors (follower i+1 over i);
    /// none with fewer than two followers.
    #[serde(default)]
    pub string_gain: Option<f64>,
    /// String stability as the field defines it (L-infinity): the largest peak spacing error
    /// of followers 2..N over follower 1's; above 1, a disturbance grew down the line.
    #[serde(default)]
    pub string_gain_vs_first: Option<f64>,
    /// Followers that could not stand in line behind the leader's final pose: the route
    /// crosses itself closer behind its end than the line is long (see [`standstill_overlaps`]).
    #[serde(default)]
    pub standstill_overlaps: Vec<StandstillOverlap>,
    pub followers: Vec<FollowerReport>,
}

/// Two robots (0 = leader) whose footprints would overlap, standing where.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StandstillOverlap {
    pub ahead: usize,
    pub behind: usize,
    pub x_m: f64,
    pub y_m: f64,
}

/// Whether a line fits its route: the leader at the end of `path` and each follower behind
/// the one before along the path, `spacing_m` axle to axle (its standstill gap), facing along
/// it. Overlapping footprints mean the route crosses itself closer behind its end than the line
/// is long: no follower can finish it without a collision, however it is controlled.
pub fn standstill_overlaps(
    path: &Polyline,
    followers: usize,
    spacing_m: f64,
    footprint: Footprint,
) -> Vec<StandstillOverlap> {
    let end = path.length_m();
    let poses: Vec<Pose2> = (0..=followers)
        .filter_map(|k| path.pose_at_arc(end - k as f64 * spacing_m))
        .collect();
    let corners: Vec<[Vec2; 4]> = poses.iter().map(|p| footprint.corners(*p)).collect();
    let mut out = Vec::new();
    for i in 0..corners.len() {
        for j in i + 1..corners.len() {
            if quads_overlap(&corners[i], &corners[j]) {
                out.push(StandstillOverlap {
                    ahead: i,
                    behind: j,
                    x_m: poses[i].x,
                    y_m: poses[i].y,
                });
            }
        }
    }
    out
}

/// The leader's path, extended backwards along its start heading past the whole start line,
/// so followers waiting behind the start are on the path.
pub fn leader_path(run: &RunData) -> Polyline {
    trail(run, 0)
}

/// Robot `i`'s ground-truth path, extended backwards along its start heading past the whole
/// start line.
fn trail(run: &RunData, i: usize) -> Polyline {
    let Some(robot) = run.robots.get(i) else {
        return Polyline::new([], 0.0);
    };
    let mut points = Vec::new();
    if let Some(start) = robot.ground_truth.first() {
        let back = run
            .robots
            .iter()
            .filter_map(|r| r.ground_truth.first())
            .map(|s| s.pose.position().dist(start.pose.position()))
            .fold(0.0, f64::max)
            + 1.0;
        points.push(start.pose.position() - Vec2::from_polar(back, start.pose.heading_rad));
    }
    points.extend(robot.ground_truth.iter().map(|s| s.pose.position()));
    Polyline::new(points, 0.005)
}

/// Ground-truth positions at the scoring interval.
fn scored_track(run: &RunData, i: usize) -> Vec<Vec2> {
    scored_samples(run, i).map(|(_, p)| p).collect()
}

/// Robot `i`'s ground truth at the scoring interval: (time, position).
fn scored_samples(run: &RunData, i: usize) -> impl Iterator<Item = (f64, Vec2)> + '_ {
    let mut next_t = f64::NEG_INFINITY;
    run.robots[i].ground_truth.iter().filter_map(move |s| {
        if s.t_s + 1e-9 < next_t {
            return None;
        }
        next_t = s.t_s + SCORE_INTERVAL_S;
        Some((s.t_s, s.pose.position()))
    })
}

/// What an overhead camera would have tracked: each robot's samples while it is on the
/// stretch of the leader's path that every robot drove (from the leader's start to where the
/// last robot stopped). The thesis's video covered one such stretch; index resampling then
/// compares the robots place by place, as its tables do.
fn virtual_camera(path: &Polyline, tracks: &[Vec<Vec2>]) -> Vec<Vec<Vec2>> {
    let arcs: Vec<Vec<f64>> = tracks
        .iter()
        .map(|t| path.arc_positions_along(t, 0.3, 1.0))
        .collect();
    let start = arcs.first().and_then(|a| a.first()).copied().unwrap_or(0.0);
    let end = arcs
        .iter()
        .filter_map(|a| a.last())
        .copied()
        .fold(f64::INFINITY, f64::min);
    tracks
        .iter()
        .zip(&arcs)
        .map(|(t, a)| {
            t.iter()
                .zip(a)
                .filter(|(_, s)| **s >= start && **s <= end)
                .map(|(p, _)| *p)
                .collect()
        })
        .collect()
}

/// Where an overhead camera's tracks end, for the thesis metric.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CameraEnd {
    /// Where the last robot stopped: every robot is scored on the stretch all of them drove
    /// (what `convoy sim` reports).
    Shared,
    /// `before_m` of path before where the leader stopped, or where the robot itself stopped
    /// if that is sooner (0: each robot to its own stop, a camera that sees the line at rest).
    Section { before_m: f64 },
}

/// The thesis metric's mean per follower with the camera's tracks ending as `end` says (all
/// begin where the leader started).
pub fn thesis_metric_means(run: &RunData, end: CameraEnd) -> Vec<f64> {
    let path = leader_path(run);
    let tracks: Vec<Vec<Vec2>> = (0..run.robots.len())
        .map(|i| scored_track(run, i))
        .collect();
    let camera = match end {
        CameraEnd::Shared => virtual_camera(&path, &tracks),
        CameraEnd::Section { before_m } => {
            let start = tracks
                .first()
                .map(|t| path.arc_positions_along(t, 0.3, 1.0))
                .and_then(|a| a.first().copied())
                .unwrap_or(0.0);
            let leader_end = tracks
                .first()
                .map(|t| path.arc_positions_along(t, 0.3, 1.0))
                .and_then(|a| a.last().copied())
                .unwrap_or(0.0);
            let end = leader_end - before_m;
            tracks
                .iter()
                .map(|t| {
                    let arcs = path.arc_positions_along(t, 0.3, 1.0);
                    t.iter()
                        .zip(arcs)
                        .filter(|(_, s)| *s >= start && *s <= end)
                        .map(|(p, _)| *p)
                        .collect()
                })
                .collect()
        }
    };
    let leader = resample_by_index(
        camera.first().map_or(&[][..], |t| t.as_slice()),
        THESIS_RESAMPLE_POINTS,
    );
    camera
        .iter()
        .skip(1)
        .map(|t| {
            let r = resample_by_index(t, THESIS_RESAMPLE_POINTS);
            let d: Vec<f64> = r.iter().zip(&leader).map(|(a, b)| a.dist(*b)).collect();
            stats::mean(&d)
        })
        .collect()
}

fn controller_ran(state: FollowerState) -> bool {
    matches!(state, FollowerState::Tracking | FollowerState::Fallback)
}

/// The spacing error of follower `i` at each of its control steps from its first sight of the
/// robot ahead: the gap along the path the robot ahead drove (from the follower's LiDAR to the
/// robot ahead's rear; on a straight the LiDAR's gap) minus `d0 + h v` at its ground-truth
/// speed. The robot ahead's own path, not the leader's: how far one robot stands from the next
/// is a matter of that link alone, and the leader's path would add every earlier robot's
/// lateral error in turns (arc length shrinks with the offset times the angle turned).
fn spacing_error(run: &RunData, i: usize, route_end_s: f64, span: Span) -> SpacingError {
    let p = &run.summary.params;
    let d0 = p.desired_distance_m;
    let h = p.v2.as_ref().map_or(0.0, |v| v.time_headway_s);
    let body = &run.summary.body;
    let robot = &run.robots[i];
    let ahead = &run.robots[i - 1];
    let start = robot
        .records
        .iter()
        .position(|r| r.state != FollowerState::Waiting)
        .unwrap_or(robot.records.len());
    let times: Vec<f64> = score_times(robot, span)
        .into_iter()
        .skip(start)
        .filter(|t| robot.pose_at(*t).is_some() && ahead.pose_at(*t).is_some())
        .collect();
    let at = |r: &crate::RobotRun| -> Vec<Vec2> {
        times
            .iter()
            .filter_map(|t| r.pose_at(*t).map(|p| p.position()))
            .collect()
    };
    let (mine, theirs) = (at(robot), at(ahead));
    let path = trail(run, i - 1);
    let (s_me, s_ahead) = (
        path.arc_positions_along(&mine, 0.3, 1.0),
        path.arc_positions_along(&theirs, 0.3, 1.0),
    );
    let samples: Vec<(f64, f64)> = times
        .iter()
        .zip(s_me.iter().zip(&s_ahead))
        .filter_map(|(t, (sm, sa))| {
            let me = robot.pose_at(*t)?;
            let before = robot.pose_at(t - 0.1)?;
            let v = (me.position() - before.position()).dot(Vec2::from_polar(1.0, me.heading_rad))
                / 0.1;
            let gap = (sa - body.footprint.rear_m) - (sm + body.lidar_x_m);
            Some((*t, gap - (d0 + h * v.max(0.0))))
        })
        .collect();
    let all: Vec<f64> = samples.iter().map(|s| s.1).collect();
    let steady: Vec<f64> = samples
        .iter()
        .filter(|s| s.0 >= route_end_s / 2.0 && s.0 <= route_end_s)
        .map(|s| s.1)
        .collect();
    SpacingError {
        mean: stats::mean(&all),
        steady_mean: stats::mean(&steady),
        rms: (all.iter().map(|e| e * e).sum::<f64>() / all.len().max(1) as f64).sqrt(),
        max: samples
            .iter()
            .filter(|s| s.0 <= route_end_s)
            .map(|s| s.1.abs())
            .fold(0.0, f64::max),
    }
}

/// The times a follower is scored at: its steps, or, for a robot driven by a program of its
/// own (no records), its ground truth at the scan rate (every 10th of the 100 Hz samples).
fn score_times(robot: &crate::RobotRun, (from_s, to_s): Span) -> Vec<f64> {
    let times: Vec<f64> = if robot.records.is_empty() {
        robot
            .ground_truth
            .iter()
            .step_by(10)
            .map(|s| s.t_s)
            .collect()
    } else {
        robot.records.iter().map(|r| r.time_s).collect()
    };
    times
        .into_iter()
        .filter(|t| *t >= from_s && *t <= to_s)
        .collect()
}

/// The true gap (our LiDAR to the robot ahead's body) at each step of follower `i`.
fn gap_stats(run: &RunData, i: usize, span: Span) -> Gap {
    let robot = &run.robots[i];
    let predecessor = &run.robots[i - 1];
    let gaps: Vec<f64> = score_times(robot, span)
        .into_iter()
        .filter_map(|t_s| {
            let me = robot.pose_at(t_s)?;
            let ahead = predecessor.pose_at(t_s)?;
            let lidar = me.transform(Vec2::new(run.summary.body.lidar_x_m, 0.0));
            Some(run.summary.body.footprint.distance_to(ahead, lidar))
        })
        .collect();
    Gap {
        mean: stats::mean(&gaps),
        min: if gaps.is_empty() {
            0.0
        } else {
            gaps.iter().copied().fold(f64::INFINITY, f64::min)
        },
        max: gaps.iter().copied().fold(0.0, f64::max),
    }
}

/// The controller's error e0 (all, and from `steady_from_s` on) and the fraction of steps its
/// output sat at a clamp, over the steps where it ran.
fn controller_stats(
    records: &[convoy_proto::FollowerRecord],
    c: &convoy_proto::ControllerParams,
    steady_from_s: f64,
) -> (ErrorE0, f64) {
    let active: Vec<_> = records.iter().filter(|r| controller_ran(r.state)).collect();
    let e0: Vec<f64> = active.iter().map(|r| r.e[0]).collect();
    let e0_steady: Vec<f64> = active
        .iter()
        .filter(|r| r.time_s >= steady_from_s)
        .map(|r| r.e[0])
        .collect();
    let u: Vec<f64> = active.iter().map(|r| r.u[0]).collect();
    let fraction = stats::share_at_limits(&u, c.u_min, c.u_max);
    (
        ErrorE0 {
            mean: stats::mean(&e0),
            steady_mean: stats::mean(&e0_steady),
        },
        fraction,
    )
}

/// How often the follower went into e-stop (entries, not frames).
fn estop_entries(records: &[convoy_proto::FollowerRecord]) -> u32 {
    let entries = records
        .windows(2)
        .filter(|w| w[1].state == FollowerState::Estop && w[0].state != FollowerState::Estop)
        .count() as u32;
    entries
        + u32::from(
            records
                .first()
                .is_some_and(|r| r.state == FollowerState::Estop),
        )
}

/// Smallest distance between robot `i`'s footprint and any other's over the run, by ground
/// truth every 10th sample (the scan rate of the simulator's 100 Hz truth).
pub fn min_clearance(run: &RunData, i: usize) -> Option<f64> {
    clearance_in(run, i, WHOLE_RUN)
}

/// [`min_clearance`] over the samples within `span`.
fn clearance_in(run: &RunData, i: usize, (from_s, to_s): Span) -> Option<f64> {
    let body = run.summary.body.footprint;
    let me = run.robots.get(i)?;
    let reach_m = 2.0 * body.bounding_radius();
    let mut best: Option<f64> = None;
    for (j, other) in run.robots.iter().enumerate() {
        if j == i {
            continue;
        }
        for (a, b) in me.ground_truth.iter().zip(&other.ground_truth).step_by(10) {
            if a.t_s < from_s || a.t_s > to_s {
                continue;
            }
            let d = a.pose.position().dist(b.pose.position());
            if d - reach_m > best.unwrap_or(f64::INFINITY) {
                continue;
            }
            let c = body.clearance(a.pose, b.pose);
            best = Some(best.map_or(c, |m| m.min(c)));
        }
    }
    best
}

/// The whole run, as a time span.
const WHOLE_RUN: Span = (f64::NEG_INFINITY, f64::INFINITY);

pub fn compute(run: &RunData) -> RunReport {
    compute_spans(run, None)
}

/// The report on the part of the run inside `window` (None: the whole run): each robot scored
/// on its own time inside it (`crate::window`), the steady figures over its second half.
pub fn compute_in(
    run: &RunData,
    window: Option<crate::window::ArcWindow>,
) -> Result<RunReport, crate::window::WindowError> {
    let Some(w) = window else {
        return Ok(compute(run));
    };
    let spans = crate::window::spans(run, &leader_path(run), w)?;
    Ok(compute_spans(
        &crate::window::cut(run, &spans),
        Some(&spans),
    ))
}

fn compute_spans(run: &RunData, spans: Option<&[Span]>) -> RunReport {
    let span_of = |i: usize| spans.and_then(|s| s.get(i)).copied().unwrap_or(WHOLE_RUN);
    let path = leader_path(run);
    let tracks: Vec<Vec<Vec2>> = (0..run.robots.len())
        .map(|i| {
            let (from_s, to_s) = span_of(i);
            scored_samples(run, i)
                .filter(|(t, _)| *t >= from_s && *t <= to_s)
                .map(|(_, p)| p)
                .collect()
        })
        .collect();
    let camera = virtual_camera(&path, &tracks);
    let leader_resampled = resample_by_index(
        camera.first().map_or(&[][..], |t| t.as_slice()),
        THESIS_RESAMPLE_POINTS,
    );
    // steady_mean: the second half of the run, as the command's contract says.
    let steady_from_s = run.summary.sim_seconds / 2.0;
    let c = &run.summary.params.controller;
    let route_end_s = run.summary.route_done_s.unwrap_or(run.summary.sim_seconds);

    let followers: Vec<FollowerReport> = (1..run.robots.len())
        .map(|i| {
            let robot = &run.robots[i];
            let cross: Vec<f64> = tracks[i].iter().map(|p| path.distance(*p)).collect();
            let cross_sorted = stats::sorted(&cross);
            let resampled = resample_by_index(&camera[i], THESIS_RESAMPLE_POINTS);
            let metric: Vec<f64> = resampled
                .iter()
                .zip(&leader_resampled)
                .map(|(a, b)| a.dist(*b))
                .collect();

            let spacing = spacing_error(run, i, route_end_s, span_of(i));
            let steady_from_s = spans
                .and_then(|s| s.get(i))
                .map_or(steady_from_s, |(a, b)| (a + b) / 2.0);
            let (e0_m, saturated_fraction) = controller_stats(&robot.records, c, steady_from_s);
            let count =
                |s: FollowerState| robot.records.iter().filter(|r| r.state == s).count() as u32;
            FollowerReport {
                robot: robot.id.clone(),
                position: i,
                cross_track_m: CrossTrack {
                    mean: stats::mean(&cross_sorted),
                    p95: stats::quantile_sorted(&cross_sorted, 0.95),
                    max: cross_sorted.last().copied().unwrap_or(0.0),
                },
                thesis_metric_m: summarize(&metric),
                gap_m: gap_stats(run, i, span_of(i)),
                e0_m,
                spacing_error_m: spacing,
                saturated_fraction,
                fallback_frames: count(FollowerState::Fallback),
                lost_frames: count(FollowerState::Lost),
                estops: estop_entries(&robot.records),
                guard_interventions: robot
                    .records
                    .iter()
                    .filter(|r| r.guard.is_some_and(|g| g.began))
                    .count() as u32,
                min_clearance_m: clearance_in(run, i, span_of(i)),
                latency_ms: None,
                dropped_frames: None,
                window_samples: spans.map(|_| tracks[i].len() as u32),
            }
        })
        .collect();
    let string_gain = followers
        .windows(2)
        .map(|w: &[FollowerReport]| w[1].spacing_error_m.max / w[0].spacing_error_m.max.max(1e-9))
        .reduce(f64::max);
    let peaks: Vec<f64> = followers.iter().map(|f| f.spacing_error_m.max).collect();
    let string_gain_vs_first = string_gain_vs_first(&peaks);
    let body = &run.summary.body;
    let standstill_overlaps = standstill_overlaps(
        &path,
        run.robots.len().saturating_sub(1),
        body.lidar_x_m + run.summary.params.desired_distance_m + body.footprint.rear_m,
        body.footprint,
    );
    RunReport {
        string_gain,
        string_gain_vs_first,
        standstill_overlaps,
        completed: run.summary.completed,
        collisions: run.summary.collisions,
        sim_seconds: run.summary.sim_seconds,
        wall_seconds: run.summary.wall_seconds,
        followers,
    }
}

/// The largest of the followers' peak spacing errors behind the first, over the first's.
fn string_gain_vs_first(peaks_m: &[f64]) -> Option<f64> {
    let (first, rest) = peaks_m.split_first()?;
    rest.iter().map(|p| p / first.max(1e-9)).reduce(f64::max)
}

impl RunReport {
    /// A readable table for the terminal.
    pub fn table(&self) -> String {
        let mut s = format!(
            "completed: {}   collisions: {}   simulated {:.1} s in {:.2} s   string gain: {} (vs the first follower: {})\n",
            self.completed,
            self.collisions,
            self.sim_seconds,
            self.wall_seconds,
            self.string_gain
                .map_or("-".to_string(), |g| format!("{g:.2}")),
            self.string_gain_vs_first
                .map_or("-".to_string(), |g| format!("{g:.2}"))
        );
        s.push_str("pos robot  cross-track mean/p95/max (m)  thesis metric mean/median (m)  gap mean/min (m)  e0 mean/steady (m)  spacing err steady/max (m)  sat   fallback lost estops\n");
        for f in &self.followers {
            s.push_str(&format!(
                "{:>3} {:<6} {:>6.3} {:>6.3} {:>6.3}             {:>6.3} {:>6.3}                  {:>6.3} {:>6.3}     {:>6.3} {:>6.3}          {:>6.3} {:>6.3}        {:>4.2}  {:>8} {:>4} {:>6}\n",
                f.position, f.robot, f.cross_track_m.mean, f.cross_track_m.p95, f.cross_track_m.max,
                f.thesis_metric_m.mean, f.thesis_metric_m.median, f.gap_m.mean, f.gap_m.min,
                f.e0_m.mean, f.e0_m.steady_mean, f.spacing_error_m.steady_mean, f.spacing_error_m.max,
                f.saturated_fraction, f.fallback_frames, f.lost_frames, f.estops
            ));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run::{BodyDims, PoseSample, RobotRun, RunSummary};
    use convoy_proto::{FollowerRecord, Pose2, Preset};

    /// Two robots driving +x at `v` with the follower's LiDAR `gap` behind the leader's rear.
    fn straight_pair(v: f64, gap: f64) -> RunData {
        let body = BodyDims::default();
        let axle_to_axle = gap + body.lidar_x_m + body.footprint.rear_m;
        let track = |x0: f64| -> Vec<PoseSample> {
            (0..=600)
                .map(|k| {
                    let t = f64::from(k) * 0.01;
                    PoseSample {
                        t_s: t,
                        pose: Pose2::new(x0 + v * t, 0.0, 0.0),
                    }
                })
                .collect()
        };
        let records = (1..60)
            .map(|k| FollowerRecord {
                time_s: f64::from(k) * 0.1,
                state: FollowerState::Tracking,
                ..FollowerRecord::default()
            })
            .collect();
        RunData {
            robots: vec![
                RobotRun {
                    id: "lead".into(),
                    ground_truth: track(0.0),
                    records: Vec::new(),
                },
                RobotRun {
                    id: "f1".into(),
                    ground_truth: track(-axle_to_axle),
                    records,
                },
            ],
            summary: RunSummary {
                params: Preset::V2.params(),
                body,
                route_done_s: Some(6.0),
                completed: true,
                collisions: 0,
                sim_seconds: 6.0,
                wall_seconds: 0.0,
            },
        }
    }

    #[test]
    fn a_follower_convoy_did_not_drive_is_scored_from_its_ground_truth() {
        let mut run = straight_pair(0.3, 0.5);
        let with_records = compute(&run).followers[0].clone();
        run.robots[1].records.clear();
        let without = compute(&run).followers[0].clone();
        assert!(
            (without.gap_m.mean - 0.5).abs() < 1e-3,
            "{:?}",
            without.gap_m
        );
        assert!((without.gap_m.mean - with_records.gap_m.mean).abs() < 1e-3);
        // The first ground-truth sample (t = 0) has no speed before it: a little off the steps'.
        assert!((without.spacing_error_m.mean - with_records.spacing_error_m.mean).abs() < 0.01);
    }

    #[test]
    fn spacing_error_is_the_gap_against_d0_plus_h_v() {
        let p = Preset::V2.params();
        let h = p.v2.as_ref().map_or(0.0, |v| v.time_headway_s);
        let wanted = p.desired_distance_m + h * 0.3;
        for extra in [0.0, 0.05, -0.04] {
            let r = compute(&straight_pair(0.3, wanted + extra));
            let s = r.followers[0].spacing_error_m;
            assert!((s.mean - extra).abs() < 2e-3, "{extra}: {s:?}");
            assert!((s.steady_mean - extra).abs() < 2e-3, "{extra}: {s:?}");
            assert!((s.max - extra.abs()).abs() < 2e-3, "{extra}: {s:?}");
        }
        // One follower: no pair to compare.
        assert_eq!(compute(&straight_pair(0.3, wanted)).string_gain, None);
        assert_eq!(
            compute(&straight_pair(0.3, wanted)).string_gain_vs_first,
            None
        );
    }

    #[test]
    fn a_camera_that_sees_each_robot_stop_scores_the_line_behind_the_leader() {
        let run = straight_pair(0.3, 0.5);
        let shared = thesis_metric_means(&run, CameraEnd::Shared);
        let own = thesis_metric_means(&run, CameraEnd::Section { before_m: 0.0 });
        let reported = compute(&run).followers[0].thesis_metric_m.mean;
        assert!(
            (shared[0] - reported).abs() < 1e-12,
            "{shared:?} {reported}"
        );
        assert!(own[0] > shared[0], "{own:?} vs {shared:?}");
    }

    #[test]
    fn string_gain_vs_first_is_the_worst_follower_over_the_first() {
        // Consecutive ratios all below 1.2, but the last is 1.44 times the first.
        let peaks = [0.10, 0.12, 0.144, 0.09];
        assert!((string_gain_vs_first(&peaks).unwrap() - 1.44).abs() < 1e-12);
        assert_eq!(string_gain_vs_first(&[0.1]), None);
        assert_eq!(string_gain_vs_first(&[0.2, 0.1]), Some(0.5));
    }

    #[test]
    fn spacing_is_measured_along_the_robot_aheads_own_path() {
        // The leader on a 1 m circle; both followers 5 cm inside it, the second exactly the
        // policy's gap behind the first along their common path. Along the leader's path that
        // gap would read 5 % long (0.05 m per radian turned).
        let body = BodyDims::default();
        let p = Preset::V2.params();
        let (v, r_in) = (0.3, 0.95);
        let h = p.v2.as_ref().map_or(0.0, |x| x.time_headway_s);
        let axle_to_axle = p.desired_distance_m + h * v + body.lidar_x_m + body.footprint.rear_m;
        let circle = |radius: f64, angle0: f64| -> Vec<PoseSample> {
            (0..=2000)
                .map(|k| {
                    let t = f64::from(k) * 0.01;
                    let a = angle0 + v * t / radius;
                    PoseSample {
                        t_s: t,
                        pose: Pose2::new(
                            radius * a.cos(),
                            radius * a.sin(),
                            a + std::f64::consts::FRAC_PI_2,
                        ),
                    }
                })
                .collect()
        };
        let a1 = -0.5;
        let a2 = a1 - axle_to_axle / r_in;
        // From when the second follower drives where the first has been.
        let records: Vec<FollowerRecord> = (40..190)
            .map(|k| FollowerRecord {
                time_s: f64::from(k) * 0.1,
                state: FollowerState::Tracking,
                ..FollowerRecord::default()
            })
            .collect();
        let robot = |id: &str, ground_truth, records| RobotRun {
            id: id.into(),
            ground_truth,
            records,
        };
        let run = RunData {
            robots: vec![
                robot("lead", circle(1.0, 0.0), Vec::new()),
                robot("f1", circle(r_in, a1), records.clone()),
                robot("f2", circle(r_in, a2), records),
            ],
            summary: RunSummary {
                params: p,
                body,
                route_done_s: Some(20.0),
                completed: true,
                collisions: 0,
                sim_seconds: 20.0,
                wall_seconds: 0.0,
            },
        };
        let e = compute(&run).followers[1].spacing_error_m;
        assert!(e.mean.abs() < 0.005 && e.max < 0.01, "{e:?}");
    }

    #[test]
    fn a_line_longer_than_the_loop_behind_the_end_does_not_fit() {
        // 4 m east, 1 m north, 2 m west, then 3 m south across the first leg at (2, 0),
        // 2 m before the end.
        let corners = [(0.0, 0.0), (4.0, 0.0), (4.0, 1.0), (2.0, 1.0), (2.0, -2.0)];
        let mut pts = Vec::new();
        for w in corners.windows(2) {
            let (a, b) = (Vec2::new(w[0].0, w[0].1), Vec2::new(w[1].0, w[1].1));
            for k in 0..100 {
                pts.push(a + (b - a).scale(f64::from(k) / 100.0));
            }
        }
        pts.push(Vec2::new(2.0, -2.0));
        let path = Polyline::new(pts, 0.005);
        let fp = convoy_proto::robot::SMR.footprint;
        // Five robots stand on the last two legs; fourteen reach back over the crossing.
        assert!(standstill_overlaps(&path, 5, 0.76, fp).is_empty());
        let hits = standstill_overlaps(&path, 14, 0.76, fp);
        assert!(!hits.is_empty());
        for h in &hits {
            assert!(h.behind >= h.ahead + 2, "{h:?}");
            assert!(
                Vec2::new(h.x_m, h.y_m).dist(Vec2::new(2.0, 0.0)) < 0.5,
                "{h:?}"
            );
        }
    }
}
