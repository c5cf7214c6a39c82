//! `convoy analyze`: reports from a run directory or an overhead-video CSV.

pub(crate) mod odometry;

use std::path::PathBuf;

use anyhow::Context;
use clap::Subcommand;
use convoy_analysis::{report, rundir, video};

use odometry::OdometryMethod;

/// A scoring window in metres of the leader's path from its start: every figure of the report
/// on that section alone (`convoy sim` and `convoy analyze run`).
#[derive(Debug, Clone, Copy, clap::Args)]
pub(crate) struct ScoreWindow {
    /// Score from this far along the leader's path (m).
    #[arg(long, requires = "score_to")]
    score_from: Option<f64>,
    /// ...to this far along it (m).
    #[arg(long, requires = "score_from")]
    score_to: Option<f64>,
}

impl ScoreWindow {
    pub(crate) fn window(&self) -> anyhow::Result<Option<convoy_analysis::window::ArcWindow>> {
        match (self.score_from, self.score_to) {
            (Some(a), Some(b)) => Ok(Some(convoy_analysis::window::ArcWindow::new(a, b)?)),
            _ => Ok(None),
        }
    }
}

#[derive(Debug, Subcommand)]
pub(crate) enum AnalyzeCmd {
    /// Score LoggerPro overhead-video tracks as the thesis did.
    Video {
        file: PathBuf,
        /// Measured lower-left corner angle of the floor square (90.12, 90.35, 87.58 for tests A-C).
        #[arg(long)]
        skew_deg: f64,
        #[arg(long)]
        json: bool,
    },
    /// The `sim --json` report from a directory written by `sim --out` or `sim serve --out`,
    /// with the run's contacts.
    Run {
        dir: PathBuf,
        #[command(flatten)]
        window: ScoreWindow,
        #[arg(long)]
        json: bool,
    },
    /// The thesis's odometry tables from a run's own logs (no ground truth): E^robot,
    /// E^centroid, E^{r->c} per follower (Tables 5-7), or each robot against the first when
    /// none has a follower log (Table 8). DIR: a `sim --out` directory, a logs.zip (or its
    /// unpacked directory), or the thesis's layout (SMRn/full_logn.csv, SMRn/logn, or logn).
    Odometry {
        dir: PathBuf,
        /// `thesis`: the thesis script's rules; `time`: matched by timestamp against the
        /// leader's path (docs/odometry.md).
        #[arg(long, value_enum, default_value = "thesis")]
        method: OdometryMethod,
        /// Convoy order, leader first, for logs without a run.json.
        #[arg(long, value_delimiter = ',', default_value = "smr11,smr8,smr15,smr6")]
        order: Vec<String>,
        #[arg(long)]
        json: bool,
    },
}

pub(crate) fn run(cmd: &AnalyzeCmd) -> anyhow::Result<()> {
    match cmd {
        AnalyzeCmd::Video {
            file,
            skew_deg,
            json,
        } => {
            anyhow::ensure!(
                skew_deg.is_finite() && (1.0..179.0).contains(skew_deg),
                "--skew-deg {skew_deg} is not a corner angle in (1, 179) degrees"
            );
            let text = std::fs::read_to_string(file)
                .with_context(|| format!("reading {}", file.display()))?;
            let tracks =
                video::parse(&text, *skew_deg).with_context(|| file.display().to_string())?;
            let r = video::report(&tracks);
            if *json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                println!("{} tracks", r.tracks);
                for (title, rows) in [
                    ("vs leader", &r.vs_leader),
                    ("vs predecessor", &r.vs_predecessor),
                    ("cross-track vs leader", &r.cross_track_vs_leader),
                ] {
                    println!("{title}:\n  pos   mean    std    min    max median     q1     q3");
                    for row in rows.iter() {
                        let s = row.summary;
                        println!(
                            "  {:>3} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>6.3}",
                            row.position, s.mean, s.std, s.min, s.max, s.median, s.q1, s.q3
                        );
                    }
                }
            }
        }
        AnalyzeCmd::Odometry {
            dir,
            method,
            order,
            json,
        } => odometry::run(dir, *method, order, *json)?,
        AnalyzeCmd::Run { dir, window, json } => {
            let (meta, run) = rundir::read_dir(dir)?;
            let r = report::compute_in(&run, window.window()?)?;
            warn_unscored(&r);
            if *json {
                let mut v = serde_json::to_value(&r)?;
                if let Some(o) = v.as_object_mut() {
                    o.insert("contacts".into(), serde_json::to_value(&meta.contacts)?);
                }
                println!("{v}");
            } else {
                print!("{}", r.table());
                for c in &meta.contacts {
                    println!("{c}");
                }
                let clearance = r
                    .followers
                    .iter()
                    .filter_map(|f| f.min_clearance_m.map(|m| format!("{} {m:.3} m", f.robot)))
                    .collect::<Vec<_>>();
                if !clearance.is_empty() {
                    println!(
                        "smallest clearance to another robot: {}",
                        clearance.join(", ")
                    );
                }
            }
        }
    }
    Ok(())
}

/// Says on stderr which followers never reached the scoring window.
pub(crate) fn warn_unscored(report: &convoy_analysis::RunReport) {
    for f in report
        .followers
        .iter()
        .filter(|f| f.window_samples == Some(0))
    {
        eprintln!(
            "warning: {} never reached the scoring window: its figures there are empty",
            f.robot
        );
    }
}
