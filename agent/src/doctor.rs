//! Bring-up checks of one robot's links (`convoy doctor`): the LiDAR, mrc with the dead-man,
//! and the server, each check a pass or a failure with the figure it measured.

use std::time::{Duration, Instant};

use convoy_proto::clock::unix_now_s;
use convoy_proto::smrcl::{DEADMAN_HOLD_S, Reply, Request};
use convoy_proto::wire::{AgentMsg, Role, ServerMsg};
use futures_util::{SinkExt, StreamExt};
use serde::Serialize;
use tokio::sync::mpsc;
use tokio_tungstenite::tungstenite::Message;

use crate::lidar::{LidarError, LidarLink, LidarSource};
use crate::mrc::{self, MrcWriter};

/// One check's outcome.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Check {
    /// What was checked, e.g. `mrc connects`.
    pub check: String,
    pub ok: bool,
    /// What was measured or what went wrong, one line.
    pub figure: String,
}

impl Check {
    fn pass(check: &str, figure: impl Into<String>) -> Self {
        Self {
            check: check.into(),
            ok: true,
            figure: figure.into(),
        }
    }
    fn fail(check: &str, figure: impl Into<String>) -> Self {
        Self {
            check: check.into(),
            ok: false,
            figure: figure.into(),
        }
    }
    fn verdict(check: &str, ok: bool, figure: impl Into<String>) -> Self {
        Self {
            check: check.into(),
            ok,
            figure: figure.into(),
        }
    }
}

/// The URG-04LX scans at 10 Hz; the check allows 5 %.
pub const SCAN_HZ: f64 = 10.0;
/// mrc samples (and streams odometry) at 100 Hz; the check allows 5 %.
pub const ODOMETRY_HZ: f64 = 100.0;
const RATE_TOLERANCE: f64 = 0.05;
/// More error codes than this share of the readings: a blocked or dirty window, or a sensor
/// facing the sky.
pub const MAX_ERROR_SHARE: f64 = 0.5;
/// Scans read for the rate and error-code checks.
const SCANS: usize = 21;
/// How long the odometry stream is timed.
const STREAM_WINDOW: Duration = Duration::from_secs(2);

/// Rate from first and last sample time and the number of samples.
fn rate_hz(n: usize, span_s: f64) -> f64 {
    if n < 2 || span_s <= 0.0 {
        0.0
    } else {
        (n - 1) as f64 / span_s
    }
}

fn within(rate: f64, nominal: f64) -> bool {
    (rate - nominal).abs() <= nominal * RATE_TOLERANCE
}

/// The LiDAR: opens, speaks SCIP 2.0, names itself a URG-04LX (or, through ulmsserver,
/// pushes scans), scans at 10 Hz with few error codes. Stops at the first failure.
pub async fn lidar_checks(source: &LidarSource) -> Vec<Check> {
    let mut out = Vec::new();
    let name = source.to_string();
    let mut link = match LidarLink::open(source).await {
        Ok(l) => l,
        Err(e) => {
            let check = match &e {
                LidarError::Scip11(..) | LidarError::Timeout { .. } => "lidar speaks SCIP 2.0",
                LidarError::Description(..) | LidarError::Status { .. } => "lidar describes itself",
                _ => "lidar opens",
            };
            if check != "lidar opens" {
                out.push(Check::pass("lidar opens", name));
            }
            out.push(Check::fail(check, e.to_string()));
            return out;
        }
    };
    out.push(Check::pass("lidar opens", name.clone()));
    if let LidarSource::Ulms(_, codec) = source {
        let g = link.geometry();
        out.push(Check::pass(
            "lidar pushes scans",
            format!(
                "ulmsserver, codec {}: {} beams from {:.2} deg, {:.3} deg apart",
                codec.name(),
                g.count,
                g.angle_min_rad.to_degrees(),
                g.angle_increment_rad.to_degrees()
            ),
        ));
        out.extend(scan_checks(&mut link).await);
        return out;
    }
    out.push(Check::pass("lidar speaks SCIP 2.0", "SCIP2.0 accepted"));
    let value = |kv: &[(String, String)], k: &str| {
        kv.iter()
            .find(|(key, _)| key == k)
            .map(|(_, v)| v.clone())
            .unwrap_or_default()
    };
    let prod = value(&link.info.vv, "PROD");
    let modl = value(&link.info.pp, "MODL");
    out.push(Check::verdict(
        "lidar is a URG-04LX",
        prod.contains("URG-04LX") || modl.contains("URG-04LX"),
        format!(
            "VV PROD {prod:?}, PP MODL {modl:?}, firmware {:?}",
            value(&link.info.vv, "FIRM")
        ),
    ));
    out.extend(scan_checks(&mut link).await);
    link.stop().await;
    out
}

async fn scan_checks(link: &mut LidarLink) -> Vec<Check> {
    if let Err(e) = link.start_streaming().await {
        return vec![Check::fail("lidar scans", e.to_string())];
    }
    let mut stamps = Vec::new();
    let (mut readings, mut errors) = (0usize, 0usize);
    for _ in 0..SCANS {
        match link.next_scan(Duration::from_secs(1)).await {
            Ok(s) => {
                stamps.push(s.timestamp_ms);
                readings += s.ranges_mm.len();
                errors += s.ranges_mm.iter().filter(|r| **r < 20).count();
            }
            Err(e) => return vec![Check::fail("lidar scan rate", e.to_string())],
        }
    }
    // The sensor's own 24-bit millisecond clock times the scans.
    let span_ms = stamps
        .windows(2)
        .map(|w| w[1].wrapping_sub(w[0]) & 0xFF_FFFF)
        .sum::<u32>();
    let hz = rate_hz(stamps.len(), f64::from(span_ms) / 1000.0);
    let share = errors as f64 / readings.max(1) as f64;
    vec![
        Check::verdict(
            "lidar scan rate",
            within(hz, SCAN_HZ),
            format!("{hz:.2} Hz over {} scans (10 Hz +- 5 %)", stamps.len()),
        ),
        Check::verdict(
            "lidar error codes",
            share <= MAX_ERROR_SHARE,
            format!(
                "{:.1} % of {readings} readings (at most {:.0} %)",
                share * 100.0,
                MAX_ERROR_SHARE * 100.0
            ),
        ),
    ]
}

/// mrc: connects, answers `eval`, streams odometry at 100 Hz, accepts `motorcmds 0 0`, and
/// runs the dead-man's queued zero after its hold. The robot is never asked to move: every
/// wheel speed sent is zero. Stops at the first failure.
pub async fn mrc_checks(addr: &str) -> Vec<Check> {
    let mut out = Vec::new();
    let (mut w, mut rx) = match mrc::connect(addr).await {
        Ok(c) => c,
        Err(e) => return vec![Check::fail("mrc connects", e.to_string())],
    };
    out.push(Check::pass("mrc connects", addr));
    let mut odometry: Vec<f64> = Vec::new();
    let v = w
        .eval(&mut rx, &["$odox", "$odoy", "$odoth"], |l| {
            if let Reply::Odometry(s) = l {
                odometry.push(s.time_s);
            }
        })
        .await;
    match v {
        Ok(v) if v.len() == 3 && v.iter().all(|x| x.is_finite()) => out.push(Check::pass(
            "mrc eval",
            format!("$odox $odoy $odoth = {:.4} {:.4} {:.4}", v[0], v[1], v[2]),
        )),
        Ok(v) => {
            out.push(Check::fail("mrc eval", format!("answered {v:?}")));
            return out;
        }
        Err(e) => {
            out.push(Check::fail("mrc eval", e.to_string()));
            return out;
        }
    }
    out.push(stream_check(&mut rx).await);
    out.extend(deadman_checks(&mut w, &mut rx).await);
    let _ = w.stop_robot().await;
    out
}

async fn stream_check(rx: &mut mpsc::Receiver<Reply>) -> Check {
    let until = Instant::now() + STREAM_WINDOW;
    let mut times = Vec::new();
    while let Ok(Some(line)) = tokio::time::timeout_at(until.into(), rx.recv()).await {
        if let Reply::Odometry(s) = line {
            times.push(s.time_s);
        }
    }
    let span = match (times.first(), times.last()) {
        (Some(a), Some(b)) => b - a,
        _ => 0.0,
    };
    let hz = rate_hz(times.len(), span);
    Check::verdict(
        "mrc odometry stream",
        within(hz, ODOMETRY_HZ),
        format!(
            "{hz:.1} Hz over {:.1} s of mrc time (100 Hz +- 5 %)",
            span.max(0.0)
        ),
    )
}

/// Sends a dead-man command with zero speeds and times, by mrc's events, how long after the
/// `wait` started its queued `motorcmds 0 0` did.
async fn deadman_checks(w: &mut MrcWriter, rx: &mut mpsc::Receiver<Reply>) -> Vec<Check> {
    let mut out = Vec::new();
    if let Err(e) = w.drive(0.0, 0.0).await {
        return vec![Check::fail("mrc accepts motorcmds 0 0", e.to_string())];
    }
    // flushcmds answers `IDn flushed`; the three queued lines `IDn queued` each.
    let mut queued = Vec::new();
    let until = Instant::now() + Duration::from_secs(2);
    while queued.len() < 3 {
        match tokio::time::timeout_at(until.into(), rx.recv()).await {
            Ok(Some(Reply::Queued(id))) => queued.push(id),
            Ok(Some(_)) => {}
            Ok(None) | Err(_) => break,
        }
    }
    let [motor, wait, zero] = queued[..] else {
        return vec![Check::fail(
            "mrc accepts motorcmds 0 0",
            format!(
                "{} of 3 dead-man lines answered IDnn queued within 2 s",
                queued.len()
            ),
        )];
    };
    out.push(Check::pass(
        "mrc accepts motorcmds 0 0",
        format!("ID{motor} queued"),
    ));
    let mut wait_started = None;
    let mut zero_started = None;
    let deadline = Instant::now() + Duration::from_secs(3);
    while zero_started.is_none() && Instant::now() < deadline {
        if w.write(&Request::GetEvent { timeout_s: 0.0 })
            .await
            .is_err()
        {
            break;
        }
        let reply = loop {
            match tokio::time::timeout_at(deadline.into(), rx.recv()).await {
                Ok(Some(Reply::Event(e))) => break Some(e),
                Ok(Some(_)) => {}
                Ok(None) | Err(_) => break None,
            }
        };
        let Some(e) = reply else { break };
        if e == format!("ID{wait} started") {
            wait_started = Some(Instant::now());
        } else if e == format!("ID{zero} started") {
            zero_started = Some(Instant::now());
        } else if e == "eventtimeout" {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }
    out.push(match (wait_started, zero_started) {
        (Some(a), Some(b)) => {
            let hold = b.duration_since(a).as_secs_f64();
            Check::verdict(
                "mrc dead-man in force",
                (hold - DEADMAN_HOLD_S).abs() <= 0.1,
                format!(
                    "the queued motorcmds 0 0 ran {hold:.2} s after its wait began ({DEADMAN_HOLD_S} s +- 0.1)"
                ),
            )
        }
        _ => Check::fail(
            "mrc dead-man in force",
            format!(
                "mrc reported no start of the wait (ID{wait}) and the zero behind it (ID{zero}) within 3 s"
            ),
        ),
    });
    out
}

/// The server: reachable, the token accepted for this robot, and the clock offset from the
/// server's ping. The hello registers the robot as online for a moment: run it with the
/// robot's agent stopped and no run going.
pub async fn server_checks(url: &str, token: &str, robot: &str, role: Role) -> Vec<Check> {
    let mut out = Vec::new();
    let ws = match crate::uplink::open_socket(&crate::uplink::agent_socket_url(url), token).await {
        Ok(ws) => ws,
        Err(crate::uplink::SocketError::Refused(status)) => {
            out.push(Check::pass("server reachable", url));
            out.push(Check::fail(
                "server accepts the token",
                format!("refused with HTTP {status}"),
            ));
            return out;
        }
        Err(crate::uplink::SocketError::Unreachable(e)) => {
            return vec![Check::fail("server reachable", format!("{url}: {e}"))];
        }
    };
    out.push(Check::pass("server reachable", url));
    let (mut tx, mut rx) = ws.split();
    let hello = AgentMsg::Hello {
        robot: robot.into(),
        role,
        version: format!("{} (doctor)", env!("CARGO_PKG_VERSION")),
        lidar: serde_json::Value::Null,
        run: None,
    };
    let text = serde_json::to_string(&hello).unwrap_or_default();
    if let Err(e) = tx.send(Message::Text(text.into())).await {
        out.push(Check::fail("server accepts the token", e.to_string()));
        return out;
    }
    let until = Instant::now() + Duration::from_secs(5);
    loop {
        let msg = tokio::time::timeout_at(until.into(), rx.next()).await;
        let Ok(Some(Ok(Message::Text(t)))) = msg else {
            out.push(Check::fail(
                "server accepts the token",
                "no ping from the server within 5 s of the hello",
            ));
            break;
        };
        if let Ok(ServerMsg::Ping { server_time_s, .. }) = serde_json::from_str::<ServerMsg>(&t) {
            let offset_ms = (unix_now_s() - server_time_s) * 1000.0;
            out.push(Check::pass(
                "server accepts the token",
                format!("hello as {robot} accepted"),
            ));
            out.push(Check::verdict(
                "clock offset",
                offset_ms.abs() < 500.0,
                format!("this clock minus the server's: {offset_ms:+.1} ms, one-way delay included (within 500 ms)"),
            ));
            break;
        }
        if let Ok(v) = serde_json::from_str::<serde_json::Value>(&t)
            && v["type"] == "error"
        {
            out.push(Check::fail(
                "server accepts the token",
                v["error"].as_str().unwrap_or("refused").to_string(),
            ));
            break;
        }
    }
    let _ = tx.send(Message::Close(None)).await;
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_are_judged_against_five_percent() {
        assert!((rate_hz(21, 2.0) - 10.0).abs() < 1e-12);
        assert!(within(10.4, SCAN_HZ) && !within(10.6, SCAN_HZ));
        assert!(within(95.5, ODOMETRY_HZ) && !within(94.0, ODOMETRY_HZ));
        assert_eq!(rate_hz(1, 1.0), 0.0);
    }
}
