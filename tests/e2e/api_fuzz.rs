//! schemathesis, an independent OpenAPI fuzzer, against `convoy demo`: every documented
//! operation but the two WebSockets (an HTTP fuzzer cannot open them; tests/server_e2e.rs
//! drives both), with the demo's operator token. No server error, every answer conforms to the
//! document (status codes, content types, schemas, headers), and every check on: schema-valid
//! requests are accepted (a robot that is not registered or not online is the hall's state, a
//! 409, which the check allows), invalid ones refused.

use crate::common;

use std::process::{Command, Stdio};
use std::time::Duration;

use convoy_lab::http;

const TOKEN: &str = "fuzz-token";

fn schemathesis() -> Option<std::path::PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|d| d.join("schemathesis"))
        .find(|p| p.is_file())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn schemathesis_finds_no_server_error_and_no_schema_violation() {
    let Some(st) = schemathesis() else {
        assert!(
            std::env::var_os("CI").is_none(),
            "schemathesis is missing in CI: scripts/install-test-deps.sh installs it"
        );
        eprintln!("SKIPPED: schemathesis not installed (scripts/install-test-deps.sh)");
        return;
    };
    let dir = common::temp_dir("fuzz");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap_or_else(|e| panic!("{e}"));
    let child = Command::new(env!("CARGO_BIN_EXE_convoy"))
        .args(["demo", "--port", &port.to_string(), "--token", TOKEN])
        .args(["--time-scale", "2", "--data"])
        .arg(dir.join("data"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("{e}"));
    let _demo = common::Killed(child);
    let addr: std::net::SocketAddr = ([127, 0, 0, 1], port).into();
    let up = tokio::time::timeout(Duration::from_secs(60), async {
        while !matches!(
            http::request(addr, TOKEN, "GET", "/api/health", None).await,
            Ok((200, _))
        ) {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await;
    assert!(up.is_ok(), "the demo did not answer /api/health");

    let work = dir.join("schemathesis");
    std::fs::create_dir_all(&work).unwrap_or_else(|e| panic!("{e}"));
    let out = tokio::task::spawn_blocking(move || {
        Command::new(st)
            .args(["run", &format!("http://{addr}/api/openapi.json")])
            .args(["-H", &format!("Authorization: Bearer {TOKEN}")])
            .args(["--checks", "all", "--max-examples", "30"])
            // One worker: with two, both threads import schemathesis's ASGI transport (anyio's
            // lazy importer compiles its source) at once, and CPython 3.11 can fail that with
            // "AST constructor recursion depth mismatch", a runtime error of the tool's own that
            // failed this test once with both cores busy (2026-12-25).
            .args(["--workers", "1", "--seed", "1"])
            .args(["--exclude-path-regex", "/ws$"])
            .env("NO_COLOR", "1")
            // Its cache and reports go there, not into the checkout.
            .current_dir(&work)
            .output()
    })
    .await
    .unwrap_or_else(|e| panic!("{e}"))
    .unwrap_or_else(|e| panic!("schemathesis: {e}"));
    let text = String::from_utf8_lossy(&out.stdout);
    let summary: Vec<&str> = text
        .lines()
        .filter(|l| l.contains("generated") || l.contains("Tested:") || l.contains("❌"))
        .collect();
    eprintln!("schemathesis: {}", summary.join(" | "));
    assert!(out.status.success(), "schemathesis failed:\n{text}");
    let _ = std::fs::remove_dir_all(&dir);
}
