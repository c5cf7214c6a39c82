//! `convoy identify`: wheel models fitted to an mrc step log, scored on it and on a
//! validation log, with the lag a follower must preview.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use convoy_analysis::identify::{self, StepLog};

#[derive(Debug, Args)]
pub(crate) struct IdentifyArgs {
    /// An mrc log of a wheel step: columns `$odox $odovelocity $time`.
    log: PathBuf,
    /// A second step log to score the models on.
    #[arg(long)]
    validate: Option<PathBuf>,
    /// The commanded step (m/s), `motorcmds V V` from standing.
    #[arg(long, default_value_t = 0.5)]
    input_mps: f64,
    /// Write the best model (by the validation fit, else the fit) into this robot profile
    /// file as the wheel model of `--robot` (or of every robot the file does not name);
    /// an existing file keeps everything else.
    #[arg(long, value_name = "FILE.json")]
    profile_out: Option<PathBuf>,
    /// With --profile-out: the robot whose wheel model this is.
    #[arg(long, requires = "profile_out")]
    robot: Option<String>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// The model `--profile-out` writes: the best validation fit, or the best fit.
fn best(fitted: &[identify::Fitted]) -> Option<&identify::Fitted> {
    let score = |f: &identify::Fitted| f.validation_fit_percent.unwrap_or(f.fit_percent);
    fitted.iter().max_by(|a, b| score(a).total_cmp(&score(b)))
}

/// Puts `model` into the profile file at `path` (created if missing).
fn write_profile(
    path: &std::path::Path,
    robot: Option<&str>,
    model: convoy_proto::plant::WheelModel,
) -> anyhow::Result<()> {
    use convoy_proto::profile::LabProfile;
    let mut lab = if path.exists() {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("--profile-out {}: cannot read", path.display()))?;
        LabProfile::from_json(&text).with_context(|| format!("--profile-out {}", path.display()))?
    } else {
        LabProfile {
            name: path
                .file_stem()
                .map_or("identified".into(), |s| s.to_string_lossy().into_owned()),
            default: Default::default(),
            robots: Default::default(),
            spread: Default::default(),
        }
    };
    match robot {
        Some(r) => {
            let entry = lab.robots.entry(r.to_string()).or_insert(lab.default);
            entry.wheel = model;
        }
        None => lab.default.wheel = model,
    }
    lab.check()
        .with_context(|| format!("--profile-out {}", path.display()))?;
    let text = serde_json::to_string_pretty(&lab)?;
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, text + "\n")
        .and_then(|()| std::fs::rename(&tmp, path))
        .with_context(|| format!("--profile-out {}: cannot write", path.display()))
}

fn read(path: &PathBuf) -> anyhow::Result<StepLog> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    StepLog::parse(&text).with_context(|| path.display().to_string())
}

pub(crate) fn run(args: &IdentifyArgs) -> anyhow::Result<()> {
    if !(args.input_mps.is_finite() && args.input_mps > 0.0 && args.input_mps <= 2.0) {
        anyhow::bail!("--input-mps {} is outside (0, 2] m/s", args.input_mps);
    }
    let log = read(&args.log)?;
    let validation = args.validate.as_ref().map(read).transpose()?;
    let fitted = identify::identify(&log, validation.as_ref(), args.input_mps);
    let thesis = identify::Model::thesis();
    let score = |l: &StepLog| {
        identify::nrmse_fit_percent(&l.v_mps, &thesis.response(&l.t_s, args.input_mps, l.off_s))
    };
    let (thesis_fit, thesis_validation) = (score(&log), validation.as_ref().map(score));
    if let Some(path) = &args.profile_out
        && let Some(b) = best(&fitted)
    {
        write_profile(path, args.robot.as_deref(), b.model.wheel_model())?;
        eprintln!(
            "wrote {} (lag {:.3} s) to {} as {}'s wheel model",
            b.name,
            b.model.equivalent_lag_s(),
            path.display(),
            args.robot.as_deref().unwrap_or("the default robot")
        );
    }
    if args.json {
        let models: Vec<serde_json::Value> = fitted
            .iter()
            .map(|f| {
                let (num, den) = f.model.coefficients();
                serde_json::json!({
                    "structure": f.name,
                    "num": num,
                    "den": den,
                    "poles": f.model.poles().iter().map(|(re, im)| [re, im]).collect::<Vec<_>>(),
                    "dc_gain": f.model.gain,
                    "dead_time_s": f.model.dead_time_s,
                    "zero_s": f.model.zero_s,
                    "fit_percent": f.fit_percent,
                    "validation_fit_percent": f.validation_fit_percent,
                    "equivalent_lag_s": f.model.equivalent_lag_s(),
                })
            })
            .collect();
        println!(
            "{}",
            serde_json::json!({
                "input_mps": args.input_mps,
                "models": models,
                "thesis_g_of_s": {"fit_percent": thesis_fit, "validation_fit_percent": thesis_validation},
            })
        );
        return Ok(());
    }
    for f in &fitted {
        let (num, den) = f.model.coefficients();
        let [(re, im), _] = f.model.poles();
        println!("{}", f.name);
        println!(
            "  G(s) = ({:.4} s + {:.4}) / (s^2 + {:.4} s + {:.4}){}",
            num[0],
            num[1],
            den[1],
            den[2],
            if f.model.dead_time_s > 0.0 {
                format!(" * exp(-{:.3} s)", f.model.dead_time_s)
            } else {
                String::new()
            }
        );
        println!(
            "  poles {re:.3} +- {:.3}i, DC gain {:.4}, dead time {:.3} s, equivalent lag {:.3} s",
            im.abs(),
            f.model.gain,
            f.model.dead_time_s,
            f.model.equivalent_lag_s()
        );
        match f.validation_fit_percent {
            Some(v) => println!("  fit {:.2} % (validation {v:.2} %)", f.fit_percent),
            None => println!("  fit {:.2} %", f.fit_percent),
        }
    }
    println!("the thesis's G(s) = 21.1 / (s^2 + 5.705 s + 20.58), for comparison");
    match thesis_validation {
        Some(v) => println!("  fit {thesis_fit:.2} % (validation {v:.2} %)"),
        None => println!("  fit {thesis_fit:.2} %"),
    }
    Ok(())
}
