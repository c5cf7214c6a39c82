//! Two servers on one PostgreSQL store (a throwaway cluster from scripts/dev-postgres.sh): a run started on one is seen starting on the other (and holds its robots there too), a parameter push on one reaches a robot connected to the other and its acknowledgement is shown on both, an e-stop pressed on one stops that robot, and so does its clearing, the robot's telemetry reaches the other's viewers, and a browser's session is good on both.

use crate::common;

use std::time::{Duration, Instant};

use common::{DevPostgres, FakeAgent, TOKEN, json_call};
use convoy_proto::wire::{AgentMsg, ServerMsg, Telemetry};
use convoy_server::store::{Store, StoreUrl};
use convoy_server::{AppState, ServerOptions, Shared};
use serde_json::{Value, json};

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
    let addr = common::serve(&state).await;
    (state, addr)
}

/// Waits until `cond` holds, for at most `PATIENCE`.
async fn until(what: &str, cond: impl Fn() -> bool) {
    let held = convoy_testkit::wait_for(common::PATIENCE, cond).await;
    assert!(held, "{what}: not within {:?}", common::PATIENCE);
}

/// The first frame of a live feed that `wanted`, within `PATIENCE`.
async fn frame(
    feed: &mut tokio::sync::broadcast::Receiver<axum::extract::ws::Utf8Bytes>,
    wanted: impl Fn(&Value) -> bool,
) -> Value {
    let deadline = tokio::time::Instant::now() + common::PATIENCE;
    loop {
        let got = tokio::time::timeout_at(deadline, feed.recv())
            .await
            .unwrap_or_else(|_| panic!("no such frame within {:?}", common::PATIENCE));
        if let Ok(text) = got {
            let v: Value = serde_json::from_str(text.as_str()).unwrap_or(Value::Null);
            if wanted(&v) {
                return v;
            }
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replicas_share_runs_parameter_pushes_and_estops() {
    let Some(pg) = DevPostgres::start("replicas_share_runs_parameter_pushes_and_estops") else {
        return;
    };
    let dir = common::temp_dir("replicas");
    let (a, _) = replica(&dir, &pg.url).await;
    let (b, b_addr) = replica(&dir, &pg.url).await;
    until("replica B listens", || b.store().peers_listening()).await;
    until("replica A listens", || a.store().peers_listening()).await;

    let token = a
        .add_agent_token("smr8")
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let mut agent = FakeAgent::connect(b_addr, &token, "smr8", "leader").await;
    common::wait_online(&b, &["smr8"]).await;
    let mut a_feed = a.hub().subscribe();

    // A run started on B: A's viewers see it start, A's API shows it running.
    let body = json!({"order": ["smr8"], "route": "drive @v0.1 :($drivendist > 5)\nstop\n"});
    let (st, created) = json_call(&b, "POST", "/api/runs", Some(body)).await;
    assert_eq!(st, axum::http::StatusCode::CREATED, "{created}");
    let id = created["id"].as_str().unwrap_or_default().to_string();
    let (st, v) = json_call(&b, "POST", &format!("/api/runs/{id}/start"), None).await;
    assert_eq!(st, axum::http::StatusCode::OK, "{v}");
    let ServerMsg::StartRun { .. } = agent.next().await else {
        panic!("no start for the robot on B")
    };
    let started = frame(&mut a_feed, |f| {
        f["type"] == "run_state" && f["run"] == id.as_str()
    })
    .await;
    assert_eq!(started["state"], "running");
    let (_, run) = json_call(&a, "GET", &format!("/api/runs/{id}"), None).await;
    assert_eq!(run["state"], "running", "{run}");

    // Parameters pushed on A reach the robot on B; its acknowledgement shows on A.
    let push = json!({"lookahead_m": 1.0});
    let (st, v) = json_call(&a, "PUT", &format!("/api/runs/{id}/params"), Some(push)).await;
    assert_eq!(st, axum::http::StatusCode::OK, "{v}");
    let ServerMsg::Params {
        run,
        version,
        params,
    } = agent.next().await
    else {
        panic!("no parameters for the robot on B")
    };
    assert_eq!((version, params.lookahead_m), (2, 1.0));
    let mut b_feed = b.hub().subscribe();
    agent.send(AgentMsg::ParamsAck { run, version }).await;
    let is_ack = |f: &Value| f["type"] == "params_ack" && f["version"] == 2 && f["robot"] == "smr8";
    frame(&mut a_feed, is_ack).await;
    frame(&mut b_feed, is_ack).await;

    let (st, v) = json_call(&a, "POST", "/api/estop", None).await;
    assert_eq!(st, axum::http::StatusCode::OK, "{v}");
    assert_eq!(
        agent.next().await,
        ServerMsg::EStop,
        "the robot on B is stopped"
    );
    until("B holds the latch", || b.estop().is_latched()).await;
    let (_, latch) = json_call(&b, "GET", "/api/estop", None).await;
    assert!(
        latch["latch"].is_object(),
        "B's API shows the e-stop: {latch}"
    );
    a_robot_on_b_confirms_on_a(&a, &mut agent).await;

    let (st, v) = json_call(&a, "POST", "/api/estop/clear", None).await;
    assert_eq!(st, axum::http::StatusCode::OK, "{v}");
    until("B's latch cleared", || !b.estop().is_latched()).await;

    // A run started on A for the robot on B: its start is handed to B; stopped on B, the run
    // no longer holds the robot on A, so A starts the next one.
    let route = "drive @v0.1 :($drivendist > 5)\nstop\n";
    for k in 0..2 {
        let body = json!({"order": ["smr8"], "route": route});
        let (st, created) = json_call(&a, "POST", "/api/runs", Some(body)).await;
        assert_eq!(st, axum::http::StatusCode::CREATED, "{created}");
        let id = created["id"].as_str().unwrap_or_default().to_string();
        let (st, v) = json_call(&a, "POST", &format!("/api/runs/{id}/start"), None).await;
        assert_eq!(st, axum::http::StatusCode::OK, "run {k} on A: {v}");
        // (Orders about the runs before may come first.)
        let started = loop {
            match agent.next().await {
                ServerMsg::StartRun { run, .. } => break run,
                ServerMsg::StopRun { .. } | ServerMsg::Params { .. } => {}
                other => panic!("the robot on B got {other:?}, not a start"),
            }
        };
        assert_eq!(started, id, "the start handed to the robot on B");
        // B cannot start another run with that robot: the store says A's run holds it.
        let body = json!({"order": ["smr8"], "route": route});
        let (_, other) = json_call(&b, "POST", "/api/runs", Some(body)).await;
        let other = other["id"].as_str().unwrap_or_default().to_string();
        let (st, v) = json_call(&b, "POST", &format!("/api/runs/{other}/start"), None).await;
        assert_eq!(st, axum::http::StatusCode::CONFLICT, "{v}");
        assert_eq!(
            v["run"],
            id.as_str(),
            "refused with the run that holds smr8: {v}"
        );
        let (st, v) = json_call(&b, "POST", &format!("/api/runs/{id}/stop"), None).await;
        assert_eq!(st, axum::http::StatusCode::OK, "{v}");
        let held = || a.runs_here(&id);
        until("A lets go of the run stopped on B", || !held()).await;
    }

    telemetry_reaches(&a, &mut agent).await;
    signed_in_on_one_signed_in_on_both(&a, &b).await;
    let _ = std::fs::remove_dir_all(&dir);
}

/// The robot on B, stopped, confirms its e-stop: A's latch (pressed on A) has it, and so
/// does the latch stored, as each replica merges the other's.
async fn a_robot_on_b_confirms_on_a(a: &Shared, agent: &mut FakeAgent) {
    agent
        .send(AgentMsg::Telemetry {
            telemetry: Telemetry::default(),
        })
        .await;
    let confirmed = |l: &convoy_server::services::estop::Latch| {
        l.robots.get("smr8").is_some_and(|c| c.stopped_s.is_some())
    };
    until("A's latch has smr8 on B confirmed", || {
        a.estop().get().is_some_and(|l| confirmed(&l))
    })
    .await;
    let deadline = Instant::now() + common::PATIENCE;
    loop {
        let stored = a.store().meta("estop").await.ok().flatten();
        let latch = stored.and_then(|t| serde_json::from_str(&t).ok());
        if latch.as_ref().is_some_and(confirmed) {
            break;
        }
        assert!(Instant::now() < deadline, "stored latch: {latch:?}");
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
}

/// The robot on B's telemetry reaches A's viewers: B passes frames on once A has said (in its
/// next "alive", within a second) that it has viewers.
async fn telemetry_reaches(a: &Shared, agent: &mut FakeAgent) {
    let mut a_feed = a.hub().subscribe();
    let deadline = Instant::now() + common::PATIENCE;
    let seen = loop {
        assert!(
            Instant::now() < deadline,
            "no telemetry of smr8 on A within {:?}",
            common::PATIENCE
        );
        let telemetry = Telemetry {
            speed_mps: 0.125,
            ..Telemetry::default()
        };
        agent.send(AgentMsg::Telemetry { telemetry }).await;
        let next = tokio::time::timeout(Duration::from_millis(200), async {
            loop {
                if let Ok(text) = a_feed.recv().await {
                    let v: Value = serde_json::from_str(text.as_str()).unwrap_or(Value::Null);
                    if v["type"] == "telemetry" && v["robot"] == "smr8" {
                        return v;
                    }
                }
            }
        });
        if let Ok(v) = next.await {
            break v;
        }
    };
    assert_eq!(seen["telemetry"]["speed_mps"], 0.125, "{seen}");
}

/// A browser signed in on A is signed in on B (the session is in the store); signed out on B,
/// it is out on A once A asks the store again.
async fn signed_in_on_one_signed_in_on_both(a: &Shared, b: &Shared) {
    let now = convoy_proto::clock::unix_now_s();
    let id = a
        .sessions()
        .create(a.store(), "ana", now)
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(
        b.sessions().lookup(b.store(), &id, now).await.as_deref(),
        Some("ana")
    );
    b.sessions()
        .remove(b.store(), &id)
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(b.sessions().lookup(b.store(), &id, now).await, None);
    let later = std::time::Instant::now() + convoy_server::http::access::SESSION_RECHECK;
    loop {
        let on_a = a.sessions().lookup(a.store(), &id, now).await;
        if on_a.is_none() {
            break;
        }
        assert!(
            std::time::Instant::now() < later + Duration::from_secs(5),
            "still signed in on A"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}
