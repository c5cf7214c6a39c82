//! A run directory (`convoy sim --out DIR`, `convoy sim serve --out DIR`): `run.json` (with the
//! world's walls and the contacts) plus per robot `ROBOT/` with `full_log.csv`,
//! `control_log.csv` (followers run by convoy), `odometry.log` and `ground_truth.csv`.

use std::fs;
use std::io::{BufWriter, Write};
use std::path::Path;

use convoy_proto::log::{CONTROL_LOG_HEADER, FULL_LOG_HEADER, GROUND_TRUTH_HEADER};
use convoy_proto::{FollowerRecord, Pose2};
use serde::{Deserialize, Serialize};

use crate::run::{PoseSample, RobotRun, RunData, RunSummary};

/// An error reading or writing a run directory, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum RunDirError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Format { path: String, message: String },
}

/// `run.json`: what cannot be read back from the CSVs.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunMeta {
    pub order: Vec<String>,
    pub route: String,
    pub preset: String,
    pub seed: u64,
    #[serde(flatten)]
    pub summary: RunSummary,
    /// The world's walls, each `[x0, y0, x1, y1]` in the world frame (m).
    #[serde(default)]
    pub walls_m: Vec<[f64; 4]>,
    /// Every contact that began, in time order.
    #[serde(default)]
    pub contacts: Vec<ContactRow>,
    /// Whether the followers were convoy's, with `full_log.csv` and `control_log.csv`; not
    /// when programs of their own drove the robots (`sim serve --out`).
    #[serde(default = "follower_logs_by_default")]
    pub follower_logs: bool,
}

fn follower_logs_by_default() -> bool {
    true
}

/// A contact that began: `robot` with another robot, or with a wall (`with` none).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ContactRow {
    pub time_s: f64,
    pub robot: String,
    pub with: Option<String>,
}

impl std::fmt::Display for ContactRow {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let with = self.with.as_deref().unwrap_or("a wall");
        write!(
            f,
            "contact at {:.1} s: {} with {with}",
            self.time_s, self.robot
        )
    }
}

/// One odometry sample as mrc logs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdoSample {
    pub t_s: f64,
    pub odom: Pose2,
    pub velocity_mps: f64,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> RunDirError + '_ {
    move |source| RunDirError::Io {
        path: path.display().to_string(),
        source,
    }
}

fn write_lines(
    path: &Path,
    header: Option<&str>,
    lines: impl Iterator<Item = String>,
) -> Result<(), RunDirError> {
    let file = fs::File::create(path).map_err(io(path))?;
    let mut w = BufWriter::new(file);
    if let Some(h) = header {
        writeln!(w, "{h}").map_err(io(path))?;
    }
    for l in lines {
        writeln!(w, "{l}").map_err(io(path))?;
    }
    w.flush().map_err(io(path))
}

/// Writes the whole run; `odometry[i]` belongs to `run.robots[i]`.
pub fn write(
    dir: &Path,
    meta: &RunMeta,
    run: &RunData,
    odometry: &[Vec<OdoSample>],
) -> Result<(), RunDirError> {
    fs::create_dir_all(dir).map_err(io(dir))?;
    let meta_path = dir.join("run.json");
    let text = serde_json::to_string_pretty(meta).map_err(|e| RunDirError::Format {
        path: meta_path.display().to_string(),
        message: e.to_string(),
    })?;
    fs::write(&meta_path, text + "\n").map_err(io(&meta_path))?;
    for (i, robot) in run.robots.iter().enumerate() {
        let rdir = dir.join(&robot.id);
        fs::create_dir_all(&rdir).map_err(io(&rdir))?;
        write_lines(
            &rdir.join("ground_truth.csv"),
            Some(GROUND_TRUTH_HEADER),
            robot.ground_truth.iter().map(|s| {
                format!(
                    "{:.3},{:.6},{:.6},{:.6}",
                    s.t_s, s.pose.x, s.pose.y, s.pose.heading_rad
                )
            }),
        )?;
        if let Some(odo) = odometry.get(i) {
            write_lines(
                &rdir.join("odometry.log"),
                None,
                odo.iter().map(|o| {
                    convoy_proto::log::mrc_log_line(
                        o.odom.x,
                        o.odom.y,
                        o.odom.heading_rad,
                        o.velocity_mps,
                        o.t_s,
                    )
                }),
            )?;
        }
        if i > 0 && meta.follower_logs {
            write_lines(
                &rdir.join("full_log.csv"),
                Some(FULL_LOG_HEADER),
                robot.records.iter().map(FollowerRecord::full_log_row),
            )?;
            write_lines(
                &rdir.join("control_log.csv"),
                Some(CONTROL_LOG_HEADER),
                robot.records.iter().map(FollowerRecord::control_log_row),
            )?;
        }
    }
    Ok(())
}

fn read(path: &Path) -> Result<String, RunDirError> {
    fs::read_to_string(path).map_err(io(path))
}

fn format_err(path: &Path, line: usize, message: impl std::fmt::Display) -> RunDirError {
    RunDirError::Format {
        path: path.display().to_string(),
        message: format!("line {line}: {message}"),
    }
}

/// Reads a run directory back into `RunData` (and its metadata).
pub fn read_dir(dir: &Path) -> Result<(RunMeta, RunData), RunDirError> {
    let meta_path = dir.join("run.json");
    let meta: RunMeta =
        serde_json::from_str(&read(&meta_path)?).map_err(|e| RunDirError::Format {
            path: meta_path.display().to_string(),
            message: e.to_string(),
        })?;
    let mut robots = Vec::new();
    for (i, id) in meta.order.iter().enumerate() {
        let rdir = dir.join(id);
        let gt_path = rdir.join("ground_truth.csv");
        let mut ground_truth = Vec::new();
        for (n, line) in read(&gt_path)?.lines().enumerate().skip(1) {
            if line.trim().is_empty() {
                continue;
            }
            let v: Result<Vec<f64>, _> = line.split(',').map(|c| c.trim().parse::<f64>()).collect();
            match v.as_deref() {
                Ok([t, x, y, h]) => ground_truth.push(PoseSample {
                    t_s: *t,
                    pose: Pose2::new(*x, *y, *h),
                }),
                _ => {
                    return Err(format_err(
                        &gt_path,
                        n + 1,
                        format!("expected t,x,y,heading, got {line:?}"),
                    ));
                }
            }
        }
        let mut records = Vec::new();
        if i > 0 && meta.follower_logs {
            let full_path = rdir.join("full_log.csv");
            let control_path = rdir.join("control_log.csv");
            let full = read(&full_path)?;
            let control = read(&control_path)?;
            let fl: Vec<&str> = full
                .lines()
                .skip(1)
                .filter(|l| !l.trim().is_empty())
                .collect();
            let cl: Vec<&str> = control
                .lines()
                .skip(1)
                .filter(|l| !l.trim().is_empty())
                .collect();
            if fl.len() != cl.len() {
                return Err(format_err(
                    &control_path,
                    cl.len() + 1,
                    format!("{} rows, but full_log.csv has {}", cl.len(), fl.len()),
                ));
            }
            for (n, (f, c)) in fl.iter().zip(&cl).enumerate() {
                records.push(
                    FollowerRecord::from_rows(f, c)
                        .map_err(|m| format_err(&full_path, n + 2, m))?,
                );
            }
        }
        robots.push(RobotRun {
            id: id.clone(),
            ground_truth,
            records,
        });
    }
    let run = RunData {
        robots,
        summary: meta.summary.clone(),
    };
    Ok((meta, run))
}
