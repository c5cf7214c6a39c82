//! `convoy bench spool`: an agent cut off from its server for hours. It records H hours of a
//! follower at 10 Hz (scans, steps, 100 Hz odometry, from a simulated thesis run) as fast as its
//! spool takes them, with no server to send to, and prints its resident memory meanwhile; then
//! `convoy server` comes up, as a process of its own, on the address the agent keeps trying,
//! and it prints how long the agent took to deliver everything, its memory meanwhile, and
//! whether every record arrived (counts from the store).

use std::time::{Duration, Instant};

use anyhow::bail;
use clap::Args;
use convoy_agent::logs::Logs;
use convoy_agent::uplink::{Uplink, UplinkConfig};
use convoy_lab::process::Killed;
use convoy_proto::wire::{OdometryRecord, RecordBody, Role, StreamKind};
use convoy_proto::{Preset, ScanRecord};
use convoy_server::model::{RunRow, RunState};
use convoy_server::store::Store;
use std::path::Path;

#[derive(Debug, Args)]
pub(crate) struct BenchSpoolArgs {
    /// Hours of records the agent makes while cut off.
    #[arg(long, default_value_t = 1.0)]
    hours: f64,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

const STEP_HZ: f64 = 10.0;
const ODOMETRY_PER_STEP: usize = 10;
const ROBOT: &str = "smr8";
const RUN: &str = "run-bench-spool";

/// This process's resident memory now, in MB (Linux; 0 elsewhere).
fn rss_mb() -> f64 {
    convoy_lab::process::status_kb(std::process::id(), "VmRSS:").map_or(0.0, |kb| kb / 1000.0)
}

/// One follower's records of a simulated thesis run, to repeat: scans, steps, odometry.
struct Sample {
    scans: Vec<ScanRecord>,
    steps: Vec<convoy_proto::FollowerRecord>,
    odometry: Vec<OdometryRecord>,
}

fn sample() -> anyhow::Result<Sample> {
    let (_, out) = super::record::thesis_run()?;
    let odometry = out.odometry[1]
        .iter()
        .map(|o| OdometryRecord {
            time_s: o.t_s,
            pose: o.odom,
            velocity_mps: o.velocity_mps,
        })
        .collect();
    Ok(Sample {
        scans: out.inputs[1].clone(),
        steps: out.run.robots[1].records.clone(),
        odometry,
    })
}

/// Records `hours` of a follower while no server is reachable, as fast as the spool takes
/// them: what was made, how long it took, and the RSS before and at its peak (MB).
async fn cut_off(
    uplink: &mut Uplink,
    sample: &Sample,
    hours: f64,
) -> ([(StreamKind, u64); 3], f64, f64, f64) {
    let rss_before = rss_mb();
    let steps = (hours * 3600.0 * STEP_HZ) as usize;
    let mut peak = rss_before;
    let t0 = Instant::now();
    for i in 0..steps {
        let scan = sample.scans[i % sample.scans.len()].clone();
        uplink.record(
            RUN,
            StreamKind::Scan,
            1,
            RecordBody::Scan {
                scan: Box::new(scan),
            },
        );
        let step = sample.steps[i % sample.steps.len()];
        uplink.record(RUN, StreamKind::Step, 1, RecordBody::Step { step });
        for k in 0..ODOMETRY_PER_STEP {
            let odometry = sample.odometry[(i * ODOMETRY_PER_STEP + k) % sample.odometry.len()];
            uplink.record(
                RUN,
                StreamKind::Odometry,
                1,
                RecordBody::Odometry { odometry },
            );
        }
        // As fast as the spool takes them (a robot makes them at 10 Hz).
        while uplink.backlog() > 0 {
            tokio::time::sleep(Duration::from_millis(1)).await;
            uplink.flush_backlog();
        }
        if i % 2000 == 0 {
            peak = peak.max(rss_mb());
        }
    }
    peak = peak.max(rss_mb());
    let produced = [
        (StreamKind::Scan, steps as u64),
        (StreamKind::Step, steps as u64),
        (StreamKind::Odometry, (steps * ODOMETRY_PER_STEP) as u64),
    ];
    (produced, t0.elapsed().as_secs_f64(), rss_before, peak)
}

pub(crate) fn run(args: &BenchSpoolArgs) -> anyhow::Result<()> {
    if !(args.hours.is_finite() && args.hours > 0.0 && args.hours <= 24.0) {
        bail!("--hours must be above 0 and at most 24, not {}", args.hours);
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    rt.block_on(bench(args))
}

/// The server's data (it is not running yet): an agent token for the robot, made the way an
/// operator makes one (`convoy server token add`), and a run the robot is in.
async fn server_data(data: &Path) -> anyhow::Result<String> {
    let out = std::process::Command::new(std::env::current_exe()?)
        .args(["server", "token", "add", ROBOT, "--agent", ROBOT, "--data"])
        .arg(data)
        .env("RUST_LOG", "warn")
        .output()?;
    if !out.status.success() {
        bail!(
            "convoy server token add: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let token = String::from_utf8_lossy(&out.stdout).trim().to_string();
    let store = Store::open(&data.join("convoy.sqlite"))?;
    store
        .insert_run(RunRow {
            id: RUN.into(),
            state: RunState::Created,
            order: vec![ROBOT.into()],
            route: "thesis".into(),
            preset: Preset::V2,
            created_at: convoy_proto::clock::unix_now_s(),
            started_at: None,
            finished_at: None,
        })
        .await?;
    Ok(token)
}

/// `convoy server` on `data` at `addr`, its own process, stopped when dropped.
fn start_server(data: &Path, addr: std::net::SocketAddr) -> anyhow::Result<Killed> {
    let child = std::process::Command::new(std::env::current_exe()?)
        // The backlog of an hour comes as fast as the store takes it.
        .args(["server", "--intake-multiple", "100000", "--bind"])
        .arg(addr.to_string())
        .arg("--data")
        .arg(data)
        .env("RUST_LOG", "warn")
        .stdout(std::process::Stdio::null())
        .spawn()?;
    Ok(Killed(child))
}

/// Per stream, the records of the run the store holds.
async fn stored(
    store: &Store,
    produced: &[(StreamKind, u64); 3],
) -> anyhow::Result<Vec<(StreamKind, u64)>> {
    let tally = store.record_tally(RUN.into()).await?;
    Ok(produced
        .iter()
        .map(|(k, _)| {
            (
                *k,
                tally
                    .iter()
                    .filter(|t| t.stream == *k)
                    .map(|t| t.stored)
                    .sum(),
            )
        })
        .collect())
}

async fn bench(args: &BenchSpoolArgs) -> anyhow::Result<()> {
    let sample = sample()?;
    let dir = std::env::temp_dir().join(format!("convoy-bench-spool-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let data = dir.join("server");
    let token = server_data(&data).await?;
    // The server's address, not listening yet: the agent is cut off.
    let addr = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?;
    let mut uplink = Uplink::start(
        UplinkConfig {
            url: format!("ws://{addr}"),
            also: Vec::new(),
            token,
            robot: ROBOT.into(),
            role: Role::Follower,
            lidar: serde_json::Value::Null,
            spool_dir: dir.join("spool"),
        },
        Logs::open(None, true)?,
    )?;
    let (produced, made_s, rss_before, cut_peak) = cut_off(&mut uplink, &sample, args.hours).await;
    if !args.json {
        println!(
            "cut off: {} h of records ({} scans, {} steps, {} odometry) made in {made_s:.0} s; agent RSS {rss_before:.1} MB before, peak {cut_peak:.1} MB",
            args.hours, produced[0].1, produced[1].1, produced[2].1
        );
    }
    // The server comes up, as a process of its own, where the agent keeps trying; this
    // process is the agent alone, and reads the store only to count.
    let server = start_server(&data, addr)?;
    let store = Store::open(&data.join("convoy.sqlite"))?;
    let t1 = Instant::now();
    let deadline = t1 + Duration::from_secs_f64(600.0 * args.hours.max(0.1));
    let mut peak = rss_mb();
    let stored = loop {
        let stored = stored(&store, &produced).await?;
        peak = peak.max(rss_mb());
        if stored.iter().zip(&produced).all(|(s, p)| s.1 >= p.1) || Instant::now() > deadline {
            break stored;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    };
    let delivered_s = t1.elapsed().as_secs_f64();
    uplink.close(Duration::from_secs(5)).await;
    drop(server);
    let whole = stored.iter().zip(&produced).all(|(s, p)| s.1 == p.1);
    let figures = serde_json::json!({
        "hours": args.hours,
        "produced": produced.iter().map(|(k, n)| (k.as_str(), *n)).collect::<std::collections::BTreeMap<_, _>>(),
        "stored": stored.iter().map(|(k, n)| (k.as_str(), *n)).collect::<std::collections::BTreeMap<_, _>>(),
        "every_record_delivered": whole,
        "made_s": made_s,
        "delivered_s": delivered_s,
        "rss_before_mb": rss_before,
        "rss_peak_cut_off_mb": cut_peak,
        "rss_peak_delivering_mb": peak,
    });
    if args.json {
        println!("{figures}");
    } else {
        println!(
            "back online: delivered in {delivered_s:.0} s; stored {stored:?}; every record delivered: {whole}; agent RSS peak while delivering {peak:.1} MB (the server is a process of its own)"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
    if !whole {
        bail!("not every record arrived: produced {produced:?}, stored {stored:?}");
    }
    Ok(())
}
