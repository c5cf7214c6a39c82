//! Many convoys at once on one server: a run owns its robots, two runs that share none run
//! together, a start that needs a robot another run holds is refused naming that run, and an
//! e-stop of one run stops only its robots.

use convoy_proto::wire::ServerMsg;
use convoy_server::Shared;
use serde_json::{Value, json};

use crate::common;

use common::{FakeAgent, json_call as call, temp_dir, wait_online};

const ROBOTS: [&str; 4] = ["smr11", "smr8", "smr15", "smr6"];

async fn setup() -> (Shared, std::net::SocketAddr, Vec<String>) {
    common::serve_agents(&temp_dir("convoys"), &ROBOTS).await
}

async fn create(state: &Shared, order: &[&str]) -> String {
    let (st, v) = call(
        state,
        "POST",
        "/api/runs",
        Some(json!({"order": order, "route": "thesis"})),
    )
    .await;
    assert_eq!(st.as_u16(), 201, "{v}");
    v["id"].as_str().unwrap_or_default().to_string()
}

async fn start(state: &Shared, id: &str) -> (u16, Value) {
    let (st, v) = call(state, "POST", &format!("/api/runs/{id}/start"), None).await;
    (st.as_u16(), v)
}

/// The next message for an agent that is a start or an e-stop (acks, params are skipped).
async fn next_order(agent: &mut FakeAgent) -> ServerMsg {
    loop {
        let m = agent.next().await;
        if matches!(m, ServerMsg::StartRun { .. } | ServerMsg::EStop) {
            return m;
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_convoys_run_at_once_and_a_third_needing_their_robot_is_refused() {
    let (state, addr, tokens) = setup().await;
    let mut agents = Vec::new();
    for (i, r) in ROBOTS.iter().enumerate() {
        let role = if i % 2 == 0 { "leader" } else { "follower" };
        agents.push(FakeAgent::connect(addr, &tokens[i], r, role).await);
    }
    wait_online(&state, &ROBOTS).await;

    let a = create(&state, &ROBOTS[0..2]).await;
    let b = create(&state, &ROBOTS[2..4]).await;
    let (st, v) = start(&state, &a).await;
    assert_eq!(st, 200, "{v}");
    let (st, v) = start(&state, &b).await;
    assert_eq!(st, 200, "a run sharing no robot starts alongside: {v}");
    for agent in &mut agents {
        assert!(matches!(
            next_order(agent).await,
            ServerMsg::StartRun { .. }
        ));
    }

    // smr8 is in run a: a run that needs it (first) is refused, naming a.
    let c = create(&state, &["smr8", "smr6"]).await;
    let (st, v) = start(&state, &c).await;
    assert_eq!(st, 409, "{v}");
    assert_eq!(v["run"], a.as_str(), "{v}");
    assert!(
        v["error"].as_str().is_some_and(|e| e.contains("smr")),
        "{v}"
    );
    let (_, runs) = call(&state, "GET", "/api/runs", None).await;
    let running = runs
        .as_array()
        .map(|r| r.iter().filter(|x| x["state"] == "running").count());
    assert_eq!(running, Some(2), "{runs}");

    // E-stop of run b: its robots stop, run a drives on.
    let (st, v) = call(&state, "POST", &format!("/api/runs/{b}/estop"), None).await;
    assert_eq!(st.as_u16(), 200, "{v}");
    let mut stopped: Vec<String> =
        serde_json::from_value(v["estopped"].clone()).unwrap_or_default();
    stopped.sort();
    assert_eq!(stopped, ["smr15", "smr6"]);
    assert!(matches!(next_order(&mut agents[2]).await, ServerMsg::EStop));
    assert!(matches!(next_order(&mut agents[3]).await, ServerMsg::EStop));
    let (_, run_a) = call(&state, "GET", &format!("/api/runs/{a}"), None).await;
    let (_, run_b) = call(&state, "GET", &format!("/api/runs/{b}"), None).await;
    assert_eq!(run_a["state"], "running", "{run_a}");
    assert_eq!(run_b["state"], "aborted", "{run_b}");
    let (_, hall) = call(&state, "GET", "/api/estop", None).await;
    assert!(
        hall["latch"].is_null(),
        "a run's e-stop latches nothing: {hall}"
    );

    // Its robots are free again: c still needs smr8 (run a), a run of b's robots starts.
    let (st, v) = start(&state, &c).await;
    assert_eq!((st, v["run"].clone()), (409, json!(a)), "{v}");
    let d = create(&state, &["smr15", "smr6"]).await;
    let (st, v) = start(&state, &d).await;
    assert_eq!(st, 200, "{v}");
}
