//! A run's recording from the store (for `run.mcap` and the analysis): each robot's raw scans,
//! steps and odometry with the clock offset to the server and its start-line alignment, and
//! the run's parameter versions and events.

use convoy_analysis::BodyDims;
use convoy_proto::wire::{RecordBody, Role, SeqRecord, StreamKind};
use convoy_proto::{Pose2, Vec2};
use convoy_record::{ParamVersion, RecordedEvent, Recording, RobotRecording, Versioned};

use crate::error::ApiError;
use crate::model::RunRow;
use crate::{Shared, runs};

/// The records of one stream whose body `pick` takes, with their seq and version.
pub(crate) fn versioned<T>(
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

/// The run's recording; without `with_scans` the raw scans (the bulk of it) are left out.
pub async fn recording(s: &Shared, run: &RunRow, with_scans: bool) -> Result<Recording, ApiError> {
    let body = BodyDims::default();
    let offsets: std::collections::HashMap<String, f64> = s
        .store
        .robots()
        .await?
        .into_iter()
        .filter_map(|r| Some((r.id, r.clock_offset_s?)))
        .collect();
    let mut rec = Recording::new(run.id.clone(), runs::route_text(&run.route).to_string());
    rec.footprint = body.footprint;
    rec.lidar_x_m = body.lidar_x_m;
    let mut start = Pose2::default();
    for (i, id) in run.order.iter().enumerate() {
        let stream = |k| s.store.records(run.id.clone(), id.clone(), k);
        let steps = versioned(stream(StreamKind::Step).await?, |b| match b {
            RecordBody::Step { step } => Some(step),
            _ => None,
        });
        let odometry = stream(StreamKind::Odometry)
            .await?
            .into_iter()
            .filter_map(|r| match r.body {
                RecordBody::Odometry { odometry } => Some(odometry),
                _ => None,
            })
            .collect();
        let scans = if with_scans {
            versioned(stream(StreamKind::Scan).await?, |b| match b {
                RecordBody::Scan { scan } => Some(*scan),
                _ => None,
            })
        } else {
            Vec::new()
        };
        if i > 0 {
            // The robot ahead's rear edge as this follower first saw it.
            if let Some(first) = steps.iter().find(|r| r.value.cluster_size > 0) {
                let fix = Vec2::new(first.value.centroid_x_m, first.value.centroid_y_m);
                start = body.start_behind(start, fix);
            }
        }
        rec.robots.push(RobotRecording {
            id: id.clone(),
            role: Some(if i == 0 { Role::Leader } else { Role::Follower }),
            to_log_clock_s: -offsets.get(id).copied().unwrap_or(0.0),
            world_from_odom: start,
            scans,
            steps,
            odometry,
            ground_truth: Vec::new(),
        });
    }
    rec.params = s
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
    rec.events = s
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
    Ok(rec)
}

/// The run as MCAP bytes, built off the async threads.
pub async fn mcap_bytes(s: &Shared, run: &RunRow) -> Result<Vec<u8>, ApiError> {
    mcap_of(recording(s, run, true).await?).await
}

/// A recording as MCAP bytes, built off the async threads.
pub async fn mcap_of(rec: Recording) -> Result<Vec<u8>, ApiError> {
    tokio::task::spawn_blocking(move || {
        convoy_record::mcap_out::write(&rec, std::io::Cursor::new(Vec::new()))
            .map(std::io::Cursor::into_inner)
            .map_err(|e| ApiError::Internal(e.to_string()))
    })
    .await
    .map_err(|e| ApiError::Internal(e.to_string()))?
}
