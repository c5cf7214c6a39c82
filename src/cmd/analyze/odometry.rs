//! `convoy analyze odometry`: the logs of a run found wherever they are (a run directory, a
//! logs.zip, the thesis's layout) and the odometry tables printed.

use std::collections::HashMap;
use std::io::Read;
use std::path::Path;

use anyhow::{Context, bail};
use convoy_analysis::BodyDims;
use convoy_analysis::odometry::{
    self, CentroidFrame, Method, RobotLogs, Row, Table, read_full_log, read_raw_log,
};

/// `--method`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum OdometryMethod {
    Thesis,
    Time,
}

/// Every text file of a run, by its path relative to the run (`ROBOT/full_log.csv`).
type Files = HashMap<String, String>;

fn zip_files(path: &Path) -> anyhow::Result<Files> {
    let file = std::fs::File::open(path).with_context(|| path.display().to_string())?;
    let mut zip = zip::ZipArchive::new(file).with_context(|| path.display().to_string())?;
    let mut files = Files::new();
    for i in 0..zip.len() {
        let mut entry = zip.by_index(i)?;
        let name = entry.name()?.to_string();
        if name.ends_with(".mcap") {
            continue;
        }
        let mut text = String::new();
        entry
            .read_to_string(&mut text)
            .with_context(|| format!("{}: {name}", path.display()))?;
        files.insert(name, text);
    }
    Ok(files)
}

fn read(path: &Path) -> anyhow::Result<Option<String>> {
    if !path.is_file() {
        return Ok(None);
    }
    std::fs::read_to_string(path)
        .map(Some)
        .with_context(|| format!("{}: cannot read", path.display()))
}

/// The order in a run.json, if there is one.
fn order_of(run_json: &str) -> anyhow::Result<Vec<String>> {
    let v: serde_json::Value = serde_json::from_str(run_json).context("run.json")?;
    let order: Vec<String> = v["order"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|r| r.as_str().map(String::from))
                .collect()
        })
        .unwrap_or_default();
    if order.is_empty() {
        bail!("run.json names no order");
    }
    Ok(order)
}

/// Our layout: `ROBOT/full_log.csv` and `ROBOT/odometry.log` per robot of run.json's order.
fn ours(
    order: &[String],
    file: impl Fn(&str) -> anyhow::Result<Option<String>>,
) -> anyhow::Result<Vec<RobotLogs>> {
    order
        .iter()
        .map(|id| {
            let full = file(&format!("{id}/full_log.csv"))?;
            let raw = file(&format!("{id}/odometry.log"))?;
            logs(id, full.as_deref(), raw.as_deref(), CentroidFrame::Lidar)
        })
        .collect()
}

fn logs(
    id: &str,
    full: Option<&str>,
    raw: Option<&str>,
    frame: CentroidFrame,
) -> anyhow::Result<RobotLogs> {
    Ok(RobotLogs {
        id: id.to_string(),
        full: full
            .map(|text| read_full_log(text, frame))
            .transpose()
            .with_context(|| format!("{id}: full log"))?,
        raw: raw
            .map(read_raw_log)
            .transpose()
            .with_context(|| format!("{id}: odometry log"))?,
    })
}

/// The thesis's layout: `SMRn/full_logn.csv` and `SMRn/logn`, or the same files flat.
fn thesis_layout(dir: &Path, order: &[String]) -> anyhow::Result<Vec<RobotLogs>> {
    order
        .iter()
        .map(|id| {
            let n = id.trim_start_matches(|c: char| c.is_ascii_alphabetic());
            let sub = dir.join(id.to_uppercase());
            let full = match read(&sub.join(format!("full_log{n}.csv")))? {
                Some(f) => Some(f),
                None => read(&dir.join(format!("full_log{n}.csv")))?,
            };
            let raw = match read(&sub.join(format!("log{n}")))? {
                Some(r) => Some(r),
                None => read(&dir.join(format!("log{n}")))?,
            };
            logs(id, full.as_deref(), raw.as_deref(), CentroidFrame::Odometry)
        })
        .collect()
}

/// The robots' logs at `path`, in convoy order.
fn load(path: &Path, order: &[String]) -> anyhow::Result<Vec<RobotLogs>> {
    if path.is_file() {
        let files = zip_files(path)?;
        let run = files
            .get("run.json")
            .with_context(|| format!("{}: no run.json in the zip", path.display()))?;
        return ours(&order_of(run)?, |name| Ok(files.get(name).cloned()));
    }
    if let Some(run) = read(&path.join("run.json"))? {
        return ours(&order_of(&run)?, |name| read(&path.join(name)));
    }
    thesis_layout(path, order)
}

fn title(t: Table) -> &'static str {
    match t {
        Table::Robot => "Table 5, E^robot",
        Table::Centroid => "Table 6, E^centroid",
        Table::RobotToCentroid => "Table 7, E^{r->c}",
        Table::LeaderProgram => "Table 8, each robot against the first (leader's program)",
    }
}

fn print(rows: &[Row], method: Method) {
    println!("method: {method:?} (docs/odometry.md)");
    for t in [
        Table::Robot,
        Table::Centroid,
        Table::RobotToCentroid,
        Table::LeaderProgram,
    ] {
        let of: Vec<&Row> = rows.iter().filter(|r| r.table == t).collect();
        if of.is_empty() {
            continue;
        }
        println!(
            "{}\n  robot   vs            points   mean    std    min    max median     q1     q3",
            title(t)
        );
        for r in of {
            println!(
                "  {:<7} {:<13} {:>6} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>6.3}",
                r.robot,
                r.reference,
                r.points,
                r.summary.mean,
                r.summary.std,
                r.summary.min,
                r.summary.max,
                r.summary.median,
                r.summary.q1,
                r.summary.q3
            );
        }
    }
}

pub(crate) fn run(
    path: &Path,
    method: OdometryMethod,
    order: &[String],
    json: bool,
) -> anyhow::Result<()> {
    let robots = load(path, order)?;
    if robots.iter().all(|r| r.raw.is_none() && r.full.is_none()) {
        bail!("{}: no logs of {} found", path.display(), order.join(", "));
    }
    let method = match method {
        OdometryMethod::Thesis => Method::Thesis,
        OdometryMethod::Time => Method::Time,
    };
    let followers_logged = robots.iter().skip(1).any(|r| r.full.is_some());
    let rows = if !followers_logged {
        odometry::leader_program_table(&robots)?
    } else if method == Method::Thesis {
        odometry::thesis_tables(&robots)?
    } else {
        odometry::time_tables(&robots, &BodyDims::default())?
    };
    if json {
        println!("{}", serde_json::json!({"method": method, "rows": rows}));
    } else {
        print(&rows, method);
    }
    Ok(())
}
