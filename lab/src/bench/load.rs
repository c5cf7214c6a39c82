//! The load agents of `convoy bench server`, run in a process of their own (`convoy bench
//! load`) so the server's CPU and memory are measured apart from the load's. Driven over
//! stdin/stdout, one JSON object a line: `{"ready": N}` once every agent is connected with a
//! run of its own, then answers to `count A B` (telemetry sent with a send time in [A, B)),
//! `estop K` (how many agents got their K-th e-stop and when the last did, of all and of each
//! server's) and `end` (records sent and acknowledged, then it exits).
use std::io::{BufRead, Write};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use convoy_proto::FollowerRecord;
use convoy_proto::clock::unix_now_s;
use convoy_proto::wire::{AgentMsg, RecordBody, Role, SeqRecord, ServerMsg, StreamKind, Telemetry};
use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;

/// What every agent has done, for the driver's questions.
#[derive(Debug, Default)]
struct Tally {
    /// Send time of every telemetry message.
    sent_s: Vec<f64>,
    /// Arrival times of the K-th e-stop (index K-1), one per agent that got it, with the
    /// agent's index.
    estops: Vec<Vec<(f64, usize)>>,
    records_sent: u64,
    /// Per agent, records acknowledged (highest `upto` + 1).
    acked: Vec<u64>,
    ready: usize,
}

type Shared = Arc<Mutex<Tally>>;

fn tally(t: &Shared) -> std::sync::MutexGuard<'_, Tally> {
    t.lock().unwrap_or_else(|e| e.into_inner())
}

/// The load agents: each with its robot name and token, agent i on the (i mod K)-th server.
#[derive(Debug, Clone)]
pub struct Load {
    pub servers: Vec<SocketAddr>,
    pub agents: Vec<(String, String)>,
    /// The operator token that starts each agent's run.
    pub operator: String,
    /// Telemetry (and step records) per agent per second.
    pub rate: f64,
}

/// Runs the load agents, answering the driver on stdin/stdout until `end`.
pub async fn run(cfg: Load) -> anyhow::Result<()> {
    let Load {
        servers,
        agents,
        operator,
        rate,
    } = cfg;
    let t: Shared = Arc::new(Mutex::new(Tally {
        acked: vec![0; agents.len()],
        ..Tally::default()
    }));
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    for (i, (robot, token)) in agents.iter().enumerate() {
        let server = servers[i % servers.len()];
        let a = Agent {
            i,
            server,
            robot: robot.clone(),
            token: token.clone(),
            operator: operator.clone(),
            rate,
            t: t.clone(),
        };
        let stop = stop_rx.clone();
        tokio::spawn(async move {
            if let Err(e) = a.run(stop).await {
                eprintln!("load agent {}: {e:#}", a.robot);
            }
        });
    }
    let deadline = Instant::now() + Duration::from_secs(120);
    while tally(&t).ready < agents.len() {
        if Instant::now() > deadline {
            bail!(
                "only {} of {} load agents connected",
                tally(&t).ready,
                agents.len()
            );
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    say(&json!({"ready": agents.len()}))?;
    let t2 = t.clone();
    let n_servers = servers.len();
    tokio::task::spawn_blocking(move || answer(&t2, &stop_tx, n_servers)).await??;
    Ok(())
}

fn say(v: &Value) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    writeln!(out, "{v}")?;
    out.flush()?;
    Ok(())
}

/// Answers the driver's questions until `end` (or its stdin closes).
fn answer(
    t: &Shared,
    stop: &tokio::sync::watch::Sender<bool>,
    servers: usize,
) -> anyhow::Result<()> {
    for line in std::io::stdin().lock().lines() {
        let line = line?;
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["count", a, b] => {
                let (a, b): (f64, f64) = (a.parse()?, b.parse()?);
                let n = tally(t)
                    .sent_s
                    .iter()
                    .filter(|s| **s >= a && **s < b)
                    .count();
                say(&json!({"sent": n}))?;
            }
            ["estop", k] => {
                let k: usize = k.parse()?;
                let g = tally(t);
                let got = g
                    .estops
                    .get(k.wrapping_sub(1))
                    .map_or(&[][..], Vec::as_slice);
                let last = |on: &dyn Fn(usize) -> bool| {
                    got.iter()
                        .filter(|(_, i)| on(*i))
                        .map(|(at, _)| *at)
                        .fold(None, |m: Option<f64>, x| Some(m.map_or(x, |m| m.max(x))))
                };
                // Agent i is on server i % servers.
                let by_server: Vec<Option<f64>> =
                    (0..servers).map(|n| last(&|i| i % servers == n)).collect();
                say(
                    &json!({"got": got.len(), "last_s": last(&|_| true), "last_s_by_server": by_server}),
                )?;
            }
            ["end"] => {
                // No more records; the ones in flight are acknowledged within moments.
                let _ = stop.send(true);
                let deadline = Instant::now() + Duration::from_secs(30);
                let (sent, acked) = loop {
                    let g = tally(t);
                    let acked: u64 = g.acked.iter().sum();
                    if acked >= g.records_sent || Instant::now() > deadline {
                        break (g.records_sent, acked);
                    }
                    drop(g);
                    std::thread::sleep(Duration::from_millis(20));
                };
                say(&json!({"records_sent": sent, "records_acked": acked}))?;
                return Ok(());
            }
            _ => say(&json!({"error": format!("unknown command {line:?}")}))?,
        }
    }
    Ok(())
}

/// One load agent: telemetry and a step record per tick; answers pings; notes e-stops and
/// acknowledgements.
struct Agent {
    i: usize,
    server: SocketAddr,
    robot: String,
    token: String,
    operator: String,
    rate: f64,
    t: Shared,
}

impl Agent {
    async fn run(&self, stop: tokio::sync::watch::Receiver<bool>) -> anyhow::Result<()> {
        use tokio_tungstenite::tungstenite::client::IntoClientRequest;
        let mut req = format!("ws://{}/api/agents/ws", self.server).into_client_request()?;
        req.headers_mut()
            .insert("authorization", format!("Bearer {}", self.token).parse()?);
        let (ws, _) = tokio_tungstenite::connect_async_with_config(
            req,
            Some(convoy_agent::uplink::ws_config()),
            true,
        )
        .await?;
        let (mut sink, mut stream) = ws.split();
        let send =
            |m: &AgentMsg| Message::Text(serde_json::to_string(m).unwrap_or_default().into());
        sink.send(send(&AgentMsg::Hello {
            robot: self.robot.clone(),
            role: Role::Follower,
            version: "bench".into(),
            lidar: Value::Null,
            run: None,
        }))
        .await?;
        let run = self.own_run().await?;
        tally(&self.t).ready += 1;
        let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / self.rate));
        let mut seq = 0u64;
        let mut estops = 0usize;
        loop {
            tokio::select! {
                _ = tick.tick() => {
                    if *stop.borrow() {
                        // Stopped: acknowledgements still come in.
                        continue;
                    }
                    let now = unix_now_s();
                    let t = Telemetry { time_s: now, speed_mps: 0.2, scan_hz: self.rate, ..Telemetry::default() };
                    sink.feed(send(&AgentMsg::Telemetry { telemetry: t })).await?;
                    let step = FollowerRecord { time_s: now, ..FollowerRecord::default() };
                    let rec = SeqRecord { seq, param_version: 1, body: RecordBody::Step { step } };
                    seq += 1;
                    let records = AgentMsg::Records { run: run.clone(), stream: StreamKind::Step, records: vec![rec] };
                    sink.send(send(&records)).await?;
                    let mut g = tally(&self.t);
                    g.sent_s.push(now);
                    g.records_sent += 1;
                }
                msg = stream.next() => {
                    let Some(Ok(Message::Text(text))) = msg else { return Ok(()) };
                    match serde_json::from_str(&text) {
                        Ok(ServerMsg::Ping { id, .. }) => {
                            sink.send(send(&AgentMsg::Pong { id, agent_time_s: unix_now_s() })).await?;
                        }
                        Ok(ServerMsg::EStop) => {
                            let at = unix_now_s();
                            estops += 1;
                            let mut g = tally(&self.t);
                            if g.estops.len() < estops {
                                g.estops.resize(estops, Vec::new());
                            }
                            g.estops[estops - 1].push((at, self.i));
                        }
                        Ok(ServerMsg::Ack { upto, .. }) => {
                            tally(&self.t).acked[self.i] = upto + 1;
                        }
                        _ => {}
                    }
                }
            }
        }
    }

    /// A run of the agent's own (created, never started), for its records: the server takes
    /// records only from robots in the run. Retried while the server has not seen it online.
    async fn own_run(&self) -> anyhow::Result<String> {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let body = json!({"order": [self.robot], "route": "thesis"});
            let (status, v) =
                crate::http::request(self.server, &self.operator, "POST", "/api/runs", Some(body))
                    .await?;
            if status == 201 {
                return v["id"].as_str().map(String::from).context("run id");
            }
            if Instant::now() > deadline {
                bail!("cannot create a run for {}: {status} {v}", self.robot);
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
}
