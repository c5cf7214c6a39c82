//! WebSockets: the agent uplink (`/api/agents/ws`, agent token) and the live feed for
//! browsers (`/api/live/ws`, operator token).

use std::time::{Duration, Instant};

use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State};
use axum::http::HeaderMap;
use axum::http::header::AUTHORIZATION;
use axum::response::{IntoResponse, Response};
use convoy_proto::wire::{AgentMsg, ServerMsg};
use futures_util::{SinkExt, StreamExt};
use serde_json::json;
use tokio::sync::mpsc;

use crate::Shared;
use crate::error::ApiError;
use convoy_proto::clock::unix_now_s;

pub async fn live_ws(State(s): State<Shared>, ws: WebSocketUpgrade) -> Response {
    ws.on_upgrade(move |socket| live(socket, s))
}

async fn live(mut socket: WebSocket, s: Shared) {
    let mut rx = s.hub.subscribe();
    let mut beams = false;
    live_loop(&mut socket, &s, &mut rx, &mut beams).await;
    if beams {
        s.hub.want_beams(false);
    }
}

/// Forwards the live feed; the client may send `{"type": "beams", "on": bool}`.
async fn live_loop(
    socket: &mut WebSocket,
    s: &Shared,
    rx: &mut tokio::sync::broadcast::Receiver<String>,
    beams: &mut bool,
) {
    loop {
        tokio::select! {
            msg = rx.recv() => match msg {
                Ok(text) => {
                    if socket.send(Message::Text(text.into())).await.is_err() {
                        return;
                    }
                }
                Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => {}
                Err(_) => return,
            },
            incoming = socket.recv() => match incoming {
                Some(Ok(Message::Text(t))) => {
                    let v: serde_json::Value = serde_json::from_str(&t).unwrap_or_default();
                    if v["type"] == "beams" && let Some(on) = v["on"].as_bool() && on != *beams {
                        *beams = on;
                        s.hub.want_beams(on);
                    }
                }
                Some(Ok(_)) => {}
                _ => return,
            },
        }
    }
}

#[derive(Debug, serde::Deserialize)]
pub struct TokenQuery {
    pub token: Option<String>,
}

pub async fn agent_ws(
    State(s): State<Shared>,
    headers: HeaderMap,
    Query(q): Query<TokenQuery>,
    ws: Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>,
) -> Response {
    let token = headers
        .get(AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "))
        .map(|t| t.trim().to_string())
        .or(q.token);
    // The token is checked before anything else, so a bad one is always a 401.
    let Some(robot) = token.and_then(|t| s.tokens().agent_for(&t)) else {
        return ApiError::Unauthorized.into_response();
    };
    match ws {
        Ok(ws) => ws.on_upgrade(move |socket| agent(socket, s, robot)),
        Err(e) => e.into_response(),
    }
}

fn send_json(msg: &ServerMsg) -> Message {
    Message::Text(serde_json::to_string(msg).unwrap_or_default().into())
}

async fn agent(socket: WebSocket, s: Shared, robot: String) {
    let (mut sink, mut stream) = socket.split();
    // The first message must say who this is.
    let hello = tokio::time::timeout(Duration::from_secs(5), stream.next()).await;
    let Ok(Some(Ok(Message::Text(text)))) = hello else {
        return;
    };
    let Ok(AgentMsg::Hello {
        robot: claimed,
        role,
        version,
        lidar,
    }) = serde_json::from_str::<AgentMsg>(&text)
    else {
        let _ = sink
            .send(Message::Text(
                json!({"type": "error", "error": "expected hello"})
                    .to_string()
                    .into(),
            ))
            .await;
        return;
    };
    if claimed != robot {
        let _ = sink.send(Message::Text(json!({"type": "error", "error": format!("this token belongs to {robot}, not {claimed}")}).to_string().into())).await;
        return;
    }
    let now = unix_now_s();
    if s.store
        .upsert_robot(&robot, &role, &version, &lidar.to_string(), now)
        .is_err()
    {
        return;
    }
    let (tx, mut rx) = mpsc::unbounded_channel::<ServerMsg>();
    let (ptx, mut prx) = mpsc::unbounded_channel::<ServerMsg>();
    let conn = s.hub.connect(&robot, &role, tx.clone(), ptx);
    // A robot that reconnects into a running run picks it up where it was.
    if let Ok(runs) = s.store.runs() {
        for run in runs
            .into_iter()
            .filter(|r| r.state == "running" && r.order.contains(&robot))
        {
            if let Ok((version, params)) = crate::api::current_params(&s, &run.id, Some(&robot)) {
                let leader = run.order.first() == Some(&robot);
                let _ = tx.send(ServerMsg::StartRun {
                    run: run.id.clone(),
                    role: if leader { "leader" } else { "follower" }.into(),
                    route: None,
                    params,
                    version,
                    resume: true,
                });
            }
        }
    }
    let (pong_tx, mut pong_rx) = mpsc::unbounded_channel::<(u64, f64)>();

    // Writer: e-stop first, then commands, then pings for the clock offset.
    let (store_state, who) = (s.clone(), robot.clone());
    let writer = tokio::spawn(async move {
        let mut ping = tokio::time::interval(Duration::from_millis(500));
        let mut id = 0u64;
        let mut sent: Vec<(u64, Instant, f64)> = Vec::new();
        let mut best_rtt = f64::INFINITY;
        let mut offset = None;
        loop {
            let msg = tokio::select! {
                biased;
                Some(m) = prx.recv() => m,
                Some(m) = rx.recv() => m,
                Some((pid, agent_t)) = pong_rx.recv() => {
                    if let Some(pos) = sent.iter().position(|(i, _, _)| *i == pid) {
                        let (_, at, server_t) = sent.swap_remove(pos);
                        let rtt = at.elapsed().as_secs_f64();
                        // The exchange with the smallest round trip bounds the offset best.
                        if rtt <= best_rtt {
                            best_rtt = rtt;
                            let o = agent_t - (server_t + rtt / 2.0);
                            offset = Some(o);
                            let _ = store_state.store.set_clock_offset(&who, o);
                        }
                    }
                    continue;
                }
                _ = ping.tick() => {
                    id += 1;
                    let t = unix_now_s();
                    sent.push((id, Instant::now(), t));
                    if sent.len() > 16 { sent.remove(0); }
                    ServerMsg::Ping { id, server_time_s: t }
                }
                else => return offset,
            };
            if sink.send(send_json(&msg)).await.is_err() {
                return offset;
            }
        }
    });

    while let Some(Ok(msg)) = stream.next().await {
        let Message::Text(text) = msg else { continue };
        let parsed: Result<AgentMsg, _> = serde_json::from_str(&text);
        let Ok(msg) = parsed else {
            // Bad input changes nothing.
            continue;
        };
        handle(&s, &robot, msg, &pong_tx);
    }
    s.hub.disconnect(&robot, conn);
    writer.abort();
}

fn handle(s: &Shared, robot: &str, msg: AgentMsg, pong_tx: &mpsc::UnboundedSender<(u64, f64)>) {
    let now = unix_now_s();
    match msg {
        AgentMsg::Hello { .. } => {}
        AgentMsg::Telemetry { telemetry } => s.hub.set_telemetry(robot, telemetry),
        AgentMsg::Records {
            run,
            stream,
            records,
        } => {
            if let Ok(Some(upto)) = s.store.insert_records(&run, robot, stream, &records) {
                s.hub.send(robot, ServerMsg::Ack { run, stream, upto });
            }
        }
        AgentMsg::ParamsAck { run, version } => {
            if s.store.ack_params(&run, version, robot, now).is_ok() {
                s.hub.publish(
                    json!({"type": "params_ack", "run": run, "version": version, "robot": robot}),
                );
            }
        }
        AgentMsg::Pong { id, agent_time_s } => {
            let _ = pong_tx.send((id, agent_time_s));
        }
        AgentMsg::RouteDone { run } => {
            if let Ok(mut d) = s.route_done.lock() {
                d.insert(run.clone());
            }
            let _ = s
                .store
                .add_event(Some(&run), Some(robot), now, "route_done", "");
            s.hub
                .publish(json!({"type": "route_done", "run": run, "robot": robot}));
        }
        AgentMsg::Stopped { run } => {
            let _ = s
                .store
                .add_event(Some(&run), Some(robot), now, "stopped", "");
        }
        AgentMsg::Beams { time_s, points_mm } => {
            s.hub.publish(
                json!({"type": "beams", "robot": robot, "time_s": time_s, "points_mm": points_mm}),
            );
        }
        AgentMsg::Event { run, kind, detail } => {
            let _ = s
                .store
                .add_event(run.as_deref(), Some(robot), now, &kind, &detail);
            s.hub
                .publish(json!({"type": "event", "robot": robot, "kind": kind, "detail": detail}));
        }
    }
}
