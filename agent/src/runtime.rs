//! The agent: one robot's loop on its real links. A follower is paced by LiDAR scans and
//! calls the pure [`Follower`] core; a leader plays an SMR-CL route on mrc. Logs are written
//! as the run goes; the robot is stopped whenever the agent stops or loses its LiDAR.

use std::collections::VecDeque;
use std::future::Future;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use convoy_proto::{FollowerParams, FollowerRecord, ScanGeometry, ScanView, Vec2};
use serde_json::json;
use tokio::sync::{mpsc, watch};

use crate::lidar::{LidarError, LidarLink, LidarSource, Scan};
use crate::logs::{LogError, LogSink, Logs};
use crate::mrc::{self, ClockMap, MrcError, MrcWriter, OdometryBuffer};
use crate::uplink::{Control, Uplink, UplinkConfig, UplinkError};
use convoy_follower::{Follower, Relayed};
use convoy_proto::clock::unix_now_s;
use convoy_proto::latency::{LatencyMs, LatencyRecorder};
use convoy_proto::smrcl::{OdoSample, Reply, Request};
use convoy_proto::wire::{AgentMsg, EventKind, OdometryRecord, RecordBody, StreamKind, Telemetry};

pub use convoy_proto::wire::Role;

/// Everything an agent needs.
#[derive(Debug, Clone)]
pub struct AgentConfig {
    pub robot: String,
    pub role: Role,
    pub lidar: Option<LidarSource>,
    pub mrc_addr: String,
    /// The leader's SMR-CL route.
    pub route: Option<String>,
    pub params: FollowerParams,
    pub log_dir: Option<PathBuf>,
    /// Keep every record in memory for the report (the in-process simulator uses them).
    pub keep_records: bool,
    /// The coordinator: with it, the agent waits for runs and follows the server's orders;
    /// without it, a follower follows at once and a leader plays `route` once.
    pub server: Option<UplinkConfig>,
}

/// What an agent did.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct AgentReport {
    pub robot: String,
    pub scans: u64,
    pub dropped_frames: u64,
    /// Scan received to `motorcmds` written (none for a leader, or before the first scan).
    pub latency_ms: Option<LatencyMs>,
    pub lidar_losses: u32,
    pub lidar_stops: u32,
    pub mrc_reconnects: u32,
    pub route_done: bool,
    #[serde(skip)]
    pub records: Vec<FollowerRecord>,
}

/// Why an agent could not start or had to stop.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    #[error(transparent)]
    Lidar(#[from] LidarError),
    #[error(transparent)]
    Mrc(#[from] MrcError),
    #[error(transparent)]
    Log(#[from] LogError),
    #[error("{0}")]
    Config(String),
    #[error(transparent)]
    Uplink(#[from] UplinkError),
}

/// A leader stops its route after this long without the server.
pub const SERVER_LOSS_STOP: Duration = Duration::from_secs(2);

/// The LiDAR is considered lost after this long without a scan (mrc clock).
pub const LIDAR_TIMEOUT_S: f64 = 0.3;

/// Runs the agent until its work is done (a leader's route) or `shutdown` resolves.
pub async fn run(
    cfg: AgentConfig,
    shutdown: impl Future<Output = ()>,
) -> Result<AgentReport, AgentError> {
    match cfg.role {
        Role::Follower => run_follower(cfg, shutdown).await,
        Role::Leader => run_leader(cfg, shutdown).await,
    }
}

enum LidarEvent {
    Scan(Scan, u64),
    Lost,
    Back,
}

/// Owns the LiDAR: streams scans, reopens with backoff when it vanishes, QT at the end.
async fn lidar_task(
    mut link: LidarLink,
    source: LidarSource,
    tx: mpsc::Sender<LidarEvent>,
    mut stop: watch::Receiver<bool>,
) {
    let mut dropped_before = 0u64;
    loop {
        let result = tokio::select! {
            r = link.next_scan(Duration::from_millis(500)) => r,
            _ = stop.changed() => {
                link.stop().await;
                return;
            }
        };
        match result {
            Ok(scan) => {
                if tx
                    .send(LidarEvent::Scan(scan, dropped_before + link.dropped_frames))
                    .await
                    .is_err()
                {
                    link.stop().await;
                    return;
                }
            }
            Err(e) => {
                dropped_before += link.dropped_frames;
                tracing::warn!(lidar = %source, error = %e, "LiDAR lost; reopening");
                let _ = tx.send(LidarEvent::Lost).await;
                let mut backoff = Duration::from_millis(50);
                link = loop {
                    tokio::select! {
                        _ = tokio::time::sleep(backoff) => {}
                        _ = stop.changed() => return,
                    }
                    match LidarLink::open(&source).await {
                        Ok(mut l) => match l.start_streaming().await {
                            Ok(()) => break l,
                            Err(e) => {
                                tracing::debug!(lidar = %source, error = %e, "LiDAR not streaming yet")
                            }
                        },
                        Err(e) if backoff >= Duration::from_secs(1) => {
                            tracing::debug!(lidar = %source, error = %e, "LiDAR still gone")
                        }
                        Err(_) => {}
                    }
                    backoff = (backoff * 2).min(Duration::from_secs(2));
                };
                tracing::info!(lidar = %source, "LiDAR is back");
                let _ = tx.send(LidarEvent::Back).await;
            }
        }
    }
}

/// The mrc link with reconnection: a dead link is retried with backoff, and whatever could not
/// be sent is dropped (a stale wheel command is worse than none).
struct Mrc {
    addr: String,
    writer: Option<MrcWriter>,
    rx: Option<mpsc::UnboundedReceiver<Reply>>,
    next_try: Instant,
    backoff: Duration,
    reconnects: u32,
}

impl Mrc {
    async fn connect(addr: &str) -> Result<Self, MrcError> {
        let (w, rx) = mrc::connect(addr).await?;
        Ok(Self {
            addr: addr.into(),
            writer: Some(w),
            rx: Some(rx),
            next_try: Instant::now(),
            backoff: Duration::from_millis(50),
            reconnects: 0,
        })
    }

    async fn ensure(&mut self) -> bool {
        if self.writer.is_some() {
            return true;
        }
        if Instant::now() < self.next_try {
            return false;
        }
        match mrc::connect(&self.addr).await {
            Ok((w, rx)) => {
                self.writer = Some(w);
                self.rx = Some(rx);
                self.reconnects += 1;
                self.backoff = Duration::from_millis(50);
                tracing::info!(mrc = %self.addr, reconnects = self.reconnects, "mrc reconnected");
                true
            }
            Err(_) => {
                self.next_try = Instant::now() + self.backoff;
                self.backoff = (self.backoff * 2).min(Duration::from_secs(2));
                false
            }
        }
    }

    fn lost(&mut self) {
        if self.writer.take().is_some() {
            tracing::warn!(mrc = %self.addr, "mrc connection lost; reconnecting");
        }
        self.rx = None;
        self.next_try = Instant::now();
    }

    async fn write(&mut self, request: &Request) -> bool {
        if !self.ensure().await {
            return false;
        }
        let ok = match &mut self.writer {
            Some(w) => w.write(request).await.is_ok(),
            None => false,
        };
        if !ok {
            self.lost();
        }
        ok
    }

    async fn stop_robot(&mut self) {
        self.write(&Request::MotorCmds {
            left_mps: 0.0,
            right_mps: 0.0,
        })
        .await;
        self.write(&Request::FlushCmds).await;
    }

    /// The next line, or pending forever while disconnected.
    async fn recv(&mut self) -> Option<Reply> {
        match &mut self.rx {
            Some(rx) => rx.recv().await,
            None => std::future::pending().await,
        }
    }
}

async fn run_follower(
    cfg: AgentConfig,
    shutdown: impl Future<Output = ()>,
) -> Result<AgentReport, AgentError> {
    let source = cfg
        .lidar
        .clone()
        .ok_or_else(|| AgentError::Config("a follower needs --lidar".into()))?;
    let mut mrc = Mrc::connect(&cfg.mrc_addr).await?;
    let mut link = LidarLink::open(&source).await?;
    link.start_streaming().await?;
    let geometry = link.geometry();
    let local_logs = Logs::open(cfg.log_dir.as_ref(), true)?;
    {
        let model = link
            .info
            .pp
            .iter()
            .find(|(k, _)| k == "MODL")
            .map_or("?", |(_, v)| v.as_str());
        tracing::info!(robot = %cfg.robot, lidar = %source, model, beams = geometry.count, mrc = %cfg.mrc_addr, "follower connected");
    }
    let (scan_tx, mut scans) = mpsc::channel(2);
    let (stop_tx, stop_rx) = watch::channel(false);
    let kv = |pairs: &[(String, String)]| -> serde_json::Value {
        pairs
            .iter()
            .map(|(k, v)| (k.clone(), serde_json::Value::from(v.clone())))
            .collect::<serde_json::Map<_, _>>()
            .into()
    };
    let lidar_info = serde_json::json!({"vv": kv(&link.info.vv), "pp": kv(&link.info.pp)});
    let lidar = tokio::spawn(lidar_task(link, source, scan_tx, stop_rx));

    // With a server the uplink writes the local logs together with its spool.
    let (logs, mut uplink) = match cfg.server.clone() {
        Some(u) => {
            let u = Uplink::start(
                UplinkConfig {
                    lidar: lidar_info,
                    ..u
                },
                local_logs,
            )?;
            (LogSink::disabled(), Some(u))
        }
        None => (local_logs.spawn(), None),
    };
    // Without a server the follower follows at once; with one it waits to be started.
    let mut run: Option<(String, u32)> = uplink.is_none().then(|| ("local".to_string(), 0));
    let mut params = cfg.params.clone();
    let mut follower = Follower::new();
    let mut odo = OdometryBuffer::default();
    let mut clock = ClockMap::default();
    let mut report = AgentReport {
        robot: cfg.robot.clone(),
        ..AgentReport::default()
    };
    let mut latencies = LatencyRecorder::new();
    let mut last_scan_mrc_s: Option<f64> = None;
    let mut last_scan_host = Instant::now();
    let mut stopped_blind = false;
    let mut scan_times_s: VecDeque<f64> = VecDeque::with_capacity(16);
    let mut beams_on = false;
    // The robot ahead's speed as last relayed, and when it arrived.
    let mut ahead_speed: Option<(f64, bool, Instant)> = None;
    let mut watchdog = tokio::time::interval(Duration::from_millis(50));
    tokio::pin!(shutdown);

    loop {
        tokio::select! {
            () = &mut shutdown => break,
            ev = scans.recv() => match ev {
                Some(LidarEvent::Scan(scan, dropped)) => {
                    report.dropped_frames = dropped;
                    let Some(latest) = odo.latest() else { continue };
                    let t = clock.map(scan.timestamp_ms, latest.time_s);
                    let pose = odo.pose_at(t).unwrap_or(latest.pose);
                    report.scans += 1;
                    last_scan_mrc_s = Some(t);
                    last_scan_host = Instant::now();
                    stopped_blind = false;
                    scan_times_s.push_back(t);
                    while scan_times_s.front().is_some_and(|f| t - f >= 1.0) {
                        scan_times_s.pop_front();
                    }
                    let span_s = scan_times_s.back().zip(scan_times_s.front()).map_or(0.0, |(b, f)| b - f);
                    let scan_hz = if span_s > 0.0 { (scan_times_s.len() - 1) as f64 / span_s } else { 0.0 };
                    // Beams for the dashboard, every 5th scan while asked for (after the command).
                    let beams = beams_on && report.scans.is_multiple_of(5);
                    let Some((run_id, version)) = &run else {
                        // Not in a run: the robot stays where it is.
                        if let Some(u) = &uplink {
                            u.telemetry(Telemetry { time_s: unix_now_s(), pose, speed_mps: latest.velocity_mps, scan_hz, ..Telemetry::default() });
                            if beams {
                                u.send(beams_msg(&geometry, &scan.ranges_mm));
                            }
                        }
                        continue;
                    };
                    let view = ScanView { geometry: &geometry, ranges_mm: &scan.ranges_mm };
                    // On the scan's clock: arrived this long before the scan did.
                    let relayed = ahead_speed.map(|(speed_mps, commanded, at)| Relayed {
                        speed_mps,
                        commanded,
                        received_s: t - scan.received.saturating_duration_since(at).as_secs_f64(),
                    });
                    let (cmd, rec) = follower.step(t, &view, pose, &params, relayed);
                    if mrc.write(&Request::MotorCmds { left_mps: cmd.left_mps, right_mps: cmd.right_mps }).await {
                        latencies.record_ms(scan.received.elapsed().as_secs_f64() * 1000.0);
                    }
                    logs.record(&rec);
                    if let Some(u) = &mut uplink {
                        u.record(run_id, StreamKind::Step, *version, RecordBody::Step { step: rec });
                        u.telemetry(Telemetry {
                            time_s: unix_now_s(),
                            pose,
                            speed_mps: latest.velocity_mps,
                            speed_cmd_mps: Some(rec.velocity_cmd_mps),
                            relayed: follower.relayed(),
                            distance_m: (rec.distance_m >= 0.0).then_some(rec.distance_m),
                            cluster_size: rec.cluster_size,
                            state: rec.state,
                            param_version: *version,
                            scan_hz,
                            target_lidar_m: follower.aim_lidar_m(),
                            ahead_lidar_m: (rec.cluster_size > 0).then_some(Vec2::new(rec.centroid_x_m, rec.centroid_y_m)),
                        });
                        if beams {
                            u.send(beams_msg(&geometry, &scan.ranges_mm));
                        }
                    }
                    if cfg.keep_records {
                        report.records.push(rec);
                    }
                }
                Some(LidarEvent::Lost) => {
                    report.lidar_losses += 1;
                    if !stopped_blind {
                        mrc.stop_robot().await;
                        report.lidar_stops += 1;
                        stopped_blind = true;
                    }
                }
                Some(LidarEvent::Back) => clock.reset(),
                None => break,
            },
            line = mrc.recv() => match line {
                Some(Reply::Odometry(s)) => {
                    odo.push(s);
                    logs.odometry(&s);
                    if let (Some(u), Some((run_id, version))) = (&mut uplink, &run) {
                        u.record(run_id, StreamKind::Odometry, *version, odometry_body(&s));
                    }
                    let blind = last_scan_mrc_s.is_some_and(|t| s.time_s - t > LIDAR_TIMEOUT_S);
                    if blind && !stopped_blind {
                        mrc.stop_robot().await;
                        report.lidar_stops += 1;
                        stopped_blind = true;
                    }
                }
                Some(_) => {}
                None => {
                    mrc.lost();
                    odo.clear();
                    clock.reset();
                }
            },
            ctl = next_control(&mut uplink) => match ctl {
                Control::Start { run: id, params: p, version, resume, .. } => {
                    if !resume {
                        reset_odometry(&mut mrc).await;
                        odo.clear();
                    }
                    follower = Follower::new();
                    ahead_speed = None;
                    params = p;
                    if let Some(u) = &uplink {
                        u.send(AgentMsg::ParamsAck { run: id.clone(), version });
                    }
                    tracing::info!(robot = %cfg.robot, run = %id, param_version = version, "run started");
                    run = Some((id, version));
                }
                Control::Params { run: id, version, params: p } => {
                    // Applied between two control steps: the next scan uses the whole new set.
                    if let Some((current, v)) = &mut run && *current == id {
                        params = p;
                        *v = version;
                        if let Some(u) = &uplink {
                            u.send(AgentMsg::ParamsAck { run: id, version });
                        }
                    }
                }
                Control::Stop { run: id } => {
                    if run.as_ref().is_some_and(|(r, _)| *r == id) {
                        mrc.stop_robot().await;
                        run = None;
                        if let Some(u) = &uplink {
                            u.send(AgentMsg::Stopped { run: id });
                        }
                    }
                }
                Control::EStop => {
                    mrc.stop_robot().await;
                    if let Some(u) = &uplink {
                        u.send(AgentMsg::Event { run: run.as_ref().map(|(r, _)| r.clone()), kind: EventKind::Estop, detail: "motorcmds 0 0, flushcmds".into() });
                    }
                    run = None;
                }
                Control::Beams { on } => beams_on = on,
                Control::AheadSpeed { speed_mps, commanded } => {
                    ahead_speed = Some((speed_mps, commanded, Instant::now()));
                }
            },
            _ = watchdog.tick() => {
                // Without mrc's clock (stream gone), fall back to ours.
                if !stopped_blind && report.scans > 0 && last_scan_host.elapsed() > Duration::from_secs(1) {
                    mrc.stop_robot().await;
                    report.lidar_stops += 1;
                    stopped_blind = true;
                }
                if mrc.writer.is_none() {
                    mrc.ensure().await;
                }
            }
        }
    }
    mrc.stop_robot().await;
    let _ = stop_tx.send(true);
    let _ = lidar.await;
    logs.finish().await;
    if let Some(u) = uplink {
        u.close(Duration::from_secs(2)).await;
    }
    report.latency_ms = latencies.summary();
    report.mrc_reconnects = mrc.reconnects;
    Ok(report)
}

/// How a route ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum RouteEnd {
    Done,
    Aborted,
    Shutdown,
}

fn route_lines(route: &str) -> Result<Vec<Request>, AgentError> {
    convoy_proto::smrcl::route_requests(route)
        .map_err(|e| AgentError::Config(format!("route: {e}")))
}

async fn run_leader(
    cfg: AgentConfig,
    shutdown: impl Future<Output = ()>,
) -> Result<AgentReport, AgentError> {
    let mut mrc = Mrc::connect(&cfg.mrc_addr).await?;
    let local_logs = Logs::open(cfg.log_dir.as_ref(), false)?;
    let (logs, mut uplink) = match cfg.server.clone() {
        Some(u) => (LogSink::disabled(), Some(Uplink::start(u, local_logs)?)),
        None => (local_logs.spawn(), None),
    };
    let mut report = AgentReport {
        robot: cfg.robot.clone(),
        ..AgentReport::default()
    };
    tokio::pin!(shutdown);
    if uplink.is_none() {
        let route = cfg
            .route
            .clone()
            .ok_or_else(|| AgentError::Config("a leader needs --route".into()))?;
        let lines = route_lines(&route)?;
        let end = play_route(
            &cfg,
            &mut mrc,
            &logs,
            &lines,
            &mut uplink,
            None,
            &mut shutdown,
        )
        .await?;
        report.route_done = end == RouteEnd::Done;
    } else {
        loop {
            tokio::select! {
                () = &mut shutdown => break,
                ctl = next_control(&mut uplink) => match ctl {
                    // A resumed run's route is already in mrc's queue (or done): nothing to replay.
                    Control::Start { resume: true, .. } => {}
                    Control::Start { run, route, version, .. } => {
                        let lines = match route.as_deref().map(route_lines) {
                            Some(Ok(l)) => l,
                            Some(Err(e)) => {
                                if let Some(u) = &uplink {
                                    u.send(AgentMsg::Event { run: Some(run), kind: EventKind::Error, detail: e.to_string() });
                                }
                                continue;
                            }
                            None => continue,
                        };
                        if let Some(u) = &uplink {
                            u.send(AgentMsg::ParamsAck { run: run.clone(), version });
                        }
                        reset_odometry(&mut mrc).await;
                        let end = play_route(&cfg, &mut mrc, &logs, &lines, &mut uplink, Some((&run, version)), &mut shutdown).await?;
                        if end == RouteEnd::Done {
                            report.route_done = true;
                            if let Some(u) = &uplink {
                                u.send(AgentMsg::RouteDone { run });
                            }
                        }
                        if end == RouteEnd::Shutdown {
                            break;
                        }
                    }
                    Control::Params { run, version, .. } => {
                        if let Some(u) = &uplink {
                            u.send(AgentMsg::ParamsAck { run, version });
                        }
                    }
                    Control::Stop { .. } | Control::EStop => mrc.stop_robot().await,
                    Control::Beams { .. } | Control::AheadSpeed { .. } => {}
                },
                line = mrc.recv() => match line {
                    Some(Reply::Odometry(s)) => {
                        if let Some(u) = &uplink {
                            u.telemetry(Telemetry { time_s: unix_now_s(), pose: s.pose, speed_mps: s.velocity_mps, ..Telemetry::default() });
                        }
                    }
                    Some(_) => {}
                    None => mrc.lost(),
                },
            }
        }
        mrc.stop_robot().await;
    }
    logs.finish().await;
    if let Some(u) = uplink {
        u.close(Duration::from_secs(2)).await;
    }
    report.mrc_reconnects = mrc.reconnects;
    Ok(report)
}

/// Queues the route on mrc and watches it to the end: done once the last statement has
/// started and the robot has been still for 0.5 s.
async fn play_route(
    cfg: &AgentConfig,
    mrc: &mut Mrc,
    logs: &LogSink,
    lines: &[Request],
    uplink: &mut Option<Uplink>,
    run: Option<(&str, u32)>,
    shutdown: &mut (impl Future<Output = ()> + Unpin),
) -> Result<RouteEnd, AgentError> {
    for l in lines {
        if !mrc.write(l).await {
            return Err(MrcError::Lost(cfg.mrc_addr.clone()).into());
        }
    }
    let mut queued: Vec<u32> = Vec::new();
    let mut last_started = 0u32;
    let mut still_since: Option<f64> = None;
    let mut poll = tokio::time::interval(Duration::from_millis(100));
    loop {
        tokio::select! {
            () = &mut *shutdown => {
                mrc.stop_robot().await;
                return Ok(RouteEnd::Shutdown);
            }
            ctl = next_control(uplink) => match ctl {
                Control::Stop { .. } | Control::EStop => {
                    mrc.stop_robot().await;
                    if let (Some(u), Some((r, _))) = (uplink.as_ref(), run) {
                        u.send(AgentMsg::Stopped { run: r.to_string() });
                    }
                    return Ok(RouteEnd::Aborted);
                }
                Control::Params { run, version, .. } => {
                    if let Some(u) = uplink.as_ref() {
                        u.send(AgentMsg::ParamsAck { run, version });
                    }
                }
                Control::Start { .. } | Control::Beams { .. } | Control::AheadSpeed { .. } => {}
            },
            _ = poll.tick() => {
                // A leader that lost the server for 2 s stops, so the convoy halts behind it.
                let lost = uplink.as_ref().and_then(Uplink::disconnected_for).is_some_and(|d| d > SERVER_LOSS_STOP);
                if run.is_some() && lost {
                    mrc.stop_robot().await;
                    if let (Some(u), Some((r, _))) = (uplink.as_ref(), run) {
                        u.send(AgentMsg::Event { run: Some(r.to_string()), kind: EventKind::ServerLost, detail: "route stopped after 2 s without the server".into() });
                    }
                    tracing::warn!(robot = %cfg.robot, "server unreachable for 2 s; route stopped");
                    return Ok(RouteEnd::Aborted);
                }
                mrc.write(&Request::GetEvent { timeout_s: 0.0 }).await;
            }
            line = mrc.recv() => match line {
                Some(Reply::Queued(id)) => queued.push(id),
                Some(Reply::Event(e)) => {
                    let started = e.strip_prefix("ID").and_then(|r| r.strip_suffix(" started")).and_then(|n| n.parse::<u32>().ok());
                    if let Some(id) = started {
                        last_started = last_started.max(id);
                        let k = queued.iter().position(|q| *q == id).map_or(0, |p| p + 1);
                        tracing::debug!(robot = %cfg.robot, statement = k, of = lines.len(), "route statement started");
                    }
                }
                Some(Reply::Odometry(s)) => {
                    logs.odometry(&s);
                    if let Some(u) = uplink.as_mut() {
                        if let Some((r, v)) = run {
                            u.record(r, StreamKind::Odometry, v, odometry_body(&s));
                        }
                        u.telemetry(Telemetry { time_s: unix_now_s(), pose: s.pose, speed_mps: s.velocity_mps, param_version: run.map_or(0, |r| r.1), ..Telemetry::default() });
                    }
                    // The odometry reset and the route's own lines are all queued first.
                    let all_started = queued.len() >= lines.len() && queued.last().is_some_and(|l| last_started >= *l);
                    if all_started && s.velocity_mps.abs() < 0.005 {
                        let since = *still_since.get_or_insert(s.time_s);
                        if s.time_s - since > 0.5 {
                            return Ok(RouteEnd::Done);
                        }
                    } else {
                        still_since = None;
                    }
                }
                Some(_) => {}
                None => {
                    // The route lives in mrc's queue; a lost link cannot resend it, so stop.
                    mrc.lost();
                    return Err(MrcError::Lost(cfg.mrc_addr.clone()).into());
                }
            }
        }
    }
}

/// The next order from the server, or pending forever without one.
async fn next_control(uplink: &mut Option<Uplink>) -> Control {
    match uplink {
        Some(u) => match u.control.recv().await {
            Some(c) => c,
            None => std::future::pending().await,
        },
        None => std::future::pending().await,
    }
}

/// Zero odometry at the start of a run (queued, so it happens before anything queued after).
async fn reset_odometry(mrc: &mut Mrc) {
    for v in ["$odox", "$odoy", "$odoth"] {
        if let Ok(set) = Request::statement(&format!("set \"{v}\" 0")) {
            mrc.write(&set).await;
        }
    }
}

fn odometry_body(s: &OdoSample) -> RecordBody {
    RecordBody::Odometry {
        odometry: OdometryRecord {
            time_s: s.time_s,
            pose: s.pose,
            velocity_mps: s.velocity_mps,
        },
    }
}

/// The stats summary as one JSON object.
pub fn stats_json(r: &AgentReport) -> serde_json::Value {
    json!({
        "robot": r.robot,
        "scans": r.scans,
        "dropped_frames": r.dropped_frames,
        "latency_ms": r.latency_ms,
        "lidar_losses": r.lidar_losses,
        "lidar_stops": r.lidar_stops,
        "mrc_reconnects": r.mrc_reconnects,
        "route_done": r.route_done,
    })
}

/// Every 2nd valid beam's end point in the LiDAR frame, in millimetres (for the dashboard).
fn beams_msg(g: &ScanGeometry, ranges_mm: &[u32]) -> AgentMsg {
    let view = ScanView {
        geometry: g,
        ranges_mm,
    };
    let points_mm = (0..view.len())
        .step_by(2)
        .filter_map(|i| {
            let p = Vec2::from_polar(view.range_m(i)? * 1000.0, g.angle_rad(i));
            Some([p.x.round() as i32, p.y.round() as i32])
        })
        .collect();
    AgentMsg::Beams {
        time_s: unix_now_s(),
        points_mm,
    }
}
