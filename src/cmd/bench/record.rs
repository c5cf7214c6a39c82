//! `convoy bench record`: what recording costs, per robot-hour: the bytes of each stream as
//! the agent spools and sends it (one JSON line a record, a scan packed, as the server stores its body), and
//! of the run's MCAP, measured on a simulated thesis run.

use clap::Args;
use convoy_proto::wire::{OdometryRecord, RecordBody, SeqRecord};
use convoy_proto::{Preset, ScanRecord};
use convoy_sim::lockstep::{self, SimConfig};
use convoy_sim::scenario;

#[derive(Debug, Args)]
pub(crate) struct BenchRecordArgs {
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

const SECONDS_PER_HOUR: f64 = 3600.0;

fn line_bytes(body: RecordBody) -> usize {
    let rec = SeqRecord {
        seq: 123_456,
        param_version: 1,
        body,
    };
    serde_json::to_vec(&rec).map_or(0, |v| v.len() + 1)
}

/// A simulated thesis run of a leader and three followers with every step's inputs kept:
/// what the recording benches measure.
pub(crate) fn thesis_run() -> anyhow::Result<(SimConfig, lockstep::SimOutput)> {
    let mut cfg = SimConfig::new(
        convoy_proto::smrcl::THESIS_ROUTE.to_string(),
        3,
        Preset::Thesis.params(),
        scenario::thesis_world(3),
    );
    cfg.record_inputs = true;
    let out = lockstep::run(&cfg, |_| {})?;
    Ok((cfg, out))
}

pub(crate) fn run(args: &BenchRecordArgs) -> anyhow::Result<()> {
    let (cfg, out) = thesis_run()?;
    let hours = out.run.summary.sim_seconds / SECONDS_PER_HOUR;
    let follower = 1;
    let scans: usize = out.inputs[follower]
        .iter()
        .map(|s: &ScanRecord| {
            line_bytes(RecordBody::Scan {
                scan: Box::new(s.clone()),
            })
        })
        .sum();
    let steps: usize = out.run.robots[follower]
        .records
        .iter()
        .map(|r| line_bytes(RecordBody::Step { step: *r }))
        .sum();
    let odometry: usize = out.odometry[follower]
        .iter()
        .map(|o| {
            line_bytes(RecordBody::Odometry {
                odometry: OdometryRecord {
                    time_s: o.t_s,
                    pose: o.odom,
                    velocity_mps: o.velocity_mps,
                },
            })
        })
        .sum();
    let mut rec = convoy_sim::recording::recording(&cfg, &out);
    let mcap = convoy_record::mcap_out::write(&rec, std::io::Cursor::new(Vec::new()))?
        .into_inner()
        .len();
    // What a server records of the same run: no simulator's ground truth.
    rec.robots.iter_mut().for_each(|r| r.ground_truth.clear());
    let mcap_server = convoy_record::mcap_out::write(&rec, std::io::Cursor::new(Vec::new()))?
        .into_inner()
        .len();
    let per_hour_mb = |bytes: usize| bytes as f64 / hours / 1e6;
    let robots = out.run.robots.len() as f64;
    let figures = serde_json::json!({
        "sim_seconds": out.run.summary.sim_seconds,
        "follower_mb_per_robot_hour": {
            "scan": per_hour_mb(scans),
            "step": per_hour_mb(steps),
            "odometry": per_hour_mb(odometry),
            "total": per_hour_mb(scans + steps + odometry),
        },
        "scan_bytes_per_record": scans as f64 / out.inputs[follower].len().max(1) as f64,
        "mcap_mb_per_robot_hour": per_hour_mb(mcap) / robots,
        "mcap_without_ground_truth_mb_per_robot_hour": per_hour_mb(mcap_server) / robots,
    });
    if args.json {
        println!("{figures}");
    } else {
        let f = &figures["follower_mb_per_robot_hour"];
        println!(
            "one follower, spooled and stored as JSON lines (scans packed): scans {:.1} MB/h ({:.0} B a scan), steps {:.1} MB/h, odometry {:.1} MB/h, total {:.1} MB per robot-hour",
            f["scan"].as_f64().unwrap_or(0.0),
            figures["scan_bytes_per_record"].as_f64().unwrap_or(0.0),
            f["step"].as_f64().unwrap_or(0.0),
            f["odometry"].as_f64().unwrap_or(0.0),
            f["total"].as_f64().unwrap_or(0.0),
        );
        println!(
            "run.mcap (zstd, with ground truth): {:.1} MB per robot-hour; without the simulator's ground truth, as a server records the run: {:.1}",
            figures["mcap_mb_per_robot_hour"].as_f64().unwrap_or(0.0),
            figures["mcap_without_ground_truth_mb_per_robot_hour"]
                .as_f64()
                .unwrap_or(0.0)
        );
    }
    Ok(())
}
