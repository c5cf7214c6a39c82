//! `convoy`: the one binary. Subcommands run the simulator, the analysis and SCIP tools.

mod agent_cmd;
#[cfg(feature = "lab")]
mod analyze_cmd;
#[cfg(feature = "lab")]
mod bench_cmd;
#[cfg(feature = "lab")]
mod bench_download_cmd;
#[cfg(feature = "lab")]
mod bench_load_cmd;
#[cfg(feature = "lab")]
mod bench_record_cmd;
#[cfg(feature = "lab")]
mod bench_sim_cmd;
#[cfg(feature = "lab")]
mod bench_spool_cmd;
#[cfg(feature = "lab")]
mod demo_cmd;
mod doctor_cmd;
#[cfg(feature = "lab")]
mod fidelity_cmd;
#[cfg(feature = "lab")]
mod identify_cmd;
#[cfg(feature = "lab")]
mod odometry_cmd;
mod params_cmd;
mod params_file;
#[cfg(feature = "lab")]
mod replay_cmd;
mod scip_cmd;
#[cfg(feature = "lab")]
mod server_cmd;
#[cfg(feature = "lab")]
mod sim_cmd;
#[cfg(feature = "lab")]
mod sim_serve_cmd;
#[cfg(feature = "lab")]
mod sim_shared;
#[cfg(feature = "lab")]
mod sweep_cmd;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "convoy",
    version,
    about = "LiDAR convoy of small mobile robots"
)]
struct Cli {
    /// How log lines on stderr are written; `RUST_LOG` picks what is logged (default info).
    #[arg(long, global = true, value_enum, default_value = "text")]
    log_format: convoy_wiring::logging::LogFormat,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Server, simulated robots and their agents in one process; prints the dashboard URL.
    #[cfg(feature = "lab")]
    Demo(demo_cmd::DemoArgs),
    /// Simulate a convoy in lockstep and report how well it followed.
    #[cfg(feature = "lab")]
    Sim(sim_cmd::SimArgs),
    /// Metrics and thesis tables from logs or an overhead-video CSV.
    #[cfg(feature = "lab")]
    #[command(subcommand)]
    Analyze(analyze_cmd::AnalyzeCmd),
    /// Wheel models (2 poles, 0 or 1 zero, with and without dead time) fitted to an mrc step
    /// log, with their fit and the lag a follower must preview.
    #[cfg(feature = "lab")]
    Identify(identify_cmd::IdentifyArgs),
    /// The simulator with robot profiles against the real convoy's logs (docs/fidelity.md).
    #[cfg(feature = "lab")]
    Fidelity(fidelity_cmd::FidelityArgs),
    /// A recorded run through the follower core again, open loop, with the recorded or other
    /// parameters: how the commands differ.
    #[cfg(feature = "lab")]
    Replay(replay_cmd::ReplayArgs),
    /// Measurements that print figures (load generator for the server).
    #[cfg(feature = "lab")]
    #[command(subcommand)]
    Bench(BenchCmd),
    /// Many simulations at once on every core: `orderings` runs every order of the robots.
    #[cfg(feature = "lab")]
    #[command(subcommand)]
    Sweep(sweep_cmd::SweepCmd),
    /// The coordinator: runs, live parameters, run logs, tokens.
    #[cfg(feature = "lab")]
    Server(server_cmd::ServerArgs),
    /// Run one robot: its LiDAR and mrc links and the follower loop (or the leader's route).
    Agent(Box<agent_cmd::AgentArgs>),
    /// Bring-up checks of one robot: LiDAR, mrc (with the dead-man), server; one line per
    /// check with its figure, exit 0 only if all pass. Run it with the robot's agent stopped
    /// and no run going (it opens the LiDAR and says hello to the server as the robot).
    Doctor(doctor_cmd::DoctorArgs),
    /// Every follower parameter: unit, range, which preset uses it, meaning (`--markdown`:
    /// docs/parameters.md).
    Params(params_cmd::ParamsArgs),
    /// Talk SCIP 2.0 (Hokuyo URG): decode captures.
    #[command(subcommand)]
    Scip(scip_cmd::ScipCmd),
}

/// The async runtime for commands that talk to devices.
fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?)
}

/// Resolves on SIGINT or SIGTERM.
async fn shutdown_signal() {
    use tokio::signal::unix::{SignalKind, signal};
    match (
        signal(SignalKind::interrupt()),
        signal(SignalKind::terminate()),
    ) {
        (Ok(mut int), Ok(mut term)) => {
            tokio::select! {
                _ = int.recv() => {}
                _ = term.recv() => {}
            }
        }
        _ => {
            let _ = tokio::signal::ctrl_c().await;
        }
    }
}

#[cfg(feature = "lab")]
#[derive(Debug, Subcommand)]
enum BenchCmd {
    /// N agents at R Hz against a real server: telemetry latency to a live socket, server CPU,
    /// and e-stop latency to the simulated robots' wheels.
    Server(bench_cmd::BenchServerArgs),
    /// The lockstep engine on one core: robot-seconds simulated per wall second at each robot
    /// count, and how the cost per robot-second grows.
    Sim(bench_sim_cmd::BenchSimArgs),
    /// What recording costs: bytes per robot-hour of each stream and of run.mcap.
    Record(bench_record_cmd::BenchRecordArgs),
    /// An agent cut off from its server for H hours: its memory while it spools, and whether
    /// every record arrives once the server is back.
    Spool(bench_spool_cmd::BenchSpoolArgs),
    /// The server's memory while it sends an H-hour run of N robots (run.mcap, logs.zip), and
    /// whether each download holds every stored record.
    Download(bench_download_cmd::BenchDownloadArgs),
    /// The load agents of `bench server`, in their own process (driven over stdin/stdout).
    #[command(hide = true)]
    Load(bench_load_cmd::BenchLoadArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let log_format = cli.log_format;
    convoy_wiring::logging::init(log_format);
    let result = match cli.command {
        #[cfg(feature = "lab")]
        Command::Sim(args) => sim_cmd::run(&args),
        #[cfg(feature = "lab")]
        Command::Demo(args) => demo_cmd::run(&args),
        #[cfg(feature = "lab")]
        Command::Analyze(cmd) => analyze_cmd::run(&cmd),
        Command::Scip(cmd) => scip_cmd::run(&cmd),
        Command::Params(args) => params_cmd::run(&args),
        #[cfg(feature = "lab")]
        Command::Identify(args) => identify_cmd::run(&args),
        #[cfg(feature = "lab")]
        Command::Fidelity(args) => fidelity_cmd::run(&args),
        #[cfg(feature = "lab")]
        Command::Replay(args) => replay_cmd::run(&args),
        Command::Agent(args) => agent_cmd::run(&args),
        Command::Doctor(args) => doctor_cmd::run(&args),
        #[cfg(feature = "lab")]
        Command::Server(args) => server_cmd::run(&args),
        #[cfg(feature = "lab")]
        Command::Bench(BenchCmd::Server(args)) => bench_cmd::run(&args),
        #[cfg(feature = "lab")]
        Command::Bench(BenchCmd::Sim(args)) => bench_sim_cmd::run(&args),
        #[cfg(feature = "lab")]
        Command::Bench(BenchCmd::Record(args)) => bench_record_cmd::run(&args),
        #[cfg(feature = "lab")]
        Command::Bench(BenchCmd::Load(args)) => bench_load_cmd::run(&args),
        #[cfg(feature = "lab")]
        Command::Bench(BenchCmd::Spool(args)) => bench_spool_cmd::run(&args),
        #[cfg(feature = "lab")]
        Command::Bench(BenchCmd::Download(args)) => bench_download_cmd::run(&args),
        #[cfg(feature = "lab")]
        Command::Sweep(cmd) => sweep_cmd::run(&cmd),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // Said once: as a log line where logs are read by machines, else to the user.
            if log_format == convoy_wiring::logging::LogFormat::Json {
                tracing::error!(error = %format!("{e:#}"), "command failed");
            } else {
                eprintln!("error: {e:#}");
            }
            ExitCode::FAILURE
        }
    }
}
