//! `convoy replay`: a recorded run (run.mcap, or a run directory holding one) through the
//! follower core again, open loop, with the recorded or other parameters.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::Args;
use convoy_record::Recording;
use convoy_replay::run::{Command, ParamsChoice, RobotReplay, replay};

#[derive(Debug, Args)]
pub(crate) struct ReplayArgs {
    /// A run's `run.mcap`, or a directory holding one (`convoy sim --out DIR`, an unpacked
    /// logs.zip).
    run: PathBuf,
    /// Only this robot.
    #[arg(long)]
    robot: Option<String>,
    /// Replay with this preset instead of the recorded parameters.
    #[arg(long)]
    preset: Option<String>,
    /// Replay with this JSON file of parameters (over `--preset`, else over thesis).
    #[arg(long)]
    params: Option<PathBuf>,
    /// Write the recorded and replayed commands of every robot to this MCAP.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// The recording at `path` (a file, or `path/run.mcap`).
pub(crate) fn load(path: &Path) -> anyhow::Result<Recording> {
    let file = if path.is_dir() {
        path.join("run.mcap")
    } else {
        path.to_path_buf()
    };
    let bytes = std::fs::read(&file).with_context(|| format!("{}: cannot read", file.display()))?;
    convoy_record::mcap_in::read(&bytes).with_context(|| file.display().to_string())
}

fn choice(args: &ReplayArgs) -> anyhow::Result<(ParamsChoice, String)> {
    Ok(match (&args.preset, &args.params) {
        (None, None) => (ParamsChoice::Recorded, "recorded".into()),
        (preset, file) => {
            let name = preset.as_deref().unwrap_or("thesis");
            let p = crate::params_file::load_params(name, file.as_ref())?;
            let what = match file {
                Some(f) => format!("{} over preset {name}", f.display()),
                None => format!("preset {name}"),
            };
            (ParamsChoice::Fixed(Box::new(p)), what)
        }
    })
}

fn write_out(path: &Path, rec: &Recording, robots: &[RobotReplay]) -> anyhow::Result<()> {
    let mut series: Vec<(String, Vec<(u64, Command)>)> = Vec::new();
    for r in robots {
        let Some(robot) = rec.robots.iter().find(|x| x.id == r.robot) else {
            continue;
        };
        let timed = |cs: &[Command]| -> Vec<(u64, Command)> {
            cs.iter()
                .map(|c| (robot.log_time_ns(c.time_s), *c))
                .collect()
        };
        series.push((format!("/{}/command/recorded", r.robot), timed(&r.recorded)));
        series.push((format!("/{}/command/replayed", r.robot), timed(&r.replayed)));
    }
    let file = std::fs::File::create(path).with_context(|| path.display().to_string())?;
    convoy_record::mcap_out::write_series(std::io::BufWriter::new(file), &series)
        .with_context(|| path.display().to_string())?;
    Ok(())
}

fn print_table(what: &str, robots: &[RobotReplay]) {
    println!("replayed with {what}, open loop (docs/replay.md: what this cannot tell)");
    println!("robot   scans  compared  differing  max |diff| m/s  mean |diff| m/s  largest at");
    for r in robots {
        let at = r.largest_difference.map_or("-".to_string(), |d| {
            format!(
                "seq {} t {:.2} s ({:.2}, {:.2}) m",
                d.seq, d.time_s, d.pose.x, d.pose.y
            )
        });
        println!(
            "{:<7} {:>5}  {:>8}  {:>9}  {:>14.6}  {:>15.6}  {at}",
            r.robot, r.scans, r.compared, r.differing, r.max_abs_diff_mps, r.mean_abs_diff_mps
        );
        if r.missing_params > 0 {
            println!(
                "        {} scans not replayed: their parameter version is not in the recording",
                r.missing_params
            );
        }
    }
}

pub(crate) fn run(args: &ReplayArgs) -> anyhow::Result<()> {
    let rec = load(&args.run)?;
    if let Some(r) = &args.robot
        && !rec.robots.iter().any(|x| &x.id == r)
    {
        let ids: Vec<&str> = rec.robots.iter().map(|x| x.id.as_str()).collect();
        bail!("no robot {r} in the recording; it has {}", ids.join(", "));
    }
    let (choice, what) = choice(args)?;
    let robots = replay(&rec, args.robot.as_deref(), &choice);
    if robots.is_empty() {
        bail!(
            "the recording holds no scans to replay (a run recorded before scans were kept, or a leader only)"
        );
    }
    if let Some(out) = &args.out {
        write_out(out, &rec, &robots)?;
    }
    if args.json {
        let v = serde_json::json!({"run": rec.run, "params": what, "robots": robots});
        println!("{v}");
    } else {
        print_table(&what, &robots);
        if let Some(out) = &args.out {
            println!(
                "recorded and replayed commands written to {}",
                out.display()
            );
        }
    }
    Ok(())
}
