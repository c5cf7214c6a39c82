//! Every route of the coordinator, over its real router and a real WebSocket for agents:
//! 401s, 422s naming the problem, a run's lifecycle, a parameter push acknowledged by every
//! agent, lossless records with duplicates ignored, downloads, and a restart.

use axum::http::StatusCode;
use convoy_proto::wire::{AgentMsg, Role, ServerMsg, StreamKind};
use convoy_server::{AppState, Shared};
use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;

use crate::common;

use common::{
    FakeAgent, PATIENCE, TOKEN, Ws, call, json_call, odo, step, temp_dir, until, wait_online,
};

/// What the route checks share once agents are connected.
struct Ctx {
    state: Shared,
    dir: std::path::PathBuf,
    live: LiveWs,
    leader: FakeAgent,
    follower: FakeAgent,
    /// The run the checks act on.
    id: String,
    /// smr8's full_log.csv as first downloaded.
    csv: String,
}

type LiveWs = Ws;

async fn setup() -> (
    Shared,
    std::net::SocketAddr,
    Vec<String>,
    std::path::PathBuf,
) {
    let dir = temp_dir("routes");
    // The hall's map: one short wall 25 m ahead of the start line, far from the thesis route.
    let options = convoy_server::ServerOptions {
        world: Some(convoy_server::model::WorldView {
            walls: vec![[25.0, -0.5, 25.0, 0.5]],
            source: "test".into(),
            starts: Default::default(),
        }),
        ..convoy_server::ServerOptions::default()
    };
    let robots = ["smr11", "smr8", "smr15"];
    let (state, addr, tokens) = common::serve_agents_with(&dir, &robots, options).await;
    (state, addr, tokens, dir)
}

/// Health needs no token; everything else answers 401 without one.
async fn tokens_are_required(state: &Shared, tokens: &[String]) {
    // Health needs no token; everything else but the API's document answers 401 without one
    // (or with a wrong one).
    let (st, body) = call(state, "GET", "/api/health", None, None).await;
    assert_eq!(st, StatusCode::OK);
    assert_eq!(
        serde_json::from_slice::<Value>(&body).unwrap_or_default(),
        json!({"status": "ok", "reason": null, "since_s": null, "simulation": false})
    );
    let guarded = [
        ("GET", "/api/presets"),
        ("POST", "/api/sim/reset"),
        ("GET", "/api/robots"),
        ("GET", "/api/runs"),
        ("POST", "/api/runs"),
        ("GET", "/api/runs/x"),
        ("POST", "/api/runs/x/start"),
        ("POST", "/api/runs/x/stop"),
        ("POST", "/api/estop"),
        ("PUT", "/api/runs/x/params"),
        ("GET", "/api/runs/x/params"),
        ("GET", "/api/runs/x/logs.zip"),
        ("GET", "/api/runs/x/analysis"),
        ("POST", "/api/routes/draw"),
        ("GET", "/api/runs/x/events.jsonl"),
        ("GET", "/api/runs/x/robots/smr8/full_log.csv"),
        ("GET", "/api/robot"),
        ("GET", "/api/live/ws"),
        ("GET", "/api/agents/ws"),
    ];
    for (m, uri) in guarded {
        for token in [None, Some("wrong")] {
            let (st, _) = call(state, m, uri, token, None).await;
            assert_eq!(st, StatusCode::UNAUTHORIZED, "{m} {uri} with {token:?}");
        }
    }
    // An agent token is not an operator token.
    let (st, _) = call(state, "GET", "/api/runs", Some(&tokens[0]), None).await;
    assert_eq!(st, StatusCode::UNAUTHORIZED);
}

/// The live feed, two agents online and one known but offline.
async fn agents_connect(
    state: &Shared,
    addr: std::net::SocketAddr,
    tokens: &[String],
) -> (LiveWs, FakeAgent, FakeAgent) {
    // The live feed (browsers sign in by cookie; here the bearer header).
    let (live, _) = tokio_tungstenite::connect_async(common::bearer_request(
        &format!("ws://{addr}/api/live/ws"),
        TOKEN,
    ))
    .await
    .unwrap_or_else(|e| panic!("{e}"));
    let leader = FakeAgent::connect(addr, &tokens[0], "smr11", "leader").await;
    let follower = FakeAgent::connect(addr, &tokens[1], "smr8", "follower").await;
    // smr15 is known but goes offline.
    let gone = FakeAgent::connect(addr, &tokens[2], "smr15", "follower").await;
    wait_online(state, &["smr11", "smr8", "smr15"]).await;
    drop(gone);
    // Registered (its hello stored) and gone again.
    let known_offline = common::until(common::PATIENCE, || async {
        let (_, robots) = json_call(state, "GET", "/api/robots", None).await;
        robots
            .as_array()
            .is_some_and(|a| a.iter().any(|r| r["id"] == "smr15" && r["online"] == false))
    })
    .await;
    assert!(known_offline, "smr15 registered and went offline");

    let (st, robots) = json_call(state, "GET", "/api/robots", None).await;
    assert_eq!(st, StatusCode::OK);
    let online: Vec<(String, bool)> = robots
        .as_array()
        .cloned()
        .unwrap_or_default()
        .iter()
        .map(|r| {
            (
                r["id"].as_str().unwrap_or("").to_string(),
                r["online"] == true,
            )
        })
        .collect();
    assert!(
        online.contains(&("smr8".into(), true)) && online.contains(&("smr11".into(), true)),
        "{robots}"
    );
    assert!(online.contains(&("smr15".into(), false)), "{robots}");
    (live, leader, follower)
}

async fn bad_runs_are_refused(state: &Shared) {
    // The hall's map of `setup`: one short wall 25 m ahead of the start line.
    // 422s (and 409s) naming the problem.
    let bad = [
        (
            json!({"order": ["smr11", "smr8"], "route": "fwd 1 @v0.3\ndrive @v0.3 :($drivendist > 30)\nstop\n"}),
            "the route does not fit the hall: at statement 2 (line 2, `drive @v0.3 :($drivendist > 30)`) the robot would pass 0.03 m from wall 0 (25.00, -0.50)-(25.00, 0.50), at (24.72, 0.00); the footprint needs 0.05 m",
            Some("route"),
        ),
        (json!({"order": []}), "order is empty", Some("order")),
        (
            json!({"order": ["smr11", "smr99"]}),
            "unknown robot smr99",
            Some("order"),
        ),
        (
            json!({"order": ["smr11", "smr15"]}),
            "robot smr15 is offline",
            Some("order"),
        ),
        (
            json!({"order": ["smr11", "smr8"], "route": "drive @vfast"}),
            "route does not parse",
            Some("route"),
        ),
        (
            json!({"order": ["smr11", "smr8"], "preset": "nope"}),
            "unknown preset",
            Some("preset"),
        ),
        (
            json!({"order": ["smr11", "smr8"], "params": {"range_max_m": 0.01}}),
            "range_max_m",
            Some("range_max_m"),
        ),
        (
            json!({"order": ["smr11", "smr8"], "params": {"controller": {"scale": 1.0}}}),
            "unstable",
            Some("controller"),
        ),
        (json!({"order": "smr11"}), "invalid run", None),
    ];
    for (body, needle, field) in bad {
        let (st, v) = json_call(state, "POST", "/api/runs", Some(body.clone())).await;
        // A robot unknown or offline is the hall's state (409), the rest the request's (422).
        let want = if needle.starts_with("unknown robot") || needle.ends_with("offline") {
            StatusCode::CONFLICT
        } else {
            StatusCode::UNPROCESSABLE_ENTITY
        };
        assert_eq!(st, want, "{body}: {v}");
        assert!(
            v["error"].as_str().is_some_and(|e| e.contains(needle)),
            "{body}: {v}"
        );
        if let Some(f) = field {
            assert_eq!(v["field"], f, "{body}: {v}");
        }
    }
    let (st, _) = call(
        state,
        "POST",
        "/api/runs",
        Some(TOKEN),
        Some(json!("{not json")),
    )
    .await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY);
}

/// Waypoints to a route: the SMR-CL and its plan; refused naming the segment that passes the
/// hall's wall (25 m ahead) too close, and naming a bad waypoint; a field out of its range is
/// a 422; the drawn program is a route `POST /api/runs` takes.
async fn routes_are_drawn(state: &Shared) {
    let points =
        |p: &[[f64; 2]]| -> Value { p.iter().map(|[x, y]| json!({"x_m": x, "y_m": y})).collect() };
    let draw =
        |body: Value| async move { json_call(state, "POST", "/api/routes/draw", Some(body)).await };
    let (st, v) = draw(json!({"waypoints": points(&[[3.0, 0.0], [3.0, 3.0], [0.0, 3.0]])})).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let program = v["program"].as_str().unwrap_or_default().to_string();
    assert!(program.contains("turnr 0.5 90.000"), "{}", v["refused"]);
    let length = v["plan"]["length_m"].as_f64().unwrap_or_default();
    // Straights 2.5 + 2 + 2.5 m and two quarter arcs of 0.5 m.
    assert!((8.5..8.65).contains(&length), "{length} m: {program}");
    assert_eq!(
        (v["walls_checked"].clone(), v["refused"].clone()),
        (json!(true), Value::Null)
    );
    let through = points(&[[2.0, 0.0], [2.0, 1.5], [24.9, 1.5], [24.9, -2.0]]);
    let (st, v) = draw(json!({"waypoints": through})).await;
    assert_eq!(st, StatusCode::OK);
    let e = v["refused"].as_str().unwrap_or_default();
    assert!(
        e.contains("segment 4 (waypoint 3 to waypoint 4)") && e.contains("wall 0"),
        "{}",
        v["program"]
    );
    assert_eq!(v["program"], Value::Null);
    for (body, needle) in [
        (
            json!({"waypoints": points(&[[2.0, 0.0], [2.0, 0.0]])}),
            "waypoint 2",
        ),
        (
            json!({"waypoints": points(&[[0.0, 0.3]])}),
            "turning circle",
        ),
    ] {
        let (st, v) = draw(body.clone()).await;
        assert_eq!(st, StatusCode::OK, "{body}: {v}");
        assert!(
            v["refused"].as_str().is_some_and(|e| e.contains(needle)),
            "{body}: {v}"
        );
    }
    for body in [
        json!({"waypoints": []}),
        json!({"waypoints": points(&[[1.0, 0.0]]), "speed_mps": 3}),
        json!({"waypoints": [[1.0, 0.0]]}),
    ] {
        let (st, v) = draw(body.clone()).await;
        assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{body}: {v}");
    }
    let (st, v) = json_call(
        state,
        "POST",
        "/api/runs",
        Some(json!({"order": ["smr11", "smr8"], "route": program})),
    )
    .await;
    assert_eq!(st, StatusCode::CREATED, "{v}");
}

/// A drawn route saved under a name: listed with its plan's length, downloaded as the same
/// .smr, its name refused a second time; a program that does not parse or passes a wall is
/// not saved and says why; removed, it is gone.
async fn routes_are_saved(state: &Shared) {
    let wp = json!([{"x_m": 3.0, "y_m": 0.0}, {"x_m": 3.0, "y_m": 3.0}, {"x_m": 0.0, "y_m": 3.0}]);
    let (_, drawn) = json_call(
        state,
        "POST",
        "/api/routes/draw",
        Some(json!({"waypoints": wp})),
    )
    .await;
    let program = drawn["program"].as_str().unwrap_or_default().to_string();
    let save =
        |name: &str, program: &str| json!({"name": name, "program": program, "leader": "smr11"});
    let (st, v) = json_call(
        state,
        "POST",
        "/api/routes",
        Some(save("lab-loop", &program)),
    )
    .await;
    assert_eq!(st, StatusCode::CREATED, "{v}");
    assert_eq!(v["route"]["saved_by"], "server-token", "{v}");
    assert_eq!(v["route"]["length_m"], drawn["plan"]["length_m"], "{v}");
    let (st, v) = json_call(
        state,
        "POST",
        "/api/routes",
        Some(save("lab-loop", "stop\n")),
    )
    .await;
    assert_eq!(st, StatusCode::CONFLICT, "{v}");
    let (st, v) = json_call(state, "POST", "/api/routes", Some(save("bad", "fly 3\n"))).await;
    assert!(
        st == StatusCode::OK
            && v["refused"]
                .as_str()
                .is_some_and(|r| r.contains("does not parse")),
        "{v}"
    );
    let (st, v) = json_call(
        state,
        "POST",
        "/api/routes",
        Some(save("far", "drive @v0.3 :($drivendist > 30)\n")),
    )
    .await;
    assert!(
        st == StatusCode::OK && v["refused"].as_str().is_some_and(|r| r.contains("wall")),
        "{v}"
    );
    for name in ["", "draw", "a/b"] {
        let (st, v) = json_call(state, "POST", "/api/routes", Some(save(name, "stop\n"))).await;
        assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{name:?}: {v}");
    }
    let (_, list) = json_call(state, "GET", "/api/routes", None).await;
    let names: Vec<&str> = list
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|r| r["name"].as_str())
        .collect();
    assert_eq!(names, ["lab-loop"], "{list}");
    let smr_of = || {
        call(
            state,
            "GET",
            "/api/routes/lab-loop/route.smr",
            Some(TOKEN),
            None,
        )
    };
    let (st, smr) = smr_of().await;
    assert_eq!(st, StatusCode::OK);
    assert_eq!(String::from_utf8_lossy(&smr), program);
    let (st, _) = call(state, "DELETE", "/api/routes/lab-loop", Some(TOKEN), None).await;
    assert_eq!(st, StatusCode::NO_CONTENT);
    assert_eq!(smr_of().await.0, StatusCode::NOT_FOUND);
}

async fn run_is_created(c: &mut Ctx) {
    let Ctx {
        state, live, id, ..
    } = c;
    let (st, created) = json_call(state, "POST", "/api/runs", Some(json!({"order": ["smr11", "smr8"], "route": "thesis", "preset": "thesis", "params": {"lookahead_m": 0.9}}))).await;
    assert_eq!(st, StatusCode::CREATED, "{created}");
    *id = created["id"].as_str().unwrap_or_default().to_string();
    let mut seen = Vec::new();
    while !seen
        .iter()
        .any(|v: &Value| v["type"] == "run" && v["run"]["id"] == id.as_str())
    {
        let msg = tokio::time::timeout(common::PATIENCE, live.next())
            .await
            .unwrap_or_else(|_| panic!("live feed silent: {seen:?}"));
        if let Some(Ok(Message::Text(t))) = msg {
            seen.push(serde_json::from_str(&t).unwrap_or(Value::Null));
        }
    }
    assert!(
        seen.iter()
            .any(|v| v["type"] == "robot" && v["online"] == true),
        "robot states on the live feed: {seen:?}"
    );
    assert!(
        seen.iter().any(|v| v["type"] == "telemetry"),
        "telemetry on the live feed: {seen:?}"
    );
    let (st, run) = json_call(state, "GET", &format!("/api/runs/{id}"), None).await;
    assert_eq!(
        (st, run["state"].clone(), run["order"].clone()),
        (StatusCode::OK, json!("created"), json!(["smr11", "smr8"]))
    );
    assert!(run["created_at"].as_f64().is_some());
    let (_, runs) = json_call(state, "GET", "/api/runs", None).await;
    assert_eq!(runs[0]["id"], id.as_str());
    let (st, _) = json_call(state, "GET", "/api/runs/nope", None).await;
    assert_eq!(st, StatusCode::NOT_FOUND);
}

async fn start_reaches_agents(c: &mut Ctx) {
    let Ctx {
        state,
        leader,
        follower,
        id,
        ..
    } = c;
    // Start: both agents get their start, the leader with the route.
    let (st, _) = json_call(state, "POST", &format!("/api/runs/{id}/start"), None).await;
    assert_eq!(st, StatusCode::OK);
    let ServerMsg::StartRun {
        role,
        route,
        params,
        version,
        ..
    } = follower.next().await
    else {
        panic!("no start for the follower")
    };
    assert_eq!(
        (role.as_str(), route, version, params.lookahead_m),
        ("follower", None, 1, 0.9)
    );
    let ServerMsg::StartRun { role, route, .. } = leader.next().await else {
        panic!("no start for the leader")
    };
    assert_eq!(role, Role::Leader);
    assert!(route.is_some_and(|r| r.contains("turnr 0.5 90")));
    let (st, _) = json_call(state, "POST", &format!("/api/runs/{id}/start"), None).await;
    assert_eq!(st, StatusCode::CONFLICT);
}

/// Invalid and unstable parameter sets are refused, naming the field.
async fn live_parameters(c: &mut Ctx) {
    let Ctx { state, id, .. } = c;
    let (st, v) = json_call(
        state,
        "PUT",
        &format!("/api/runs/{id}/params"),
        Some(json!({"delay_frames": -2})),
    )
    .await;
    assert_eq!(
        (st, v["field"].clone()),
        (StatusCode::UNPROCESSABLE_ENTITY, json!("delay_frames")),
        "{v}"
    );
    let (st, v) = json_call(
        state,
        "PUT",
        &format!("/api/runs/{id}/params"),
        Some(json!({"controller": {"a": [1.0, -5.0, 6.0]}})),
    )
    .await;
    assert_eq!(
        (st, v["field"].clone()),
        (StatusCode::UNPROCESSABLE_ENTITY, json!("controller.a")),
        "{v}"
    );
    let (st, v) = json_call(
        state,
        "PUT",
        &format!("/api/runs/{id}/params?robot=smr99"),
        Some(json!({"lookahead_m": 1.0})),
    )
    .await;
    assert_eq!(
        (st, v["field"].clone()),
        (StatusCode::UNPROCESSABLE_ENTITY, json!("robot")),
        "{v}"
    );
}

/// A valid parameter push reaches every agent; one for one robot reaches only it.
async fn live_parameters_are_pushed(c: &mut Ctx) {
    let Ctx {
        state,
        leader,
        follower,
        id,
        ..
    } = c;
    let (st, v) = json_call(
        state,
        "PUT",
        &format!("/api/runs/{id}/params"),
        Some(json!({"desired_distance_m": 0.3})),
    )
    .await;
    assert_eq!(
        (st, v["version"].clone()),
        (StatusCode::OK, json!(2)),
        "{v}"
    );
    for agent in [leader, follower] {
        let ServerMsg::Params {
            version,
            params,
            run,
        } = agent.next().await
        else {
            panic!("no params")
        };
        assert_eq!(
            (version, params.desired_distance_m, params.lookahead_m),
            (2, 0.3, 0.9)
        );
        agent.send(AgentMsg::ParamsAck { run, version }).await;
    }
    let (st, v) = json_call(
        state,
        "PUT",
        &format!("/api/runs/{id}/params?robot=smr8"),
        Some(json!({"lookahead_m": 1.1})),
    )
    .await;
    assert_eq!((st, v["version"].clone()), (StatusCode::OK, json!(3)));
    let ServerMsg::Params {
        version,
        params,
        run,
    } = follower.next().await
    else {
        panic!("no params")
    };
    assert_eq!(
        (version, params.desired_distance_m, params.lookahead_m),
        (3, 0.3, 1.1)
    );
    follower.send(AgentMsg::ParamsAck { run, version }).await;
    let params_uri = format!("/api/runs/{id}/params");
    let acked = common::until(common::PATIENCE, || async {
        let p = json_call(state, "GET", &params_uri, None).await.1;
        p["history"][2]["acked"] == json!({"smr8": true})
    })
    .await;
    assert!(acked, "version 3 not acknowledged");
    let p = json_call(state, "GET", &params_uri, None).await.1;
    assert_eq!(p["current"]["desired_distance_m"], 0.3);
    let history = p["history"].as_array().cloned().unwrap_or_default();
    assert_eq!(history.len(), 3);
    assert_eq!(
        history[1]["acked"],
        json!({"smr11": true, "smr8": true}),
        "{p}"
    );
    assert_eq!(history[2]["acked"], json!({"smr8": true}), "{p}");
}

async fn records_are_acknowledged(c: &mut Ctx) {
    let Ctx {
        leader,
        follower,
        id,
        ..
    } = c;
    // Records: stored once each, acknowledged up to the last contiguous seq.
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
    follower
        .send(AgentMsg::Records {
            run: id.clone(),
            stream: StreamKind::Step,
            records: (5..15).map(step).collect(),
        })
        .await;
    assert_eq!(
        follower.next().await,
        ServerMsg::Ack {
            run: id.clone(),
            stream: StreamKind::Step,
            upto: 14
        }
    );
    follower
        .send(AgentMsg::Records {
            run: id.clone(),
            stream: StreamKind::Step,
            records: vec![step(20)],
        })
        .await;
    assert_eq!(
        follower.next().await,
        ServerMsg::Ack {
            run: id.clone(),
            stream: StreamKind::Step,
            upto: 14
        },
        "a gap holds the ack back"
    );
    // The hole is asked for again, without a reconnect, and filled.
    assert_eq!(
        follower.next().await,
        ServerMsg::Resend {
            run: id.clone(),
            stream: StreamKind::Step,
            from: 15
        }
    );
    follower
        .send(AgentMsg::Records {
            run: id.clone(),
            stream: StreamKind::Step,
            records: (15..20).map(step).collect(),
        })
        .await;
    assert_eq!(
        follower.next().await,
        ServerMsg::Ack {
            run: id.clone(),
            stream: StreamKind::Step,
            upto: 20
        }
    );
    for (agent, robot) in [(follower, "smr8"), (leader, "smr11")] {
        let _ = robot;
        agent
            .send(AgentMsg::Records {
                run: id.clone(),
                stream: StreamKind::Odometry,
                records: (0..50).map(odo).collect(),
            })
            .await;
        assert_eq!(
            agent.next().await,
            ServerMsg::Ack {
                run: id.clone(),
                stream: StreamKind::Odometry,
                upto: 49
            }
        );
    }
}

async fn downloads(c: &mut Ctx) {
    let Ctx {
        state,
        follower,
        id,
        csv,
        ..
    } = c;
    // Garbage from an agent changes nothing and does not close the link; each message is
    // counted as refused on the robot's row (an agent writing what cannot be read is seen).
    let refused_before = state.hub().refused("smr8");
    follower
        .ws
        .send(Message::Text("{\"type\": \"records\", \"run\": 5}".into()))
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    follower
        .ws
        .send(Message::Text("not json".into()))
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let counted = until(PATIENCE, || async {
        state.hub().refused("smr8") >= refused_before + 2
    })
    .await;
    assert!(
        counted,
        "refused {} before, {} after",
        refused_before,
        state.hub().refused("smr8")
    );

    let (st, csv_bytes) = call(
        state,
        "GET",
        &format!("/api/runs/{id}/robots/smr8/full_log.csv"),
        Some(TOKEN),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::OK);
    *csv = String::from_utf8_lossy(&csv_bytes).to_string();
    let lines: Vec<&str> = csv.lines().collect();
    assert!(lines[0].starts_with("Time,Angle,Distance,Robot_X,Robot_Y,Robot_Heading_deg,Centroid_X,Centroid_Y,ClusterSize,Velocity_cmd"));
    assert!(lines[0].ends_with(",seq,param_version"));
    // Seqs 0..=20: the hole 15..20 was filled after the server asked for it.
    assert_eq!(lines.len(), 1 + 21);
    let seqs: Vec<&str> = lines[1..]
        .iter()
        .map(|l| l.rsplit(',').nth(1).unwrap_or(""))
        .collect();
    assert_eq!(
        seqs[..],
        (0..21)
            .map(|i| i.to_string())
            .collect::<Vec<_>>()
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>()[..]
    );
    let (st, control) = call(
        state,
        "GET",
        &format!("/api/runs/{id}/robots/smr8/control_log.csv"),
        Some(TOKEN),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::OK);
    assert!(
        String::from_utf8_lossy(&control)
            .starts_with("Time,v_l,v_r,u0,u1,u2,e0,e1,e2,seq,param_version\n")
    );
    let (st, odolog) = call(
        state,
        "GET",
        &format!("/api/runs/{id}/robots/smr8/odometry.log"),
        Some(TOKEN),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::OK);
    assert_eq!(String::from_utf8_lossy(&odolog).lines().count(), 50);
    let (st, _) = call(
        state,
        "GET",
        &format!("/api/runs/{id}/robots/smr8/other.txt"),
        Some(TOKEN),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::NOT_FOUND);
    let (st, _) = call(
        state,
        "GET",
        &format!("/api/runs/{id}/robots/smr99/full_log.csv"),
        Some(TOKEN),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::NOT_FOUND);
}

async fn zip_events_presets(c: &mut Ctx) {
    let Ctx { state, id, .. } = c;
    let (st, zip) = call(
        state,
        "GET",
        &format!("/api/runs/{id}/logs.zip"),
        Some(TOKEN),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::OK);
    let mut archive =
        zip::ZipArchive::new(std::io::Cursor::new(zip)).unwrap_or_else(|e| panic!("{e}"));
    let names: Vec<String> = (0..archive.len())
        .filter_map(|i| {
            archive
                .by_index(i)
                .ok()
                .and_then(|f| f.name().ok().map(|n| n.to_string()))
        })
        .collect();
    for n in [
        "run.json",
        "events.jsonl",
        "smr8/full_log.csv",
        "smr8/control_log.csv",
        "smr8/odometry.log",
        "smr11/full_log.csv",
        "smr11/odometry.log",
    ] {
        assert!(names.iter().any(|x| x == n), "{n} missing from {names:?}");
    }
    let mut run_json = String::new();
    std::io::Read::read_to_string(
        &mut archive
            .by_name("run.json")
            .unwrap_or_else(|e| panic!("{e}")),
        &mut run_json,
    )
    .unwrap_or_default();
    let run_json: Value = serde_json::from_str(&run_json).unwrap_or_default();
    assert_eq!(run_json["order"], json!(["smr11", "smr8"]));
    assert_eq!(run_json["params_history"].as_array().map(Vec::len), Some(3));
    assert!(
        run_json["clock_offsets_s"]["smr8"]
            .as_f64()
            .is_some_and(|o| (o - 100.0).abs() < 1.0),
        "{run_json}"
    );

    let (st, ev) = call(
        state,
        "GET",
        &format!("/api/runs/{id}/events.jsonl"),
        Some(TOKEN),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::OK);
    assert!(
        String::from_utf8_lossy(&ev)
            .lines()
            .any(|l| l.contains("\"running\""))
    );
    let (st, analysis) = json_call(state, "GET", &format!("/api/runs/{id}/analysis"), None).await;
    assert_eq!(st, StatusCode::OK, "{analysis}");
    assert_eq!(analysis["report"]["followers"][0]["robot"], "smr8");
    let (st, doc) = json_call(state, "GET", "/api/openapi.json", None).await;
    assert_eq!(st, StatusCode::OK);
    assert!(doc["paths"]["/api/runs/{id}/params"]["put"].is_object());
    // Every preset by name; no simulation to reset on a server of real robots.
    let (st, presets) = json_call(state, "GET", "/api/presets", None).await;
    assert_eq!(st, StatusCode::OK);
    assert!(presets["v2"]["v2"]["time_headway_s"].is_number() && presets["thesis"]["v2"].is_null());
    let (st, v) = json_call(state, "POST", "/api/sim/reset", None).await;
    assert_eq!(st, StatusCode::NOT_FOUND, "{v}");
}

async fn estop_and_stop(c: &mut Ctx) {
    let Ctx {
        state,
        leader,
        follower,
        id,
        ..
    } = c;
    // E-stop reaches every agent, ahead of anything queued, and aborts the run.
    let (st, v) = json_call(state, "POST", "/api/estop", None).await;
    assert_eq!(st, StatusCode::OK);
    assert_eq!(v["estopped"].as_array().map(Vec::len), Some(2), "{v}");
    assert_eq!(follower.next().await, ServerMsg::EStop);
    assert_eq!(leader.next().await, ServerMsg::EStop);
    let (_, run) = json_call(state, "GET", &format!("/api/runs/{id}"), None).await;
    assert_eq!(run["state"], "aborted");
    let (st, _) = json_call(
        state,
        "PUT",
        &format!("/api/runs/{id}/params"),
        Some(json!({"lookahead_m": 1.0})),
    )
    .await;
    assert_eq!(st, StatusCode::CONFLICT);

    // Stop on a second run.
    let (_, created) = json_call(
        state,
        "POST",
        "/api/runs",
        Some(json!({"order": ["smr11", "smr8"]})),
    )
    .await;
    let id2 = created["id"].as_str().unwrap_or_default().to_string();
    json_call(state, "POST", &format!("/api/runs/{id2}/start"), None).await;
    let (st, v) = json_call(state, "POST", &format!("/api/runs/{id2}/stop"), None).await;
    assert_eq!((st, v["state"].clone()), (StatusCode::OK, json!("aborted")));
}

async fn restart_keeps_everything(c: Ctx) {
    let Ctx {
        state,
        id,
        csv,
        dir,
        ..
    } = c;
    // A restart loses nothing acknowledged.
    drop(state);
    let (again, _) = AppState::open(&dir, Some(TOKEN.into())).unwrap_or_else(|e| panic!("{e}"));
    let (_, run) = json_call(&again, "GET", &format!("/api/runs/{id}"), None).await;
    assert_eq!(run["state"], "aborted");
    let (_, csv2) = call(
        &again,
        "GET",
        &format!("/api/runs/{id}/robots/smr8/full_log.csv"),
        Some(TOKEN),
        None,
    )
    .await;
    assert_eq!(String::from_utf8_lossy(&csv2), csv);
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_route() {
    let (state, addr, tokens, dir) = setup().await;
    tokens_are_required(&state, &tokens).await;
    let (live, leader, follower) = agents_connect(&state, addr, &tokens).await;
    bad_runs_are_refused(&state).await;
    routes_are_drawn(&state).await;
    routes_are_saved(&state).await;
    let mut c = Ctx {
        state,
        dir,
        live,
        leader,
        follower,
        id: String::new(),
        csv: String::new(),
    };
    run_is_created(&mut c).await;
    start_reaches_agents(&mut c).await;
    live_parameters(&mut c).await;
    live_parameters_are_pushed(&mut c).await;
    records_are_acknowledged(&mut c).await;
    downloads(&mut c).await;
    zip_events_presets(&mut c).await;
    estop_and_stop(&mut c).await;
    restart_keeps_everything(c).await;
}

#[test]
fn operator_token_is_generated_once_and_kept() {
    let dir = temp_dir("token");
    let (a, fresh) = AppState::open(&dir, None).unwrap_or_else(|e| panic!("{e}"));
    let t = fresh.unwrap_or_else(|| panic!("a first start generates a token"));
    assert_eq!(a.tokens().operator(), t);
    drop(a);
    let (b, fresh) = AppState::open(&dir, None).unwrap_or_else(|e| panic!("{e}"));
    assert!(fresh.is_none());
    assert_eq!(b.tokens().operator(), t);
    let _ = std::fs::remove_dir_all(&dir);
}
