//! An acknowledged record survives a crash: a real `convoy server` process takes log records
//! from an agent's WebSocket, is killed with SIGKILL right after its last acknowledgement,
//! started again on the same data, and serves every record it acknowledged.

use crate::common;

use std::net::SocketAddr;
use std::path::Path;
use std::process::{Command, Stdio};

use common::Killed;
use std::time::Duration;

use convoy_lab::http;
use convoy_proto::FollowerRecord;
use convoy_proto::wire::{AgentMsg, RecordBody, Role, SeqRecord, ServerMsg, StreamKind};
use futures_util::{SinkExt, StreamExt};
use serde_json::json;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

const TOKEN: &str = "crash-operator";
const BATCHES: u64 = 40;
const PER_BATCH: u64 = 100;
/// Generous: the deadline only matters when something is broken.
const DEADLINE: Duration = Duration::from_secs(30);

fn free_addr() -> SocketAddr {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap_or_else(|e| panic!("{e}"));
    l.local_addr().unwrap_or_else(|e| panic!("{e}"))
}

async fn start_server(data: &Path, addr: SocketAddr) -> Killed {
    let child = Command::new(env!("CARGO_BIN_EXE_convoy"))
        .args(["server", "--bind", &addr.to_string(), "--data"])
        .arg(data)
        // The agent here sends as fast as it is acknowledged, far past a robot's rate.
        .args(["--intake-multiple", "10000"])
        .env("CONVOY_TOKEN", TOKEN)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("server: {e}"));
    let server = Killed(child);
    let up = tokio::time::timeout(DEADLINE, async {
        while http::request(addr, TOKEN, "GET", "/api/health", None)
            .await
            .map(|(s, _)| s)
            .unwrap_or(0)
            != 200
        {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    })
    .await;
    assert!(up.is_ok(), "server on {addr} did not answer /api/health");
    server
}

fn record(seq: u64) -> SeqRecord {
    SeqRecord {
        seq,
        param_version: 1,
        body: RecordBody::Step {
            step: FollowerRecord {
                time_s: 1_800_000_000.0 + seq as f64 * 0.1,
                ..FollowerRecord::default()
            },
        },
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn acknowledged_records_survive_sigkill() {
    let dir = std::env::temp_dir().join(format!("convoy-crash-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let data = dir.join("server");
    let out = Command::new(env!("CARGO_BIN_EXE_convoy"))
        .args([
            "server", "token", "add", "smr8", "--agent", "smr8", "--data",
        ])
        .arg(&data)
        .env("CONVOY_TOKEN", TOKEN)
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    let agent_token = String::from_utf8_lossy(&out.stdout).trim().to_string();
    assert_eq!(agent_token.len(), 32, "{out:?}");
    let addr = free_addr();
    let server = start_server(&data, addr).await;

    // The agent says hello, so a run can name it.
    let mut req = format!("ws://{addr}/api/agents/ws")
        .into_client_request()
        .unwrap_or_else(|e| panic!("{e}"));
    let bearer = format!("Bearer {agent_token}")
        .parse()
        .unwrap_or_else(|e| panic!("{e:?}"));
    req.headers_mut().insert("authorization", bearer);
    let (mut ws, _) = tokio_tungstenite::connect_async(req)
        .await
        .unwrap_or_else(|e| panic!("agent socket: {e}"));
    let hello = AgentMsg::Hello {
        robot: "smr8".into(),
        role: Role::Leader,
        version: "test".into(),
        lidar: json!({}),
        run: None,
    };
    let text = |m: &AgentMsg| Message::Text(serde_json::to_string(m).unwrap_or_default().into());
    ws.send(text(&hello))
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let created = tokio::time::timeout(DEADLINE, async {
        loop {
            let body = json!({"order": ["smr8"], "preset": "thesis"});
            let (st, v) = http::request(addr, TOKEN, "POST", "/api/runs", Some(body))
                .await
                .unwrap_or_else(|e| panic!("{e}"));
            if st == 201 {
                return v["id"].as_str().unwrap_or_default().to_string();
            }
            // 409 "offline" until the hello has been taken.
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    })
    .await;
    let run = created.unwrap_or_else(|_| panic!("no run could be created"));

    // Every batch is sent as an agent would, and each acknowledgement is awaited.
    let mut acked = None;
    for b in 0..BATCHES {
        let records = (b * PER_BATCH..(b + 1) * PER_BATCH).map(record).collect();
        let msg = AgentMsg::Records {
            run: run.clone(),
            stream: StreamKind::Step,
            records,
        };
        ws.send(text(&msg)).await.unwrap_or_else(|e| panic!("{e}"));
        let want = (b + 1) * PER_BATCH - 1;
        let got = tokio::time::timeout(DEADLINE, async {
            while let Some(Ok(m)) = ws.next().await {
                let Message::Text(t) = m else { continue };
                if let Ok(ServerMsg::Ack { upto, .. }) = serde_json::from_str::<ServerMsg>(&t)
                    && upto >= want
                {
                    return Some(upto);
                }
            }
            None
        })
        .await;
        acked = got.ok().flatten();
        assert_eq!(acked, Some(want), "batch {b} was not acknowledged");
    }
    // SIGKILL at once: no shutdown, no checkpoint.
    drop(server);
    drop(ws);

    let server = start_server(&data, addr).await;
    let (st, csv) = http::request_bytes(
        addr,
        TOKEN,
        "GET",
        &format!("/api/runs/{run}/robots/smr8/full_log.csv"),
        None,
    )
    .await
    .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(st, 200, "{}", String::from_utf8_lossy(&csv));
    let rows = String::from_utf8_lossy(&csv).lines().skip(1).count() as u64;
    let acked_count = acked.map_or(0, |a| a + 1);
    assert_eq!(
        rows, acked_count,
        "acknowledged {acked_count} records, found {rows}"
    );
    drop(server);
    let _ = std::fs::remove_dir_all(&dir);
}
