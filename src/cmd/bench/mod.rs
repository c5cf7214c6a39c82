//! `convoy bench`: measurements that print figures, one file per bench.

pub(crate) mod download;
pub(crate) mod load;
pub(crate) mod record;
pub(crate) mod server;
pub(crate) mod sim;
pub(crate) mod spool;

use clap::Subcommand;

#[derive(Debug, Subcommand)]
pub(crate) enum BenchCmd {
    /// N agents at R Hz against a real server: telemetry latency to a live socket, server CPU,
    /// and e-stop latency to the simulated robots' wheels.
    Server(server::BenchServerArgs),
    /// The lockstep engine on one core: robot-seconds simulated per wall second at each robot
    /// count, and how the cost per robot-second grows.
    Sim(sim::BenchSimArgs),
    /// What recording costs: bytes per robot-hour of each stream and of run.mcap.
    Record(record::BenchRecordArgs),
    /// An agent cut off from its server for H hours: its memory while it spools, and whether
    /// every record arrives once the server is back.
    Spool(spool::BenchSpoolArgs),
    /// The server's memory while it sends an H-hour run of N robots (run.mcap, logs.zip), and
    /// whether each download holds every stored record.
    Download(download::BenchDownloadArgs),
    /// The load agents of `bench server`, in their own process (driven over stdin/stdout).
    #[command(hide = true)]
    Load(load::BenchLoadArgs),
}

/// Runs one bench.
pub(crate) fn run(cmd: BenchCmd) -> anyhow::Result<()> {
    match cmd {
        BenchCmd::Server(args) => server::run(&args),
        BenchCmd::Sim(args) => sim::run(&args),
        BenchCmd::Record(args) => record::run(&args),
        BenchCmd::Spool(args) => spool::run(&args),
        BenchCmd::Download(args) => download::run(&args),
        BenchCmd::Load(args) => load::run(&args),
    }
}
