//! What the workspace's integration tests share, a dev-dependency only: waiting on a condition
//! with a deadline (never a sleep to synchronise), a fresh directory, a throwaway PostgreSQL.

mod postgres;

use std::path::PathBuf;
use std::time::{Duration, Instant};

pub use postgres::DevPostgres;

/// How long a test waits for what should come before it fails: generous, for a busy machine;
/// it costs nothing when the thing comes at once.
pub const PATIENCE: Duration = Duration::from_secs(30);

/// Polls the async `cond` (every 10 ms) until it holds or `timeout` passes; whether it held.
pub async fn until<F, Fut>(timeout: Duration, mut cond: F) -> bool
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = bool>,
{
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if cond().await {
            return true;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    cond().await
}

/// Polls `cond` (every 5 ms) until it holds or `timeout` passes; whether it held.
pub async fn wait_for(timeout: Duration, cond: impl FnMut() -> bool) -> bool {
    poll_every(Duration::from_millis(5), timeout, cond).await
}

/// Polls `cond` every `interval` (for a condition that is costly to ask) until it holds or
/// `timeout` passes; whether it held.
pub async fn poll_every(
    interval: Duration,
    timeout: Duration,
    mut cond: impl FnMut() -> bool,
) -> bool {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if cond() {
            return true;
        }
        tokio::time::sleep(interval).await;
    }
    cond()
}

/// A listener on a free loopback port, and its address.
pub async fn loopback() -> (tokio::net::TcpListener, std::net::SocketAddr) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .unwrap_or_else(|e| panic!("binding a loopback port: {e}"));
    let addr = listener
        .local_addr()
        .unwrap_or_else(|e| panic!("loopback address: {e}"));
    (listener, addr)
}

/// A fresh, empty directory for the test `name`, under the system's temp dir, unique to this
/// process.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("convoy-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    dir
}
