//! An agent is trusted with its own robot's runs and nothing else, and a restart never leaves
//! a run `running` with nobody driving: forged route_done and records refused and counted,
//! and every running run reconciled with its robots when they reconnect. Over the real router
//! and real WebSockets.

use crate::common;

use std::time::Duration;

use axum::http::StatusCode;
use common::{FakeAgent, TOKEN, call, json_call, step, temp_dir, wait_online};
use convoy_proto::clock::unix_now_s;
use convoy_proto::wire::{AgentMsg, ServerMsg, StreamKind};
use convoy_server::model::RunState;
use convoy_server::{AppState, ServerOptions, Shared};
use futures_util::StreamExt;
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;

/// A server on `dir` with agent tokens for smr11, smr8 and smr15; its address and the tokens,
/// and a sender that shuts it down.
async fn serve(
    dir: &std::path::Path,
    options: ServerOptions,
) -> (
    Shared,
    std::net::SocketAddr,
    Vec<String>,
    tokio::sync::oneshot::Sender<()>,
) {
    let options = ServerOptions {
        operator_token: Some(TOKEN.into()),
        ..options
    };
    let (state, _) = AppState::open_with(dir, options).unwrap_or_else(|e| panic!("{e}"));
    let mut tokens = Vec::new();
    for r in ["smr11", "smr8", "smr15"] {
        tokens.push(
            state
                .add_agent_token(r)
                .await
                .unwrap_or_else(|e| panic!("{e}")),
        );
    }
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let addr = listener.local_addr().unwrap_or_else(|e| panic!("{e}"));
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    tokio::spawn(convoy_server::serve(listener, state.clone(), async move {
        let _ = stop_rx.await;
    }));
    (state, addr, tokens, stop_tx)
}

async fn robot_row(state: &Shared, robot: &str) -> Value {
    let (_, robots) = json_call(state, "GET", "/api/robots", None).await;
    robots
        .as_array()
        .and_then(|a| a.iter().find(|r| r["id"] == robot).cloned())
        .unwrap_or(Value::Null)
}

async fn refused(state: &Shared, robot: &str) -> u64 {
    robot_row(state, robot).await["refused"]
        .as_u64()
        .unwrap_or(0)
}

/// Waits (up to `secs`) until `robot` has `n` refusals; the count seen.
async fn until_refused(state: &Shared, robot: &str, n: u64, secs: u64) -> u64 {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(secs);
    loop {
        let got = refused(state, robot).await;
        if got >= n || tokio::time::Instant::now() > deadline {
            return got;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

async fn run_state(state: &Shared, id: &str) -> String {
    let (_, run) = json_call(state, "GET", &format!("/api/runs/{id}"), None).await;
    run["state"].as_str().unwrap_or("").to_string()
}

/// Creates and starts a run of `order`; its id.
async fn started_run(state: &Shared, order: &[&str]) -> String {
    let (st, created) = json_call(
        state,
        "POST",
        "/api/runs",
        Some(json!({"order": order, "route": "thesis"})),
    )
    .await;
    assert_eq!(st, StatusCode::CREATED, "{created}");
    let id = created["id"].as_str().unwrap_or_default().to_string();
    let (st, v) = json_call(state, "POST", &format!("/api/runs/{id}/start"), None).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    id
}

/// The next message that is not a ping, an ack or a beams switch, within 10 s.
async fn next_order(agent: &mut FakeAgent) -> ServerMsg {
    loop {
        let m = agent.next().await;
        if !matches!(m, ServerMsg::Ack { .. } | ServerMsg::Beams { .. }) {
            return m;
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn agents_are_taken_only_for_their_own_runs() {
    let dir = temp_dir("scoped");
    let (state, addr, tokens, _stop) = serve(&dir, ServerOptions::default()).await;
    let mut leader = FakeAgent::connect(addr, &tokens[0], "smr11", "leader").await;
    let mut follower = FakeAgent::connect(addr, &tokens[1], "smr8", "follower").await;
    let mut outsider = FakeAgent::connect(addr, &tokens[2], "smr15", "follower").await;
    wait_online(&state, &["smr11", "smr8", "smr15"]).await;
    let id = started_run(&state, &["smr11", "smr8"]).await;
    assert!(matches!(
        next_order(&mut follower).await,
        ServerMsg::StartRun { .. }
    ));
    assert!(matches!(
        next_order(&mut leader).await,
        ServerMsg::StartRun { .. }
    ));

    // A route done from a robot outside the run, and from a follower: refused, counted.
    outsider.send(AgentMsg::RouteDone { run: id.clone() }).await;
    assert_eq!(until_refused(&state, "smr15", 1, 10).await, 1);
    follower.send(AgentMsg::RouteDone { run: id.clone() }).await;
    assert_eq!(until_refused(&state, "smr8", 1, 10).await, 1);
    assert_eq!(run_state(&state, &id).await, "running");

    // Records into a run the robot is not in, and into no run at all: nothing stored.
    outsider
        .send(AgentMsg::Records {
            run: id.clone(),
            stream: StreamKind::Step,
            records: (0..10).map(step).collect(),
        })
        .await;
    outsider
        .send(AgentMsg::Records {
            run: "run-nonexistent".into(),
            stream: StreamKind::Step,
            records: (0..10).map(step).collect(),
        })
        .await;
    assert_eq!(until_refused(&state, "smr15", 3, 10).await, 3);
    let stored = state
        .store()
        .records(id.clone(), "smr15".into(), StreamKind::Step)
        .await
        .unwrap_or_default();
    assert!(
        stored.is_empty(),
        "{} records of smr15 stored",
        stored.len()
    );
    let stored = state
        .store()
        .records("run-nonexistent".into(), "smr15".into(), StreamKind::Step)
        .await
        .unwrap_or_default();
    assert!(stored.is_empty());

    // The follower's own records are taken.
    follower
        .send(AgentMsg::Records {
            run: id.clone(),
            stream: StreamKind::Step,
            records: (0..10).map(step).collect(),
        })
        .await;
    assert_eq!(
        follower.next().await,
        ServerMsg::Ack {
            run: id.clone(),
            stream: StreamKind::Step,
            upto: 9
        }
    );

    // Still holding: a token for smr8 cannot speak as smr15.
    let url = format!("ws://{addr}/api/agents/ws?token={}", tokens[1]);
    let (mut ws, _) = tokio_tungstenite::connect_async(url)
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let hello =
        json!({"type": "hello", "robot": "smr15", "role": "follower", "version": "x", "lidar": {}});
    futures_util::SinkExt::send(&mut ws, Message::Text(hello.to_string().into()))
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let answer = tokio::time::timeout(Duration::from_secs(10), ws.next()).await;
    let Ok(Some(Ok(Message::Text(t)))) = answer else {
        panic!("no answer to a forged hello: {answer:?}");
    };
    assert!(t.contains("belongs to smr8, not smr15"), "{t}");

    // The leader's route done is taken: the run finishes once everyone is still.
    leader.send(AgentMsg::RouteDone { run: id.clone() }).await;
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    while run_state(&state, &id).await != "finished" && tokio::time::Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(run_state(&state, &id).await, "finished");
    assert_eq!(refused(&state, "smr11").await, 0);
    let _ = std::fs::remove_dir_all(&dir);
}

/// How many records of smr8's `stream` in run `id` the store holds.
async fn stored(state: &Shared, id: &str, stream: StreamKind) -> usize {
    state
        .store()
        .records(id.to_string(), "smr8".into(), stream)
        .await
        .map(|r| r.len())
        .unwrap_or_else(|e| panic!("{e}"))
}

/// The next message that is an ack or a resend, within 10 s.
async fn next_ack_or_resend(agent: &mut FakeAgent) -> ServerMsg {
    loop {
        let m = agent.next().await;
        if matches!(m, ServerMsg::Ack { .. } | ServerMsg::Resend { .. }) {
            return m;
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_run_that_is_over_refuses_what_its_agents_make_after_the_end() {
    let (state, addr, tokens, _stop) =
        serve(&temp_dir("after-end"), ServerOptions::default()).await;
    let mut leader = FakeAgent::connect(addr, &tokens[0], "smr11", "leader").await;
    let mut follower = FakeAgent::connect(addr, &tokens[1], "smr8", "follower").await;
    wait_online(&state, &["smr11", "smr8"]).await;
    let id = started_run(&state, &["smr11", "smr8"]).await;
    for agent in [&mut leader, &mut follower] {
        assert!(matches!(
            next_order(agent).await,
            ServerMsg::StartRun { .. }
        ));
    }
    let records = |stream, seqs: std::ops::Range<u64>| AgentMsg::Records {
        run: id.clone(),
        stream,
        records: seqs
            .map(if stream == StreamKind::Step {
                step
            } else {
                common::odo
            })
            .collect(),
    };
    follower.send(records(StreamKind::Step, 0..10)).await;
    assert!(matches!(
        next_ack_or_resend(&mut follower).await,
        ServerMsg::Ack { upto: 9, .. }
    ));

    let (st, v) = json_call(&state, "POST", &format!("/api/runs/{id}/estop"), None).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(run_state(&state, &id).await, "aborted");
    // Past the grace, the agent streams on as if the run went on, not having said where its
    // records end: refused and counted, none stored.
    tokio::time::sleep(Duration::from_secs_f64(
        convoy_server::rules::intake::END_GRACE_S + 2.0,
    ))
    .await;
    let before = refused(&state, "smr8").await;
    follower.send(records(StreamKind::Odometry, 0..10)).await;
    follower.send(records(StreamKind::Step, 10..15)).await;
    assert_eq!(
        until_refused(&state, "smr8", before + 15, 10).await,
        before + 15
    );
    assert_eq!(
        stored(&state, &id, StreamKind::Odometry).await,
        0,
        "odometry made after the end stored"
    );
    assert_eq!(
        stored(&state, &id, StreamKind::Step).await,
        10,
        "steps made after the end stored"
    );

    // Once it says its odometry ends at 9 (what it made before the end), the server asks for
    // it again and takes it; steps after the end it said stay refused.
    follower
        .send(AgentMsg::RecordEnds {
            run: id.clone(),
            ends: vec![
                convoy_proto::wire::StreamEnd {
                    stream: StreamKind::Odometry,
                    last_seq: Some(9),
                },
                convoy_proto::wire::StreamEnd {
                    stream: StreamKind::Step,
                    last_seq: Some(9),
                },
            ],
        })
        .await;
    assert_eq!(
        next_ack_or_resend(&mut follower).await,
        ServerMsg::Resend {
            run: id.clone(),
            stream: StreamKind::Odometry,
            from: 0
        }
    );
    follower.send(records(StreamKind::Odometry, 0..10)).await;
    assert!(matches!(
        next_ack_or_resend(&mut follower).await,
        ServerMsg::Ack { upto: 9, .. }
    ));
    follower.send(records(StreamKind::Step, 10..15)).await;
    assert_eq!(
        until_refused(&state, "smr8", before + 20, 10).await,
        before + 20
    );
    assert_eq!(stored(&state, &id, StreamKind::Odometry).await, 10);
    assert_eq!(stored(&state, &id, StreamKind::Step).await, 10);
    let metrics = state.metrics().render(state.hub(), false);
    assert!(
        metrics.contains("convoy_records_after_end_total 20"),
        "{metrics}"
    );
}

/// The run's events, as the download gives them.
async fn events(state: &Shared, id: &str) -> String {
    let (_, body) = call(
        state,
        "GET",
        &format!("/api/runs/{id}/events.jsonl"),
        Some(TOKEN),
        None,
    )
    .await;
    String::from_utf8_lossy(&body).into_owned()
}

async fn until_state(state: &Shared, id: &str, want: &str, secs: u64) -> String {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(secs);
    loop {
        let got = run_state(state, id).await;
        if got == want || tokio::time::Instant::now() > deadline {
            return got;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn after_a_restart_every_running_run_resumes_or_ends_aborted() {
    let dir = temp_dir("restart");
    let options = ServerOptions {
        offline_abort: Duration::from_secs(3),
        ..ServerOptions::default()
    };
    let (state, addr, tokens, stop) = serve(&dir, options.clone()).await;
    // Three runs: one whose leader drives on, one whose leader lost its route, one whose
    // leader never comes back.
    let mut smr11 = FakeAgent::connect(addr, &tokens[0], "smr11", "leader").await;
    let mut smr8 = FakeAgent::connect(addr, &tokens[1], "smr8", "follower").await;
    let smr15 = FakeAgent::connect(addr, &tokens[2], "smr15", "leader").await;
    wait_online(&state, &["smr11", "smr8", "smr15"]).await;
    // The first is started; the other two share its robots, which a start refuses now, so
    // they are marked running in the store as an older convoy (which let runs share robots)
    // may have left them.
    let mut runs = vec![started_run(&state, &["smr11", "smr8"]).await];
    assert!(matches!(
        next_order(&mut smr8).await,
        ServerMsg::StartRun { .. }
    ));
    assert!(matches!(
        next_order(&mut smr11).await,
        ServerMsg::StartRun { .. }
    ));
    for leader in ["smr11", "smr15"] {
        let (st, created) = json_call(
            &state,
            "POST",
            "/api/runs",
            Some(json!({"order": [leader, "smr8"], "route": "thesis"})),
        )
        .await;
        assert_eq!(st, StatusCode::CREATED, "{created}");
        let id = created["id"].as_str().unwrap_or_default().to_string();
        let marked = state
            .store()
            .set_run_state(id.clone(), RunState::Running, unix_now_s())
            .await;
        assert!(marked.is_ok(), "{marked:?}");
        runs.push(id);
    }

    drop((smr11, smr8, smr15));
    // The server goes away and comes back on the same data.
    let _ = stop.send(());
    drop(state);
    let (state, addr, tokens, _stop) = serve(&dir, options).await;
    for id in &runs {
        assert_eq!(
            run_state(&state, id).await,
            "running",
            "{id} before its robots are back"
        );
    }

    // The first run's leader is still driving it; the second's is not (a leader stops after
    // 2 s without the server). smr15 never comes back.
    let back = tokio::time::Instant::now();
    let mut leader =
        FakeAgent::connect_carrying(addr, &tokens[0], "smr11", "leader", Some(&runs[0])).await;
    let mut follower =
        FakeAgent::connect_carrying(addr, &tokens[1], "smr8", "follower", Some(&runs[0])).await;
    assert_eq!(
        until_state(&state, &runs[1], "aborted", 10).await,
        "aborted"
    );
    // smr11 leads both: it is told to stop the second and to resume the first, in either order.
    let mut to_leader = Vec::new();
    while !to_leader
        .iter()
        .any(|m| matches!(m, ServerMsg::StartRun { .. }))
        && to_leader.len() < 4
    {
        to_leader.push(next_order(&mut leader).await);
    }
    assert!(
        to_leader
            .iter()
            .any(|m| matches!(m, ServerMsg::StartRun { run, resume: true, .. } if *run == runs[0])),
        "{to_leader:?}"
    );
    assert!(
        !to_leader
            .iter()
            .any(|m| matches!(m, ServerMsg::StopRun { run } if *run == runs[0])),
        "{to_leader:?}"
    );
    assert_eq!(run_state(&state, &runs[0]).await, "running");
    let why = events(&state, &runs[1]).await;
    assert!(
        why.contains("reconnected without driving the route"),
        "{why}"
    );
    // The run whose leader is gone for good ends too, once it has been offline long enough.
    assert_eq!(
        until_state(&state, &runs[2], "aborted", 10).await,
        "aborted"
    );
    let why = events(&state, &runs[2]).await;
    assert!(why.contains("smr15 has been offline"), "{why}");
    let took = back.elapsed();
    assert!(took < Duration::from_secs(10), "reconciled in {took:?}");
    // The follower of the surviving run resumed too; the aborted runs told it to stop.
    // smr8 is in all three: each resumes, the two aborted ones are stopped, in any order.
    let resumed = |m: &ServerMsg| matches!(m, ServerMsg::StartRun { run, resume: true, .. } if *run == runs[0]);
    let mut orders = Vec::new();
    while !orders.iter().any(resumed) && orders.len() < 5 {
        orders.push(next_order(&mut follower).await);
    }
    assert!(orders.iter().any(resumed), "{orders:?}");
    assert_eq!(run_state(&state, &runs[0]).await, "running");
    let _ = std::fs::remove_dir_all(&dir);
}
