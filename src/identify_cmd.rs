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
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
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
            serde_json::json!({"input_mps": args.input_mps, "models": models})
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
    Ok(())
}
