//! What the server's integration tests share: calls over the real router, an agent speaking
//! the uplink protocol over a real WebSocket, records.
#![allow(dead_code, unreachable_pub)]

use axum::body::Body;
use axum::http::{Request, StatusCode};
use convoy_proto::wire::{
    AgentMsg, OdometryRecord, RecordBody, Role, SeqRecord, ServerMsg, Telemetry,
};
use convoy_proto::{FollowerRecord, Pose2};
use convoy_server::{Shared, app};
use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;
use tower::ServiceExt;

pub const TOKEN: &str = "operator-secret";

pub use convoy_testkit::{DevPostgres, PATIENCE, temp_dir, until};

/// A server on a fresh store in `dir` with [`TOKEN`] as its operator token, on a loopback
/// port, with an agent token for each of `robots` (in that order).
pub async fn serve_agents(
    dir: &std::path::Path,
    robots: &[&str],
) -> (Shared, std::net::SocketAddr, Vec<String>) {
    serve_agents_with(dir, robots, convoy_server::ServerOptions::default()).await
}

/// [`serve_agents`] with `options` besides the operator token.
pub async fn serve_agents_with(
    dir: &std::path::Path,
    robots: &[&str],
    options: convoy_server::ServerOptions,
) -> (Shared, std::net::SocketAddr, Vec<String>) {
    let options = convoy_server::ServerOptions {
        operator_token: Some(TOKEN.into()),
        ..options
    };
    let (state, fresh) =
        convoy_server::AppState::open_with(dir, options).unwrap_or_else(|e| panic!("{e}"));
    assert!(
        fresh.is_none(),
        "the given token is used, not a generated one"
    );
    let mut tokens = Vec::new();
    for r in robots {
        tokens.push(
            state
                .add_agent_token(r)
                .await
                .unwrap_or_else(|e| panic!("{e}")),
        );
    }
    let addr = serve(&state).await;
    (state, addr, tokens)
}

/// Serves `state` on a loopback port until the test ends; its address.
pub async fn serve(state: &Shared) -> std::net::SocketAddr {
    let (listener, addr) = convoy_testkit::loopback().await;
    tokio::spawn(convoy_server::serve(
        listener,
        state.clone(),
        std::future::pending(),
    ));
    addr
}

pub async fn call(
    state: &Shared,
    method: &str,
    uri: &str,
    token: Option<&str>,
    body: Option<Value>,
) -> (StatusCode, Vec<u8>) {
    let auth = token.map(|t| format!("Bearer {t}"));
    let headers: Vec<(&str, &str)> = auth.iter().map(|a| ("authorization", a.as_str())).collect();
    let (status, _, body) = call_with(state, method, uri, &headers, body).await;
    (status, body)
}

/// A request with any headers; the status, the response's headers and its body.
pub async fn call_with(
    state: &Shared,
    method: &str,
    uri: &str,
    headers: &[(&str, &str)],
    body: Option<Value>,
) -> (StatusCode, axum::http::HeaderMap, Vec<u8>) {
    let mut req = Request::builder().method(method).uri(uri);
    for (k, v) in headers {
        req = req.header(*k, *v);
    }
    let req = match body {
        Some(b) => req
            .header("content-type", "application/json")
            .body(Body::from(b.to_string())),
        None => req.body(Body::empty()),
    }
    .unwrap_or_else(|e| panic!("{e}"));
    let resp = app(state.clone())
        .oneshot(req)
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let (status, headers) = (resp.status(), resp.headers().clone());
    let bytes = axum::body::to_bytes(resp.into_body(), 1 << 26)
        .await
        .unwrap_or_default();
    (status, headers, bytes.to_vec())
}

pub async fn json_call(
    state: &Shared,
    method: &str,
    uri: &str,
    body: Option<Value>,
) -> (StatusCode, Value) {
    let (st, b) = call(state, method, uri, Some(TOKEN), body).await;
    (st, serde_json::from_slice(&b).unwrap_or(Value::Null))
}

/// A WebSocket request with the bearer token in its header (never in the URL).
pub fn bearer_request(url: &str, token: &str) -> tokio_tungstenite::tungstenite::http::Request<()> {
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let mut req = url.into_client_request().unwrap_or_else(|e| panic!("{e}"));
    let value = format!("Bearer {token}")
        .parse()
        .unwrap_or_else(|e| panic!("{e:?}"));
    req.headers_mut().insert("authorization", value);
    req
}

pub type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// An agent speaking the uplink protocol.
pub struct FakeAgent {
    pub ws: Ws,
}

impl FakeAgent {
    pub async fn connect(addr: std::net::SocketAddr, token: &str, robot: &str, role: &str) -> Self {
        Self::connect_carrying(addr, token, robot, role, None).await
    }

    /// Connects saying in its hello that it is carrying out `run`.
    pub async fn connect_carrying(
        addr: std::net::SocketAddr,
        token: &str,
        robot: &str,
        role: &str,
        run: Option<&str>,
    ) -> Self {
        let url = format!("ws://{addr}/api/agents/ws?token={token}");
        let (mut ws, _) = tokio_tungstenite::connect_async(url)
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        let hello = AgentMsg::Hello {
            robot: robot.into(),
            role: Role::from_name(role).unwrap_or_else(|| panic!("role {role}")),
            version: "test".into(),
            lidar: json!({"MODL": "URG-04LX"}),
            run: run.map(String::from),
        };
        ws.send(Message::Text(
            serde_json::to_string(&hello).unwrap_or_default().into(),
        ))
        .await
        .unwrap_or_else(|e| panic!("{e}"));
        let mut me = Self { ws };
        me.send(AgentMsg::Telemetry {
            telemetry: Telemetry::default(),
        })
        .await;
        me
    }

    pub async fn send(&mut self, m: AgentMsg) {
        self.ws
            .send(Message::Text(
                serde_json::to_string(&m).unwrap_or_default().into(),
            ))
            .await
            .unwrap_or_else(|e| panic!("{e}"));
    }

    /// The next server message that is not a ping (pings are answered).
    pub async fn next(&mut self) -> ServerMsg {
        loop {
            let msg = tokio::time::timeout(PATIENCE, self.ws.next())
                .await
                .unwrap_or_else(|_| panic!("no message"));
            let Some(Ok(Message::Text(t))) = msg else {
                continue;
            };
            let m: ServerMsg = serde_json::from_str(&t).unwrap_or_else(|e| panic!("{e}: {t}"));
            if let ServerMsg::Ping { id, server_time_s } = m {
                self.send(AgentMsg::Pong {
                    id,
                    agent_time_s: server_time_s + 100.0,
                })
                .await;
                continue;
            }
            return m;
        }
    }
}

pub fn step(seq: u64) -> SeqRecord {
    let rec = FollowerRecord {
        time_s: seq as f64 * 0.1,
        distance_m: 0.45,
        cluster_size: 90,
        ..FollowerRecord::default()
    };
    SeqRecord {
        seq,
        param_version: 1,
        body: RecordBody::Step { step: rec },
    }
}

pub fn odo(seq: u64) -> SeqRecord {
    let o = OdometryRecord {
        time_s: 100.0 + seq as f64 * 0.01,
        pose: Pose2::new(seq as f64 * 0.002, 0.0, 0.0),
        velocity_mps: 0.2,
    };
    SeqRecord {
        seq,
        param_version: 1,
        body: RecordBody::Odometry { odometry: o },
    }
}

pub async fn wait_online(state: &Shared, robots: &[&str]) {
    let online = until(PATIENCE, || async {
        robots.iter().all(|r| state.hub().is_online(r))
    })
    .await;
    assert!(online, "robots not online");
}
