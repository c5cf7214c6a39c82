//! The leader's loop: plays its SMR-CL route, once or whenever the server starts a run, as
//! dead-man wheel commands from the agent ([`super::route`]), so the route stops with the
//! agent; and stops it when the server has been gone for [`SERVER_LOSS_STOP`].

use std::future::Future;
use std::time::Duration;

use convoy_proto::FollowerParams;
use convoy_proto::clock::unix_now_s;
use convoy_proto::smrcl::{OdoSample, Reply};
use convoy_proto::wire::{
    AgentMsg, EventKind, HAND_ROUTE, RecordBody, StreamKind, Telemetry, TeleopRecord,
};

use super::config::{
    AgentConfig, AgentError, AgentReport, SERVER_LOSS_STOP, end_run, next_control, odometry_body,
    record_event, reset_odometry, tell,
};
use super::eyes::{Eyes, next_event};
use super::hand::HandPlayer;
use super::route::{RoutePlayer, RouteStep};
use crate::lidar::LidarEvent;
use crate::logs::{LogSink, Logs};
use crate::mrc::{MrcError, MrcLink};
use crate::uplink::{Control, Uplink};

/// How a route ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum RouteEnd {
    Done,
    Aborted,
    Shutdown,
}

fn route_player(route: &str) -> Result<RoutePlayer, AgentError> {
    RoutePlayer::new(route, convoy_proto::robot::SMR.wheel_base_m)
        .map_err(|e| AgentError::Config(format!("route: {e}")))
}

/// What drives the leader through a run: its SMR-CL route, or an operator's hand.
#[derive(Debug)]
enum Player {
    Route(Box<RoutePlayer>),
    Hand(HandPlayer),
}

impl Player {
    /// The player of a run's route: [`HAND_ROUTE`] is driven by hand within the run's limits.
    fn of_run(route: &str, params: &FollowerParams) -> Result<Self, AgentError> {
        if route == HAND_ROUTE {
            Ok(Self::Hand(HandPlayer::new(
                params.hand,
                convoy_proto::robot::SMR.wheel_base_m,
            )))
        } else {
            route_player(route).map(|p| Self::Route(Box::new(p)))
        }
    }

    /// One odometry sample, at `wall_s` on the agent's own clock (the hand's dead-man).
    fn on_odometry(&mut self, s: OdoSample, wall_s: f64) -> RouteStep {
        match self {
            Self::Route(p) => p.on_odometry(s),
            Self::Hand(h) => h.on_odometry(s, wall_s),
        }
    }
}

pub(crate) async fn run_leader(
    cfg: AgentConfig,
    shutdown: impl Future<Output = ()>,
) -> Result<AgentReport, AgentError> {
    let mut mrc = MrcLink::connect(&cfg.mrc_addr).await?;
    let mut eyes = Eyes::open(&cfg).await?;
    let local_logs = Logs::open(cfg.log_dir.as_ref(), false)?;
    let (mut logs, mut uplink) = match cfg.server.clone() {
        Some(u) => (LogSink::disabled(), Some(Uplink::start(u, local_logs)?)),
        None => (local_logs.spawn(), None),
    };
    let mut report = AgentReport {
        robot: cfg.robot.clone(),
        ..AgentReport::default()
    };
    tokio::pin!(shutdown);
    if uplink.is_none() {
        let links = Links {
            mrc: &mut mrc,
            eyes: &mut eyes,
            logs: &mut logs,
            uplink: &mut uplink,
        };
        report.route_done = play_alone(&cfg, links, &mut shutdown).await?;
    } else {
        loop {
            tokio::select! {
                () = &mut shutdown => break,
                ctl = next_control(&mut uplink) => match ctl {
                    // Only a leader still playing the route is resumed (the server aborts the
                    // run of one that comes back without it); that one is inside play_route.
                    Control::StartRun { resume: true, .. } => {}
                    Control::StartRun { run, route, version, params, .. } => {
                        let player = match route.as_deref().map(|r| Player::of_run(r, &params)) {
                            Some(Ok(l)) => l,
                            Some(Err(e)) => {
                                record_event(&mut uplink, Some((&run, version)), EventKind::Error, e.to_string());
                                continue;
                            }
                            None => continue,
                        };
                        tell(&mut uplink, AgentMsg::ParamsAck { run: run.clone(), version });
                        set_current_run(&uplink, Some(&run));
                        if let Some(e) = eyes.as_mut() {
                            e.set_params(&params);
                            e.restart();
                        }
                        let links = Links { mrc: &mut mrc, eyes: &mut eyes, logs: &mut logs, uplink: &mut uplink };
                        let end = play_route(&cfg, links, player, Some((&run, version)), &mut shutdown).await;
                        set_current_run(&uplink, None);
                        end_run(&mut uplink, &run);
                        let end = end?;
                        if end == RouteEnd::Done {
                            report.route_done = true;
                            tell(&mut uplink, AgentMsg::RouteDone { run });
                        }
                        if end == RouteEnd::Shutdown {
                            break;
                        }
                    }
                    Control::Params { run, version, .. } => {
                        tell(&mut uplink, AgentMsg::ParamsAck { run, version });
                    }
                    Control::StopRun { .. } | Control::EStop => mrc.stop_robot().await,
                    Control::Hold { .. }
                    | Control::Beams { .. }
                    | Control::AheadSpeed { .. }
                    | Control::Teleop { .. }
                    | Control::Ack { .. }
                    | Control::Resend { .. }
                    | Control::Ping { .. }
                    | Control::EndsStored { .. } => {}
                },
                line = mrc.recv() => match line {
                    Some(Reply::Odometry(s)) => {
                        if let Some(u) = &uplink {
                            u.telemetry(Telemetry { time_s: unix_now_s(), robot_time_s: Some(s.time_s), pose: s.pose, speed_mps: s.velocity_mps, ..guard_telemetry(&eyes) });
                        }
                    }
                    Some(_) => {}
                    None => mrc.lost(),
                },
                // Between runs the scans only keep the stream fresh.
                _ = next_event(&mut eyes) => {}
            }
        }
        mrc.stop_robot().await;
    }
    if let Some(e) = eyes {
        e.close().await;
    }
    logs.finish().await;
    if let Some(u) = uplink {
        u.close(Duration::from_secs(2)).await;
    }
    report.mrc_reconnects = mrc.reconnects;
    Ok(report)
}

/// Without a server: plays `--route` once; whether it ran to its end.
async fn play_alone(
    cfg: &AgentConfig,
    links: Links<'_>,
    shutdown: &mut (impl Future<Output = ()> + Unpin),
) -> Result<bool, AgentError> {
    let route = cfg.route.as_deref().map(route_player).transpose()?;
    let player = route.ok_or_else(|| AgentError::Config("a leader needs --route".into()))?;
    let player = Player::Route(Box::new(player));
    let end = play_route(cfg, links, player, None, shutdown).await?;
    Ok(end == RouteEnd::Done)
}

/// The leader's links a route is played on.
struct Links<'a> {
    mrc: &'a mut MrcLink,
    eyes: &'a mut Option<Eyes>,
    logs: &'a mut LogSink,
    uplink: &'a mut Option<Uplink>,
}

/// Telemetry's guard fields, the rest default.
fn guard_telemetry(eyes: &Option<Eyes>) -> Telemetry {
    let (guard_interventions, guard_last) = eyes.as_ref().map_or((0, None), Eyes::interventions);
    Telemetry {
        guard_holding: eyes.as_ref().is_some_and(Eyes::holding),
        guard_interventions,
        guard_last,
        ..Telemetry::default()
    }
}

/// Tells the uplink which run the leader is driving (for the hello after a reconnect).
fn set_current_run(uplink: &Option<Uplink>, run: Option<&str>) {
    if let Some(u) = uplink {
        u.set_current_run(run);
    }
}

/// Plays the route from zeroed odometry to the end: done once the last statement has run and
/// the robot has been still for 0.5 s.
async fn play_route(
    cfg: &AgentConfig,
    links: Links<'_>,
    mut player: Player,
    run: Option<(&str, u32)>,
    shutdown: &mut (impl Future<Output = ()> + Unpin),
) -> Result<RouteEnd, AgentError> {
    let Links {
        mrc,
        eyes,
        logs,
        uplink,
    } = links;
    reset_odometry(mrc).await;
    // The agent's own clock, for the hand's dead-man.
    let began = tokio::time::Instant::now();
    let wall_s = || began.elapsed().as_secs_f64();
    let mut poll = tokio::time::interval(Duration::from_millis(500));
    // Held with its run, the route stands (its statements wait on the odometry).
    let mut held = false;
    // The newest odometry's time, which places an operator's command in the record.
    let mut robot_time_s = None;
    loop {
        tokio::select! {
            () = &mut *shutdown => {
                mrc.stop_robot().await;
                return Ok(RouteEnd::Shutdown);
            }
            ctl = next_control(uplink) => match ctl {
                Control::StopRun { .. } | Control::EStop => {
                    mrc.stop_robot().await;
                    if let Some((r, _)) = run {
                        tell(uplink, AgentMsg::Stopped { run: r.to_string() });
                    }
                    return Ok(RouteEnd::Aborted);
                }
                Control::Params { run, version, params } => {
                    if let Some(e) = eyes.as_mut() {
                        e.set_params(&params);
                    }
                    if let Player::Hand(h) = &mut player {
                        h.set_limits(params.hand);
                    }
                    tell(uplink, AgentMsg::ParamsAck { run, version });
                }
                Control::Teleop { run: r, v_mps, omega_rad_s, by } => match &mut player {
                    Player::Hand(h) if run.is_some_and(|(id, _)| id == r) => {
                        h.on_command(v_mps, omega_rad_s, wall_s());
                        let teleop = TeleopRecord { time_s: unix_now_s(), robot_time_s, v_mps, omega_rad_s, by };
                        record_teleop(uplink, run, teleop);
                    }
                    _ => {}
                },
                Control::Hold { run: r, on } if run.is_some_and(|(id, _)| id == r) => {
                    held = on;
                    if on {
                        mrc.stop_robot().await;
                    }
                    tracing::warn!(robot = %cfg.robot, run = %r, held = on, "run hold: the route {}", if on { "stands" } else { "goes on" });
                }
                Control::Hold { .. } => {}
                Control::StartRun { .. }
                | Control::Beams { .. }
                | Control::AheadSpeed { .. }
                | Control::Ack { .. }
                | Control::Resend { .. }
                | Control::Ping { .. }
                    | Control::EndsStored { .. } => {}
            },
            _ = poll.tick() => {
                // A leader that lost the server for 2 s stops, so the convoy halts behind it.
                let lost = uplink.as_ref().and_then(Uplink::disconnected_for).is_some_and(|d| d > SERVER_LOSS_STOP);
                if run.is_some() && lost {
                    mrc.stop_robot().await;
                    record_event(uplink, run, EventKind::ServerLost, "route stopped after 2 s without the server".into());
                    tracing::warn!(robot = %cfg.robot, "server unreachable for 2 s; route stopped");
                    return Ok(RouteEnd::Aborted);
                }
            }
            ev = next_event(eyes) => on_lidar(cfg, mrc, eyes, uplink, run, ev).await,
            line = mrc.recv() => match line {
                Some(Reply::Odometry(s)) => {
                    logs.odometry(&s);
                    robot_time_s = Some(s.time_s);
                    if let Some(e) = eyes.as_mut() {
                        e.tick(s.time_s);
                    }
                    if let Some(u) = uplink.as_mut() {
                        if let Some((r, v)) = run {
                            u.record(r, StreamKind::Odometry, v, odometry_body(&s));
                        }
                        u.telemetry(Telemetry { time_s: unix_now_s(), robot_time_s: Some(s.time_s), pose: s.pose, speed_mps: s.velocity_mps, param_version: run.map_or(0, |r| r.1), held, ..guard_telemetry(eyes) });
                    }
                    let step = player.on_odometry(s, wall_s());
                    player_news(cfg, uplink, run, &mut player);
                    if let Some(end) = on_step(cfg, mrc, eyes, held, s.time_s, step).await? {
                        return Ok(end);
                    }
                }
                Some(_) => {}
                None => {
                    // The robot stops by itself (the dead-man); a route half driven is not
                    // picked up again on a new link.
                    mrc.lost();
                    return Err(MrcError::Lost(cfg.mrc_addr.clone()).into());
                }
            }
        }
    }
}

/// An operator's command taken by the hand-driven leader, kept in the run's teleop stream.
fn record_teleop(uplink: &mut Option<Uplink>, run: Option<(&str, u32)>, teleop: TeleopRecord) {
    if let (Some(u), Some((r, version))) = (uplink.as_mut(), run) {
        u.record(
            r,
            StreamKind::Teleop,
            version,
            RecordBody::Teleop { teleop },
        );
    }
}

/// What the player has to tell after a sample: the route's statements (debug log), the
/// hand's dead-man stop (an event of the run).
fn player_news(
    cfg: &AgentConfig,
    uplink: &mut Option<Uplink>,
    run: Option<(&str, u32)>,
    player: &mut Player,
) {
    match player {
        Player::Route(p) => {
            while let Some(e) = p.next_event() {
                let (k, of) = p.progress();
                tracing::debug!(robot = %cfg.robot, event = %e, statement = k, of, "route");
            }
        }
        Player::Hand(h) => {
            if let Some(note) = h.take_note() {
                let what = note.describe();
                tracing::info!(robot = %cfg.robot, "{what}");
                record_event(uplink, run, EventKind::Hand, what);
            }
        }
    }
}

/// One step of the route player: the wheel command written (held at zero while the run is
/// held, through the guard), the odometry reset, or the route's end.
async fn on_step(
    cfg: &AgentConfig,
    mrc: &mut MrcLink,
    eyes: &mut Option<Eyes>,
    held: bool,
    time_s: f64,
    step: RouteStep,
) -> Result<Option<RouteEnd>, AgentError> {
    match step {
        RouteStep::Hold => {}
        RouteStep::Drive(l, r) => {
            let (l, r) = if held { (0.0, 0.0) } else { (l, r) };
            let cmd = eyes.as_mut().map_or((l, r), |e| {
                let c = e.drive(time_s, l, r);
                (c.left_mps, c.right_mps)
            });
            if !mrc.drive(cmd.0, cmd.1).await {
                return Err(MrcError::Lost(cfg.mrc_addr.clone()).into());
            }
        }
        RouteStep::ResetOdometry => reset_odometry(mrc).await,
        RouteStep::Done => {
            mrc.stop_robot().await;
            return Ok(Some(RouteEnd::Done));
        }
        RouteStep::ResetFailed => {
            mrc.stop_robot().await;
            return Err(AgentError::Config(format!(
                "mrc at {} did not zero the odometry within 2 s of `set \"$odox\" 0`",
                cfg.mrc_addr
            )));
        }
    }
    Ok(None)
}

/// The leader's LiDAR during a route: a scan through the guard (the held-back command written
/// at once, an intervention told), or the LiDAR lost (the route held at zero) or back.
async fn on_lidar(
    cfg: &AgentConfig,
    mrc: &mut MrcLink,
    eyes: &mut Option<Eyes>,
    uplink: &mut Option<Uplink>,
    run: Option<(&str, u32)>,
    ev: LidarEvent,
) {
    let Some(e) = eyes.as_mut() else {
        return;
    };
    match ev {
        LidarEvent::Scan(scan, _) => {
            let checked = e.on_scan(&scan);
            let Some(cmd) = checked.command else {
                return;
            };
            mrc.drive(cmd.left_mps, cmd.right_mps).await;
            if let Some(n) = checked.note.filter(|n| n.began) {
                let what = n.describe();
                tracing::warn!(robot = %cfg.robot, "{what}");
                record_event(uplink, run, EventKind::Guard, what);
            }
        }
        LidarEvent::Lost => {
            e.set_blind(true);
            mrc.stop_robot().await;
            tracing::warn!(robot = %cfg.robot, "leader's LiDAR lost: the route is held until it is back");
            record_event(
                uplink,
                run,
                EventKind::Error,
                "LiDAR lost: route held at zero".into(),
            );
        }
        LidarEvent::Back => e.set_blind(false),
    }
}
