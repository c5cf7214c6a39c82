//! `convoy demo --foxglove-port P`: a client speaking the Foxglove WebSocket protocol (the
//! SDK's subprotocol, foxglove.sdk.v1) gets serverInfo and the advertised channels, subscribes
//! to one robot's scan and receives at least 9 a second while the convoy drives; the run's
//! parameters are there, read-only until the client gives the operator token.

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
        printed
            .iter()
            .any(|l| l == &format!("foxglove: ws://127.0.0.1:{fox}")),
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

    let mut req = format!("ws://127.0.0.1:{fox}")
        .into_client_request()
        .unwrap_or_else(|e| panic!("{e}"));
    req.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        "foxglove.sdk.v1"
            .parse()
            .unwrap_or_else(|e| panic!("{e:?}")),
    );
    let (mut ws, _) = tokio_tungstenite::connect_async(req)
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
