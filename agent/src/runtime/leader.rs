//! The leader's loop: plays its SMR-CL route, once or whenever the server starts a run, as
//! dead-man wheel commands from the agent ([`super::route`]), so the route stops with the
//! agent; and stops it when the server has been gone for [`SERVER_LOSS_STOP`].

use std::future::Future;
use std::time::Duration;

use convoy_proto::clock::unix_now_s;
use convoy_proto::smrcl::Reply;
use convoy_proto::wire::{AgentMsg, EventKind, StreamKind, Telemetry};

use super::config::{
    AgentConfig, AgentError, AgentReport, SERVER_LOSS_STOP, next_control, odometry_body,
    record_event, reset_odometry, tell,
};
use super::route::{RoutePlayer, RouteStep};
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

pub(crate) async fn run_leader(
    cfg: AgentConfig,
    shutdown: impl Future<Output = ()>,
) -> Result<AgentReport, AgentError> {
    let mut mrc = MrcLink::connect(&cfg.mrc_addr).await?;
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
        let route = cfg
            .route
            .clone()
            .ok_or_else(|| AgentError::Config("a leader needs --route".into()))?;
        let player = route_player(&route)?;
        let end = play_route(
            &cfg,
            &mut mrc,
            &mut logs,
            player,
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
                    // Only a leader still playing the route is resumed (the server aborts the
                    // run of one that comes back without it); that one is inside play_route.
                    Control::StartRun { resume: true, .. } => {}
                    Control::StartRun { run, route, version, .. } => {
                        let player = match route.as_deref().map(route_player) {
                            Some(Ok(l)) => l,
                            Some(Err(e)) => {
                                record_event(&mut uplink, Some((&run, version)), EventKind::Error, e.to_string());
                                continue;
                            }
                            None => continue,
                        };
                        tell(&mut uplink, AgentMsg::ParamsAck { run: run.clone(), version });
                        set_current_run(&uplink, Some(&run));
                        let end = play_route(&cfg, &mut mrc, &mut logs, player, &mut uplink, Some((&run, version)), &mut shutdown).await;
                        set_current_run(&uplink, None);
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
                    Control::Beams { .. }
                    | Control::AheadSpeed { .. }
                    | Control::Ack { .. }
                    | Control::Resend { .. }
                    | Control::Ping { .. } => {}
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
    mrc: &mut MrcLink,
    logs: &mut LogSink,
    mut player: RoutePlayer,
    uplink: &mut Option<Uplink>,
    run: Option<(&str, u32)>,
    shutdown: &mut (impl Future<Output = ()> + Unpin),
) -> Result<RouteEnd, AgentError> {
    reset_odometry(mrc).await;
    let mut poll = tokio::time::interval(Duration::from_millis(500));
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
                Control::Params { run, version, .. } => {
                    tell(uplink, AgentMsg::ParamsAck { run, version });
                }
                Control::StartRun { .. }
                | Control::Beams { .. }
                | Control::AheadSpeed { .. }
                | Control::Ack { .. }
                | Control::Resend { .. }
                | Control::Ping { .. } => {}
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
            line = mrc.recv() => match line {
                Some(Reply::Odometry(s)) => {
                    logs.odometry(&s);
                    if let Some(u) = uplink.as_mut() {
                        if let Some((r, v)) = run {
                            u.record(r, StreamKind::Odometry, v, odometry_body(&s));
                        }
                        u.telemetry(Telemetry { time_s: unix_now_s(), pose: s.pose, speed_mps: s.velocity_mps, param_version: run.map_or(0, |r| r.1), ..Telemetry::default() });
                    }
                    let step = player.on_odometry(s);
                    while let Some(e) = player.next_event() {
                        let (k, of) = player.progress();
                        tracing::debug!(robot = %cfg.robot, event = %e, statement = k, of, "route");
                    }
                    match step {
                        RouteStep::Hold => {}
                        RouteStep::Drive(l, r) => {
                            if !mrc.drive(l, r).await {
                                return Err(MrcError::Lost(cfg.mrc_addr.clone()).into());
                            }
                        }
                        RouteStep::ResetOdometry => reset_odometry(mrc).await,
                        RouteStep::Done => {
                            mrc.stop_robot().await;
                            return Ok(RouteEnd::Done);
                        }
                        RouteStep::ResetFailed => {
                            mrc.stop_robot().await;
                            return Err(AgentError::Config(format!("mrc at {} did not zero the odometry within 2 s of `set \"$odox\" 0`", cfg.mrc_addr)));
                        }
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
