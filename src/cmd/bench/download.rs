//! `convoy bench download`: the server's memory while it sends an H-hour run of N robots. It
//! puts the run in a store (a simulated thesis run repeated end to end, each stream's times
//! and seqs carried on), starts `convoy server` on that store as a process of its own,
//! downloads run.mcap and logs.zip to disk, and prints the server's resident memory before and
//! at its peak during each download, and whether each download holds every stored record.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Args;
use convoy_lab::process::Killed;
use convoy_proto::wire::{OdometryRecord, RecordBody, SeqRecord, StreamEnd, StreamKind};
use convoy_proto::{FollowerRecord, Preset, ScanRecord};
use convoy_server::model::{RunRow, RunState};
use convoy_server::store::Store;
use convoy_sim::lockstep::{self, SimConfig};
use convoy_sim::scenario;

#[derive(Debug, Args)]
pub(crate) struct BenchDownloadArgs {
    /// Hours of the run in the store.
    #[arg(long, default_value_t = 1.0)]
    hours: f64,
    /// Robots in the run: a leader and its followers (2 to 10).
    #[arg(long, default_value_t = 4)]
    robots: usize,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

const RUN: &str = "run-bench-download";
const TOKEN: &str = "bench-download-operator";
/// Records a store write holds (each write waits for the disk: few and large fill fast).
const BATCH: usize = 20_000;
/// How often the server's memory is sampled.
const SAMPLE_EVERY: Duration = Duration::from_millis(20);

/// One robot's streams of a simulated thesis run, to repeat end to end.
struct RobotSample {
    id: String,
    scans: Vec<ScanRecord>,
    steps: Vec<FollowerRecord>,
    odometry: Vec<OdometryRecord>,
}

/// A thesis run of `robots` robots, and how long it lasted (the period it repeats with).
fn sample(robots: usize) -> anyhow::Result<(Vec<RobotSample>, f64)> {
    let followers = robots - 1;
    let mut cfg = SimConfig::new(
        convoy_proto::smrcl::THESIS_ROUTE.to_string(),
        followers,
        Preset::Thesis.params(),
        scenario::thesis_world(followers),
    );
    cfg.record_inputs = true;
    let out = lockstep::run(&cfg, |_| {})?;
    let period_s = out.run.summary.sim_seconds.ceil() + 1.0;
    let samples = out
        .run
        .robots
        .iter()
        .enumerate()
        .map(|(k, r)| RobotSample {
            id: r.id.clone(),
            scans: out.inputs.get(k).cloned().unwrap_or_default(),
            steps: r.records.clone(),
            odometry: out.odometry[k]
                .iter()
                .map(|o| OdometryRecord {
                    time_s: o.t_s,
                    pose: o.odom,
                    velocity_mps: o.velocity_mps,
                })
                .collect(),
        })
        .collect();
    Ok((samples, period_s))
}

/// Record `i` of robot `r`'s stream, its times moved on by `shift_s`.
fn shifted(stream: StreamKind, r: &RobotSample, i: usize, shift_s: f64) -> RecordBody {
    match stream {
        StreamKind::Scan => {
            let mut scan = r.scans[i].clone();
            scan.time_s += shift_s;
            scan.host_time_s += shift_s;
            RecordBody::Scan {
                scan: Box::new(scan),
            }
        }
        StreamKind::Step => {
            let mut step = r.steps[i];
            step.time_s += shift_s;
            RecordBody::Step { step }
        }
        _ => {
            let mut odometry = r.odometry[i];
            odometry.time_s += shift_s;
            RecordBody::Odometry { odometry }
        }
    }
}

fn sample_len(stream: StreamKind, r: &RobotSample) -> usize {
    match stream {
        StreamKind::Scan => r.scans.len(),
        StreamKind::Step => r.steps.len(),
        _ => r.odometry.len(),
    }
}

/// Puts `hours` of the repeated run in `store`, with each stream's end reported (the record is
/// whole): per robot and stream, the records stored.
async fn fill(
    store: &Store,
    samples: &[RobotSample],
    period_s: f64,
    hours: f64,
) -> anyhow::Result<BTreeMap<(String, &'static str), u64>> {
    let end_s = hours * 3600.0;
    let repeats = (end_s / period_s).ceil() as usize;
    let mut stored = BTreeMap::new();
    let t0 = Instant::now();
    for (n, r) in samples.iter().enumerate() {
        let mut ends = Vec::new();
        for stream in [StreamKind::Scan, StreamKind::Step, StreamKind::Odometry] {
            let len = sample_len(stream, r);
            let mut pending = std::collections::VecDeque::new();
            let mut batch = Vec::with_capacity(BATCH);
            let mut seq = 0u64;
            for rep in 0..repeats {
                let shift_s = rep as f64 * period_s;
                for i in 0..len {
                    let body = shifted(stream, r, i, shift_s);
                    if body_time_s(&body) >= end_s {
                        break;
                    }
                    batch.push(SeqRecord {
                        seq,
                        param_version: 1,
                        body,
                    });
                    seq += 1;
                    if batch.len() == BATCH {
                        let full = std::mem::replace(&mut batch, Vec::with_capacity(BATCH));
                        pending.push_back(
                            store
                                .queue_records(RUN.into(), r.id.clone(), stream, full)
                                .await?,
                        );
                        if pending.len() > 4
                            && let Some(p) = pending.pop_front()
                        {
                            p.await?;
                        }
                    }
                }
            }
            if !batch.is_empty() {
                pending.push_back(
                    store
                        .queue_records(RUN.into(), r.id.clone(), stream, batch)
                        .await?,
                );
            }
            for p in pending {
                p.await?;
            }
            ends.push(StreamEnd {
                stream,
                last_seq: seq.checked_sub(1),
            });
            stored.insert((r.id.clone(), stream.as_str()), seq);
        }
        store
            .put_record_ends(RUN.into(), r.id.clone(), ends)
            .await?;
        eprintln!(
            "store: robot {}/{} in ({:.0} s)",
            n + 1,
            samples.len(),
            t0.elapsed().as_secs_f64()
        );
    }
    Ok(stored)
}

fn body_time_s(b: &RecordBody) -> f64 {
    match b {
        RecordBody::Scan { scan } => scan.time_s,
        RecordBody::Step { step } => step.time_s,
        RecordBody::Odometry { odometry } => odometry.time_s,
        _ => 0.0,
    }
}

/// The store with the run in it, and what it holds.
fn make_store(
    dir: &Path,
    samples: &[RobotSample],
    period_s: f64,
    hours: f64,
) -> anyhow::Result<BTreeMap<(String, &'static str), u64>> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    rt.block_on(async {
        let store = Store::open(&dir.join("convoy.sqlite"))?;
        let now = convoy_proto::clock::unix_now_s();
        store
            .insert_run(RunRow {
                id: RUN.into(),
                state: RunState::Finished,
                order: samples.iter().map(|r| r.id.clone()).collect(),
                route: "thesis".into(),
                preset: Preset::Thesis,
                created_at: now,
                started_at: Some(now),
                finished_at: Some(now + hours * 3600.0),
            })
            .await?;
        fill(&store, samples, period_s, hours).await
    })
}

/// A line of /proc/PID/status in MB (Linux; None elsewhere).
fn status_mb(pid: u32, key: &str) -> Option<f64> {
    Some(convoy_lab::process::status_kb(pid, key)? / 1000.0)
}

/// The server's RSS sampled on a thread of its own while a download goes: the highest seen.
struct Sampler {
    stop: Arc<AtomicBool>,
    peak_kb: Arc<AtomicU64>,
    thread: std::thread::JoinHandle<()>,
}

impl Sampler {
    fn start(pid: u32) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let peak_kb = Arc::new(AtomicU64::new(0));
        let (s, p) = (stop.clone(), peak_kb.clone());
        let thread = std::thread::spawn(move || {
            while !s.load(Ordering::Relaxed) {
                if let Some(mb) = status_mb(pid, "VmRSS:") {
                    p.fetch_max((mb * 1000.0) as u64, Ordering::Relaxed);
                }
                std::thread::sleep(SAMPLE_EVERY);
            }
        });
        Self {
            stop,
            peak_kb,
            thread,
        }
    }

    /// The highest RSS seen, MB.
    fn stop(self) -> f64 {
        self.stop.store(true, Ordering::Relaxed);
        let _ = self.thread.join();
        self.peak_kb.load(Ordering::Relaxed) as f64 / 1000.0
    }
}

/// GET `path` over HTTP/1.0 (the body ends when the connection does), the body written to
/// `to` as it comes: the status and the `X-Convoy-Records` header.
fn download(port: u16, path: &str, to: &Path) -> anyhow::Result<(u16, String)> {
    let mut sock = std::net::TcpStream::connect(("127.0.0.1", port))?;
    write!(
        sock,
        "GET {path} HTTP/1.0\r\nHost: 127.0.0.1:{port}\r\nAuthorization: Bearer {TOKEN}\r\n\r\n"
    )?;
    let mut r = BufReader::with_capacity(1 << 16, sock);
    let mut status = 0;
    let mut records = String::new();
    loop {
        let mut line = String::new();
        if r.read_line(&mut line)? == 0 {
            bail!("{path}: the answer ended in its header");
        }
        let line = line.trim_end();
        if line.is_empty() {
            break;
        }
        if let Some(code) = line.strip_prefix("HTTP/1.") {
            status = code.get(2..5).and_then(|c| c.parse().ok()).unwrap_or(0);
        } else if let Some((k, v)) = line.split_once(':')
            && k.eq_ignore_ascii_case(convoy_server::services::record_state::HEADER)
        {
            records = v.trim().to_string();
        }
    }
    let mut file = std::io::BufWriter::new(std::fs::File::create(to)?);
    std::io::copy(&mut r, &mut file)?;
    file.flush()?;
    Ok((status, records))
}

/// Per robot and stream, what run.mcap holds: scans, steps (`record`) and odometry.
fn mcap_counts(
    bytes: &[u8],
    robots: &[String],
) -> anyhow::Result<BTreeMap<(String, &'static str), u64>> {
    let by_topic = convoy_record::mcap_in::sample_counts(bytes)?;
    let mut out = BTreeMap::new();
    for id in robots {
        for (stream, topic) in [
            (StreamKind::Scan, "scan"),
            (StreamKind::Step, "record"),
            (StreamKind::Odometry, "odometry"),
        ] {
            let n = by_topic
                .get(&format!("/{id}/{topic}"))
                .copied()
                .unwrap_or(0);
            out.insert((id.clone(), stream.as_str()), n);
        }
    }
    Ok(out)
}

/// Lines of a zip entry.
fn entry_lines(zip: &mut zip::ZipArchive<std::fs::File>, name: &str) -> anyhow::Result<u64> {
    let entry = zip.by_name(name).with_context(|| name.to_string())?;
    let mut n = 0;
    for line in BufReader::new(entry).split(b'\n') {
        line?;
        n += 1;
    }
    Ok(n)
}

/// Per robot and stream, what logs.zip holds: steps in full_log.csv (the control log must
/// agree), odometry in odometry.log, scans in its run.mcap.
fn zip_counts(
    path: &Path,
    robots: &[String],
) -> anyhow::Result<BTreeMap<(String, &'static str), u64>> {
    let mut zip = zip::ZipArchive::new(std::fs::File::open(path)?)?;
    let mut mcap = Vec::new();
    zip.by_name("run.mcap")?.read_to_end(&mut mcap)?;
    let mut out = mcap_counts(&mcap, robots)?;
    drop(mcap);
    for id in robots {
        let full = entry_lines(&mut zip, &format!("{id}/full_log.csv"))?.saturating_sub(1);
        let control = entry_lines(&mut zip, &format!("{id}/control_log.csv"))?.saturating_sub(1);
        if full != control {
            bail!("{id}: full_log.csv has {full} steps, control_log.csv {control}");
        }
        out.insert((id.clone(), StreamKind::Step.as_str()), full);
        let odometry = entry_lines(&mut zip, &format!("{id}/odometry.log"))?;
        out.insert((id.clone(), StreamKind::Odometry.as_str()), odometry);
    }
    Ok(out)
}

fn start_server(dir: &Path) -> anyhow::Result<(Killed, u16)> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let child = std::process::Command::new(std::env::current_exe()?)
        .args(["server", "--bind", &format!("127.0.0.1:{port}"), "--data"])
        .arg(dir)
        .env("CONVOY_TOKEN", TOKEN)
        .env("RUST_LOG", "warn")
        .stdout(std::process::Stdio::null())
        .spawn()?;
    let server = Killed(child);
    let deadline = Instant::now() + Duration::from_secs(60);
    let probe = dir.join("probe.json");
    loop {
        if let Ok((200, _)) = download(port, &format!("/api/runs/{RUN}"), &probe) {
            return Ok((server, port));
        }
        if Instant::now() > deadline {
            bail!("the server did not answer on port {port} within 60 s");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// One download's figures.
fn measure(
    pid: u32,
    port: u16,
    what: &str,
    to: &Path,
    idle_mb: f64,
) -> anyhow::Result<(serde_json::Value, u16, String)> {
    let before = status_mb(pid, "VmRSS:").unwrap_or(0.0);
    let sampler = Sampler::start(pid);
    let t0 = Instant::now();
    let (status, records) = download(port, &format!("/api/runs/{RUN}/{what}"), to)?;
    let took_s = t0.elapsed().as_secs_f64();
    let peak = sampler.stop().max(before);
    let bytes = std::fs::metadata(to)?.len();
    Ok((
        serde_json::json!({
            "bytes": bytes, "seconds": took_s, "mb_per_s": bytes as f64 / 1e6 / took_s,
            "rss_before_mb": before, "rss_peak_mb": peak, "rss_growth_mb": peak - before,
            "rss_growth_from_idle_mb": peak - idle_mb,
            "records": records,
        }),
        status,
        records,
    ))
}

pub(crate) fn run(args: &BenchDownloadArgs) -> anyhow::Result<()> {
    if !(args.hours.is_finite() && args.hours > 0.0 && args.hours <= 24.0) {
        bail!("--hours must be above 0 and at most 24, not {}", args.hours);
    }
    if !(2..=10).contains(&args.robots) {
        bail!("--robots must be 2 to 10, not {}", args.robots);
    }
    let dir: PathBuf =
        std::env::temp_dir().join(format!("convoy-bench-download-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let result = bench(args, &dir);
    let _ = std::fs::remove_dir_all(&dir);
    result
}

fn bench(args: &BenchDownloadArgs, dir: &Path) -> anyhow::Result<()> {
    let (samples, period_s) = sample(args.robots)?;
    let t0 = Instant::now();
    let stored = make_store(dir, &samples, period_s, args.hours)?;
    let fill_s = t0.elapsed().as_secs_f64();
    let store_mb = ["convoy.sqlite", "convoy.sqlite-wal"]
        .iter()
        .filter_map(|f| std::fs::metadata(dir.join(f)).ok())
        .map(|m| m.len() as f64 / 1e6)
        .sum::<f64>();
    let total: u64 = stored.values().sum();
    eprintln!(
        "store: {total} records of {} h x {} robots in {fill_s:.0} s ({store_mb:.0} MB); serving",
        args.hours, args.robots
    );
    let (server, port) = start_server(dir)?;
    let pid = server.id();
    let robots: Vec<String> = samples.iter().map(|r| r.id.clone()).collect();
    let mut figures = serde_json::json!({
        "hours": args.hours, "robots": args.robots, "records": total, "store_mb": store_mb,
        "fill_s": fill_s,
    });
    let mut whole = true;
    // The server's RSS idle, before the first download.
    let idle_mb = status_mb(pid, "VmRSS:").unwrap_or(0.0);
    figures["server_rss_idle_mb"] = idle_mb.into();
    for what in ["run.mcap", "logs.zip"] {
        let to = dir.join(what);
        let (mut f, status, records) = measure(pid, port, what, &to, idle_mb)?;
        if status != 200 {
            bail!("GET {what}: HTTP {status}");
        }
        let got = if what == "run.mcap" {
            mcap_counts(&std::fs::read(&to)?, &robots)?
        } else {
            zip_counts(&to, &robots)?
        };
        let every = got == stored;
        whole &= every;
        f["every_record"] = every.into();
        figures[what] = f.clone();
        if !args.json {
            println!(
                "{what}: {:.1} MB in {:.1} s ({:.0} MB/s), {records}; server RSS {:.1} MB before, peak {:.1} MB (growth {:.1} MB; {:.1} MB over the idle server's {idle_mb:.1}); every stored record in it: {every}",
                f["bytes"].as_f64().unwrap_or(0.0) / 1e6,
                f["seconds"].as_f64().unwrap_or(0.0),
                f["mb_per_s"].as_f64().unwrap_or(0.0),
                f["rss_before_mb"].as_f64().unwrap_or(0.0),
                f["rss_peak_mb"].as_f64().unwrap_or(0.0),
                f["rss_growth_mb"].as_f64().unwrap_or(0.0),
                f["rss_growth_from_idle_mb"].as_f64().unwrap_or(0.0),
            );
        }
        if !every {
            eprintln!("{what}: stored {stored:?}, in the download {got:?}");
        }
        let _ = std::fs::remove_file(&to);
    }
    figures["server_rss_high_water_mb"] = status_mb(pid, "VmHWM:").unwrap_or(0.0).into();
    drop(server);
    if args.json {
        println!("{figures}");
    } else {
        println!(
            "server RSS high-water mark over its life: {:.1} MB",
            figures["server_rss_high_water_mb"].as_f64().unwrap_or(0.0)
        );
    }
    if !whole {
        bail!("a download did not hold every stored record");
    }
    Ok(())
}
