//! Two servers on one PostgreSQL store (a throwaway cluster from scripts/dev-postgres.sh): an e-stop pressed on one reaches a robot connected to the other, and so does its clearing.

mod common;

use std::time::{Duration, Instant};

use common::{DevPostgres, FakeAgent, TOKEN, json_call};
use convoy_proto::wire::ServerMsg;
use convoy_server::store::{Store, StoreUrl};
use convoy_server::{AppState, ServerOptions, Shared};

/// A replica on `url`, its tokens in `dir` (shared by the replicas), on a loopback port.
async fn replica(dir: &std::path::Path, url: &str) -> (Shared, std::net::SocketAddr) {
    let url = StoreUrl::parse(url).unwrap_or_else(|e| panic!("{e}"));
    let store = Store::connect(&url).await.unwrap_or_else(|e| panic!("{e}"));
    let options = ServerOptions {
        operator_token: Some(TOKEN.into()),
        store: Some(store),
        ..ServerOptions::default()
    };
    let (state, _) = AppState::open_with(dir, options).unwrap_or_else(|e| panic!("{e}"));
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let addr = listener.local_addr().unwrap_or_else(|e| panic!("{e}"));
    tokio::spawn(convoy_server::serve(
        listener,
        state.clone(),
        std::future::pending(),
    ));
    (state, addr)
}

/// Waits until `cond` holds, for at most 10 s.
async fn until(what: &str, cond: impl Fn() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(10);
    while !cond() {
        assert!(Instant::now() < deadline, "{what}: not within 10 s");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_estop_on_one_replica_stops_the_robots_on_the_other() {
    let Some(pg) = DevPostgres::start("an_estop_on_one_replica_stops_the_robots_on_the_other")
    else {
        return;
    };
    let dir = common::temp_dir("replicas");
    let (a, _) = replica(&dir, &pg.url).await;
    let (b, b_addr) = replica(&dir, &pg.url).await;
    until("replica B listens", || b.store.peers_listening()).await;
    until("replica A listens", || a.store.peers_listening()).await;

    let token = a
        .tokens
        .write()
        .map(|mut t| t.add_agent("smr8").unwrap_or_default())
        .unwrap_or_default();
    let mut agent = FakeAgent::connect(b_addr, &token, "smr8", "leader").await;
    common::wait_online(&b, &["smr8"]).await;

    let (st, v) = json_call(&a, "POST", "/api/estop", None).await;
    assert_eq!(st, axum::http::StatusCode::OK, "{v}");
    assert_eq!(
        agent.next().await,
        ServerMsg::EStop,
        "the robot on B is stopped"
    );
    until("B holds the latch", || b.estop.is_latched()).await;
    let (_, latch) = json_call(&b, "GET", "/api/estop", None).await;
    assert!(
        latch["latch"].is_object(),
        "B's API shows the e-stop: {latch}"
    );

    let (st, v) = json_call(&a, "POST", "/api/estop/clear", None).await;
    assert_eq!(st, axum::http::StatusCode::OK, "{v}");
    until("B's latch cleared", || !b.estop.is_latched()).await;
    let _ = std::fs::remove_dir_all(&dir);
}
