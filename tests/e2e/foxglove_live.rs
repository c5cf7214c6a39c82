//! `convoy demo --foxglove-port P`: a client speaking the Foxglove WebSocket protocol (the
//! SDK's subprotocol, foxglove.sdk.v1) with a viewer's token in its URL, as docs/recording.md
//! tells the Foxglove app to connect, gets serverInfo and the advertised channels, subscribes to one robot's scan and receives at least 9 a
//! second while the convoy drives; the run's parameters are there, read-only until the client
//! gives the operator token. Without a token, with a wrong one, from a foreign Origin or to a
//! foreign Host name it is refused. 300 clients that subscribe and then never read cost the
//! server less than 64 MB, are held to 8, dropped once behind, and leave a real agent's
//! telemetry on time.

use crate::common;

use std::time::{Duration, Instant};

use common::demo::{get, start_demo_with, stop_demo};
use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap_or(0)
}

/// The next JSON message with `op`, within `secs` (binary messages in between are skipped).
async fn next_op(ws: &mut Ws, op: &str, secs: u64) -> Value {
    let until = tokio::time::Instant::now() + Duration::from_secs(secs);
    loop {
        let msg = tokio::time::timeout_at(until, ws.next())
            .await
            .unwrap_or_else(|_| panic!("no {op} within {secs} s"));
        if let Some(Ok(Message::Text(t))) = msg {
            let v: Value = serde_json::from_str(&t).unwrap_or_default();
            if v["op"] == op {
                return v;
            }
        }
    }
}

/// Messages on subscription `sub` over `window`.
async fn count_messages(ws: &mut Ws, sub: u32, window: Duration) -> usize {
    let until = tokio::time::Instant::now() + window;
    let mut n = 0;
    while let Ok(Some(Ok(msg))) = tokio::time::timeout_at(until, ws.next()).await {
        if let Message::Binary(b) = msg
            && b.first() == Some(&1)
            && b.get(1..5)
                .is_some_and(|id| u32::from_le_bytes([id[0], id[1], id[2], id[3]]) == sub)
        {
            n += 1;
        }
    }
    n
}

/// A viewer's token, made with the demo's admin token.
fn viewer_token(port: u16) -> String {
    let body = json!({"role": "viewer", "name": "foxglove-viewer"}).to_string();
    let (st, made) = get(port, "/api/tokens", "demo-token", "POST", &body);
    assert_eq!(st, 201, "{made}");
    let made: Value = serde_json::from_str(&made).unwrap_or_default();
    made["token"].as_str().unwrap_or_default().to_string()
}

/// The upgrade the Foxglove app sends: `ws://HOST:PORT/?token=TOKEN` (docs/recording.md),
/// the SDK's subprotocol, and `headers`.
fn foxglove_request(
    fox: u16,
    token: Option<&str>,
    headers: &[(&'static str, &str)],
) -> tokio_tungstenite::tungstenite::handshake::client::Request {
    let url = match token {
        Some(t) => format!("ws://127.0.0.1:{fox}/?token={t}"),
        None => format!("ws://127.0.0.1:{fox}/"),
    };
    let mut req = url.into_client_request().unwrap_or_else(|e| panic!("{e}"));
    let mut put = |k: &'static str, v: &str| {
        req.headers_mut()
            .insert(k, v.parse().unwrap_or_else(|e| panic!("{e:?}")));
    };
    put("Sec-WebSocket-Protocol", "foxglove.sdk.v1");
    for (k, v) in headers {
        put(k, v);
    }
    req
}

/// The HTTP status an upgrade was refused with (0 if it was not).
async fn refused_with(req: tokio_tungstenite::tungstenite::handshake::client::Request) -> u16 {
    match tokio_tungstenite::connect_async(req).await {
        Ok(_) => 0,
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => r.status().as_u16(),
        Err(e) => panic!("{e}"),
    }
}

async fn refused_without_a_viewer_token_or_from_elsewhere(fox: u16) {
    assert_eq!(
        refused_with(foxglove_request(fox, None, &[])).await,
        401,
        "no token"
    );
    assert_eq!(
        refused_with(foxglove_request(fox, Some("not-a-token"), &[])).await,
        401
    );
    let origin = [("Origin", "https://evil.example")];
    assert_eq!(
        refused_with(foxglove_request(fox, Some("demo-token"), &origin)).await,
        403,
        "a foreign Origin"
    );
    let host = [("Host", "evil.example")];
    assert_eq!(
        refused_with(foxglove_request(fox, Some("demo-token"), &host)).await,
        403,
        "a foreign Host name"
    );
}

fn param(values: &Value, name: &str) -> Option<f64> {
    values["parameters"]
        .as_array()?
        .iter()
        .find(|p| p["name"] == name)?["value"]
        .as_f64()
}

/// The run's parameters over the protocol: read-only until the client gives the operator
/// token, then a change is pushed as a new version.
async fn parameters_are_read_only_until_the_token(ws: &mut Ws, run: &str, port: u16) {
    // Parameters: the run's, read-only without the operator token.
    let name = format!("{run}.desired_distance_m");
    let get_all = json!({"op": "getParameters", "parameterNames": [], "id": "g"});
    ws.send(Message::Text(get_all.to_string().into()))
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let values = next_op(ws, "parameterValues", 10).await;
    let before = param(&values, &name).unwrap_or_else(|| panic!("{values}"));
    let set = |v: f64, id: &str| {
        json!({"op": "setParameters", "id": id, "parameters": [{"name": name, "value": v}]})
            .to_string()
    };
    ws.send(Message::Text(set(before + 0.05, "s1").into()))
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let answer = next_op(ws, "parameterValues", 10).await;
    assert_eq!(param(&answer, &name), Some(before), "read-only: {answer}");
    let token = json!({"op": "setParameters", "id": "t", "parameters": [{"name": "operator_token", "value": "demo-token"}]});
    ws.send(Message::Text(token.to_string().into()))
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let _ = next_op(ws, "parameterValues", 10).await;
    ws.send(Message::Text(set(before + 0.05, "s2").into()))
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let answer = next_op(ws, "parameterValues", 10).await;
    let after = param(&answer, &name).unwrap_or(f64::NAN);
    assert!((after - (before + 0.05)).abs() < 1e-9, "{answer}");
    let (_, params) = get(
        port,
        &format!("/api/runs/{run}/params"),
        "demo-token",
        "GET",
        "",
    );
    assert!(
        params.contains("\"version\":2"),
        "a new version was pushed: {params}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_foxglove_client_sees_the_convoy_live() {
    let dir = common::temp_dir("foxglove-live");
    let fox = free_port();
    let (demo, port, printed) = start_demo_with(&dir, &["--foxglove-port", &fox.to_string()]);
    assert!(
        printed.iter().any(|l| l.starts_with(&format!(
            "foxglove: ws://127.0.0.1:{fox}/?token=VIEWER_TOKEN"
        ))),
        "{printed:?}"
    );
    let online = common::demo::robots_where(port, 4, 30, |r| r["online"] == true);
    assert_eq!(online, 4);
    let (_, runs) = get(port, "/api/runs", "demo-token", "GET", "");
    let runs: Value = serde_json::from_str(&runs).unwrap_or_default();
    let run = runs[0]["id"].as_str().unwrap_or_default().to_string();
    let (st, body) = get(
        port,
        &format!("/api/runs/{run}/start"),
        "demo-token",
        "POST",
        "",
    );
    assert_eq!(st, 200, "{body}");

    let viewer = viewer_token(port);
    refused_without_a_viewer_token_or_from_elsewhere(fox).await;
    let (mut ws, _) = tokio_tungstenite::connect_async(foxglove_request(fox, Some(&viewer), &[]))
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let info = next_op(&mut ws, "serverInfo", 10).await;
    assert!(
        info["capabilities"]
            .as_array()
            .is_some_and(|c| c.contains(&json!("parameters"))),
        "{info}"
    );
    // Channels are advertised as robots' records arrive.
    let until = Instant::now() + Duration::from_secs(20);
    let scan = loop {
        let adv = next_op(&mut ws, "advertise", 20).await;
        let found = adv["channels"]
            .as_array()
            .and_then(|cs| cs.iter().find(|c| c["topic"] == "/smr8/scan").cloned());
        if let Some(c) = found {
            break c;
        }
        assert!(Instant::now() < until, "no /smr8/scan advertised");
    };
    assert_eq!(scan["schemaName"], "foxglove.LaserScan", "{scan}");

    assert_eq!(scan["encoding"], "protobuf");
    let channel = scan["id"].as_u64().unwrap_or(0);
    let sub = json!({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channel}]});
    ws.send(Message::Text(sub.to_string().into()))
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let n = count_messages(&mut ws, 7, Duration::from_secs(3)).await;
    eprintln!("/smr8/scan: {n} messages in 3 s");
    assert!(n >= 27, "{n} scans in 3 s");

    parameters_are_read_only_until_the_token(&mut ws, &run, port).await;
    stop_demo(demo);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The demo process's resident memory, MB.
fn rss_mb(pid: u32) -> f64 {
    convoy_lab::process::status_kb(pid, "VmRSS:").map_or(0.0, |kb| kb / 1024.0)
}

/// Polls `cond` every 100 ms (each poll asks the server for `/metrics`, so not faster) until
/// it holds or `timeout` passes; whether it held.
async fn every_100_ms(timeout: Duration, cond: impl FnMut() -> bool) -> bool {
    convoy_testkit::poll_every(Duration::from_millis(100), timeout, cond).await
}

/// A metric's value in the demo's `/metrics` (0 if absent).
fn metric(port: u16, token: &str, name: &str) -> f64 {
    let (_, text) = get(port, "/metrics", token, "GET", "");
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.trim().parse().ok())
        .unwrap_or(0.0)
}

/// A client that subscribes to every channel advertised within 3 s and then never reads
/// again (its socket's receive buffer 4 KiB, so it is soon behind); None if refused.
async fn subscriber_that_stops_reading(fox: u16, token: &str) -> Option<Ws> {
    let sock = tokio::net::TcpSocket::new_v4().ok()?;
    sock.set_recv_buffer_size(4096).ok()?;
    let tcp = sock.connect(([127, 0, 0, 1], fox).into()).await.ok()?;
    let req = foxglove_request(fox, Some(token), &[]);
    let stream = tokio_tungstenite::MaybeTlsStream::Plain(tcp);
    let (mut ws, _) = tokio_tungstenite::client_async(req, stream).await.ok()?;
    let mut channels = Vec::new();
    let until = tokio::time::Instant::now() + Duration::from_secs(3);
    while let Ok(Some(Ok(msg))) = tokio::time::timeout_at(until, ws.next()).await {
        if let Message::Text(t) = msg {
            let v: Value = serde_json::from_str(&t).unwrap_or_default();
            if v["op"] == "advertise" {
                channels.extend(
                    v["channels"]
                        .as_array()
                        .into_iter()
                        .flatten()
                        .filter_map(|c| c["id"].as_u64()),
                );
            }
        }
    }
    let subs: Vec<Value> = channels
        .iter()
        .enumerate()
        .map(|(i, c)| json!({"id": i, "channelId": c}))
        .collect();
    let sub = json!({"op": "subscribe", "subscriptions": subs});
    ws.send(Message::Text(sub.to_string().into())).await.ok()?;
    Some(ws)
}

/// Telemetry of every robot as a viewer on the API's live WebSocket gets it: how late each
/// arrives (now minus the agent's own stamp, same machine), while `run` holds.
async fn telemetry_lateness_ms(
    port: u16,
    token: String,
    run: std::sync::Arc<std::sync::atomic::AtomicBool>,
    seen: std::sync::Arc<std::sync::atomic::AtomicUsize>,
) -> Vec<(Instant, f64)> {
    let mut req = format!("ws://127.0.0.1:{port}/api/live/ws")
        .into_client_request()
        .unwrap_or_else(|e| panic!("{e}"));
    req.headers_mut().insert(
        "Authorization",
        format!("Bearer {token}")
            .parse()
            .unwrap_or_else(|e| panic!("{e:?}")),
    );
    let (mut ws, _) = tokio_tungstenite::connect_async(req)
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let mut late = Vec::new();
    while run.load(std::sync::atomic::Ordering::SeqCst) {
        let Ok(Some(Ok(Message::Text(t)))) =
            tokio::time::timeout(Duration::from_secs(1), ws.next()).await
        else {
            continue;
        };
        let v: Value = serde_json::from_str(&t).unwrap_or_default();
        if let Some(stamp) = v["telemetry"]["time_s"].as_f64() {
            late.push((
                Instant::now(),
                (convoy_proto::clock::unix_now_s() - stamp) * 1000.0,
            ));
            seen.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        }
    }
    late
}

/// What a crowd of 300 did to the server.
struct Crowd {
    refused: f64,
    dropped: f64,
    closed: bool,
    grew_mb: f64,
    before_mb: f64,
    after_mb: f64,
    telemetry: usize,
    p99_ms: f64,
    /// Before the crowd came.
    p99_alone_ms: f64,
}

/// 300 clients that subscribe and stop reading, against a standing demo convoy started with
/// `extra`.
async fn crowd(name: &str, extra: &[&str]) -> Crowd {
    let dir = common::temp_dir(name);
    let fox = free_port();
    let mut args = vec!["--foxglove-port".to_string(), fox.to_string()];
    args.extend(extra.iter().map(|a| a.to_string()));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let (demo, port, _) = start_demo_with(&dir, &args);
    let pid = demo.0.id();
    let online = common::demo::robots_where(port, 4, 30, |r| r["online"] == true);
    assert_eq!(online, 4);
    // The convoy stands (no run recording, so the server's memory holds still): every robot's
    // telemetry and transforms stream to the clients.
    let viewer = viewer_token(port);
    let watching = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
    let seen = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let lateness = tokio::spawn(telemetry_lateness_ms(
        port,
        viewer.clone(),
        watching.clone(),
        seen.clone(),
    ));
    // The telemetry without the crowd: 200 messages (5 s of four robots' 10 Hz).
    let baseline = common::wait_for(Duration::from_secs(60), || {
        seen.load(std::sync::atomic::Ordering::SeqCst) >= 200
    })
    .await;
    assert!(baseline, "no telemetry on the live WebSocket");
    let before = (0..10).map(|_| rss_mb(pid)).sum::<f64>() / 10.0;
    let crowd_from = Instant::now();

    let mut tasks = Vec::new();
    for _ in 0..300 {
        let t = viewer.clone();
        tasks.push(tokio::spawn(async move {
            subscriber_that_stops_reading(fox, &t).await
        }));
    }
    let mut peak = before;
    let mut held = Vec::new();
    for t in tasks {
        if let Some(ws) = t.await.unwrap_or_else(|e| panic!("{e}")) {
            held.push(ws);
        }
        peak = peak.max(rss_mb(pid));
    }
    let refused = metric(port, &viewer, "convoy_foxglove_refused_total");
    // Behind for 5 s, each let-in client is dropped; the memory is sampled for its peak until
    // all of them are.
    let let_in = held.len() as f64;
    let all_dropped = every_100_ms(Duration::from_secs(60), || {
        peak = peak.max(rss_mb(pid));
        metric(port, &viewer, "convoy_foxglove_dropped_total") >= let_in
    })
    .await;
    assert!(
        all_dropped,
        "the {let_in} clients let in were not all dropped"
    );
    let dropped = metric(port, &viewer, "convoy_foxglove_dropped_total");
    drop(held);
    let closed = every_100_ms(Duration::from_secs(10), || {
        metric(port, &viewer, "convoy_foxglove_clients") == 0.0
    })
    .await;
    // The memory given back: waited for (within 10 % of before), then measured.
    let _ = every_100_ms(Duration::from_secs(20), || rss_mb(pid) <= 1.1 * before).await;
    let after = (0..10).map(|_| rss_mb(pid)).sum::<f64>() / 10.0;
    watching.store(false, std::sync::atomic::Ordering::SeqCst);
    let all = lateness.await.unwrap_or_else(|e| panic!("{e}"));
    let p99_of = |crowd: bool| {
        let mut late: Vec<f64> = all
            .iter()
            .filter(|(at, _)| (*at >= crowd_from) == crowd)
            .map(|(_, ms)| *ms)
            .collect();
        late.sort_by(f64::total_cmp);
        let p99 = late.get(late.len() * 99 / 100).copied().unwrap_or(f64::NAN);
        (late, p99)
    };
    let (_, p99_alone) = p99_of(false);
    let (late, p99) = p99_of(true);
    println!(
        "foxglove crowd {extra:?}: RSS {before:.1} MB before, {peak:.1} peak (+{:.1}), {after:.1} after; \
         refused {refused}, dropped {dropped}; telemetry {} messages, p99 {p99:.1} ms \
         (alone before: {p99_alone:.1} ms), max {:.1} ms",
        peak - before,
        late.len(),
        late.last().copied().unwrap_or(f64::NAN)
    );
    stop_demo(demo);
    let _ = std::fs::remove_dir_all(&dir);
    Crowd {
        refused,
        dropped,
        closed,
        grew_mb: peak - before,
        before_mb: before,
        after_mb: after,
        telemetry: late.len(),
        p99_ms: p99,
        p99_alone_ms: p99_alone,
    }
}

/// What must hold of any crowd: the memory bounded and given back, telemetry on time.
fn bounded(c: &Crowd) {
    assert!(c.closed, "every client's place given back");
    assert!(c.grew_mb < 64.0, "RSS grew {:.1} MB", c.grew_mb);
    assert!(
        (c.after_mb - c.before_mb).abs() <= 0.1 * c.before_mb,
        "RSS {:.1} MB after, {:.1} before",
        c.after_mb,
        c.before_mb
    );
    assert!(c.telemetry > 100, "telemetry arrived: {}", c.telemetry);
    // Timing is the bench's to measure on a quiet machine (the note has the figure); here, on
    // a machine as busy as the suite makes it, the crowd must not make a real agent's telemetry
    // late beyond what the same machine did without it (the probe saw 429 ms).
    let bound = 2.0 * c.p99_alone_ms + 25.0;
    assert!(
        c.p99_ms < bound,
        "telemetry p99 {:.1} ms with the crowd, {:.1} ms without",
        c.p99_ms,
        c.p99_alone_ms
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn three_hundred_foxglove_clients_that_stop_reading_are_held_to_eight_and_dropped() {
    let c = crowd("foxglove-crowd", &[]).await;
    assert!(
        c.refused >= 292.0,
        "held to 8 clients: {} refused",
        c.refused
    );
    assert!(c.dropped >= 8.0, "the 8 behind are dropped: {}", c.dropped);
    bounded(&c);
}
