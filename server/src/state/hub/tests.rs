//! The hub's tests: alignment at the start line, the e-stop's order, the speed relay.

use std::collections::HashSet;

use super::*;
use convoy_proto::Vec2;

fn aligned(rx: &mut broadcast::Receiver<Utf8Bytes>) -> Option<Pose2> {
    let v: serde_json::Value = serde_json::from_str(rx.try_recv().ok()?.as_str()).ok()?;
    serde_json::from_value(v["aligned_pose"].clone()).ok()
}

#[test]
fn live_positions_chain_from_the_first_fix_of_the_robot_ahead() {
    let hub = Hub::default();
    let mut rx = hub.subscribe();
    hub.begin_run("r1", &["lead".to_string(), "f1".to_string()]);
    // The follower reports before the leader: nothing to chain to yet.
    let fix = Vec2::new(0.385, 0.0);
    let t = |x: f64, ahead: Option<Vec2>| Telemetry {
        pose: Pose2::new(x, 0.0, 0.0),
        ahead_lidar_m: ahead,
        ..Telemetry::default()
    };
    hub.set_telemetry("f1", t(0.0, Some(fix)));
    assert_eq!(aligned(&mut rx), None);
    hub.set_telemetry("lead", t(0.0, None));
    assert_eq!(aligned(&mut rx), Some(Pose2::default()));
    hub.set_telemetry("f1", t(0.1, Some(fix)));
    let p = aligned(&mut rx).unwrap_or_default();
    // 0.255 LiDAR + 0.385 + 0.12 rear = 0.76 behind the leader's start, then 0.1 driven.
    assert!(
        (p.x - (-0.76 + 0.1)).abs() < 1e-9 && p.y.abs() < 1e-12,
        "{p:?}"
    );
    // A robot not in the run gets no aligned pose.
    hub.set_telemetry("other", t(1.0, None));
    assert_eq!(aligned(&mut rx), None);
}

/// A connected robot's commands' and e-stops' receiving ends.
type Inboxes = (mpsc::Receiver<ServerMsg>, mpsc::Receiver<Stop>);

/// Connects each robot as a follower.
fn connect_all<'a>(hub: &Hub, robots: &[&'a str]) -> HashMap<&'a str, Inboxes> {
    let mut queues = HashMap::new();
    for r in robots {
        let (tx, rx) = mpsc::channel(COMMAND_QUEUE);
        let (priority, stops) = mpsc::channel(ESTOP_QUEUE);
        hub.connect(Connect {
            robot: (*r).into(),
            role: Role::Follower,
            token_name: (*r).into(),
            tx,
            priority,
        });
        queues.insert(*r, (rx, stops));
    }
    queues
}

#[test]
fn the_estop_goes_to_the_driving_robots_first_then_every_other_once() {
    let hub = Hub::default();
    let mut stops: HashMap<_, _> = connect_all(&hub, &["idle1", "lead", "idle2", "f1", "gone"])
        .into_iter()
        .map(|(r, (_, stops))| (r, stops))
        .collect();
    // An agent whose writer is gone is not told it was stopped.
    drop(stops.remove("gone"));
    let driving: HashSet<String> = ["lead", "f1"].map(String::from).into();
    let got = hub.estop_all(&driving);
    assert_eq!(got.len(), 4, "{got:?}");
    let first: HashSet<String> = got[..2].iter().cloned().collect();
    assert_eq!(first, driving, "{got:?}");
    // Pressed again while the first is still queued: each robot still counted once.
    assert_eq!(hub.estop_all(&driving).len(), 4);
    // Each queue has the first press's stop, then the second's. The first press's
    // fan-out counts the four, and is over when the last of them is written (dropped).
    let mut got: Vec<Stop> = stops
        .values_mut()
        .filter_map(|rx| rx.try_recv().ok())
        .collect();
    assert_eq!(got.len(), 4);
    assert!(got.iter().all(|s| s.fanout() == (4, 4)));
    got.truncate(1);
    assert_eq!(got[0].fanout(), (4, 1));
}

#[test]
fn each_robots_speed_goes_to_the_robot_behind_it() {
    let hub = Hub::default();
    let mut queues = connect_all(&hub, &["lead", "f1", "f2", "other"]);
    let mut inbox: HashMap<_, _> = queues.iter_mut().map(|(r, (rx, _))| (*r, rx)).collect();
    let mut next = |r: &str| inbox.get_mut(r).and_then(|rx| rx.try_recv().ok());
    let order: Vec<String> = ["lead", "f1", "f2"].map(String::from).to_vec();
    hub.begin_run("r1", &order);
    let t = |speed_mps: f64, speed_cmd_mps: Option<f64>| Telemetry {
        speed_mps,
        speed_cmd_mps,
        ..Telemetry::default()
    };
    // The leader's measured speed, a follower's command.
    hub.set_telemetry("lead", t(0.3, None));
    hub.set_telemetry("f1", t(0.29, Some(0.31)));
    hub.set_telemetry("f2", t(0.28, Some(0.3)));
    hub.set_telemetry("other", t(0.1, Some(0.1)));
    assert_eq!(
        next("f1"),
        Some(ServerMsg::AheadSpeed {
            speed_mps: 0.3,
            commanded: false
        })
    );
    assert_eq!(
        next("f2"),
        Some(ServerMsg::AheadSpeed {
            speed_mps: 0.31,
            commanded: true
        })
    );
    // Nobody is behind the last robot; a robot outside the run relays nothing.
    assert_eq!(next("f1"), None);
    assert_eq!(next("f2"), None);
    assert_eq!(next("lead"), None);
    assert_eq!(next("other"), None);
    // A second convoy at once: its speeds stay in it. f2 leaves run r1 for it.
    hub.begin_run("r2", &["other".to_string(), "f2".to_string()]);
    hub.set_telemetry("other", t(0.2, None));
    hub.set_telemetry("f1", t(0.29, Some(0.31)));
    assert_eq!(
        next("f2"),
        Some(ServerMsg::AheadSpeed {
            speed_mps: 0.2,
            commanded: false
        })
    );
    assert_eq!(next("f2"), None, "f1 is no longer ahead of f2");
}
