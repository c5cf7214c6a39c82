//! What `convoy sim` and `convoy sim serve` share: how the LiDARs are reached, the time
//! scale's bounds, the pseudo-terminals' directory, and writing a run directory.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use convoy_analysis::rundir::{self, RunMeta};
use convoy_sim::devices::LidarVia;

/// How the simulated LiDARs are reached.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum LidarViaArg {
    Pty,
    Ulms,
}

impl From<LidarViaArg> for LidarVia {
    fn from(v: LidarViaArg) -> Self {
        match v {
            LidarViaArg::Pty => LidarVia::Pty,
            LidarViaArg::Ulms => LidarVia::Ulms,
        }
    }
}

pub(crate) fn check_time_scale(x: f64) -> anyhow::Result<()> {
    if !(x.is_finite() && (0.05..=50.0).contains(&x)) {
        bail!("--time-scale {x} is outside [0.05, 50]");
    }
    Ok(())
}

pub(crate) fn link_dir() -> PathBuf {
    std::env::temp_dir().join(format!("convoy-sim-{}", std::process::id()))
}

/// The world's walls as run.json keeps them.
pub(crate) fn walls_m(world: &convoy_sim::world::World) -> Vec<[f64; 4]> {
    world
        .walls
        .iter()
        .map(|w| [w.a.x, w.a.y, w.b.x, w.b.y])
        .collect()
}

/// The engine's contacts with the robots named.
pub(crate) fn contact_rows(
    run: &convoy_analysis::run::RunData,
    contacts: &[convoy_sim::engine::Contact],
) -> Vec<rundir::ContactRow> {
    let name = |i: usize| run.robots.get(i).map_or("?".to_string(), |r| r.id.clone());
    contacts
        .iter()
        .map(|c| rundir::ContactRow {
            time_s: c.time_s,
            robot: name(c.a),
            with: c.b.map(name),
        })
        .collect()
}

/// Writes a run directory: run.json, each robot's logs and ground truth, and run.mcap.
pub(crate) fn write_run_dir(
    dir: &Path,
    meta: &RunMeta,
    out: &convoy_sim::lockstep::SimOutput,
    rec: &convoy_record::Recording,
) -> anyhow::Result<()> {
    rundir::write(dir, meta, &out.run, &out.odometry)?;
    write_mcap(&dir.join("run.mcap"), rec)
}

/// Writes a recording to `path` as MCAP (replacing it).
pub(crate) fn write_mcap(path: &Path, rec: &convoy_record::Recording) -> anyhow::Result<()> {
    let file = std::fs::File::create(path).with_context(|| path.display().to_string())?;
    let w = convoy_record::mcap_out::write(rec, std::io::BufWriter::new(file))
        .with_context(|| path.display().to_string())?;
    w.into_inner()
        .map_err(|e| e.into_error())
        .and_then(|f| f.sync_all())
        .with_context(|| path.display().to_string())
}
