//! Tokens change on a running server: `convoy server token add` and `revoke`, run as a user
//! would while `convoy server` runs on the same data (the tokens are in its store). An added
//! token works on its first request; a revoked operator is refused and a revoked agent
//! disconnected within the server's token watch (0.5 s).

use crate::common;

use std::net::SocketAddr;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use convoy_lab::http;
use futures_util::{SinkExt, StreamExt};
use serde_json::json;
use tokio_tungstenite::tungstenite::Message;

const TOKEN: &str = "live-operator";
const DEADLINE: Duration = Duration::from_secs(30);

fn token_cmd(data: &Path, args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_convoy"))
        .args(["server", "token"])
        .args(args)
        .arg("--data")
        .arg(data)
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(out.status.success(), "token {args:?}: {out:?}");
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

async fn status(addr: SocketAddr, token: &str) -> u16 {
    http::request(addr, token, "GET", "/api/robots", None)
        .await
        .map(|(s, _)| s)
        .unwrap_or(0)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tokens_added_and_revoked_on_a_running_server_take_effect_within_the_watch() {
    let dir = std::env::temp_dir().join(format!("convoy-tokens-live-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let data = dir.join("server");
    std::fs::create_dir_all(&data).unwrap_or_else(|e| panic!("{e}"));
    let addr: SocketAddr = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .unwrap_or_else(|e| panic!("{e}"));
    let _server = common::convoy_server(&data, addr, Some(TOKEN));
    let up = tokio::time::timeout(DEADLINE, async {
        while status(addr, TOKEN).await != 200 {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await;
    assert!(up.is_ok(), "the server did not come up");

    // An operator token, added while the server runs, works on the very next request.
    let alice = token_cmd(&data, &["add", "alice", "--operator"]);
    assert_eq!(status(addr, &alice).await, 200);
    // An agent token is no operator's.
    let agent = token_cmd(&data, &["add", "smr8", "--agent", "smr8"]);
    assert_eq!(status(addr, &agent).await, 401);
    let listed = token_cmd(&data, &["list"]);
    assert!(
        listed.contains("alice\toperator") && listed.contains("smr8\tagent of smr8"),
        "{listed}"
    );

    // The agent connects at once with its new token.
    let url = format!("ws://{addr}/api/agents/ws?token={agent}");
    let (mut ws, _) = tokio_tungstenite::connect_async(url.clone())
        .await
        .unwrap_or_else(|e| panic!("a new agent token is refused: {e}"));
    let hello =
        json!({"type": "hello", "robot": "smr8", "role": "follower", "version": "t", "lidar": {}});
    ws.send(Message::Text(hello.to_string().into()))
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let online = tokio::time::timeout(DEADLINE, async {
        loop {
            let (_, robots) = http::request(addr, TOKEN, "GET", "/api/robots", None)
                .await
                .unwrap_or_default();
            let on = robots
                .as_array()
                .is_some_and(|a| a.iter().any(|r| r["id"] == "smr8" && r["online"] == true));
            if on {
                return;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await;
    assert!(online.is_ok(), "the agent never came online");

    // Revoked: the operator's next request is refused, the agent is dropped and cannot return.
    token_cmd(&data, &["revoke", "alice"]);
    let refused = tokio::time::timeout(DEADLINE, async {
        while status(addr, &alice).await != 401 {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await;
    assert!(refused.is_ok(), "the revoked operator is still let in");
    token_cmd(&data, &["revoke", "smr8"]);
    let closed = tokio::time::timeout(DEADLINE, async {
        loop {
            match ws.next().await {
                Some(Ok(Message::Close(_))) | Some(Err(_)) | None => return,
                Some(Ok(_)) => {}
            }
        }
    })
    .await;
    assert!(closed.is_ok(), "the revoked agent is still connected");
    let again = tokio_tungstenite::connect_async(url).await;
    assert!(again.is_err(), "a revoked agent token still connects");
    // The operator token of the server itself is not in the store and stays.
    assert_eq!(status(addr, TOKEN).await, 200);
    let _ = std::fs::remove_dir_all(&dir);
}
