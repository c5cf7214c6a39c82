//! A 600 MB line without a newline from mrc: the agent (the real binary, on a PTY LiDAR and a
//! TCP mrc link through a proxy that can turn hostile) stops the robot, closes the link at its
//! line cap, reopens it, and never holds the line in memory.

use crate::common;

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use common::until;
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::{TcpListener, TcpStream};

const FLOOD_BYTES: u64 = 600 * 1024 * 1024;

/// What the proxy saw.
#[derive(Default)]
struct Seen {
    /// Connections accepted from the agent.
    conns: AtomicUsize,
    /// Set to make the first connection send the flood instead of mrc's lines.
    flood: AtomicBool,
    /// Bytes of the flood the agent took before it closed the link.
    flooded_bytes: AtomicU64,
    /// (connection, line) the agent sent to mrc, from the flood on.
    lines: Mutex<Vec<(usize, String)>>,
}

async fn proxy(listener: TcpListener, upstream: std::net::SocketAddr, seen: Arc<Seen>) {
    loop {
        let Ok((agent, _)) = listener.accept().await else {
            return;
        };
        let conn = seen.conns.fetch_add(1, Ordering::SeqCst) + 1;
        let Ok(mrc) = TcpStream::connect(upstream).await else {
            return;
        };
        let (agent_rd, mut agent_wr) = agent.into_split();
        let (mrc_rd, mut mrc_wr) = mrc.into_split();
        let up = seen.clone();
        // Agent to mrc: forwarded line by line, noted once the flood has begun.
        tokio::spawn(async move {
            let mut lines = BufReader::new(agent_rd).lines();
            while let Ok(Some(l)) = lines.next_line().await {
                if up.flood.load(Ordering::SeqCst) {
                    up.lines.lock().map(|mut v| v.push((conn, l.clone()))).ok();
                }
                if mrc_wr.write_all(format!("{l}\n").as_bytes()).await.is_err() {
                    return;
                }
            }
        });
        let down = seen.clone();
        // mrc to agent, until the first connection turns into a 600 MB line.
        tokio::spawn(async move {
            let mut lines = BufReader::new(mrc_rd).lines();
            loop {
                if conn == 1 && down.flood.load(Ordering::SeqCst) {
                    let chunk = vec![b'x'; 1024 * 1024];
                    let mut sent = 0u64;
                    while sent < FLOOD_BYTES && agent_wr.write_all(&chunk).await.is_ok() {
                        sent += chunk.len() as u64;
                    }
                    down.flooded_bytes.store(sent, Ordering::SeqCst);
                    return;
                }
                let line = tokio::time::timeout(Duration::from_millis(50), lines.next_line()).await;
                match line {
                    Ok(Ok(Some(l))) => {
                        if agent_wr
                            .write_all(format!("{l}\n").as_bytes())
                            .await
                            .is_err()
                        {
                            return;
                        }
                    }
                    Ok(_) => return,
                    Err(_) => {}
                }
            }
        });
    }
}

/// The peak resident memory of a process, in bytes (Linux: VmHWM).
fn peak_rss_bytes(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_600_mb_mrc_line_stops_the_robot_and_the_link_is_reopened_in_little_memory() {
    let world = common::two_robots(1.0, "flood").await;
    let ep = world.endpoints()[1].clone();
    let listener = TcpListener::bind("127.0.0.1:0")
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let proxy_addr = listener.local_addr().unwrap_or_else(|e| panic!("{e}"));
    let seen = Arc::new(Seen::default());
    tokio::spawn(proxy(listener, ep.mrc, seen.clone()));

    let child = std::process::Command::new(env!("CARGO_BIN_EXE_convoy"))
        .args([
            "agent", "--robot", &ep.robot, "--role", "follower", "--lidar",
        ])
        .arg(&ep.lidar)
        .args(["--mrc", &proxy_addr.to_string(), "--preset", "thesis"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("{e}"));
    let agent = common::Killed(child);
    let pid = agent.0.id();
    let driving = || world.with_engine(|e| e.robots[1].command().0.abs() > 0.01);
    assert!(
        until(Duration::from_secs(60), || async { driving() }).await,
        "the follower drives"
    );

    seen.flood.store(true, Ordering::SeqCst);
    assert!(
        until(Duration::from_secs(60), || async {
            seen.conns.load(Ordering::SeqCst) >= 2
        })
        .await,
        "the agent reopens the mrc link"
    );
    assert!(
        until(Duration::from_secs(60), || async {
            seen.flooded_bytes.load(Ordering::SeqCst) > 0
        })
        .await,
        "the flood ends"
    );
    assert!(
        until(Duration::from_secs(60), || async { driving() }).await,
        "the follower drives again"
    );

    let flooded = seen.flooded_bytes.load(Ordering::SeqCst);
    assert!(
        flooded < FLOOD_BYTES,
        "the agent read all {flooded} bytes of the line"
    );
    let lines = seen.lines.lock().map(|v| v.clone()).unwrap_or_default();
    let stops = |conn: usize| {
        let on: Vec<&str> = lines
            .iter()
            .filter(|(c, _)| *c == conn)
            .map(|(_, l)| l.as_str())
            .collect();
        // A stop is `flushcmds` then `motorcmds 0 0` with no `wait` behind it (a dead-man
        // wheel command at zero has one).
        (0..on.len()).any(|i| {
            on[i] == "flushcmds"
                && on
                    .get(i + 1)
                    .is_some_and(|l| l.starts_with("motorcmds 0.0000 0.0000"))
                && on.get(i + 2).is_none_or(|l| !l.starts_with("wait"))
        })
    };
    assert!(stops(1), "no stop on the flooded link: {lines:?}");
    assert!(
        stops(2),
        "the reopened link did not start with a stop: {lines:?}"
    );
    let peak = peak_rss_bytes(pid).unwrap_or(u64::MAX);
    eprintln!(
        "flood: the agent took {flooded} of {FLOOD_BYTES} bytes, peak memory {:.1} MB",
        peak as f64 / 1e6
    );
    assert!(peak < 50_000_000, "agent peak memory {peak} bytes");
}
