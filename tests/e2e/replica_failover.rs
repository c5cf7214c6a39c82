//! Faults of the shared store's servers, with real processes: `convoy server`s on one PostgreSQL store (scripts/dev-postgres.sh), a simulated convoy of four (`convoy sim serve`) and its `convoy agent`s given every server's address. A replica killed with SIGKILL mid-run: the agents reconnect to the other, resend what was not acknowledged, and the run finishes there. PostgreSQL stopped mid-run until the leader's route is over: the convoy drives on, the route done is taken and its event held, the server says the store is away, an e-stop still reaches the robots, and once the store is back everything is stored. Either way every record is stored once and none is missing.

use crate::common;

use std::net::SocketAddr;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{Killed, temp_dir};
use convoy_proto::wire::StreamKind;
use convoy_server::store::{Store, StoreUrl};
use convoy_testkit::DevPostgres;
use serde_json::{Value, json};

const TOKEN: &str = "failover-operator-token";

/// The two halls (each four agents, a simulator, servers and a database) take turns: on two
/// cores, two at once starve the convoys' control loops.
static ONE_HALL_AT_A_TIME: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

fn free_addr() -> SocketAddr {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .unwrap_or_else(|e| panic!("{e}"))
}

fn replica(data: &std::path::Path, addr: SocketAddr, url: &str, log: &std::path::Path) -> Killed {
    let err = std::fs::File::create(log).unwrap_or_else(|e| panic!("{e}"));
    let child = Command::new(env!("CARGO_BIN_EXE_convoy"))
        .args([
            "server",
            "--bind",
            &addr.to_string(),
            "--store",
            url,
            "--data",
        ])
        .arg(data)
        .env("CONVOY_TOKEN", TOKEN)
        .stdout(Stdio::null())
        .stderr(err)
        .spawn()
        .unwrap_or_else(|e| panic!("{e}"));
    Killed(child)
}

async fn http(addr: SocketAddr, method: &str, path: &str, body: Option<Value>) -> (u16, Value) {
    convoy_lab::http::request(addr, TOKEN, method, path, body)
        .await
        .unwrap_or((0, Value::Null))
}

/// The robots `addr` has online.
async fn online(addr: SocketAddr) -> Vec<String> {
    let (_, robots) = http(addr, "GET", "/api/robots", None).await;
    robots
        .as_array()
        .into_iter()
        .flatten()
        .filter(|r| r["online"] == true)
        .filter_map(|r| r["id"].as_str().map(String::from))
        .collect()
}

/// The hall: the servers, the simulator and the agents (all killed when dropped).
struct Hall {
    dir: std::path::PathBuf,
    servers: Vec<(SocketAddr, Killed)>,
    order: Vec<String>,
    _sim: Killed,
    _agents: Vec<Killed>,
}

impl Hall {
    /// `replicas` servers on `url`, four simulated robots and their agents, all online on
    /// the first server.
    async fn start(name: &str, url: &str, replicas: usize) -> Self {
        let dir = temp_dir(name);
        let data = dir.join("data");
        std::fs::create_dir_all(&data).unwrap_or_else(|e| panic!("{e}"));
        let mut servers = Vec::new();
        for i in 0..replicas {
            let addr = free_addr();
            let log = dir.join(format!("server-{i}.log"));
            servers.push((addr, replica(&data, addr, url, &log)));
        }
        for (addr, _) in &servers {
            let addr = *addr;
            let up = common::until(Duration::from_secs(60), || async move {
                tokio::net::TcpStream::connect(addr).await.is_ok()
            })
            .await;
            assert!(up, "server {addr} did not listen");
        }
        let (sim, robots) = simulator();
        let list: Vec<String> = servers.iter().map(|(a, _)| format!("ws://{a}")).collect();
        let agents = robots
            .iter()
            .enumerate()
            .map(|(i, r)| agent(&dir, url, r, i == 0, &list.join(",")))
            .collect();
        let order: Vec<String> = robots
            .iter()
            .map(|r| r["robot"].as_str().unwrap_or_default().to_string())
            .collect();
        let hall = Self {
            dir,
            servers,
            order,
            _sim: sim,
            _agents: agents,
        };
        assert!(hall.all_online_on(0).await, "the agents did not connect");
        hall
    }

    fn addr(&self, i: usize) -> SocketAddr {
        self.servers[i].0
    }

    /// Whether every robot is online on server `i` (within 20 s).
    async fn all_online_on(&self, i: usize) -> bool {
        let (addr, order) = (self.addr(i), self.order.clone());
        common::until(Duration::from_secs(20), || {
            let order = order.clone();
            async move {
                let on = online(addr).await;
                order.iter().all(|r| on.contains(r))
            }
        })
        .await
    }

    /// A run of the convoy on server `i`, started: its id.
    async fn start_run(&self, i: usize) -> String {
        // 4 m: the thesis world that `sim serve` puts around each lane has a wall 5.05 m
        // ahead of the start line, which the leader's guard would stop it before.
        let route = "drive @v0.2 :($drivendist > 4)\nstop\n";
        let body = json!({"order": self.order, "route": route, "preset": "v2"});
        let (st, created) = http(self.addr(i), "POST", "/api/runs", Some(body)).await;
        assert_eq!(st, 201, "{created}");
        let id = created["id"].as_str().unwrap_or_default().to_string();
        let (st, v) = http(self.addr(i), "POST", &format!("/api/runs/{id}/start"), None).await;
        assert_eq!(st, 200, "{v}");
        id
    }

    /// Waits until the first follower's control steps in the store reach `n` (60 s at most).
    async fn steps_stored(&self, store: &Store, id: &str, n: usize) -> bool {
        let follower = self.order[1].clone();
        common::until(Duration::from_secs(60), || {
            let (store, id, robot) = (store.clone(), id.to_string(), follower.clone());
            async move {
                let stored = store.records(id, robot, StreamKind::Step).await;
                stored.map(|r| r.len()).unwrap_or(0) >= n
            }
        })
        .await
    }

    /// Waits until server `i` says the run is `state` (90 s at most).
    async fn run_is(&self, i: usize, id: &str, state: &str) -> bool {
        let addr = self.addr(i);
        common::until(Duration::from_secs(90), || async move {
            http(addr, "GET", &format!("/api/runs/{id}"), None).await.1["state"] == state
        })
        .await
    }
}

/// The last lines of a server's log, for a failure's message.
fn tail(log: &std::path::Path) -> String {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(60)..].join("\n")
}

impl Drop for Hall {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// `convoy sim serve`: four robots, their endpoints (the leader first).
fn simulator() -> (Killed, Vec<Value>) {
    let mut sim = Command::new(env!("CARGO_BIN_EXE_convoy"))
        .args(["sim", "serve", "--json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("{e}"));
    let out = sim.stdout.take().unwrap_or_else(|| panic!("no stdout"));
    let sim = Killed(sim);
    let mut lines = std::io::BufRead::lines(std::io::BufReader::new(out));
    let mut robots: Vec<Value> = Vec::new();
    while robots.len() < 4 {
        let line = lines
            .next()
            .unwrap_or_else(|| panic!("sim serve ended"))
            .unwrap_or_else(|e| panic!("{e}"));
        robots.push(serde_json::from_str(&line).unwrap_or_else(|e| panic!("{e}: {line}")));
    }
    (sim, robots)
}

/// `convoy agent` for the simulated robot `r`, its token added to the replicas' store `url`,
/// given `servers`.
fn agent(dir: &std::path::Path, url: &str, r: &Value, leader: bool, servers: &str) -> Killed {
    let robot = r["robot"].as_str().unwrap_or_default().to_string();
    let data = dir.join("cli").display().to_string();
    let token = common::convoy(&[
        "server", "token", "add", &robot, "--agent", &robot, "--data", &data, "--store", url,
    ]);
    assert!(token.status.success(), "token for {robot}");
    let token_file = dir.join(format!("{robot}.token"));
    std::fs::write(&token_file, &token.stdout).unwrap_or_else(|e| panic!("{e}"));
    let log = std::fs::File::create(dir.join(format!("agent-{robot}.log")))
        .unwrap_or_else(|e| panic!("{e}"));
    let child = Command::new(env!("CARGO_BIN_EXE_convoy"))
        .args([
            "agent",
            "--robot",
            &robot,
            "--role",
            if leader { "leader" } else { "follower" },
        ])
        .args(["--lidar", r["lidar"].as_str().unwrap_or_default()])
        .args(["--mrc", r["mrc"].as_str().unwrap_or_default()])
        .args(["--server", servers, "--token-file"])
        .arg(&token_file)
        .arg("--spool-dir")
        .arg(dir.join("spool").join(&robot))
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .unwrap_or_else(|e| panic!("{e}"));
    Killed(child)
}

/// A follower's control steps in a run of the hall's route (4 m at 0.2 m/s: 20 s or more at
/// 10 Hz, 200 steps), with room for a slow start.
const MIN_STEPS: usize = 150;

/// Every robot's streams of the run (a leader has no control steps): seqs from 0 without a
/// gap, each once, the followers' control steps all there (what an outage held back is resent when the server asks: given 60 s to
/// arrive); the run's state changes once each.
async fn all_stored_once(store: &Store, id: &str, order: &[String], log: &std::path::Path) {
    let deadline = Instant::now() + Duration::from_secs(60);
    let streams = loop {
        let streams = stored_streams(store, id, order).await;
        let whole = streams.iter().all(|(_, stream, seqs)| {
            *seqs == (0..seqs.len() as u64).collect::<Vec<_>>()
                && (*stream != StreamKind::Step || seqs.len() >= MIN_STEPS)
        });
        if whole || Instant::now() > deadline {
            break streams;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    };
    for (robot, stream, seqs) in &streams {
        let expected: Vec<u64> = (0..seqs.len() as u64).collect();
        assert!(!seqs.is_empty(), "{robot} {stream:?}: nothing stored");
        assert!(
            *stream != StreamKind::Step || seqs.len() >= MIN_STEPS,
            "{robot}: {} control steps stored of a run of 20 s or more: {}",
            seqs.len(),
            tail(log)
        );
        assert_eq!(*seqs, expected, "{robot} {stream:?}: a gap or a duplicate");
        eprintln!(
            "{robot} {}: {} records, seq 0..={}",
            stream.as_str(),
            seqs.len(),
            seqs.len() - 1
        );
    }
    let events = store
        .events(Some(id.to_string()))
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let count = |kind: &str| events.iter().filter(|e| e.kind.as_str() == kind).count();
    assert_eq!(
        (count("running"), count("route_done"), count("finished")),
        (1, 1, 1),
        "{events:?}\n{}",
        tail(log)
    );
}

/// The seqs stored of each robot's streams (a leader has no control steps), in order.
async fn stored_streams(
    store: &Store,
    id: &str,
    order: &[String],
) -> Vec<(String, StreamKind, Vec<u64>)> {
    let mut out = Vec::new();
    for (i, robot) in order.iter().enumerate() {
        let streams: &[StreamKind] = if i == 0 {
            &[StreamKind::Odometry]
        } else {
            &[StreamKind::Step, StreamKind::Odometry]
        };
        for &stream in streams {
            let recs = store
                .records(id.to_string(), robot.clone(), stream)
                .await
                .unwrap_or_else(|e| panic!("{e}"));
            out.push((robot.clone(), stream, recs.iter().map(|r| r.seq).collect()));
        }
    }
    out
}

async fn store_of(pg: &DevPostgres) -> Store {
    let url = StoreUrl::parse(&pg.url).unwrap_or_else(|e| panic!("{e}"));
    Store::connect(&url).await.unwrap_or_else(|e| panic!("{e}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replica_killed_mid_run_loses_no_record() {
    let _turn = ONE_HALL_AT_A_TIME.lock().await;
    let Some(pg) = DevPostgres::start("a_replica_killed_mid_run_loses_no_record") else {
        return;
    };
    let mut hall = Hall::start("replica-killed", &pg.url, 2).await;
    let id = hall.start_run(0).await;
    let store = store_of(&pg).await;
    // A couple of seconds of records stored through A, then A is killed.
    assert!(
        hall.steps_stored(&store, &id, 20).await,
        "no steps stored through A"
    );
    let a = &mut hall.servers[0].1;
    let _ = a.0.kill(); // SIGKILL
    let _ = a.0.wait();
    let killed = Instant::now();
    assert!(
        hall.all_online_on(1).await,
        "the agents did not reconnect to B"
    );
    eprintln!(
        "agents on B {:.3} s after A was killed",
        killed.elapsed().as_secs_f64()
    );
    assert!(
        hall.run_is(1, &id, "finished").await,
        "the run did not finish on B"
    );
    all_stored_once(&store, &id, &hall.order, &hall.dir.join("server-1.log")).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_stopped_mid_run_the_convoy_drives_on_and_catches_up() {
    let _turn = ONE_HALL_AT_A_TIME.lock().await;
    let Some(pg) = DevPostgres::start("postgres_stopped_mid_run_the_convoy_drives_on") else {
        return;
    };
    let hall = Hall::start("store-stopped", &pg.url, 1).await;
    let id = hall.start_run(0).await;
    let store = store_of(&pg).await;
    assert!(hall.steps_stored(&store, &id, 20).await, "no steps stored");
    pg.control("down");
    // The server says so (the dashboard's banner reads this); the convoy drives on (the run
    // finishes, and its records have no gap across the outage).
    let addr = hall.addr(0);
    let said = common::until(Duration::from_secs(20), || async move {
        let (_, h) = http(addr, "GET", "/api/health", None).await;
        h["status"] == "degraded"
            && h["reason"]
                .as_str()
                .is_some_and(|r| r.contains("database unreachable"))
    })
    .await;
    assert!(said, "the server did not say the store is away");
    // The store stays away until the leader's route is over: the server takes the route
    // done (it says it once) and holds its event, with nothing to read or write it in.
    let log = hall.dir.join("server-0.log");
    let done = common::wait_for(Duration::from_secs(90), || {
        std::fs::read_to_string(&log).is_ok_and(|l| l.contains("route done"))
    })
    .await;
    assert!(
        done,
        "no route done while the store was away: {}",
        tail(&log)
    );
    pg.control("up");
    assert!(
        hall.run_is(0, &id, "finished").await,
        "the run did not finish: {}",
        tail(&log)
    );
    let back = common::until(Duration::from_secs(20), || async move {
        http(addr, "GET", "/api/health", None).await.1["status"] == "ok"
    })
    .await;
    assert!(back, "the server still says the store is away");
    all_stored_once(&store, &id, &hall.order, &log).await;

    // An e-stop with the store away still reaches every robot.
    pg.control("down");
    let (st, v) = http(addr, "POST", "/api/estop", None).await;
    assert_eq!(st, 200, "{v}");
    let sent = v["estopped"].as_array().map_or(0, Vec::len);
    assert_eq!(sent, hall.order.len(), "{v}");
    pg.control("up");
}
