//! The server's disk fills up mid-run (a small tmpfs; mounting one needs root, which CI has):
//! health says `degraded` with the reason, nothing unwritten is acknowledged, and once space
//! returns the hole is asked for again and filled within 5 s, on the same connection. The
//! agent is the real uplink; the server the real one on a real SQLite file.

use crate::common;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use convoy_agent::uplink::Uplink;
use convoy_lab::http;
use convoy_proto::wire::StreamKind;
use convoy_server::{ServerOptions, Shared};

const TOKEN: &str = "op";
const RUN: &str = "run-full";

/// A tmpfs of `mib` MiB at `dir`, unmounted when dropped.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: &Path, mib: u32) -> Result<Self, String> {
        std::fs::create_dir_all(dir).map_err(|e| e.to_string())?;
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={mib}m"), "tmpfs"])
            .arg(dir)
            .output()
            .map_err(|e| e.to_string())?;
        if out.status.success() {
            Ok(Self(dir.to_path_buf()))
        } else {
            Err(String::from_utf8_lossy(&out.stderr).trim().to_string())
        }
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// Fills the file system of `path` until a write fails; the bytes written.
fn fill(path: &Path) -> u64 {
    let Ok(mut f) = std::fs::File::create(path) else {
        return 0;
    };
    let chunk = vec![0u8; 64 * 1024];
    let mut n = 0u64;
    while f.write_all(&chunk).is_ok() {
        n += chunk.len() as u64;
    }
    let _ = f.sync_all();
    n
}

/// Seqs stored without a gap from 0, and how many are stored.
async fn stored(state: &Shared) -> (Option<u64>, usize) {
    let recs = state
        .store()
        .records(RUN.into(), "smr8".into(), StreamKind::Step)
        .await
        .unwrap_or_default();
    let mut upto = None;
    for r in &recs {
        if r.seq != upto.map_or(0, |u: u64| u + 1) {
            break;
        }
        upto = Some(r.seq);
    }
    (upto, recs.len())
}

async fn health(addr: std::net::SocketAddr) -> serde_json::Value {
    http::request(addr, TOKEN, "GET", "/api/health", None)
        .await
        .map(|(_, v)| v)
        .unwrap_or_default()
}

/// The agent's acknowledged watermark, from its spool.
fn acked(spool: &Path) -> Option<u64> {
    std::fs::read_to_string(spool.join(format!("{RUN}.step.acked")))
        .ok()?
        .trim()
        .parse()
        .ok()
}

/// Queues records at 100 a second for `secs`, from `next` on; the next seq.
async fn produce(uplink: &mut Uplink, next: u64, secs: f64) -> u64 {
    let start = Instant::now();
    let mut n = next;
    let mut tick = tokio::time::interval(Duration::from_millis(10));
    while start.elapsed().as_secs_f64() < secs {
        tick.tick().await;
        uplink.record(RUN, StreamKind::Step, 1, common::step_body(n));
        n += 1;
    }
    n
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_disk_degrades_health_loses_nothing_and_the_hole_is_filled_after() {
    let dir = common::temp_dir("disk-full");
    let mnt = dir.join("mnt");
    let _tmpfs = match Tmpfs::mount(&mnt, 16) {
        Ok(t) => t,
        Err(e) => {
            assert!(
                std::env::var_os("CI").is_none(),
                "cannot mount a tmpfs in CI (it runs as root): {e}"
            );
            eprintln!("SKIPPED: cannot mount a tmpfs (needs root): {e}");
            return;
        }
    };
    let options = ServerOptions {
        operator_token: Some(TOKEN.into()),
        ..ServerOptions::default()
    };
    let (state, addr, token) = common::server_with_run(&mnt.join("server"), options, RUN).await;
    let spool = dir.join("spool");
    let mut uplink = common::uplink(addr, token, spool.clone());

    // A healthy start.
    let mut next = produce(&mut uplink, 0, 1.0).await;
    assert!(
        common::until(Duration::from_secs(30), || async {
            stored(&state).await.0.is_some_and(|u| u + 1 >= next)
        })
        .await,
        "records were not stored before the disk filled"
    );
    let conn = state.hub().conn_id("smr8");
    assert!(conn.is_some());

    // The disk fills up while records keep coming.
    let filler = mnt.join("filler");
    let filled = fill(&filler);
    let mut degraded = serde_json::Value::Null;
    let deadline = Instant::now() + Duration::from_secs(30);
    while Instant::now() < deadline {
        next = produce(&mut uplink, next, 0.2).await;
        let h = health(addr).await;
        if h["status"] == "degraded" {
            degraded = h;
            break;
        }
    }
    eprintln!("disk full: filler {filled} bytes; health {degraded}");
    assert_eq!(degraded["status"], "degraded", "health never said degraded");
    assert!(
        degraded["reason"]
            .as_str()
            .is_some_and(|r| r.contains("disk full")),
        "{degraded}"
    );
    next = produce(&mut uplink, next, 2.0).await;
    // Nothing acknowledged is missing: the agent's watermark is within what is stored.
    let (upto, count) = stored(&state).await;
    let agent_acked = acked(&spool);
    assert!(
        agent_acked.is_some() && agent_acked <= upto,
        "acknowledged up to {agent_acked:?}, stored without a gap up to {upto:?} ({count} stored)"
    );
    assert!(
        upto.is_some_and(|u| u + 1 < next),
        "nothing was held back while the disk was full"
    );

    // Space returns; the agent has stopped producing. Everything arrives within 5 s.
    std::fs::remove_file(&filler).unwrap_or_else(|e| panic!("{e}"));
    let freed = Instant::now();
    let filled_in = common::until(Duration::from_secs(30), || async {
        stored(&state).await.0.is_some_and(|u| u + 1 == next)
    })
    .await;
    let took = freed.elapsed();
    let (upto, count) = stored(&state).await;
    eprintln!(
        "disk full: {next} records; the hole was filled {:.2} s after space returned ({count} stored, contiguous to {upto:?})",
        took.as_secs_f64()
    );
    assert!(filled_in, "{count} of {next} stored");
    assert!(took < Duration::from_secs(5), "the hole took {took:?}");
    assert_eq!(health(addr).await["status"], "ok");
    assert_eq!(state.hub().conn_id("smr8"), conn, "the agent reconnected");
    assert_eq!(uplink.disconnected_for(), None);
    uplink.close(Duration::from_secs(2)).await;
    drop(state);
    let _ = std::fs::remove_dir_all(&dir);
}
