//! A hand-driven run on `convoy demo`: an operator takes the leader's controls on the live
//! WebSocket and drives it through a turn with the followers behind; a second page cannot
//! take them; the leader's own dead-man stops it when the commands stop, and a page that
//! closes while driving stops it too.

use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

use crate::common;
use common::demo::{get, one_demo, start_run, stop_demo};

type Page =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// A new person's token (`role`: viewer, operator), made by the demo's admin.
fn token_for(port: u16, name: &str, role: &str) -> String {
    let body = json!({"role": role, "name": name}).to_string();
    let (st, made) = get(port, "/api/tokens", "demo-token", "POST", &body);
    assert_eq!(st, 201, "{made}");
    serde_json::from_str::<Value>(&made).unwrap_or_default()["token"]
        .as_str()
        .unwrap_or_default()
        .to_string()
}

/// A dashboard page's live WebSocket, signed in with `token`.
async fn page(port: u16, token: &str) -> Page {
    let mut req = format!("ws://127.0.0.1:{port}/api/live/ws")
        .into_client_request()
        .unwrap_or_else(|e| panic!("{e}"));
    req.headers_mut().insert(
        "authorization",
        format!("Bearer {token}")
            .parse()
            .unwrap_or_else(|e| panic!("{e}")),
    );
    let (ws, _) = tokio_tungstenite::connect_async(req)
        .await
        .unwrap_or_else(|e| panic!("live ws: {e}"));
    ws
}

async fn say(ws: &mut Page, msg: Value) {
    ws.send(Message::Text(msg.to_string().into()))
        .await
        .unwrap_or_else(|e| panic!("{e}"));
}

/// The first message of `kind` the page is told within 10 s.
async fn told(ws: &mut Page, kind: &str) -> Value {
    let until = tokio::time::Instant::now() + Duration::from_secs(10);
    loop {
        let next = tokio::time::timeout_at(until, ws.next())
            .await
            .unwrap_or_else(|_| panic!("no {kind} message in 10 s"));
        let Some(Ok(Message::Text(t))) = next else {
            continue;
        };
        let v: Value = serde_json::from_str(&t).unwrap_or_default();
        if v["type"] == kind {
            return v;
        }
    }
}

/// The robots as the API lists them, by id.
fn robots(port: u16) -> Vec<Value> {
    let (_, body) = get(port, "/api/robots", "demo-token", "GET", "");
    serde_json::from_str::<Value>(&body)
        .ok()
        .and_then(|v| v.as_array().cloned())
        .unwrap_or_default()
}

fn robot(all: &[Value], id: &str) -> Value {
    all.iter()
        .find(|r| r["id"] == id)
        .cloned()
        .unwrap_or_default()
}

/// Sends the command at 15 Hz for `secs` (a held key); per follower, how many of the robot
/// list's samples found it tracking, of how many; the leader's top speed; the commands sent.
async fn hold_key(
    ws: &mut Page,
    port: u16,
    run: &str,
    secs: f64,
    omega: impl Fn(f64) -> f64,
) -> (Vec<(usize, usize)>, f64, usize) {
    let began = Instant::now();
    let mut tick = tokio::time::interval(Duration::from_millis(66));
    let mut tracking = vec![(0, 0); 3];
    let mut top = 0.0f64;
    let mut k = 0u32;
    while began.elapsed().as_secs_f64() < secs {
        tick.tick().await;
        let t = began.elapsed().as_secs_f64();
        let cmd = json!({"type": "teleop", "run": run, "v_mps": 0.25, "omega_rad_s": omega(t)});
        say(ws, cmd).await;
        k += 1;
        if k.is_multiple_of(5) {
            let all = tokio::task::block_in_place(|| robots(port));
            top = top.max(robot(&all, "smr11")["speed_mps"].as_f64().unwrap_or(0.0));
            for (i, id) in ["smr8", "smr15", "smr6"].iter().enumerate() {
                tracking[i].1 += 1;
                if robot(&all, id)["state"] == "tracking" {
                    tracking[i].0 += 1;
                }
            }
        }
    }
    (tracking, top, k as usize)
}

/// Waits until the leader's measured speed is below 1 cm/s; how long that took.
fn leader_stands(port: u16, within: Duration) -> Option<Duration> {
    let from = Instant::now();
    while from.elapsed() < within {
        let speed = robot(&robots(port), "smr11")["speed_mps"]
            .as_f64()
            .unwrap_or(1.0);
        if speed.abs() < 0.01 {
            return Some(from.elapsed());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

/// The run's events of `kind` (events.jsonl).
fn events(port: u16, run: &str, kind: &str) -> Vec<Value> {
    let (_, body) = get(
        port,
        &format!("/api/runs/{run}/events.jsonl"),
        "demo-token",
        "GET",
        "",
    );
    body.lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter(|e| e["kind"] == kind)
        .collect()
}

#[test]
fn an_operator_drives_the_leader_and_its_dead_man_stops_it() {
    let _one = one_demo();
    let dir = common::temp_dir("hand");
    let (demo, port) = common::demo::four_online(&dir, "1");
    let run = start_run(
        port,
        r#"{"order": ["smr11", "smr8", "smr15", "smr6"], "route": "hand", "preset": "v2"}"#,
    );
    let others = [
        token_for(port, "bob", "operator"),
        token_for(port, "eve", "viewer"),
    ];
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap_or_else(|e| panic!("{e}"));
    let mut sent = 0;
    rt.block_on(async {
        let (mut a, mut b) = take_controls(port, &run, &others).await;
        let driven = drive_and_release(&mut a, port, &run).await;
        // Driving again, then the page closes with the key held: the leader stops.
        let (_, _, again) = hold_key(&mut a, port, &run, 2.0, |_| 0.0).await;
        sent = driven + again;
        drop(a);
        let stood = tokio::task::block_in_place(|| leader_stands(port, Duration::from_secs(5)));
        println!("leader standing {stood:?} after its page closed");
        assert!(
            stood.is_some(),
            "the leader did not stop when its page closed"
        );
        let released = told(&mut b, "controls").await;
        assert!(released["holder"].is_null(), "{released}");
    });
    let audit = events(port, &run, "audit");
    assert!(
        audit.iter().any(|e| e["detail"]
            .as_str()
            .is_some_and(|d| d.contains("release the controls: the page's connection closed"))),
        "{audit:?}"
    );
    // Nothing touched: no follower's guard stopped the convoy, and the simulated hall's ground
    // truth saw no contact (the demo logs each).
    let estops = events(port, &run, "estop");
    assert!(estops.is_empty(), "{estops:?}");
    let contacts = common::demo::contacts(&dir);
    assert_eq!(
        contacts,
        0,
        "contacts in the simulated hall: see {}",
        dir.display()
    );
    common::demo::stop_run(port, &run);
    recorded_commands(port, &run, sent);
    saved_as_a_route(port, &run);
    stop_demo(demo);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The run's MCAP holds the operator's commands on `/smr11/teleop`: every one `sent` (0.25
/// m/s) in order, each with the operator's name, and the server's stops (the page closed);
/// and it replays as any run does.
fn recorded_commands(port: u16, run: &str, sent: usize) {
    let path = format!("/api/runs/{run}/run.mcap?wait=30");
    let (st, bytes) = common::demo::request(port, &path, "demo-token", "GET", "");
    assert_eq!(st, 200, "{}", String::from_utf8_lossy(&bytes));
    let rec = convoy_record::mcap_in::read(&bytes).unwrap_or_else(|e| panic!("run.mcap: {e}"));
    let leader = rec
        .robots
        .iter()
        .find(|r| r.id == "smr11")
        .unwrap_or_else(|| panic!("no smr11 in run.mcap"));
    let commands = &leader.teleop;
    let seqs: Vec<u64> = commands.iter().map(|c| c.seq).collect();
    let moving = commands.iter().filter(|c| c.value.v_mps > 0.0).count();
    let stops = commands.len() - moving;
    println!(
        "/smr11/teleop: {} commands ({moving} driving, {stops} stops) of {sent} sent",
        commands.len()
    );
    assert!(
        seqs.iter().copied().eq(0..commands.len() as u64),
        "{seqs:?}"
    );
    assert!(
        commands.iter().all(|c| c.value.by == "server-token"),
        "{:?}",
        commands.iter().map(|c| &c.value.by).collect::<Vec<_>>()
    );
    assert_eq!(moving, sent, "every command the operator sent, once");
    assert!((1..=3).contains(&stops), "{stops} stops");
    // Placed among the leader's odometry: after its first sample, in order.
    let first_odo_s = leader.odometry.first().map_or(f64::INFINITY, |o| o.time_s);
    let placed: Vec<f64> = commands
        .iter()
        .filter_map(|c| c.value.robot_time_s)
        .collect();
    assert_eq!(
        placed.len(),
        commands.len(),
        "each command placed in robot time"
    );
    assert!(placed.windows(2).all(|w| w[0] <= w[1]) && placed[0] >= first_odo_s);
    // Replayed like any run: each follower's recorded scans through the core give its
    // recorded commands exactly.
    let choice = convoy_replay::run::ParamsChoice::Recorded;
    for r in convoy_replay::run::replay(&rec, None, &choice) {
        println!(
            "replay {}: {} of {} steps compared, {} differ",
            r.robot, r.compared, r.scans, r.differing
        );
        assert!(r.compared > 0 && r.differing == 0, "{}: {r:?}", r.robot);
    }
}

/// The path the leader was driven, saved as a route: one left turn of about the 1.5 rad it
/// was turned (0.5 rad/s for 3 s), between straights.
fn saved_as_a_route(port: u16, run: &str) {
    let (st, body) = get(
        port,
        &format!("/api/runs/{run}/route"),
        "demo-token",
        "POST",
        r#"{"name": "by-hand"}"#,
    );
    let v: Value = serde_json::from_str(&body).unwrap_or_default();
    assert_eq!(st, 201, "{body}");
    let program = v["route"]["program"].as_str().unwrap_or_default();
    let turned_deg: f64 = program
        .lines()
        .filter_map(|l| l.strip_prefix("turnr "))
        .filter_map(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        .sum();
    println!(
        "saved as a route: {:.2} m, turning {turned_deg:.1} deg:\n{program}",
        v["route"]["length_m"].as_f64().unwrap_or_default()
    );
    assert!((60.0..110.0).contains(&turned_deg), "{program}");
    assert!(
        v["route"]["length_m"].as_f64().is_some_and(|l| l > 2.0),
        "{body}"
    );
}

/// The page is told its request was refused, in words holding `why`.
async fn refused_with(ws: &mut Page, why: &str) {
    let refused = told(ws, "controls_refused").await;
    assert!(
        refused["message"].as_str().is_some_and(|m| m.contains(why)),
        "{refused}"
    );
}

/// Page `a` takes the controls of `run` (a command before is refused); a second operator's
/// page `b` cannot, nor can a viewer's. `others`: bob's (operator) and eve's (viewer) tokens.
async fn take_controls(port: u16, run: &str, others: &[String; 2]) -> (Page, Page) {
    let mut a = page(port, "demo-token").await;
    say(
        &mut a,
        json!({"type": "teleop", "run": run, "v_mps": 0.2, "omega_rad_s": 0.0}),
    )
    .await;
    refused_with(&mut a, "take the controls").await;
    say(&mut a, json!({"type": "take_controls", "run": run})).await;
    let taken = told(&mut a, "controls").await;
    assert_eq!(taken["holder"]["operator"], "server-token", "{taken}");
    let mut b = page(port, &others[0]).await;
    say(&mut b, json!({"type": "take_controls", "run": run})).await;
    refused_with(&mut b, "server-token holds the controls").await;
    say(
        &mut b,
        json!({"type": "teleop", "run": run, "v_mps": 0.2, "omega_rad_s": 0.0}),
    )
    .await;
    refused_with(&mut b, "take the controls").await;
    let mut viewer = page(port, &others[1]).await;
    say(&mut viewer, json!({"type": "take_controls", "run": run})).await;
    refused_with(&mut viewer, "eve is a viewer").await;
    (a, b)
}

/// Ten seconds of a held key through a left turn, the followers tracking; then released: the
/// leader's own dead-man stops it 0.3 s after the last command, by its agent's record.
async fn drive_and_release(a: &mut Page, port: u16, run: &str) -> usize {
    let turn = |t: f64| if (5.0..8.0).contains(&t) { 0.5 } else { 0.0 };
    let (tracking, top, sent) = hold_key(a, port, run, 10.0, turn).await;
    println!("leader's top speed {top:.3} m/s; followers tracking (samples of): {tracking:?}");
    assert!(top > 0.15, "the leader drove: {top}");
    for (i, (n, of)) in tracking.iter().enumerate() {
        assert!(*n * 2 > *of, "follower {} tracking {n} of {of}", i + 1);
    }
    let released = Instant::now();
    let stood = tokio::task::block_in_place(|| leader_stands(port, Duration::from_secs(5)));
    println!("leader standing {stood:?} after the last command");
    assert!(stood.is_some(), "the leader did not stop");
    let stop = tokio::task::block_in_place(|| {
        let until = Instant::now() + Duration::from_secs(10);
        loop {
            let mut hand = events(port, run, "hand");
            hand.retain(|e| e["detail"].as_str().is_some_and(|d| d.contains("dead-man")));
            if !hand.is_empty() || Instant::now() > until {
                break hand;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    });
    let detail = stop
        .first()
        .and_then(|e| e["detail"].as_str())
        .unwrap_or_default()
        .to_string();
    let silent_ms: f64 = detail
        .strip_prefix("stopped by the dead-man: no operator command for ")
        .and_then(|d| d.strip_suffix(" ms"))
        .and_then(|d| d.parse().ok())
        .unwrap_or_else(|| panic!("no dead-man stop among the events: {stop:?}"));
    println!(
        "the agent's record: {detail} ({:.0} ms after the last command, by the test's clock)",
        released.elapsed().as_secs_f64() * 1000.0
    );
    assert!((300.0..350.0).contains(&silent_ms), "{detail}");
    sent
}
