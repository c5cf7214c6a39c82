//! `convoy replay`: a recorded run (run.mcap, or a run directory holding one) through the
//! follower core again, open loop, with the recorded or other parameters.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::Args;
use convoy_record::Recording;
use convoy_replay::run::{Command, ParamsChoice, RobotReplay, replay};
use convoy_replay::thesis::{self, ThesisReplay};

#[derive(Debug, Args)]
pub(crate) struct ReplayArgs {
    /// A run's `run.mcap`, or a directory holding one (`convoy sim --out DIR`, an unpacked
    /// logs.zip).
    #[arg(required_unless_present = "thesis_log")]
    run: Option<PathBuf>,
    /// Instead: a directory with the thesis program's `full_logN.csv` and `control_logN.csv`
    /// (one follower or several), replayed through the thesis preset.
    #[arg(long, conflicts_with_all = ["run", "robot", "preset", "params", "out"])]
    thesis_log: Option<PathBuf>,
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
            let p = convoy_wiring::params_file::load_params(name, file.as_ref())?;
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

/// Every `full_logN.csv` in `dir` with its `control_logN.csv`, by N.
fn thesis_pairs(dir: &Path) -> anyhow::Result<Vec<(String, PathBuf, PathBuf)>> {
    let entries =
        std::fs::read_dir(dir).with_context(|| format!("{}: cannot read", dir.display()))?;
    let mut pairs = Vec::new();
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(n) = name
            .strip_prefix("full_log")
            .and_then(|r| r.strip_suffix(".csv"))
        else {
            continue;
        };
        let control = dir.join(format!("control_log{n}.csv"));
        if !control.is_file() {
            bail!("{} has no {}", e.path().display(), control.display());
        }
        pairs.push((format!("smr{n}"), e.path(), control));
    }
    if pairs.is_empty() {
        bail!(
            "{}: no full_logN.csv with its control_logN.csv",
            dir.display()
        );
    }
    pairs.sort();
    Ok(pairs)
}

fn print_thesis(r: &ThesisReplay) {
    println!(
        "{}: {} rows, {} controller steps; within {} m/s: u0 {:.2} %, v_l {:.2} %, v_r {:.2} %",
        r.name,
        r.rows,
        r.steps,
        thesis::TOLERANCE_MPS,
        100.0 * r.u0_share,
        100.0 * r.v_l_share,
        100.0 * r.v_r_share
    );
    for (kind, n) in &r.kinds {
        if *kind != thesis::RowKind::Step {
            let line = r.first_non_step_lines.get(kind).copied().unwrap_or(0);
            println!(
                "  {n:>4} rows not steps (first at line {line}): {}",
                kind.reason()
            );
        }
    }
    for m in &r.mismatches {
        println!(
            "  line {}: logged u0 {:.3} v_l {:.3} v_r {:.3}, recomputed {:.4} {:.4} {:.4}: {}",
            m.line,
            m.logged[0],
            m.logged[1],
            m.logged[2],
            m.recomputed[0],
            m.recomputed[1],
            m.recomputed[2],
            m.reason
        );
    }
}

fn run_thesis(dir: &Path, json: bool) -> anyhow::Result<()> {
    let p = convoy_proto::FollowerParams::thesis();
    let mut out = Vec::new();
    for (name, full, control) in thesis_pairs(dir)? {
        let read = |f: &Path| {
            std::fs::read_to_string(f).with_context(|| format!("{}: cannot read", f.display()))
        };
        let rows = thesis::read(&read(&full)?, &read(&control)?)
            .with_context(|| format!("{} / {}", full.display(), control.display()))?;
        out.push(thesis::replay(&name, &rows, &p));
    }
    if json {
        println!(
            "{}",
            serde_json::json!({"preset": "thesis", "tolerance_mps": thesis::TOLERANCE_MPS, "followers": out})
        );
    } else {
        println!(
            "the thesis preset over the thesis program's logs in {}",
            dir.display()
        );
        out.iter().for_each(print_thesis);
    }
    Ok(())
}

pub(crate) fn run(args: &ReplayArgs) -> anyhow::Result<()> {
    if let Some(dir) = &args.thesis_log {
        return run_thesis(dir, args.json);
    }
    let Some(path) = &args.run else {
        bail!("give a run.mcap (or its directory), or --thesis-log DIR");
    };
    let rec = load(path)?;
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
