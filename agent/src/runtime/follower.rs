//! The follower's runner on its real links: a [`FollowerLoop`] owns the links and has one
//! method per event (a scan, the LiDAR lost or back, a line from mrc, an order from the server,
//! a watchdog tick), each handing the event to the pure loop (`convoy_follower::robot`) and
//! carrying out what it decides; [`run_follower`] opens the links and feeds it the events.

use std::collections::VecDeque;
use std::future::Future;
use std::time::{Duration, Instant};

use convoy_follower::robot::{Action, RobotLoop, ScanIn, Start, StopCause};
use convoy_proto::clock::unix_now_s;
use convoy_proto::latency::LatencyRecorder;
use convoy_proto::smrcl::Reply;
use convoy_proto::wire::{AgentMsg, EventKind, RecordBody, StreamKind, Telemetry};
use convoy_proto::{FollowerRecord, RangesMm, ScanGeometry, ScanRecord, ScanView, Vec2};
use tokio::sync::{mpsc, watch};

use super::config::{
    AgentConfig, AgentError, AgentReport, beams_msg, end_run, next_control, odometry_body,
    record_event, reset_odometry, tell,
};
use super::route::{RouteStep, ZeroWait};
use crate::lidar::{LidarEvent, LidarLink, LidarSource, Scan, stream_scans};
use crate::logs::{LogSink, Logs};
use crate::mrc::{ClockMap, MrcLink, OdometryBuffer};
use crate::uplink::{Control, Uplink, UplinkConfig};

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

/// One follower robot's links and bookkeeping around its pure loop.
#[derive(Debug)]
struct FollowerLoop {
    cfg: AgentConfig,
    mrc: MrcLink,
    geometry: ScanGeometry,
    logs: LogSink,
    uplink: Option<Uplink>,
    /// The robot's decisions: orders, versions, blind stops, the hold, the follower itself.
    robot: RobotLoop,
    odo: OdometryBuffer,
    /// Set by a run's odometry reset until mrc's samples show it: the samples still on their
    /// way from before (the old frame, where the last run left the robot) are not the run's.
    odo_reset: Option<ZeroWait>,
    clock: ClockMap,
    report: AgentReport,
    latencies: LatencyRecorder,
    scan_rate: ScanRate,
    beams_on: bool,
    /// The host clock's origin: the loop is given host times as seconds since.
    epoch: Instant,
}

impl FollowerLoop {
    fn host_s(&self, at: Instant) -> f64 {
        at.saturating_duration_since(self.epoch).as_secs_f64()
    }

    /// Carries out what the loop decided, in order.
    async fn act(&mut self, actions: impl IntoIterator<Item = Action>) {
        for a in actions {
            self.act_one(a).await;
        }
    }

    async fn act_one(&mut self, action: Action) {
        let robot = &self.cfg.robot;
        match action {
            Action::Stop(cause) => {
                self.mrc.stop_robot().await;
                if cause == StopCause::Estop {
                    tracing::warn!(robot = %robot, "e-stop");
                }
            }
            Action::ResetOdometry => {
                reset_odometry(&mut self.mrc).await;
                self.odo.clear();
                self.odo_reset = Some(ZeroWait::new());
            }
            Action::EndRun(run) => end_run(&mut self.uplink, &run),
            Action::CurrentRun(run) => {
                if let Some(u) = &self.uplink {
                    u.set_current_run(run.as_deref());
                }
            }
            Action::Started {
                run,
                version,
                resume,
            } => {
                tracing::info!(robot = %robot, run = %run, param_version = version, resume, "run started");
            }
            Action::Ack { run, version } => {
                tracing::info!(robot = %robot, run = %run, param_version = version, "parameters applied");
                tell(&mut self.uplink, AgentMsg::ParamsAck { run, version });
            }
            Action::Stale {
                run,
                version,
                in_force,
            } => {
                tracing::info!(robot = %robot, run = %run, param_version = version, in_force, "older parameter version ignored");
            }
            Action::Stopped { run } => tell(&mut self.uplink, AgentMsg::Stopped { run }),
            Action::Event { run, kind, detail } => record_event(
                &mut self.uplink,
                run.as_ref().map(|r| (r.run.as_str(), r.version)),
                kind,
                detail,
            ),
            Action::Hold { run, on } => {
                tracing::warn!(robot = %robot, run = %run, held = on, "run hold");
            }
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
        let scan_hz = self.scan_rate.tick(t);
        let beams = self.beams_on && self.report.scans.is_multiple_of(BEAMS_EVERY);
        let input = ScanIn {
            time_s: t,
            received_host_s: self.host_s(scan.received),
            pose,
            scan: ScanView {
                geometry: &self.geometry,
                ranges_mm: &scan.ranges_mm,
            },
        };
        let Some(step) = self.robot.on_scan(input) else {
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
        let cmd = step.command;
        let written = self.mrc.drive(cmd.left_mps, cmd.right_mps).await;
        let latency_ms = written.then(|| scan.received.elapsed().as_secs_f64() * 1000.0);
        if let Some(ms) = latency_ms {
            self.latencies.record_ms(ms);
        }
        self.logs.record(&step.record);
        let version = &step.version;
        let Some(run_id) = self.robot.run().map(|r| r.run.as_str()) else {
            return;
        };
        if let Some(note) = step.guard_began {
            let what = note.describe();
            tracing::warn!(robot = %self.cfg.robot, run = %run_id, "{what}");
            record_event(
                &mut self.uplink,
                Some((run_id, *version)),
                EventKind::Guard,
                what,
            );
        }
        let telemetry = Telemetry {
            scan_to_command_ms: latency_ms,
            ..self.telemetry(&step.record, pose, latest.velocity_mps, *version, scan_hz)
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
                relayed: step.relayed,
                fresh: step.fresh,
            };
            if beams {
                u.send(beams_msg(&self.geometry, &input.ranges_mm.0));
            }
            u.record(
                run_id,
                StreamKind::Scan,
                *version,
                RecordBody::Scan {
                    scan: Box::new(input),
                },
            );
            u.record(
                run_id,
                StreamKind::Step,
                *version,
                RecordBody::Step { step: step.record },
            );
            u.telemetry(telemetry);
        }
        if self.cfg.keep_records {
            self.report.records.push(step.record);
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
        let follower = self.robot.follower();
        let (guard_interventions, guard_last) = self.robot.guard_summary();
        Telemetry {
            time_s: unix_now_s(),
            robot_time_s: self.odo.latest().map(|o| o.time_s),
            pose,
            speed_mps,
            speed_cmd_mps: Some(rec.velocity_cmd_mps),
            relayed: follower.relayed(),
            distance_m: (rec.distance_m >= 0.0).then_some(rec.distance_m),
            cluster_size: rec.cluster_size,
            state: rec.state,
            param_version,
            scan_hz,
            target_lidar_m: follower.aim_lidar_m(),
            ahead_lidar_m: (rec.cluster_size > 0)
                .then_some(Vec2::new(rec.centroid_x_m, rec.centroid_y_m)),
            dropped_frames: self.report.dropped_frames,
            guard_holding: rec.guard.is_some(),
            held: self.robot.held(),
            guard_interventions,
            guard_last,
            ..Telemetry::default()
        }
    }

    /// The LiDAR went away: the robot stops (once) until it is back.
    async fn on_lidar_lost(&mut self) {
        let a = self.robot.on_lidar_lost();
        self.act(a).await;
    }

    /// The LiDAR is back: its clock starts afresh.
    fn on_lidar_back(&mut self) {
        self.clock.reset();
    }

    /// Whether a sample is in the run's frame: not one from before an odometry reset that mrc
    /// has not shown yet (a run started where the last one left the robot would otherwise
    /// see its odometry jump to zero a step in, and its path with it).
    fn reset_shown(&mut self, s: &convoy_proto::smrcl::OdoSample) -> bool {
        let Some(wait) = self.odo_reset.as_mut() else {
            return true;
        };
        match wait.on_sample(s) {
            None => {
                self.odo_reset = None;
                true
            }
            Some(RouteStep::ResetFailed) => {
                tracing::warn!(robot = %self.cfg.robot, "mrc did not zero the odometry within 2 s: its samples are taken as they are");
                self.odo_reset = None;
                true
            }
            Some(_) => false,
        }
    }

    /// A line from mrc, or None when the connection is gone.
    async fn on_mrc(&mut self, line: Option<Reply>) {
        match line {
            Some(Reply::Odometry(s)) => {
                self.logs.odometry(&s);
                if self.reset_shown(&s) {
                    self.odo.push(s);
                    if let (Some(u), Some(r)) = (&mut self.uplink, self.robot.run()) {
                        u.record(&r.run, StreamKind::Odometry, r.version, odometry_body(&s));
                    }
                }
                let a = self.robot.on_odometry(s.time_s);
                self.act(a).await;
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
        let actions = match ctl {
            Control::StartRun {
                run,
                params,
                version,
                resume,
                ..
            } => self.robot.on_start(Start {
                run,
                version,
                params,
                resume,
            }),
            Control::Params {
                run,
                version,
                params,
            } => self.robot.on_params(run, version, params),
            Control::StopRun { run } => self.robot.on_stop(run),
            Control::EStop => self.robot.on_estop(),
            Control::Hold { run, on } => self.robot.on_hold(run, on),
            Control::Beams { on } => {
                self.beams_on = on;
                Vec::new()
            }
            Control::AheadSpeed {
                speed_mps,
                commanded,
            } => {
                let now = self.host_s(Instant::now());
                self.robot.on_ahead_speed(speed_mps, commanded, now);
                Vec::new()
            }
            // A follower is never driven by hand.
            Control::Teleop { .. } => Vec::new(),
            // The uplink's own business.
            Control::Ack { .. }
            | Control::Ping { .. }
            | Control::Resend { .. }
            | Control::EndsStored { .. } => Vec::new(),
        };
        self.act(actions).await;
    }

    /// The watchdog: no scans on the host's clock stops the robot; a lost mrc is retried.
    async fn on_tick(&mut self) {
        let a = self.robot.on_tick(self.host_s(Instant::now()));
        self.act(a).await;
        self.mrc.ensure().await;
    }

    /// Stops the robot, closes the logs and the uplink, and says what happened.
    async fn finish(mut self) -> AgentReport {
        self.mrc.stop_robot().await;
        self.logs.finish().await;
        if let Some(u) = self.uplink {
            u.close(Duration::from_secs(2)).await;
        }
        (self.report.lidar_stops, self.report.lidar_losses) = self.robot.lidar_counts();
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
    let robot = if uplink.is_none() {
        RobotLoop::following("local", cfg.params.clone())
    } else {
        RobotLoop::new(cfg.params.clone())
    };
    let lp = FollowerLoop {
        report: AgentReport {
            robot: cfg.robot.clone(),
            ..AgentReport::default()
        },
        cfg,
        mrc,
        geometry,
        logs,
        uplink,
        robot,
        odo: OdometryBuffer::default(),
        odo_reset: None,
        clock: ClockMap::default(),
        latencies: LatencyRecorder::new(),
        scan_rate: ScanRate::default(),
        beams_on: false,
        epoch: Instant::now(),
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
