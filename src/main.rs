//! `convoy`: the one binary. Subcommands run the simulator, the analysis and SCIP tools.

mod analyze_cmd;
mod scip_cmd;
mod sim_cmd;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "convoy",
    version,
    about = "LiDAR convoy of small mobile robots"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Simulate a convoy in lockstep and report how well it followed.
    Sim(sim_cmd::SimArgs),
    /// Metrics and thesis tables from logs or an overhead-video CSV.
    #[command(subcommand)]
    Analyze(analyze_cmd::AnalyzeCmd),
    /// Talk SCIP 2.0 (Hokuyo URG): decode captures.
    #[command(subcommand)]
    Scip(scip_cmd::ScipCmd),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Sim(args) => sim_cmd::run(&args),
        Command::Analyze(cmd) => analyze_cmd::run(&cmd),
        Command::Scip(cmd) => scip_cmd::run(&cmd),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
