//! An agent that writes 100 times the scan rate of records for 20 s: the server stores no more
//! than the agent's ceiling allows meanwhile, and once the agent slows down every record
//! arrives, asked for again without a reconnect. The agent is the real uplink (spool on disk,
//! WebSocket over TCP); the server is the real one on a real SQLite file.

use crate::common;

use std::time::{Duration, Instant};

use convoy_proto::wire::StreamKind;
use convoy_server::ServerOptions;
use convoy_server::rules::intake::{IntakeConfig, SCAN_HZ};

const FLOOD_S: f64 = 20.0;
const FLOOD_HZ: f64 = 100.0 * SCAN_HZ;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flooding_agent_is_held_to_its_ceiling_and_loses_nothing() {
    let dir = common::temp_dir("flood");
    // 50 times the scan rate: 500 records/s, a burst of 1000.
    let ceiling = IntakeConfig::scan_multiple(50.0);
    let options = ServerOptions {
        operator_token: Some("op".into()),
        intake: ceiling,
        ..ServerOptions::default()
    };
    let run = "run-flood".to_string();
    let (state, addr, token) = common::server_with_run(&dir.join("server"), options, &run).await;
    let mut uplink = common::uplink(addr, token, dir.join("spool"));
    let stored = || {
        let (store, run) = (state.store().clone(), run.clone());
        async move {
            store
                .records(run, "smr8".into(), StreamKind::Step)
                .await
                .map(|r| r.len())
                .unwrap_or(0)
        }
    };

    // The flood: 1000 records a second, in 10 ms slices, for 20 s.
    let start = Instant::now();
    let mut sent = 0u64;
    let mut tick = tokio::time::interval(Duration::from_millis(10));
    while start.elapsed().as_secs_f64() < FLOOD_S {
        tick.tick().await;
        let due = (start.elapsed().as_secs_f64() * FLOOD_HZ) as u64;
        while sent < due {
            uplink.record(&run, StreamKind::Step, 1, common::step_body(sent));
            sent += 1;
        }
    }
    let flood_s = start.elapsed().as_secs_f64();
    let during = stored().await;
    let allowed = ceiling.burst + ceiling.records_per_s * flood_s;
    eprintln!(
        "flood: {sent} records in {flood_s:.1} s; stored meanwhile {during} (ceiling allows {allowed:.0})"
    );
    assert!(sent as f64 >= 0.9 * FLOOD_HZ * FLOOD_S, "only {sent} sent");
    assert!(
        during as f64 <= allowed,
        "{during} stored in {flood_s:.1} s, past the ceiling's {allowed:.0}"
    );

    // The agent is quiet now: everything arrives.
    let caught_up = common::until(Duration::from_secs(120), || async {
        stored().await as u64 == sent
    })
    .await;
    let all = stored().await;
    eprintln!(
        "flood: all {all} of {sent} stored {:.1} s after the flood ended",
        start.elapsed().as_secs_f64() - flood_s
    );
    assert!(caught_up, "{all} of {sent} records stored");
    assert_eq!(
        uplink.disconnected_for(),
        None,
        "the agent stayed connected"
    );
    uplink.close(Duration::from_secs(2)).await;
    let _ = std::fs::remove_dir_all(&dir);
}
