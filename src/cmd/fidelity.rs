//! `convoy fidelity`: the simulator with a lab profile against the real convoy's data, as the
//! table in docs/fidelity.md (the experiment is `convoy_lab::fidelity`'s).

use std::path::PathBuf;

use clap::Args;
use convoy_lab::fidelity::{self, Experiment};

#[derive(Debug, Args)]
pub(crate) struct FidelityArgs {
    /// The thesis's logs: `testA/full_logN.csv`, `control_logN.csv` and
    /// `wheel-oscillations/control_log15.csv` (analysis/tests/fixtures/thesis-logs).
    #[arg(long)]
    real: PathBuf,
    /// Robot profiles to simulate.
    #[arg(long, default_value = "thesis-lab")]
    robots: String,
    /// Seeds 1..=K.
    #[arg(long, default_value_t = 5)]
    seeds: u64,
    /// Add the ledger: every model term with its source, and its effect on each figure
    /// measured by switching it off alone.
    #[arg(long)]
    ledger: bool,
    /// Print one JSON object instead of the Markdown report.
    #[arg(long)]
    json: bool,
}

pub(crate) fn run(args: &FidelityArgs) -> anyhow::Result<()> {
    let ex = Experiment {
        real: args.real.clone(),
        lab: crate::cmd::sim::load_lab(&args.robots)?,
        robots_name: args.robots.clone(),
        seeds: args.seeds,
        thesis: convoy_wiring::params_file::load_params("thesis", None)?,
        unscaled: convoy_wiring::params_file::load_params("thesis-unscaled", None)?,
    };
    let out = fidelity::run(&ex)?;
    let ledger = if args.ledger {
        Some(convoy_lab::ledger::run(&ex)?)
    } else {
        None
    };
    if args.json {
        let mut v = serde_json::to_value(&out)?;
        if let (Some(o), Some(l)) = (v.as_object_mut(), &ledger) {
            o.insert("ledger".into(), serde_json::to_value(l)?);
        }
        println!("{v}");
    } else {
        print!("{}", fidelity::markdown(&out, ledger.is_some()));
        if let Some(l) = &ledger {
            print!("{}", convoy_lab::ledger::markdown(l));
        }
    }
    Ok(())
}
