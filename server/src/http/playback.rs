//! A run for the dashboard's replay: each robot's pose (odometry placed at the start line),
//! speed, gap and follower state at 10 Hz on the server's clock, and the timeline's markers
//! (parameter pushes, e-stops and other events, fallback and lost frames).

use axum::Json;
use axum::extract::{Path, State};
use convoy_proto::{FollowerState, Pose2};
use convoy_record::RobotRecording;
use serde::Serialize;
use utoipa::ToSchema;

use crate::error::ApiError;
use crate::services::recording;
use crate::services::runs;
use crate::state::Shared;

/// mrc logs odometry at 100 Hz; the replay draws every tenth sample.
const ODOMETRY_EVERY: usize = 10;

/// One robot at one moment of the run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, ToSchema)]
pub struct PlaybackSample {
    /// Seconds since the run's first sample.
    pub t_s: f64,
    pub pose: Pose2,
    pub speed_mps: f64,
    /// The follower's measured gap to the robot ahead at its latest step (None: the leader,
    /// or no target).
    pub gap_m: Option<f64>,
    pub state: Option<FollowerState>,
}

#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct PlaybackRobot {
    pub id: String,
    pub samples: Vec<PlaybackSample>,
}

/// A moment on the timeline worth a mark.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct PlaybackMarker {
    pub t_s: f64,
    /// `params`, `estop`, `fallback`, `lost`, or another event's kind.
    pub kind: String,
    pub robot: Option<String>,
    pub label: String,
}

/// `GET /api/runs/{id}/playback`.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct Playback {
    pub run: String,
    /// The first sample's time (server clock, Unix seconds); every `t_s` counts from it.
    pub start_s: f64,
    pub duration_s: f64,
    pub robots: Vec<PlaybackRobot>,
    pub markers: Vec<PlaybackMarker>,
}

fn samples(r: &RobotRecording, t0: f64) -> (Vec<PlaybackSample>, Vec<PlaybackMarker>) {
    let mut out = Vec::new();
    let mut markers = Vec::new();
    let mut step = 0;
    let mut last_state = None;
    for o in r.odometry.iter().step_by(ODOMETRY_EVERY) {
        // The latest step at or before this sample.
        while r
            .steps
            .get(step + 1)
            .is_some_and(|s| s.value.time_s <= o.time_s)
        {
            step += 1;
        }
        let s = r.steps.get(step).filter(|s| s.value.time_s <= o.time_s);
        let t_s = o.time_s + r.to_log_clock_s - t0;
        let state = s.map(|s| s.value.state);
        if let Some(st @ (FollowerState::Fallback | FollowerState::Lost)) = state
            && last_state != state
        {
            markers.push(PlaybackMarker {
                t_s,
                kind: st.as_str().to_string(),
                robot: Some(r.id.clone()),
                label: format!("{} {}", r.id, st.as_str()),
            });
        }
        last_state = state;
        out.push(PlaybackSample {
            t_s,
            pose: r.world_from_odom.compose(o.pose),
            speed_mps: o.velocity_mps,
            gap_m: s.and_then(|s| (s.value.distance_m >= 0.0).then_some(s.value.distance_m)),
            state,
        });
    }
    (out, markers)
}

/// A run's replay: every robot's track and the timeline's markers.
#[utoipa::path(get, path = "/api/runs/{id}/playback", tag = "logs", params(("id" = String, Path)),
    responses((status = 200, body = Playback),
        (status = 401, body = crate::model::ErrorBody), (status = 404, body = crate::model::ErrorBody)))]
pub async fn playback(
    State(s): State<Shared>,
    Path(id): Path<String>,
) -> Result<Json<Playback>, ApiError> {
    let run = runs::find_run(s.store(), &id).await?;
    let rec = recording::recording(&s, &run).await?;
    let t0 = rec
        .robots
        .iter()
        .filter_map(|r| r.odometry.first().map(|o| o.time_s + r.to_log_clock_s))
        .fold(f64::INFINITY, f64::min);
    let t0 = if t0.is_finite() { t0 } else { 0.0 };
    let mut robots = Vec::new();
    let mut markers = Vec::new();
    for r in &rec.robots {
        let (samples, m) = samples(r, t0);
        markers.extend(m);
        robots.push(PlaybackRobot {
            id: r.id.clone(),
            samples,
        });
    }
    markers.extend(rec.params.iter().map(|p| PlaybackMarker {
        t_s: p.time_s - t0,
        kind: "params".into(),
        robot: p.robot.clone(),
        label: format!("parameters v{}", p.version),
    }));
    markers.extend(rec.events.iter().map(|e| PlaybackMarker {
        t_s: e.time_s - t0,
        kind: e.kind.as_str().to_string(),
        robot: e.robot.clone(),
        label: if e.detail.is_empty() {
            e.kind.as_str().to_string()
        } else {
            format!("{}: {}", e.kind.as_str(), e.detail)
        },
    }));
    markers.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    let duration_s = robots
        .iter()
        .filter_map(|r| r.samples.last().map(|s| s.t_s))
        .fold(0.0, f64::max);
    Ok(Json(Playback {
        run: id,
        start_s: t0,
        duration_s,
        robots,
        markers,
    }))
}
