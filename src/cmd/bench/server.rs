//! `convoy bench server`: load agents (in a process of their own, `convoy bench load`)
//! against a real `convoy server` process, plus three simulated robots with real agents for
//! e-stop timing to the wheels. It prints figures; it asserts nothing.

use anyhow::bail;
use clap::Args;
use convoy_lab::bench::server::ServerBench;
use convoy_server::store::StoreUrl;

#[derive(Debug, Args)]
pub(crate) struct BenchServerArgs {
    /// Load-generating agents.
    #[arg(long, default_value_t = 50)]
    agents: usize,
    /// Telemetry (and log records) per agent per second.
    #[arg(long, default_value_t = 10.0)]
    rate: f64,
    /// How long the telemetry measurement runs.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// E-stops to time under that load.
    #[arg(long, default_value_t = 10)]
    estops: usize,
    /// The server's store: a PostgreSQL URL (`scripts/dev-postgres.sh` prints one); without
    /// it, SQLite in a temporary data directory.
    #[arg(long, value_parser = crate::cmd::server::store_url)]
    store: Option<StoreUrl>,
    /// Server processes on the one --store (PostgreSQL), the load agents split between them
    /// in turn; e-stops are pressed on the first.
    #[arg(long, default_value_t = 1, requires = "store")]
    replicas: usize,
    #[arg(long)]
    json: bool,
}

pub(crate) fn run(args: &BenchServerArgs) -> anyhow::Result<()> {
    if args.agents == 0 || !(args.rate > 0.0 && args.rate <= 100.0) {
        bail!("--agents must be at least 1 and --rate in (0, 100]");
    }
    let exe = std::env::current_exe()?;
    let dir = std::env::temp_dir().join(format!("convoy-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let data = dir.join("server");
    std::fs::create_dir_all(&data)?;
    let rt = crate::runtime()?;
    let bench = ServerBench {
        exe,
        agents: args.agents,
        rate: args.rate,
        seconds: args.seconds,
        estops: args.estops,
        postgres: match &args.store {
            Some(StoreUrl::Postgres(url)) => Some(url.clone()),
            _ => None,
        },
        replicas: args.replicas,
    };
    let result = rt.block_on(convoy_lab::bench::server::run(&bench, &dir, &data));
    let _ = std::fs::remove_dir_all(&dir);
    let figures = result?;
    if args.json {
        println!("{figures}");
    } else {
        println!("{}", serde_json::to_string_pretty(&figures)?);
    }
    Ok(())
}
