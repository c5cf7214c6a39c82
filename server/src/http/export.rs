//! Downloads: per robot `full_log.csv` and `control_log.csv` (thesis columns, then `seq` and
//! `param_version`), the mrc-format `odometry.log`, `events.jsonl`, `logs.zip` with `run.json`,
//! and the analysis report computed from the stored records.

use std::io::Write;

use axum::body::Body;
use axum::extract::rejection::QueryRejection;
use axum::extract::{Path, Query, State};
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use convoy_analysis::{BodyDims, PoseSample, RobotRun, RunData, RunSummary, report};
use convoy_proto::FollowerParams;
use convoy_proto::FollowerRecord;
use convoy_record::mcap_out::{NoSeek, RunWriter};
use serde::Deserialize;
use serde_json::{Value, json};
use utoipa::IntoParams;

use crate::error::ApiError;
use crate::http::body_pipe::{self, PipeError};
use crate::model::RunRow;
use crate::model::RunState;
use crate::services::record_state::{self, RecordsState, RecordsView};
use crate::services::recording;
use crate::services::recording::{RunMerge, RunMessage};
use crate::services::robot_logs::{LogFile, Spill};
use crate::services::runs;
use crate::state::Shared;
use crate::store::Store;

pub async fn robot_file_text(
    s: &Shared,
    run: &str,
    robot: &str,
    file: &str,
) -> Result<String, ApiError> {
    let Some(file) = LogFile::parse(file) else {
        return Err(ApiError::NotFound(format!(
            "no file {file}; there are full_log.csv, control_log.csv, odometry.log"
        )));
    };
    Ok(match file {
        LogFile::Full | LogFile::Control => {
            file.text(&recording::steps_of(s, run, robot).await?, &[])
        }
        LogFile::Odometry => file.text(&[], &recording::odometry_of(s, run, robot).await?),
    })
}

/// A download named `name`: its bytes, or a body written while it is sent.
fn attachment(name: &str, mime: &'static str, body: impl Into<Body>) -> Response {
    (
        [
            (header::CONTENT_TYPE, mime.to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{name}\""),
            ),
        ],
        body.into(),
    )
        .into_response()
}

/// One robot's log file of a run: `full_log.csv`, `control_log.csv` (the thesis's columns,
/// then ours) or `odometry.log` (mrc's log format).
#[utoipa::path(get, path = "/api/runs/{id}/robots/{robot}/{file}", tag = "logs",
    params(("id" = String, Path), ("robot" = String, Path),
        ("file" = String, Path, description = "full_log.csv, control_log.csv or odometry.log")),
    responses((status = 200, content_type = "text/csv", body = String),
        (status = 401, body = crate::model::ErrorBody), (status = 404, body = crate::model::ErrorBody)))]
pub async fn robot_file(
    State(s): State<Shared>,
    Path((id, robot, file)): Path<(String, String, String)>,
) -> Result<Response, ApiError> {
    let run = runs::find_run(s.store(), &id).await?;
    if !run.order.contains(&robot) {
        return Err(ApiError::NotFound(format!(
            "robot {robot} is not in run {id}"
        )));
    }
    let text = robot_file_text(&s, &id, &robot, &file).await?;
    let mime = if file.ends_with(".csv") {
        "text/csv"
    } else {
        "text/plain"
    };
    Ok(attachment(&file, mime, text.into_bytes()))
}

async fn events_text(store: &Store, id: &str) -> Result<String, ApiError> {
    Ok(store
        .events(Some(id.to_string()))
        .await?
        .into_iter()
        .map(|e| serde_json::to_string(&e).unwrap_or_default() + "\n")
        .collect())
}

/// A run's events, one JSON object a line.
#[utoipa::path(get, path = "/api/runs/{id}/events.jsonl", tag = "logs", params(("id" = String, Path)),
    responses((status = 200, content_type = "application/x-ndjson", body = String),
        (status = 401, body = crate::model::ErrorBody), (status = 404, body = crate::model::ErrorBody)))]
pub async fn events_jsonl(
    State(store): State<Store>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    runs::find_run(&store, &id).await?;
    Ok(attachment(
        "events.jsonl",
        "application/x-ndjson",
        events_text(&store, &id).await?.into_bytes(),
    ))
}

/// Every event of the hall and of every run, one JSON object a line: the whole audit trail
/// (logins, e-stops and their clearing, tokens added) with each run's own events.
#[utoipa::path(get, path = "/api/events.jsonl", tag = "logs",
    responses((status = 200, content_type = "application/x-ndjson", body = String),
        (status = 401, body = crate::model::ErrorBody)))]
pub async fn hall_events_jsonl(State(store): State<Store>) -> Result<Response, ApiError> {
    let text: String = store
        .events(None)
        .await?
        .into_iter()
        .map(|e| serde_json::to_string(&e).unwrap_or_default() + "\n")
        .collect();
    Ok(attachment(
        "events.jsonl",
        "application/x-ndjson",
        text.into_bytes(),
    ))
}

/// A download's `?wait=S`: hold it until the run's record is complete, or S seconds.
#[derive(Debug, Clone, Copy, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct DownloadQuery {
    /// Seconds to wait at most for the run's record to be complete (0 to 120; held 20 s at
    /// most, so the answer comes within the server's 30 s request timeout).
    #[param(minimum = 0, maximum = 120)]
    pub wait: Option<f64>,
}

/// The run's records state for a download, found before anything is read (so a download
/// that says `complete` holds everything): at once, or after waiting as `?wait=S` asks.
async fn download_state(
    s: &Shared,
    run: &RunRow,
    q: Result<Query<DownloadQuery>, QueryRejection>,
) -> Result<RecordsState, ApiError> {
    let Query(q) =
        q.map_err(|e| ApiError::invalid(format!("bad query: {}", e.body_text()), Some("wait")))?;
    match q.wait {
        None => Ok(record_state::of_run(s, run).await?),
        Some(w) if w.is_finite() && (0.0..=record_state::WAIT_MAX_S).contains(&w) => {
            Ok(record_state::wait_complete(s, run, w).await?)
        }
        Some(w) => Err(ApiError::invalid(
            format!(
                "wait must be 0 to {} seconds, not {w}",
                record_state::WAIT_MAX_S
            ),
            Some("wait"),
        )),
    }
}

/// `run.json`: order, route, parameter history, clock offsets, and the records state the
/// download was made in.
pub async fn run_json(
    store: &Store,
    run: &RunRow,
    records: &RecordsState,
) -> Result<Value, ApiError> {
    let offsets: serde_json::Map<String, Value> = store
        .robots()
        .await?
        .into_iter()
        .filter(|r| run.order.contains(&r.id))
        .map(|r| (r.id, json!(r.clock_offset_s)))
        .collect();
    Ok(json!({
        "id": run.id, "state": run.state, "order": run.order, "route": runs::route_text(&run.route),
        "preset": run.preset, "created_at": run.created_at, "started_at": run.started_at, "finished_at": run.finished_at,
        "params_history": store.params_history(run.id.clone()).await?, "clock_offsets_s": offsets,
        "records": RecordsView::from(records.clone()),
    }))
}

/// A download written while it is sent, with its records state in the `X-Convoy-Records`
/// header.
fn streamed(name: &str, mime: &'static str, body: Body, state: &RecordsState) -> Response {
    let mut r = attachment(name, mime, body);
    if let Ok(v) = HeaderValue::from_str(&state.header_value()) {
        r.headers_mut().insert(record_state::HEADER, v);
    }
    r
}

/// Every message of the run onto `mcap` in log-time order, each step and odometry sample
/// also onto `spill` if there is one.
fn write_run<W: Write + Send + 'static>(
    merge: &mut RunMerge,
    mcap: &mut RunWriter<NoSeek<W>>,
    mut spill: Option<&mut Spill>,
) -> Result<(), PipeError> {
    while let Some((t, m)) = merge.next_message()? {
        mcap.log(t, m.item());
        if let Some(spill) = spill.as_deref_mut() {
            match &m {
                RunMessage::Step(k, step) => spill.step(*k, step)?,
                RunMessage::Odometry(k, o) => spill.odometry(*k, o)?,
                _ => {}
            }
        }
    }
    Ok(())
}

/// Every log of a run in one zip: run.json, events.jsonl, run.mcap and each robot's files,
/// written while it is sent. Its records state (complete, or what is still missing) is in
/// run.json and the `X-Convoy-Records` header; `?wait=S` holds it until complete or S
/// seconds.
#[utoipa::path(get, path = "/api/runs/{id}/logs.zip", tag = "logs", params(("id" = String, Path), DownloadQuery),
    responses((status = 200, content_type = "application/zip", body = Vec<u8>),
        (status = 401, body = crate::model::ErrorBody), (status = 404, body = crate::model::ErrorBody),
        (status = 422, body = crate::model::ErrorBody)))]
pub async fn logs_zip(
    State(s): State<Shared>,
    Path(id): Path<String>,
    q: Result<Query<DownloadQuery>, QueryRejection>,
) -> Result<Response, ApiError> {
    let run = runs::find_run(s.store(), &id).await?;
    let state = download_state(&s, &run, q).await?;
    let run = runs::find_run(s.store(), &id).await?;
    let head = vec![
        (
            "run.json",
            serde_json::to_string_pretty(&run_json(s.store(), &run, &state).await?)
                .unwrap_or_default()
                .into_bytes(),
        ),
        (
            "events.jsonl",
            events_text(s.store(), &id).await?.into_bytes(),
        ),
    ];
    let plan = recording::plan(&s, &run).await?;
    let mut merge = RunMerge::new(s.store.clone(), &plan, tokio::runtime::Handle::current());
    let body = body_pipe::pipe(format!("{id}/logs.zip"), move |out| {
        let deflated = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Deflated);
        let mut zip = zip::ZipWriter::new_stream(out);
        for (name, bytes) in head {
            zip.start_file(name, deflated)?;
            zip.write_all(&bytes)?;
        }
        // Already zstd-compressed; zip64 in case a long run of many robots passes 4 GiB.
        let stored = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Stored)
            .large_file(true);
        zip.start_file("run.mcap", stored)?;
        let ids: Vec<String> = plan.info.robots.iter().map(|r| r.id.clone()).collect();
        // Each robot's records are read once, for its files and run.mcap alike: the files of
        // one download agree with each other even while records still arrive.
        let mut spill = Spill::new(&ids)?;
        let mut mcap = RunWriter::streaming(zip, &plan.info, &[])?;
        write_run(&mut merge, &mut mcap, Some(&mut spill))?;
        let mut zip = mcap.finish()?.into_inner();
        for (name, mut file) in spill.into_files()? {
            zip.start_file(name, deflated)?;
            std::io::copy(&mut file, &mut zip)?;
        }
        Ok(zip.finish()?.into_inner().finish()?)
    });
    Ok(streamed(
        &format!("{id}-logs.zip"),
        "application/zip",
        body,
        &state,
    ))
}

/// The run report from stored odometry and steps. Without ground truth, each robot's odometry
/// is placed on the start line: the leader at the origin, each follower where its first LiDAR
/// fix of the robot ahead puts it. Times are moved onto the server's clock by the offsets.
pub async fn analysis_data(s: &Shared, run: &RunRow) -> Result<RunData, ApiError> {
    let (_, params): (u32, FollowerParams) = runs::current_params(s.store(), &run.id, None).await?;
    let rec = recording::recording(s, run).await?;
    let mut robots: Vec<RobotRun> = rec
        .robots
        .into_iter()
        .map(|r| RobotRun {
            ground_truth: r
                .odometry
                .iter()
                .map(|o| PoseSample {
                    t_s: o.time_s + r.to_log_clock_s,
                    pose: r.world_from_odom.compose(o.pose),
                })
                .collect(),
            records: r
                .steps
                .into_iter()
                .map(|s| FollowerRecord {
                    time_s: s.value.time_s + r.to_log_clock_s,
                    ..s.value
                })
                .collect(),
            id: r.id,
        })
        .collect();
    let t0 = robots
        .iter()
        .filter_map(|r| r.ground_truth.first().map(|g| g.t_s))
        .fold(f64::INFINITY, f64::min);
    let t0 = if t0.is_finite() { t0 } else { 0.0 };
    for r in &mut robots {
        r.ground_truth.iter_mut().for_each(|g| g.t_s -= t0);
        r.records.iter_mut().for_each(|x| x.time_s -= t0);
    }
    let end = robots
        .iter()
        .filter_map(|r| r.ground_truth.last().map(|g| g.t_s))
        .fold(0.0, f64::max);
    Ok(RunData {
        robots,
        summary: RunSummary {
            params,
            body: BodyDims {
                footprint: rec.footprint,
                lidar_x_m: rec.lidar_x_m,
            },
            route_done_s: None,
            completed: run.state == RunState::Finished,
            collisions: 0,
            sim_seconds: end,
            wall_seconds: run
                .finished_at
                .zip(run.started_at)
                .map_or(0.0, |(f, st)| f - st),
        },
    })
}

/// The run as MCAP (Foxglove schemas): every robot's scans, transforms, records, the
/// parameter versions and events on the server's clock, written while it is sent. Its records
/// state is in the `X-Convoy-Records` header; `?wait=S` holds it until complete or S seconds.
#[utoipa::path(get, path = "/api/runs/{id}/run.mcap", tag = "logs", params(("id" = String, Path), DownloadQuery),
    responses((status = 200, content_type = "application/octet-stream", body = Vec<u8>),
        (status = 401, body = crate::model::ErrorBody), (status = 404, body = crate::model::ErrorBody),
        (status = 422, body = crate::model::ErrorBody)))]
pub async fn run_mcap(
    State(s): State<Shared>,
    Path(id): Path<String>,
    q: Result<Query<DownloadQuery>, QueryRejection>,
) -> Result<Response, ApiError> {
    let run = runs::find_run(s.store(), &id).await?;
    let state = download_state(&s, &run, q).await?;
    let run = runs::find_run(s.store(), &id).await?;
    let plan = recording::plan(&s, &run).await?;
    let mut merge = RunMerge::new(s.store.clone(), &plan, tokio::runtime::Handle::current());
    let body = body_pipe::pipe(format!("{id}/run.mcap"), move |out| {
        let mut mcap = RunWriter::streaming(out, &plan.info, &[])?;
        write_run(&mut merge, &mut mcap, None)?;
        Ok(mcap.finish()?.into_inner().finish()?)
    });
    Ok(streamed(
        "run.mcap",
        "application/octet-stream",
        body,
        &state,
    ))
}

/// The analysis tables of a run (cross-track and the thesis metric per convoy position), from
/// its odometry aligned at the start line.
#[utoipa::path(get, path = "/api/runs/{id}/analysis", tag = "logs", params(("id" = String, Path)),
    responses((status = 200, body = Object),
        (status = 401, body = crate::model::ErrorBody), (status = 404, body = crate::model::ErrorBody)))]
pub async fn analysis(
    State(s): State<Shared>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let run = runs::find_run(s.store(), &id).await?;
    let data = analysis_data(&s, &run).await?;
    Ok(axum::Json(
        json!({"source": "odometry aligned at the start line", "report": report::compute(&data)}),
    )
    .into_response())
}
