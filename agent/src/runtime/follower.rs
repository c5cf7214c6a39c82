//! The follower's loop on its real links: a [`FollowerLoop`] owns the robot's state and has one
//! method per event (a scan, the LiDAR lost or back, a line from mrc, an order from the server,
//! a watchdog tick); [`run_follower`] opens the links and feeds it the events.

use std::collections::VecDeque;
use std::future::Future;
use std::time::{Duration, Instant};

use convoy_follower::{Follower, Relayed, WheelCommand};
use convoy_proto::clock::unix_now_s;
use convoy_proto::latency::LatencyRecorder;
use convoy_proto::smrcl::Reply;
use convoy_proto::wire::{AgentMsg, EventKind, RecordBody, StreamKind, Telemetry};
use convoy_proto::{
    FollowerParams, FollowerRecord, RangesMm, ScanGeometry, ScanRecord, ScanView, Vec2,
};
use tokio::sync::{mpsc, watch};

use super::versions::{Offer, VersionGate};

use super::config::{
    AgentConfig, AgentError, AgentReport, LIDAR_TIMEOUT_S, beams_msg, end_run, next_control,
    odometry_body, record_event, reset_odometry, tell,
};
use crate::lidar::{LidarEvent, LidarLink, LidarSource, Scan, stream_scans};
use crate::logs::{LogSink, Logs};
use crate::mrc::{ClockMap, MrcLink, OdometryBuffer};
use crate::uplink::{Control, Uplink, UplinkConfig};

/// Without mrc's clock (its stream gone), the robot is stopped after this long without a scan
/// on the host's clock.
const HOST_SCAN_TIMEOUT: Duration = Duration::from_secs(1);
/// Dashboard beams go with every this many scans while a browser asks for them.
const BEAMS_EVERY: u64 = 5;

/// Scans per second over the last second.
#[derive(Debug, Default)]
struct ScanRate {
    times_s: VecDeque<f64>,
}

impl ScanRate {
    fn tick(&mut self, t_s: f64) -> f64 {
        self.times_s.push_back(t_s);
        while self.times_s.front().is_some_and(|f| t_s - f >= 1.0) {
            self.times_s.pop_front();
        }
        let span_s = self
            .times_s
            .back()
            .zip(self.times_s.front())
            .map_or(0.0, |(b, f)| b - f);
        if span_s > 0.0 {
            (self.times_s.len() - 1) as f64 / span_s
        } else {
            0.0
        }
    }
}

/// One follower robot's state between events.
#[derive(Debug)]
struct FollowerLoop {
    cfg: AgentConfig,
    mrc: MrcLink,
    geometry: ScanGeometry,
    logs: LogSink,
    uplink: Option<Uplink>,
    /// The run being followed and its parameter version; without a server, "local" at once.
    run: Option<(String, u32)>,
    params: FollowerParams,
    versions: VersionGate,
    follower: Follower,
    /// The follower was started afresh and has not stepped since (recorded with the next scan).
    follower_fresh: bool,
    odo: OdometryBuffer,
    clock: ClockMap,
    report: AgentReport,
    latencies: LatencyRecorder,
    last_scan_mrc_s: Option<f64>,
    last_scan_host: Instant,
    /// The robot was stopped for want of scans, and has not had one since.
    stopped_blind: bool,
    scan_rate: ScanRate,
    beams_on: bool,
    /// The robot ahead's speed as last relayed (speed, commanded, when it arrived).
    ahead_speed: Option<(f64, bool, Instant)>,
    /// The guard's interventions in followers this agent started before the current one,
    /// and its latest intervention.
    guard_before: u64,
    guard_last: Option<convoy_proto::GuardNote>,
    /// The run is held by the server: the robot stands until released.
    held: bool,
}

impl FollowerLoop {
    fn tell(&mut self, msg: AgentMsg) {
        tell(&mut self.uplink, msg);
    }

    /// Stops the robot once for want of scans.
    async fn stop_blind(&mut self) {
        if !self.stopped_blind {
            self.mrc.stop_robot().await;
            self.report.lidar_stops += 1;
            self.stopped_blind = true;
        }
    }

    /// A scan: one control step, its wheel command written at once, then the logs.
    async fn on_scan(&mut self, scan: Scan, dropped: u64) {
        self.report.dropped_frames = dropped;
        let Some(latest) = self.odo.latest() else {
            return;
        };
        let t = self.clock.map(scan.timestamp_ms, latest.time_s);
        let pose = self.odo.pose_at(t).unwrap_or(latest.pose);
        self.report.scans += 1;
        self.last_scan_mrc_s = Some(t);
        self.last_scan_host = Instant::now();
        self.stopped_blind = false;
        let scan_hz = self.scan_rate.tick(t);
        let beams = self.beams_on && self.report.scans.is_multiple_of(BEAMS_EVERY);
        let Some((run_id, version)) = &self.run else {
            // Not in a run: the robot stays where it is.
            let idle = self.idle_telemetry(pose, &latest, scan_hz);
            if let Some(u) = &mut self.uplink {
                u.telemetry(idle);
                if beams {
                    u.send(beams_msg(&self.geometry, &scan.ranges_mm));
                }
            }
            return;
        };
        let version = *version;
        let view = ScanView {
            geometry: &self.geometry,
            ranges_mm: &scan.ranges_mm,
        };
        // On the scan's clock: arrived this long before the scan did.
        let relayed = self.ahead_speed.map(|(speed_mps, commanded, at)| Relayed {
            speed_mps,
            commanded,
            received_s: t - scan.received.saturating_duration_since(at).as_secs_f64(),
        });
        let (cmd, rec) = self.follower.step(t, &view, pose, &self.params, relayed);
        // Held with its run, the robot stands (the follower keeps tracking for the release).
        let cmd = if self.held { WheelCommand::STOP } else { cmd };
        let written = self.mrc.drive(cmd.left_mps, cmd.right_mps).await;
        let latency_ms = written.then(|| scan.received.elapsed().as_secs_f64() * 1000.0);
        if let Some(ms) = latency_ms {
            self.latencies.record_ms(ms);
        }
        let fresh = std::mem::take(&mut self.follower_fresh);
        self.logs.record(&rec);
        if let Some(note) = rec.guard {
            self.guard_last = Some(note);
            if note.began {
                let what = note.describe();
                tracing::warn!(robot = %self.cfg.robot, run = %run_id, "{what}");
                record_event(
                    &mut self.uplink,
                    Some((run_id.as_str(), version)),
                    EventKind::Guard,
                    what,
                );
            }
        }
        let telemetry = Telemetry {
            scan_to_command_ms: latency_ms,
            ..self.telemetry(&rec, pose, latest.velocity_mps, version, scan_hz)
        };
        if let Some(u) = &mut self.uplink {
            // What the step consumed, for replay; after the command is on its way.
            let host_time_s = unix_now_s() - scan.received.elapsed().as_secs_f64();
            let input = ScanRecord {
                time_s: t,
                sensor_ms: scan.timestamp_ms,
                host_time_s,
                geometry: self.geometry,
                ranges_mm: RangesMm(scan.ranges_mm),
                pose,
                relayed,
                fresh,
            };
            if beams {
                u.send(beams_msg(&self.geometry, &input.ranges_mm.0));
            }
            u.record(
                run_id,
                StreamKind::Scan,
                version,
                RecordBody::Scan {
                    scan: Box::new(input),
                },
            );
            u.record(
                run_id,
                StreamKind::Step,
                version,
                RecordBody::Step { step: rec },
            );
            u.telemetry(telemetry);
        }
        if self.cfg.keep_records {
            self.report.records.push(rec);
        }
    }

    /// What a follower outside a run reports: where it stands, its scan rate, its clock.
    fn idle_telemetry(
        &self,
        pose: convoy_proto::Pose2,
        latest: &convoy_proto::smrcl::OdoSample,
        scan_hz: f64,
    ) -> Telemetry {
        Telemetry {
            time_s: unix_now_s(),
            robot_time_s: Some(latest.time_s),
            pose,
            speed_mps: latest.velocity_mps,
            scan_hz,
            dropped_frames: self.report.dropped_frames,
            ..Telemetry::default()
        }
    }

    fn telemetry(
        &self,
        rec: &FollowerRecord,
        pose: convoy_proto::Pose2,
        speed_mps: f64,
        param_version: u32,
        scan_hz: f64,
    ) -> Telemetry {
        Telemetry {
            time_s: unix_now_s(),
            robot_time_s: self.odo.latest().map(|o| o.time_s),
            pose,
            speed_mps,
            speed_cmd_mps: Some(rec.velocity_cmd_mps),
            relayed: self.follower.relayed(),
            distance_m: (rec.distance_m >= 0.0).then_some(rec.distance_m),
            cluster_size: rec.cluster_size,
            state: rec.state,
            param_version,
            scan_hz,
            target_lidar_m: self.follower.aim_lidar_m(),
            ahead_lidar_m: (rec.cluster_size > 0)
                .then_some(Vec2::new(rec.centroid_x_m, rec.centroid_y_m)),
            dropped_frames: self.report.dropped_frames,
            guard_holding: rec.guard.is_some(),
            held: self.held,
            guard_interventions: self.follower.guard_interventions() + self.guard_before,
            guard_last: self.guard_last,
            ..Telemetry::default()
        }
    }

    /// The LiDAR went away: the robot stops (once) until it is back.
    async fn on_lidar_lost(&mut self) {
        self.report.lidar_losses += 1;
        self.stop_blind().await;
    }

    /// The LiDAR is back: its clock starts afresh.
    fn on_lidar_back(&mut self) {
        self.clock.reset();
    }

    /// A line from mrc, or None when the connection is gone.
    async fn on_mrc(&mut self, line: Option<Reply>) {
        match line {
            Some(Reply::Odometry(s)) => {
                self.odo.push(s);
                self.logs.odometry(&s);
                if let (Some(u), Some((run_id, version))) = (&mut self.uplink, &self.run) {
                    u.record(run_id, StreamKind::Odometry, *version, odometry_body(&s));
                }
                // Measured on mrc's clock: scans have stopped arriving.
                let blind = self
                    .last_scan_mrc_s
                    .is_some_and(|t| s.time_s - t > LIDAR_TIMEOUT_S);
                if blind {
                    self.stop_blind().await;
                }
            }
            Some(_) => {}
            None => {
                self.mrc.lost();
                self.odo.clear();
                self.clock.reset();
            }
        }
    }

    /// An order from the server.
    async fn on_control(&mut self, ctl: Control) {
        match ctl {
            Control::StartRun {
                run,
                params,
                version,
                resume,
                ..
            } => {
                if !resume {
                    reset_odometry(&mut self.mrc).await;
                    self.odo.clear();
                }
                let same_run = self.run.as_ref().is_some_and(|(r, _)| *r == run);
                if let Some((old, _)) = self.run.as_ref().filter(|_| !same_run) {
                    let old = old.clone();
                    end_run(&mut self.uplink, &old);
                }
                if !(resume && same_run) {
                    self.versions.clear();
                    self.held = false;
                    self.guard_before += self.follower.guard_interventions();
                    self.follower = Follower::new();
                    self.follower_fresh = true;
                    self.ahead_speed = None;
                }
                tracing::info!(robot = %self.cfg.robot, run = %run, param_version = version, resume, "run started");
                self.run = Some((run.clone(), version));
                if let Some(u) = &self.uplink {
                    u.set_current_run(Some(&run));
                }
                self.offer_params(run, version, params);
            }
            Control::Params {
                run,
                version,
                params,
            } => {
                if self
                    .run
                    .as_ref()
                    .is_some_and(|(current, _)| *current == run)
                {
                    self.offer_params(run, version, params);
                }
            }
            Control::StopRun { run } => {
                if self.run.as_ref().is_some_and(|(r, _)| *r == run) {
                    self.mrc.stop_robot().await;
                    self.run = None;
                    if let Some(u) = &self.uplink {
                        u.set_current_run(None);
                    }
                    end_run(&mut self.uplink, &run);
                    self.tell(AgentMsg::Stopped { run });
                }
            }
            Control::EStop => {
                self.mrc.stop_robot().await;
                tracing::warn!(robot = %self.cfg.robot, "e-stop");
                let run = self.run.take();
                if let Some(u) = &self.uplink {
                    u.set_current_run(None);
                }
                record_event(
                    &mut self.uplink,
                    run.as_ref().map(|(r, v)| (r.as_str(), *v)),
                    EventKind::Estop,
                    "motorcmds 0 0, flushcmds".into(),
                );
                if let Some((r, _)) = &run {
                    end_run(&mut self.uplink, r);
                }
            }
            Control::Hold { run, on } => {
                if self.run.as_ref().is_some_and(|(r, _)| *r == run) {
                    self.held = on;
                    if on {
                        self.mrc.stop_robot().await;
                    }
                    tracing::warn!(robot = %self.cfg.robot, run = %run, held = on, "run hold");
                }
            }
            Control::Beams { on } => self.beams_on = on,
            // The uplink's own business.
            Control::Ack { .. }
            | Control::Ping { .. }
            | Control::Resend { .. }
            | Control::EndsStored { .. } => {}
            Control::AheadSpeed {
                speed_mps,
                commanded,
            } => {
                self.ahead_speed = Some((speed_mps, commanded, Instant::now()));
            }
        }
    }

    /// A parameter version of the current run: applied between two control steps (the next
    /// scan uses the whole new set) if it is newer than the one in force, and acknowledged
    /// once.
    fn offer_params(&mut self, run: String, version: u32, params: FollowerParams) {
        match self.versions.offer(version) {
            Offer::Apply => {
                self.params = params;
                if let Some((_, v)) = &mut self.run {
                    *v = version;
                }
                tracing::info!(robot = %self.cfg.robot, run = %run, param_version = version, "parameters applied");
                self.tell(AgentMsg::ParamsAck { run, version });
            }
            Offer::Repeat => {}
            Offer::Stale { in_force } => {
                tracing::info!(robot = %self.cfg.robot, run = %run, param_version = version, in_force, "older parameter version ignored");
            }
        }
    }

    /// The watchdog: no scans on the host's clock stops the robot; a lost mrc is retried.
    async fn on_tick(&mut self) {
        if self.report.scans > 0 && self.last_scan_host.elapsed() > HOST_SCAN_TIMEOUT {
            self.stop_blind().await;
        }
        self.mrc.ensure().await;
    }

    /// Stops the robot, closes the logs and the uplink, and says what happened.
    async fn finish(mut self) -> AgentReport {
        self.mrc.stop_robot().await;
        self.logs.finish().await;
        if let Some(u) = self.uplink {
            u.close(Duration::from_secs(2)).await;
        }
        self.report.latency_ms = self.latencies.summary();
        self.report.mrc_reconnects = self.mrc.reconnects;
        self.report
    }
}

/// The sensor's VV and PP answers, for the server's robot list.
fn lidar_info(link: &LidarLink) -> serde_json::Value {
    let kv = |pairs: &[(String, String)]| -> serde_json::Value {
        pairs
            .iter()
            .map(|(k, v)| (k.clone(), serde_json::Value::from(v.clone())))
            .collect::<serde_json::Map<_, _>>()
            .into()
    };
    serde_json::json!({"vv": kv(&link.info.vv), "pp": kv(&link.info.pp)})
}

/// Opens the links and builds the loop; the LiDAR's scans come on the returned channel.
async fn open(cfg: AgentConfig) -> Result<(FollowerLoop, LidarLink, LidarSource), AgentError> {
    let source = cfg
        .lidar
        .clone()
        .ok_or_else(|| AgentError::Config("a follower needs --lidar".into()))?;
    let mrc = MrcLink::connect(&cfg.mrc_addr).await?;
    let mut link = LidarLink::open(&source).await?;
    link.start_streaming().await?;
    let geometry = link.geometry();
    let local_logs = Logs::open(cfg.log_dir.as_ref(), true)?;
    let model = link
        .info
        .pp
        .iter()
        .find(|(k, _)| k == "MODL")
        .map_or("?", |(_, v)| v.as_str());
    tracing::info!(robot = %cfg.robot, lidar = %source, model, beams = geometry.count, mrc = %cfg.mrc_addr, "follower connected");
    // With a server the uplink writes the local logs together with its spool.
    let (logs, uplink) = match cfg.server.clone() {
        Some(u) => {
            let u = Uplink::start(
                UplinkConfig {
                    lidar: lidar_info(&link),
                    ..u
                },
                local_logs,
            )?;
            (LogSink::disabled(), Some(u))
        }
        None => (local_logs.spawn(), None),
    };
    // Without a server the follower follows at once; with one it waits to be started.
    let run = uplink.is_none().then(|| ("local".to_string(), 0));
    let lp = FollowerLoop {
        params: cfg.params.clone(),
        report: AgentReport {
            robot: cfg.robot.clone(),
            ..AgentReport::default()
        },
        cfg,
        mrc,
        geometry,
        logs,
        uplink,
        run,
        versions: VersionGate::default(),
        follower: Follower::new(),
        follower_fresh: true,
        odo: OdometryBuffer::default(),
        clock: ClockMap::default(),
        latencies: LatencyRecorder::new(),
        last_scan_mrc_s: None,
        last_scan_host: Instant::now(),
        stopped_blind: false,
        scan_rate: ScanRate::default(),
        beams_on: false,
        ahead_speed: None,
        guard_before: 0,
        guard_last: None,
        held: false,
    };
    Ok((lp, link, source))
}

/// A follower robot until `shutdown` resolves (or its LiDAR task ends).
pub(crate) async fn run_follower(
    cfg: AgentConfig,
    shutdown: impl Future<Output = ()>,
) -> Result<AgentReport, AgentError> {
    let (mut lp, link, source) = open(cfg).await?;
    // Two scans at most wait for the loop: a late scan is worth less than a fresh one.
    let (scan_tx, mut scans) = mpsc::channel(2);
    let (stop_tx, stop_rx) = watch::channel(false);
    let lidar = tokio::spawn(stream_scans(link, source, scan_tx, stop_rx));
    let mut watchdog = tokio::time::interval(Duration::from_millis(50));
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            () = &mut shutdown => break,
            ev = scans.recv() => match ev {
                Some(LidarEvent::Scan(scan, dropped)) => lp.on_scan(scan, dropped).await,
                Some(LidarEvent::Lost) => lp.on_lidar_lost().await,
                Some(LidarEvent::Back) => lp.on_lidar_back(),
                None => break,
            },
            line = lp.mrc.recv() => lp.on_mrc(line).await,
            ctl = next_control(&mut lp.uplink) => lp.on_control(ctl).await,
            _ = watchdog.tick() => lp.on_tick().await,
        }
    }
    let _ = stop_tx.send(true);
    let _ = lidar.await;
    Ok(lp.finish().await)
}
