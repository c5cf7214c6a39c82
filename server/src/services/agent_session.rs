//! One agent's session on the uplink: its hello (checked against its token), then each
//! message it sends, taken only for runs its robot is in and only within its intake ceiling;
//! records acknowledged once durable and holes asked for again; pings for its clock offset.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use axum::extract::ws::{Message, WebSocket};
use convoy_proto::clock::unix_now_s;
use convoy_proto::wire::{
    AgentMsg, EventKind, RecordBody, Role, SeqRecord, ServerMsg, StreamEnd, StreamKind,
};
use std::future::Future;
use std::pin::Pin;

use futures_util::stream::{FuturesOrdered, SplitSink, SplitStream};
use futures_util::{FutureExt, SinkExt, StreamExt};
use tokio::sync::mpsc;

use crate::model::{LiveMsg, RunState};
use crate::rules::intake::{Intake, Refusals};
use crate::state::Shared;
use crate::state::hub::{COMMAND_QUEUE, Connect, ESTOP_QUEUE, Stop};

/// The longest message an agent may send (a batch of 200 records is about 100 KB); a longer
/// one closes its connection.
pub const AGENT_MESSAGE_MAX_BYTES: usize = 1024 * 1024;

/// How often a session takes in its committed batches, acknowledges them and looks for holes
/// to ask for again. Commits are not waited on: a commit completes the batches of every
/// agent at once, and a thousand sessions woken at that moment to acknowledge held up the
/// live frames queued behind them. A session takes in what has committed whenever its agent
/// sends (at 10 Hz, well within this), and acknowledges with the agent's next batch.
const RESEND_CHECK: Duration = Duration::from_millis(250);

/// Pongs waiting for the writer; a pong beyond these is dropped (one offset sample less).
const PONG_QUEUE: usize = 16;

/// Record batches a session has queued on the store and not yet seen committed; past this it
/// waits for the oldest before it reads on (the store's backpressure reaches the agent).
const STORING_MAX: usize = 32;

/// A batch's stream and what the store made of it.
type Stored = (
    String,
    StreamKind,
    Result<Option<u64>, crate::store::StoreError>,
);

/// Messages queued for an agent that go out in one flush, at most.
const WRITE_BATCH: usize = 32;

/// Runs whose order a session remembers; past this it forgets them all (a forged agent
/// naming new run ids cannot grow it).
const RUNS_KEPT: usize = 64;

/// An agent's connection: hello, registration, reconciliation of its runs, then its messages
/// until it goes (or the hub drops it).
pub async fn run(socket: WebSocket, s: Shared, robot: String, token_name: String) {
    let (mut sink, mut stream) = socket.split();
    let Some((role, carrying)) = hello(&s, &robot, &mut sink, &mut stream).await else {
        return;
    };
    let (tx, rx) = mpsc::channel::<ServerMsg>(COMMAND_QUEUE);
    let (ptx, prx) = mpsc::channel::<Stop>(ESTOP_QUEUE);
    let reg = s.hub.connect(Connect {
        robot: robot.clone(),
        role,
        token_name,
        tx: tx.clone(),
        priority: ptx,
    });
    s.hub.elsewhere.forget(&robot);
    crate::services::peers::tell_presence(&s, &robot, true);
    crate::services::supervisor::reconcile(&s, &robot, carrying.as_deref(), &tx).await;
    crate::services::estop::on_connect(&s, &robot);
    drop(tx);
    let (pong_tx, pong_rx) = mpsc::channel::<(u64, f64)>(PONG_QUEUE);
    let writer = tokio::spawn(write_to_agent(
        s.clone(),
        robot.clone(),
        sink,
        Inbox { rx, prx, pong_rx },
    ));
    let mut session = Session::new(s.clone(), robot.clone(), pong_tx);
    let mut check = tokio::time::interval(RESEND_CHECK);
    loop {
        tokio::select! {
            () = reg.kicked.notified() => break,
            _ = check.tick() => {
                session.take_stored();
                session.send_acks();
                session.ask_resends();
            }
            msg = stream.next() => match msg {
                Some(Ok(Message::Text(text))) => {
                    session.take_stored();
                    session.on_text(&text).await;
                }
                Some(Ok(_)) => {}
                _ => break,
            },
        }
    }
    s.hub.disconnect(&robot, reg.conn_id);
    if !s.hub.is_online(&robot) {
        crate::services::peers::tell_presence(&s, &robot, false);
        // The convoy stops together: nobody drives this robot now.
        crate::services::halt::hold_runs_of(&s, &robot, "its agent was lost").await;
    }
    s.wake.poke();
    writer.abort();
}

fn send_json(msg: &ServerMsg) -> Message {
    Message::Text(serde_json::to_string(msg).unwrap_or_default().into())
}

fn error_frame(text: &str) -> Message {
    Message::Text(
        serde_json::json!({"type": "error", "error": text})
            .to_string()
            .into(),
    )
}

/// Reads the hello (the first message, within 5 s), checks that it names the token's robot,
/// and registers the robot; its role and the run it says it is carrying out, or None when
/// the connection is to be closed.
async fn hello(
    s: &Shared,
    robot: &str,
    sink: &mut SplitSink<WebSocket, Message>,
    stream: &mut SplitStream<WebSocket>,
) -> Option<(Role, Option<String>)> {
    let first = tokio::time::timeout(Duration::from_secs(5), stream.next()).await;
    let Ok(Some(Ok(Message::Text(text)))) = first else {
        return None;
    };
    let Ok(AgentMsg::Hello {
        robot: claimed,
        role,
        version,
        lidar,
        run,
    }) = AgentMsg::from_json(&text)
    else {
        let _ = sink.send(error_frame("expected hello")).await;
        return None;
    };
    if claimed != robot {
        tracing::warn!(robot, claimed = %claimed, "agent claimed another robot; refused");
        let said = format!("this token belongs to {robot}, not {claimed}");
        let _ = sink.send(error_frame(&said)).await;
        return None;
    }
    let registered = s
        .store
        .upsert_robot(
            robot.to_string(),
            role,
            version,
            lidar.to_string(),
            unix_now_s(),
        )
        .await;
    if let Err(e) = registered {
        tracing::error!(robot, error = %e, "agent not registered");
        return None;
    }
    Some((role, run))
}

/// What the writer sends: e-stops first, then commands; pongs feed the clock offset.
struct Inbox {
    rx: mpsc::Receiver<ServerMsg>,
    prx: mpsc::Receiver<Stop>,
    pong_rx: mpsc::Receiver<(u64, f64)>,
}

impl Inbox {
    /// The next message already queued, an e-stop before any command (kept in `stops`).
    fn queued(&mut self, stops: &mut Vec<Stop>) -> Option<ServerMsg> {
        if let Ok(stop) = self.prx.try_recv() {
            stops.push(stop);
            return Some(ServerMsg::EStop);
        }
        self.rx.try_recv().ok()
    }
}

/// Writes to the agent: e-stop first, then commands, then pings for the clock offset.
async fn write_to_agent(
    s: Shared,
    robot: String,
    mut sink: SplitSink<WebSocket, Message>,
    mut inbox: Inbox,
) {
    let mut clock = ClockOffset::default();
    // One timer, reset after each ping (not a new one per message).
    let ping = tokio::time::sleep(Duration::ZERO);
    tokio::pin!(ping);
    // The e-stops in this flush: dropped once it is on the socket (see [`crate::state::hub::FanOut`]).
    let mut stops: Vec<Stop> = Vec::new();
    loop {
        let msg = tokio::select! {
            biased;
            Some(stop) = inbox.prx.recv() => {
                stops.push(stop);
                ServerMsg::EStop
            }
            Some(m) = inbox.rx.recv() => m,
            Some((id, agent_t)) = inbox.pong_rx.recv() => {
                if let Some(o) = clock.pong(id, agent_t) {
                    if let Some(f) = s.foxglove.get() {
                        f.set_clock_offset(&robot, o);
                    }
                    s.store.note_clock_offset(robot.clone(), o);
                }
                continue;
            }
            () = &mut ping => {
                ping.as_mut().reset(tokio::time::Instant::now() + clock.ping_every());
                let now_s = unix_now_s();
                // The hub knows when the agent was last heard (any message).
                let quiet_s = s.hub.link_age(&robot).map_or(f64::INFINITY, |d| d.as_secs_f64());
                if !clock.wants_ping(now_s, quiet_s) {
                    continue;
                }
                clock.ping(now_s)
            }
            else => return,
        };
        // What else is queued goes in the same flush (e-stops first).
        if sink.feed(send_json(&msg)).await.is_err() {
            return;
        }
        for _ in 0..WRITE_BATCH {
            let Some(more) = inbox.queued(&mut stops) else {
                break;
            };
            if sink.feed(send_json(&more)).await.is_err() {
                return;
            }
        }
        if sink.flush().await.is_err() {
            return;
        }
        stops.clear();
    }
}

/// The agent's clock offset from ping-pong exchanges: the one with the smallest round trip
/// bounds it best.
#[derive(Debug, Default)]
struct ClockOffset {
    next_id: u64,
    sent: Vec<(u64, Instant, f64)>,
    best_rtt_s: Option<f64>,
    /// When the last ping went (server clock, Unix s).
    last_ping_s: Option<f64>,
}

impl ClockOffset {
    /// Sent pings kept for matching their pongs.
    const KEEP: usize = 16;
    /// Pings sent quickly after the connection opens, for a good first estimate.
    const FIRST_PINGS: u64 = 8;
    /// A link quiet this long is pinged: the pong keeps it alive, so an agent that stopped
    /// sending telemetry (its LiDAR lost) is not taken for a silent link
    /// ([`crate::rules::alarms::LINK_SILENT_S`]).
    const QUIET_S: f64 = 1.0;
    /// The offset is sampled at least this often.
    const REFRESH_S: f64 = 5.0;

    /// How long until the next look: every 500 ms for the first few pings, then every second.
    fn ping_every(&self) -> Duration {
        if self.next_id < Self::FIRST_PINGS {
            Duration::from_millis(500)
        } else {
            Duration::from_secs(1)
        }
    }

    /// Whether to ping now: the first few; then only a link quiet for [`Self::QUIET_S`], or
    /// every [`Self::REFRESH_S`] (a thousand agents' pings and pongs every 500 ms were a tenth
    /// of the server's messages).
    fn wants_ping(&self, now_s: f64, quiet_s: f64) -> bool {
        self.next_id < Self::FIRST_PINGS
            || quiet_s >= Self::QUIET_S
            || self
                .last_ping_s
                .is_none_or(|at_s| now_s - at_s >= Self::REFRESH_S)
    }

    fn ping(&mut self, server_time_s: f64) -> ServerMsg {
        self.next_id += 1;
        self.last_ping_s = Some(server_time_s);
        self.sent
            .push((self.next_id, Instant::now(), server_time_s));
        if self.sent.len() > Self::KEEP {
            self.sent.remove(0);
        }
        ServerMsg::Ping {
            id: self.next_id,
            server_time_s,
        }
    }

    /// A pong: the new offset (agent minus server clock) if this exchange was the fastest yet.
    fn pong(&mut self, id: u64, agent_time_s: f64) -> Option<f64> {
        let pos = self.sent.iter().position(|(i, _, _)| *i == id)?;
        let (_, at, server_t) = self.sent.swap_remove(pos);
        let rtt = at.elapsed().as_secs_f64();
        if self.best_rtt_s.is_some_and(|b| rtt > b) {
            return None;
        }
        self.best_rtt_s = Some(rtt);
        Some(agent_time_s - (server_t + rtt / 2.0))
    }
}

/// What one connection knows about its agent.
struct Session {
    s: Shared,
    robot: String,
    pong_tx: mpsc::Sender<(u64, f64)>,
    intake: Intake,
    refusals: Refusals,
    /// Whether this robot is in each run it named (None: no such run).
    member_of: HashMap<String, bool>,
    /// Record batches queued on the store, oldest first: acknowledged in order as they commit.
    storing: FuturesOrdered<Pin<Box<dyn Future<Output = Stored> + Send + Sync>>>,
    /// Per stream, the highest seq committed and not yet acknowledged.
    acks: HashMap<(String, StreamKind), u64>,
}

impl Session {
    fn new(s: Shared, robot: String, pong_tx: mpsc::Sender<(u64, f64)>) -> Self {
        let intake = Intake::new(s.intake);
        Self {
            s,
            robot,
            pong_tx,
            intake,
            refusals: Refusals::default(),
            member_of: HashMap::new(),
            storing: FuturesOrdered::new(),
            acks: HashMap::new(),
        }
    }

    /// One message. Bad input changes nothing; every message counts against the ceiling (a
    /// batch by its records), so no agent can make the server work without bound.
    async fn on_text(&mut self, text: &str) {
        let Ok(msg) = AgentMsg::from_json(text) else {
            tracing::debug!(robot = %self.robot, "unreadable agent message dropped");
            return;
        };
        if !matches!(msg, AgentMsg::Telemetry { .. }) {
            self.s.hub.heard(&self.robot);
        }
        let cost = match &msg {
            AgentMsg::Records { records, .. } => records.len().max(1),
            _ => 1,
        };
        if !self.intake.admit(cost, unix_now_s()) {
            self.over_ceiling(msg);
            return;
        }
        match msg {
            AgentMsg::Hello { .. } => {}
            AgentMsg::Telemetry { telemetry } => {
                self.intake.set_clock_rate(telemetry.clock_rate);
                crate::services::estop::observe(&self.s, &self.robot, &telemetry);
                self.s.metrics.telemetry(&self.robot, &telemetry);
                let aligned = self.s.hub.set_telemetry(&self.robot, telemetry);
                if let Some(f) = self.s.foxglove.get() {
                    f.telemetry(&self.robot, &telemetry, aligned);
                }
                if self.s.route_done.lock().is_ok_and(|d| !d.is_empty()) {
                    self.s.wake.poke();
                }
            }
            AgentMsg::Records {
                run,
                stream,
                records,
            } => self.on_records(run, stream, records).await,
            AgentMsg::ParamsAck { run, version } => self.on_params_ack(run, version).await,
            AgentMsg::Pong { id, agent_time_s } => {
                let _ = self.pong_tx.try_send((id, agent_time_s));
            }
            AgentMsg::RouteDone { run } => self.on_route_done(run).await,
            AgentMsg::Stopped { run } => {
                if self.member(&run, "stopped").await {
                    self.event(Some(run), EventKind::Stopped, String::new())
                        .await;
                }
            }
            AgentMsg::Beams { time_s, points_mm } => {
                self.s.hub.publish(&LiveMsg::Beams {
                    robot: self.robot.clone(),
                    time_s,
                    points_mm,
                });
            }
            AgentMsg::Event { run, kind, detail } => self.on_event(run, kind, detail).await,
            AgentMsg::RecordEnds { run, ends } => self.on_record_ends(run, ends).await,
        }
    }

    /// Past the ceiling: nothing is stored or acknowledged. Records of a run this robot is
    /// known to be in are noted, so they are asked for again once the agent slows down.
    fn over_ceiling(&mut self, msg: AgentMsg) {
        if let AgentMsg::Records {
            run,
            stream,
            records,
        } = &msg
            && self.member_of.get(run).copied() == Some(true)
            && let Some(last) = records.last()
        {
            self.intake.seen(run, *stream, last.seq);
        }
        self.refuse("message", "-", "over the intake ceiling");
    }

    /// Counts a refusal (shown on the robot's row) and logs it at most once a second.
    fn refuse(&mut self, what: &str, run: &str, why: &str) {
        self.s.hub.refuse(&self.robot);
        if let Some(n) = self.refusals.refuse(unix_now_s()) {
            tracing::warn!(robot = %self.robot, what, run, why, refused = n,
                total = self.refusals.total, "agent message refused");
        }
    }

    /// The order of `run` if this server runs it now (no store read).
    fn running_order(&self, run: &str) -> Option<Vec<String>> {
        self.s
            .running
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(run)
            .cloned()
    }

    /// Whether this robot is in `run` (refused and counted if not, or if there is no such
    /// run): this server's running runs answer first, then the store.
    async fn member(&mut self, run: &str, what: &str) -> bool {
        if !self.member_of.contains_key(run) {
            if self.member_of.len() >= RUNS_KEPT {
                self.member_of.clear();
            }
            if let Some(order) = self.running_order(run) {
                let mine = order.contains(&self.robot);
                self.member_of.insert(run.to_string(), mine);
            }
        }
        if !self.member_of.contains_key(run) {
            let found = match self.s.store.run(run.to_string()).await {
                Ok(found) => found,
                Err(e) => {
                    tracing::error!(robot = %self.robot, error = %e, "cannot look up a run");
                    return false;
                }
            };
            let Some(found) = found else {
                self.refuse(what, run, "no such run");
                return false;
            };
            let mine = found.order.contains(&self.robot);
            self.member_of.insert(run.to_string(), mine);
        }
        let mine = self.member_of.get(run).copied() == Some(true);
        if !mine {
            self.refuse(what, run, "robot not in the run");
        }
        mine
    }

    /// A batch of records: stored if this robot is in the run, acknowledged up to the highest
    /// seq stored without a gap once it is on disk.
    async fn on_records(&mut self, run: String, stream: StreamKind, records: Vec<SeqRecord>) {
        if !self.member(&run, "records").await {
            return;
        }
        let Some(last) = records.last().map(|r| r.seq) else {
            return;
        };
        self.intake.seen(&run, stream, last);
        if let Some(f) = self.s.foxglove.get() {
            f.records(&self.robot, stream, &records);
        }
        // Events go to the dashboard as they arrive (a resent one again: the store keeps it once).
        for r in &records {
            if let RecordBody::Event { event } = &r.body {
                tracing::info!(robot = %self.robot, run = %run, seq = r.seq, kind = event.kind.as_str(), detail = %event.detail, "agent event");
                self.s.hub.publish(&LiveMsg::Event {
                    robot: self.robot.clone(),
                    kind: event.kind,
                    detail: event.detail.clone(),
                });
            }
        }
        while self.storing.len() >= STORING_MAX {
            let Some(done) = self.storing.next().await else {
                break;
            };
            self.on_stored(done);
        }
        self.send_acks();
        let queued = self
            .s
            .store
            .queue_records(run.clone(), self.robot.clone(), stream, records)
            .await;
        self.intake.storing(&run, stream);
        match queued {
            Ok(commit) => self
                .storing
                .push_back(Box::pin(async move { (run, stream, commit.await) })),
            Err(e) => self.on_stored((run, stream, Err(e))),
        }
    }

    /// Takes in the batches committed so far, without waiting (and without the store waking
    /// this session).
    fn take_stored(&mut self) {
        while let Some(Some(done)) = self.storing.next().now_or_never() {
            self.on_stored(done);
        }
    }

    /// Acknowledges each stream up to the highest seq committed since the last call.
    fn send_acks(&mut self) {
        for ((run, stream), upto) in self.acks.drain() {
            self.s
                .hub
                .send(&self.robot, ServerMsg::Ack { run, stream, upto });
        }
    }

    /// A batch committed (or not): to be acknowledged up to the highest seq stored without a
    /// gap ([`Self::send_acks`]).
    fn on_stored(&mut self, (run, stream, stored): Stored) {
        self.intake
            .stored(&run, stream, stored.as_ref().ok().copied().flatten());
        match stored {
            Ok(Some(upto)) => {
                let acked = self.acks.entry((run, stream)).or_insert(upto);
                *acked = (*acked).max(upto);
            }
            Ok(None) => {}
            // Not acknowledged: the agent keeps them, and they are asked for again. The store
            // logs the failure once, not once a batch.
            Err(e) if crate::store::unwritable(&e).is_some() => {}
            Err(e) => {
                tracing::error!(robot = %self.robot, run = %run, error = %e, "records not stored")
            }
        }
    }

    /// Asks the agent again for what it sent but the store does not hold, while the store
    /// can write.
    fn ask_resends(&mut self) {
        if self.s.store.degraded().is_some() {
            return;
        }
        for (run, stream, from) in self.intake.resends_due(unix_now_s()) {
            tracing::info!(robot = %self.robot, run = %run, stream = stream.as_str(), from, "asking the agent to resend");
            self.s
                .hub
                .send(&self.robot, ServerMsg::Resend { run, stream, from });
        }
    }

    /// The last seqs the agent gave out in `run`: stored (so the run knows when its record is
    /// whole), then confirmed so the agent stops sending them.
    async fn on_record_ends(&mut self, run: String, ends: Vec<StreamEnd>) {
        if !self.member(&run, "record_ends").await {
            return;
        }
        match self
            .s
            .store
            .put_record_ends(run.clone(), self.robot.clone(), ends)
            .await
        {
            Ok(()) => {
                tracing::debug!(robot = %self.robot, run = %run, "record ends noted");
                self.s.hub.send(&self.robot, ServerMsg::EndsStored { run });
            }
            // Not confirmed: the agent sends them again on its next connection.
            Err(e) => {
                tracing::warn!(robot = %self.robot, run = %run, error = %e, "cannot store record ends");
            }
        }
    }

    async fn on_params_ack(&mut self, run: String, version: u32) {
        if !self.member(&run, "params_ack").await {
            return;
        }
        let acked = self
            .s
            .store
            .ack_params(run.clone(), version, self.robot.clone(), unix_now_s())
            .await;
        if acked.is_ok() {
            tracing::info!(robot = %self.robot, run = %run, version, "parameters acknowledged");
            let ack = LiveMsg::ParamsAck {
                run,
                version,
                robot: self.robot.clone(),
            };
            crate::services::peers::share(&self.s, &ack);
        }
    }

    /// A route done: taken only from the run's leader while the run is running. This
    /// server's running runs answer first, so a route that ends while the store is away is
    /// still taken (the agent says it once); the store answers for a run not run here.
    async fn on_route_done(&mut self, run: String) {
        let order = match self.running_order(&run) {
            Some(order) => Ok(Some(order)),
            None => self.s.store.run(run.clone()).await.map(|found| {
                found
                    .filter(|r| r.state == RunState::Running)
                    .map(|r| r.order)
            }),
        };
        let why = match &order {
            Err(e) => {
                tracing::error!(robot = %self.robot, run = %run, error = %e,
                    "route done of a run neither running here nor readable in the store");
                return;
            }
            Ok(None) => Some("run is not running"),
            Ok(Some(order)) if order.first() != Some(&self.robot) => {
                Some("robot is not the run's leader")
            }
            Ok(Some(_)) => None,
        };
        if let Some(why) = why {
            self.refuse("route_done", &run, why);
            return;
        }
        tracing::info!(robot = %self.robot, run = %run, "route done");
        if let Ok(mut d) = self.s.route_done.lock() {
            d.insert(run.clone());
        }
        self.event(Some(run.clone()), EventKind::RouteDone, String::new())
            .await;
        self.s.hub.publish(&LiveMsg::RouteDone {
            run,
            robot: self.robot.clone(),
        });
        self.s.wake.poke();
    }

    /// An event the agent reports; one naming a run is taken only if the robot is in it.
    async fn on_event(&mut self, run: Option<String>, kind: EventKind, detail: String) {
        if let Some(r) = &run
            && !self.member(r, "event").await
        {
            return;
        }
        tracing::info!(robot = %self.robot, kind = kind.as_str(), detail = %detail, "agent event");
        self.event(run, kind, detail.clone()).await;
        self.s.hub.publish(&LiveMsg::Event {
            robot: self.robot.clone(),
            kind,
            detail,
        });
    }

    async fn event(&self, run: Option<String>, kind: EventKind, detail: String) {
        let stored = self
            .s
            .store
            .add_event(crate::store::EventRow::new(run, kind, detail).robot(self.robot.clone()))
            .await;
        if let Err(e) = stored
            && crate::store::unwritable(&e).is_none()
        {
            tracing::error!(robot = %self.robot, error = %e, "event not stored");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_busy_link_is_pinged_for_its_offset_only_and_a_quiet_one_every_second() {
        let mut c = ClockOffset::default();
        for i in 0..ClockOffset::FIRST_PINGS {
            let t = i as f64 * 0.5;
            assert!(c.wants_ping(t, 0.0), "ping {i} of the first few");
            c.ping(t);
        }
        assert_eq!(c.ping_every(), Duration::from_secs(1));
        let last = 3.5;
        assert!(!c.wants_ping(last + 1.0, 0.1), "heard 0.1 s ago");
        assert!(!c.wants_ping(last + 4.9, 0.1), "heard, offset fresh");
        assert!(c.wants_ping(last + 5.0, 0.1), "the offset is 5 s old");
        assert!(c.wants_ping(last + 2.0, 1.0), "quiet for a second");
    }
}
