//! The thesis's odometry tables (Tables 5-8) from a run's own logs, no ground truth needed:
//! `thesis`, the rules of the thesis's analysis script (docs/thesis-analysis.md), and `time`,
//! the same three errors matched by timestamp against the leader's path (docs/odometry.md).

use convoy_proto::{Pose2, Vec2};
use serde::Serialize;

use crate::fidelity::{LogError, columns};
use crate::path::{Polyline, resample_by_index};
use crate::run::BodyDims;
use crate::stats::{Summary, mean, quantile_hazen, std};

/// The thesis resamples the second and third followers' tracks to this many points.
pub const THESIS_POINTS: usize = 500;

/// One `full_log` row, as far as the tables need it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FollowerRow {
    pub time_s: f64,
    pub distance_m: f64,
    pub robot: Vec2,
    pub heading_deg: f64,
    /// The target in the robot's odometry frame (the thesis program logs it so:
    /// robot + R(heading) x the LiDAR fix).
    pub centroid_odom: Vec2,
    /// The target in the LiDAR frame (what convoy logs).
    pub centroid_lidar: Vec2,
    pub cluster_size: f64,
}

/// In which frame a full log's `Centroid_X`, `Centroid_Y` are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CentroidFrame {
    /// The thesis program: the robot's odometry frame.
    Odometry,
    /// convoy: the LiDAR frame.
    Lidar,
}

/// Reads a full log (the thesis program's or ours: the same leading columns), its centroid
/// columns in `frame`; both frames are kept, the logged one exactly.
pub fn read_full_log(text: &str, frame: CentroidFrame) -> Result<Vec<FollowerRow>, LogError> {
    let names = [
        "Time",
        "Distance",
        "Robot_X",
        "Robot_Y",
        "Robot_Heading_deg",
        "Centroid_X",
        "Centroid_Y",
        "ClusterSize",
    ];
    Ok(columns(text, &names)?
        .into_iter()
        .map(|c| {
            let robot = Vec2::new(c[2], c[3]);
            let heading_rad = c[4].to_radians();
            let logged = Vec2::new(c[5], c[6]);
            let (centroid_odom, centroid_lidar) = match frame {
                CentroidFrame::Odometry => (logged, (logged - robot).rotate(-heading_rad)),
                CentroidFrame::Lidar => (robot + logged.rotate(heading_rad), logged),
            };
            FollowerRow {
                time_s: c[0],
                distance_m: c[1],
                robot,
                heading_deg: c[4],
                centroid_odom,
                centroid_lidar,
                cluster_size: c[7],
            }
        })
        .collect())
}

/// One sample of mrc's raw log (`x y heading_rad velocity time`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawSample {
    pub pose: Pose2,
    pub time_s: f64,
}

/// Reads mrc's raw odometry log (the thesis's `logN`, our `odometry.log`).
pub fn read_raw_log(text: &str) -> Result<Vec<RawSample>, LogError> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            let cols: Vec<f64> = l
                .split_whitespace()
                .map(str::parse)
                .collect::<Result<_, _>>()
                .map_err(|_| LogError::Row {
                    line: i + 1,
                    message: format!("{l:?} is not five numbers"),
                })?;
            let [x, y, th, _, t] = cols[..] else {
                return Err(LogError::Row {
                    line: i + 1,
                    message: format!("{} columns, expected x y heading velocity time", cols.len()),
                });
            };
            Ok(RawSample {
                pose: Pose2::new(x, y, th),
                time_s: t,
            })
        })
        .collect()
}

/// One robot's logs in a run; the leader has no full log.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RobotLogs {
    pub id: String,
    pub full: Option<Vec<FollowerRow>>,
    pub raw: Option<Vec<RawSample>>,
}

/// How the errors are matched.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// The thesis's script: normalised sample index, its own frames and filters.
    Thesis,
    /// By timestamp, each follower placed at the start line, the leader's path the reference.
    Time,
}

/// Which error a row is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Table {
    /// Table 5, E^robot.
    Robot,
    /// Table 6, E^centroid.
    Centroid,
    /// Table 7, E^{r->c}.
    RobotToCentroid,
    /// Table 8: each robot's log against the leader's, all driving the leader's program.
    LeaderProgram,
}

/// One table row: mean, std (N - 1), min, max, median, Q1, Q3 (MATLAB's quantile), rounded to
/// 3 decimals.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    pub table: Table,
    pub robot: String,
    /// What it was compared with.
    pub reference: String,
    pub points: usize,
    #[serde(flatten)]
    pub summary: Summary,
}

/// Why the tables cannot be computed.
#[derive(Debug, thiserror::Error)]
pub enum OdometryError {
    #[error("{0} has no {1}")]
    Missing(String, &'static str),
    #[error("{0}: no rows left after the thesis's filters")]
    Empty(String),
}

fn row(table: Table, robot: &str, reference: &str, errors: &[f64]) -> Row {
    let mut s: Vec<f64> = errors.iter().copied().filter(|e| e.is_finite()).collect();
    s.sort_by(f64::total_cmp);
    Row {
        table,
        robot: robot.to_string(),
        reference: reference.to_string(),
        points: s.len(),
        summary: Summary {
            mean: mean(&s),
            std: std(&s),
            min: s.first().copied().unwrap_or(0.0),
            max: s.last().copied().unwrap_or(0.0),
            median: quantile_hazen(&s, 0.5),
            q1: quantile_hazen(&s, 0.25),
            q3: quantile_hazen(&s, 0.75),
        }
        .rounded(),
    }
}

/// Point-by-point distances of two tracks resampled to `n` points over their index.
fn index_errors(a: &[Vec2], b: &[Vec2], n: usize) -> Vec<f64> {
    let (ra, rb) = (resample_by_index(a, n), resample_by_index(b, n));
    ra.iter().zip(&rb).map(|(p, q)| (*p - *q).norm()).collect()
}

fn positions(raw: &[RawSample], drop_origin: bool) -> Vec<Vec2> {
    raw.iter()
        .map(|s| s.pose.position())
        .filter(|p| !(drop_origin && p.x == 0.0 && p.y == 0.0))
        .collect()
}

fn raw_of(r: &RobotLogs) -> Result<&[RawSample], OdometryError> {
    r.raw
        .as_deref()
        .ok_or_else(|| OdometryError::Missing(r.id.clone(), "raw odometry log"))
}

/// A follower's robot and centroid tracks in the thesis script's frame (rule 3).
fn thesis_tracks(
    robot: &RobotLogs,
    position: usize,
) -> Result<(Vec<Vec2>, Vec<Vec2>), OdometryError> {
    let full = robot
        .full
        .as_deref()
        .ok_or_else(|| OdometryError::Missing(robot.id.clone(), "full log"))?;
    let bad = |v: f64| v == -1.0 || v == -1000.0;
    let kept: Vec<&FollowerRow> = full
        .iter()
        .filter(|r| r.distance_m != -1.0 && r.cluster_size != -1.0)
        .filter(|r| !(r.robot.x == 0.0 && r.robot.y == 0.0))
        .filter(|r| position < 2 || !(bad(r.centroid_odom.x) || bad(r.centroid_odom.y)))
        .collect();
    let first = kept
        .first()
        .ok_or_else(|| OdometryError::Empty(robot.id.clone()))?;
    let theta = first.heading_deg.to_radians();
    let v = first.centroid_odom.rotate(theta);
    let robot_track = kept.iter().map(|r| r.robot.rotate(theta) - v).collect();
    let centroid_track = kept
        .iter()
        .map(|r| r.centroid_odom.rotate(theta) - v)
        .collect();
    Ok((robot_track, centroid_track))
}

/// Tables 5-7 by the thesis's rules; `robots` in convoy order, the leader first.
pub fn thesis_tables(robots: &[RobotLogs]) -> Result<Vec<Row>, OdometryError> {
    let leader = robots
        .first()
        .ok_or_else(|| OdometryError::Missing("the run".into(), "robots"))?;
    let mut rows = Vec::new();
    for (k, r) in robots.iter().enumerate().skip(1) {
        let (track, centroid) = thesis_tracks(r, k)?;
        let points = |reference_len: usize| {
            if k == 1 {
                track.len().min(reference_len)
            } else {
                THESIS_POINTS
            }
        };
        // Table 5: the first two followers against the leader's log, the third and later
        // against their predecessor's (as the script did).
        let robot_ref = if k <= 2 { leader } else { &robots[k - 1] };
        let reference = positions(raw_of(robot_ref)?, true);
        let errors = index_errors(&track, &reference, points(reference.len()));
        rows.push(row(Table::Robot, &r.id, &robot_ref.id, &errors));
        let predecessor = &robots[k - 1];
        let reference = positions(raw_of(predecessor)?, true);
        let errors = index_errors(&centroid, &reference, points(reference.len()));
        rows.push(row(Table::Centroid, &r.id, &predecessor.id, &errors));
        let errors = index_errors(&track, &centroid, points(centroid.len()));
        let own = format!("{} centroid", r.id);
        rows.push(row(Table::RobotToCentroid, &r.id, &own, &errors));
    }
    Ok(rows)
}

/// Table 8: each robot's raw log against the first's (all driving the leader's program),
/// every row kept, N = the shorter log. Mean, std, min, max and median.
pub fn leader_program_table(robots: &[RobotLogs]) -> Result<Vec<Row>, OdometryError> {
    let reference = robots
        .first()
        .ok_or_else(|| OdometryError::Missing("the run".into(), "robots"))?;
    let ref_track = positions(raw_of(reference)?, false);
    robots
        .iter()
        .skip(1)
        .map(|r| {
            let track = positions(raw_of(r)?, false);
            let errors = index_errors(&track, &ref_track, track.len().min(ref_track.len()));
            Ok(row(Table::LeaderProgram, &r.id, &reference.id, &errors))
        })
        .collect()
}

/// A raw log's pose at `t_s`, linear between samples (None outside it).
fn pose_at(raw: &[RawSample], t_s: f64) -> Option<Pose2> {
    let i = raw.partition_point(|s| s.time_s <= t_s);
    let (a, b) = (raw.get(i.checked_sub(1)?)?, raw.get(i)?);
    let f = ((t_s - a.time_s) / (b.time_s - a.time_s).max(1e-9)).clamp(0.0, 1.0);
    let p = a.pose.position() + (b.pose.position() - a.pose.position()).scale(f);
    let h = a.pose.heading_rad
        + convoy_proto::geom::wrap_angle(b.pose.heading_rad - a.pose.heading_rad) * f;
    Some(Pose2::new(p.x, p.y, h))
}

/// Tables 5-7 matched by time: every robot placed at the start line (the leader at its log's
/// origin, each follower behind the robot ahead by its first fix); E^robot is a follower's
/// distance to the leader's path driven up to that time, E^centroid the distance from its fix
/// of the robot ahead to where that robot's own odometry puts its rear edge at the same time,
/// E^{r->c} the distance from the follower to its fix.
pub fn time_tables(robots: &[RobotLogs], body: &BodyDims) -> Result<Vec<Row>, OdometryError> {
    let leader = robots
        .first()
        .ok_or_else(|| OdometryError::Missing("the run".into(), "robots"))?;
    let leader_raw = raw_of(leader)?;
    let mut starts = vec![Pose2::default()];
    let mut rows = Vec::new();
    for (k, r) in robots.iter().enumerate().skip(1) {
        let full = r
            .full
            .as_deref()
            .ok_or_else(|| OdometryError::Missing(r.id.clone(), "full log"))?;
        let kept: Vec<&FollowerRow> = full
            .iter()
            .filter(|x| x.distance_m >= 0.0 && x.cluster_size > 0.0)
            .collect();
        let first = kept
            .first()
            .ok_or_else(|| OdometryError::Empty(r.id.clone()))?;
        let start = body.start_behind(starts[k - 1], first.centroid_lidar);
        starts.push(start);
        let ahead = &robots[k - 1];
        let ahead_raw = raw_of(ahead)?;
        let (mut e_robot, mut e_centroid, mut e_rc) = (Vec::new(), Vec::new(), Vec::new());
        for x in &kept {
            let me = start.compose(Pose2::new(x.robot.x, x.robot.y, x.heading_deg.to_radians()));
            let fix = me.transform(Vec2::new(body.lidar_x_m, 0.0) + x.centroid_lidar);
            let driven: Vec<Vec2> = leader_raw
                .iter()
                .take_while(|s| s.time_s <= x.time_s)
                .map(|s| s.pose.position())
                .collect();
            if driven.len() >= 2 {
                e_robot.push(Polyline::new(driven, 0.0).distance(me.position()));
            }
            if let Some(p) = pose_at(ahead_raw, x.time_s) {
                let rear = starts[k - 1]
                    .compose(p)
                    .transform(Vec2::new(-body.footprint.rear_m, 0.0));
                e_centroid.push((fix - rear).norm());
            }
            e_rc.push((fix - me.position()).norm());
        }
        rows.push(row(Table::Robot, &r.id, &leader.id, &e_robot));
        rows.push(row(Table::Centroid, &r.id, &ahead.id, &e_centroid));
        rows.push(row(
            Table::RobotToCentroid,
            &r.id,
            &format!("{} fix", r.id),
            &e_rc,
        ));
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hazen_quantiles_are_matlabs() {
        // MATLAB: quantile([1 2 3 4], [0.25 0.5 0.75]) = 1.5 2.5 3.5.
        let s = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(quantile_hazen(&s, 0.25), 1.5);
        assert_eq!(quantile_hazen(&s, 0.5), 2.5);
        assert_eq!(quantile_hazen(&s, 0.75), 3.5);
        assert_eq!(quantile_hazen(&s, 0.0), 1.0);
        assert_eq!(quantile_hazen(&[7.0], 0.3), 7.0);
    }

    #[test]
    fn rounding_is_half_away_from_zero() {
        assert_eq!(crate::stats::round3(0.0125), 0.013);
        assert_eq!(crate::stats::round3(-0.0125), -0.013);
    }

    #[test]
    fn garbage_raw_logs_are_refused_naming_the_line() {
        let e = read_raw_log("0 0 0 0 1\nnot a log\n").map(|_| ());
        assert!(e.is_err_and(|e| e.to_string().contains("line 2")));
    }
}
