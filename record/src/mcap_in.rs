//! A recording read back from its MCAP: the run's description from the metadata record, the
//! raw inputs (the LaserScan's ranges joined with the JSON inputs), records, odometry, an
//! operator's commands, parameter versions and events from the JSON channels.

use std::collections::HashMap;

use serde::de::DeserializeOwned;

use crate::RecordError;
use crate::channels::METADATA_NAME;
use foxglove::Decode as _;

use crate::model::{
    OdometryColumns, Recording, RobotRecording, RunInfo, ScanInput, TruePose, TruthColumns,
    Versioned,
};
use convoy_proto::wire::OdometryRecord;

fn parse<T: DeserializeOwned>(topic: &str, data: &[u8]) -> Result<T, RecordError> {
    serde_json::from_slice(data).map_err(|e| RecordError::Format(format!("{topic}: {e}")))
}

/// The run's description from the `convoy` metadata record.
fn run_info(bytes: &[u8]) -> Result<RunInfo, RecordError> {
    let summary = mcap::Summary::read(bytes)?
        .ok_or_else(|| RecordError::Format("no summary section: not a finished MCAP".into()))?;
    for index in &summary.metadata_indexes {
        if index.name == METADATA_NAME {
            let m = mcap::read::metadata(bytes, index)?;
            let run = m.metadata.get("run").ok_or_else(|| {
                RecordError::Format(format!("metadata {METADATA_NAME} has no run"))
            })?;
            return parse("metadata", run.as_bytes());
        }
    }
    Err(RecordError::Format(format!(
        "no {METADATA_NAME} metadata: not a convoy recording"
    )))
}

/// `/ROBOT/odometry` as written now (samples in columns) or before (ten samples a message
/// as a list, or one a message).
#[derive(serde::Deserialize)]
#[serde(untagged)]
enum OdometryMessage {
    Columns(OdometryColumns),
    Rows { samples: Vec<OdometryRecord> },
    One(OdometryRecord),
}

/// `/ROBOT/ground_truth` as written now (in columns) or before (ten poses a message as a list).
#[derive(serde::Deserialize)]
#[serde(untagged)]
enum TruthMessage {
    Columns(TruthColumns),
    Rows { samples: Vec<TruePose> },
}

/// The samples of a batch in columns, or why they do not line up.
fn unzip<T>(topic: &str, samples: Option<Vec<T>>) -> Result<Vec<T>, RecordError> {
    samples.ok_or_else(|| RecordError::Format(format!("{topic}: columns of different lengths")))
}

/// How many records each topic of an MCAP holds: its messages, a JSON message of samples in
/// columns (a `time_s` list: odometry, ground truth) counting its samples, as does one with a
/// `samples` list (written before). Every message is read, one at a time.
pub fn sample_counts(bytes: &[u8]) -> Result<std::collections::BTreeMap<String, u64>, RecordError> {
    use serde::de::IgnoredAny;
    #[derive(serde::Deserialize)]
    #[serde(untagged)]
    enum Batched {
        Columns { time_s: Vec<IgnoredAny> },
        Rows { samples: Vec<IgnoredAny> },
    }
    let mut out = std::collections::BTreeMap::new();
    for message in mcap::MessageStream::new(bytes)? {
        let m = message?;
        let topic = m.channel.topic.as_str();
        let n = if m.channel.message_encoding == "json" {
            serde_json::from_slice::<Batched>(&m.data).map_or(1, |b| match b {
                Batched::Columns { time_s: n } | Batched::Rows { samples: n } => n.len() as u64,
            })
        } else {
            1
        };
        *out.entry(topic.to_string()).or_insert(0) += n;
    }
    Ok(out)
}

/// Reads a convoy MCAP (as written by [`crate::mcap_out::write`]).
pub fn read(bytes: &[u8]) -> Result<Recording, RecordError> {
    let info = run_info(bytes)?;
    let mut robots: Vec<RobotRecording> = info
        .robots
        .iter()
        .map(|r| RobotRecording {
            id: r.id.clone(),
            role: r.role,
            to_log_clock_s: r.to_log_clock_s,
            world_from_odom: r.world_from_odom,
            ..RobotRecording::default()
        })
        .collect();
    let index: HashMap<String, usize> = robots
        .iter()
        .enumerate()
        .map(|(k, r)| (r.id.clone(), k))
        .collect();
    let mut rec = Recording {
        footprint: info.footprint,
        lidar_x_m: info.lidar_x_m,
        ..Recording::new(info.run, info.route)
    };
    // Each robot's LaserScan ranges and scan inputs by log time, joined at the end.
    let mut laser: Vec<HashMap<u64, Vec<f64>>> = vec![HashMap::new(); robots.len()];
    let mut inputs: Vec<Vec<(u64, Versioned<ScanInput>)>> = vec![Vec::new(); robots.len()];
    for message in mcap::MessageStream::new(bytes)? {
        let m = message?;
        let topic = m.channel.topic.as_str();
        let data = m.data.as_ref();
        match topic {
            "/params" => rec.params.push(parse(topic, data)?),
            "/events" => rec.events.push(parse(topic, data)?),
            _ => {
                let Some((robot, name)) = topic.trim_start_matches('/').split_once('/') else {
                    continue;
                };
                let Some((k, r)) = index
                    .get(robot)
                    .and_then(|&k| Some((k, robots.get_mut(k)?)))
                else {
                    continue;
                };
                match name {
                    "scan" => {
                        let scan = foxglove::schemas::LaserScan::decode(data)
                            .map_err(|e| RecordError::Format(format!("{topic}: {e}")))?;
                        laser[k].insert(m.log_time, scan.ranges);
                    }
                    "input" => {
                        let value: serde_json::Value = parse(topic, data)?;
                        // Written before the ranges moved to the LaserScan: the whole record.
                        if value.get("ranges_mm").is_some() {
                            r.scans.push(parse(topic, data)?);
                        } else {
                            inputs[k].push((m.log_time, parse(topic, data)?));
                        }
                    }
                    "record" => r.steps.push(parse(topic, data)?),
                    "teleop" => r.teleop.push(parse(topic, data)?),
                    "odometry" => match parse(topic, data)? {
                        OdometryMessage::Columns(c) => {
                            r.odometry.extend(unzip(topic, c.samples())?)
                        }
                        OdometryMessage::Rows { samples } => r.odometry.extend(samples),
                        OdometryMessage::One(o) => r.odometry.push(o),
                    },
                    // Written before as foxglove.PoseInFrame, which has no time of its own.
                    "ground_truth" if m.channel.message_encoding == "json" => {
                        match parse(topic, data)? {
                            TruthMessage::Columns(c) => {
                                r.ground_truth.extend(unzip(topic, c.samples())?);
                            }
                            TruthMessage::Rows { samples } => r.ground_truth.extend(samples),
                        }
                    }
                    _ => {}
                }
            }
        }
    }
    for (k, r) in robots.iter_mut().enumerate() {
        for (t, input) in std::mem::take(&mut inputs[k]) {
            let topic = format!("/{}/input", r.id);
            let ranges = laser[k].get(&t).ok_or_else(|| {
                RecordError::Format(format!("{topic}: no /{}/scan at {t} ns", r.id))
            })?;
            let scan = input.value.join(ranges).ok_or_else(|| {
                RecordError::Format(format!("{topic}: the LaserScan at {t} ns does not fit it"))
            })?;
            r.scans.push(Versioned {
                seq: input.seq,
                param_version: input.param_version,
                value: scan,
            });
        }
    }
    // Log-time order is not seq order where two records share a time.
    for r in &mut robots {
        r.scans.sort_by_key(|s| s.seq);
        r.steps.sort_by_key(|s| s.seq);
        r.teleop.sort_by_key(|c| c.seq);
    }
    rec.robots = robots;
    Ok(rec)
}
