//! What one connection knows about its agent, and each message it sends handled: records
//! for runs its robot is in, within its ceiling, acknowledged once durable; record ends,
//! parameter acknowledgements, a route done, events.

use std::collections::HashMap;

use convoy_proto::clock::unix_now_s;
use convoy_proto::wire::{
    AgentMsg, EventKind, RecordBody, SeqRecord, ServerMsg, StreamEnd, StreamKind,
};
use std::future::Future;
use std::pin::Pin;

use futures_util::stream::FuturesOrdered;
use futures_util::{FutureExt, StreamExt};
use tokio::sync::mpsc;

use super::gate::{RunGates, Standing};
use crate::model::{LiveMsg, RunState};
use crate::rules::intake::{Intake, Refusals, taken_after_end};
use crate::state::Shared;

/// Record batches a session has queued on the store and not yet seen committed; past this it
/// waits for the oldest before it reads on (the store's backpressure reaches the agent).
const STORING_MAX: usize = 32;

/// A batch's stream and what the store made of it.
type Stored = (
    String,
    StreamKind,
    Result<Option<u64>, crate::store::StoreError>,
);

/// What one connection knows about its agent.
pub(super) struct Session {
    s: Shared,
    robot: String,
    pong_tx: mpsc::Sender<(u64, f64)>,
    intake: Intake,
    refusals: Refusals,
    /// The runs it named: whether they are its robot's, and of those over what is still taken.
    gates: RunGates,
    /// Record batches queued on the store, oldest first: acknowledged in order as they commit.
    storing: FuturesOrdered<Pin<Box<dyn Future<Output = Stored> + Send + Sync>>>,
    /// Per stream, the highest seq committed and not yet acknowledged.
    acks: HashMap<(String, StreamKind), u64>,
}

impl Session {
    pub(super) fn new(s: Shared, robot: String, pong_tx: mpsc::Sender<(u64, f64)>) -> Self {
        let intake = Intake::new(s.intake);
        Self {
            s,
            robot,
            pong_tx,
            intake,
            refusals: Refusals::default(),
            gates: RunGates::default(),
            storing: FuturesOrdered::new(),
            acks: HashMap::new(),
        }
    }

    /// One message. Bad input changes nothing; every message counts against the ceiling (a
    /// batch by its records), so no agent can make the server work without bound.
    pub(super) async fn on_text(&mut self, text: &str) {
        let msg = match AgentMsg::from_json(text) {
            Ok(msg) => msg,
            // Counted and logged (at most once a second) like any refusal: an agent that
            // writes what it cannot be read (a number JSON cannot carry, say) is seen at once.
            Err(e) => {
                self.refuse("message", "-", &format!("unreadable: {e}"));
                return;
            }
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
    pub(super) fn over_ceiling(&mut self, msg: AgentMsg) {
        if let AgentMsg::Records {
            run,
            stream,
            records,
        } = &msg
            && self.gates.known_live(run)
            && let Some(last) = records.last()
        {
            self.intake.seen(run, *stream, last.seq);
        }
        self.refuse("message", "-", "over the intake ceiling");
    }

    /// Counts a refusal (shown on the robot's row) and logs it at most once a second.
    pub(super) fn refuse(&mut self, what: &str, run: &str, why: &str) {
        self.refuse_n(what, run, why, 1);
    }

    /// Counts `n` refused records of one message, as [`Self::refuse`].
    fn refuse_n(&mut self, what: &str, run: &str, why: &str, n: u64) {
        self.s.hub.refuse_records(&self.robot, n);
        if let Some(n) = self.refusals.refuse_n(n, unix_now_s()) {
            tracing::warn!(robot = %self.robot, what, run, why, refused = n,
                total = self.refusals.total, "agent message refused");
        }
    }

    /// The order of `run` if this server runs it now (no store read).
    pub(super) fn running_order(&self, run: &str) -> Option<Vec<String>> {
        self.s
            .running
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(run)
            .cloned()
    }

    /// How `run` stands for this robot; refused and counted if it is not its run (or there
    /// is no such run), None then.
    async fn standing(&mut self, run: &str, what: &str) -> Option<Standing> {
        match self
            .gates
            .standing(&self.s, &self.robot, run, unix_now_s())
            .await
        {
            Ok(Standing::Refused(why)) => {
                self.refuse(what, run, why);
                None
            }
            Ok(standing) => Some(standing),
            Err(e) => {
                tracing::error!(robot = %self.robot, error = %e, "cannot look up a run");
                None
            }
        }
    }

    /// Whether this robot is in `run` (refused and counted if not, or if there is no such
    /// run), and, for a run that is over, whether a message without a seq still comes within
    /// the grace ([`crate::rules::intake::END_GRACE_S`]).
    pub(super) async fn member(&mut self, run: &str, what: &str) -> bool {
        match self.standing(run, what).await {
            None => false,
            Some(Standing::Ended(ended_at_s))
                if !taken_after_end(None, None, unix_now_s(), ended_at_s) =>
            {
                self.refuse(what, run, "the run is over");
                false
            }
            Some(_) => true,
        }
    }

    /// Of a batch for a run that ended at `ended_at_s`, the records its agent made before the
    /// end; the others are refused and counted (and, for want of a reported end only, asked
    /// for again once the end is reported).
    async fn made_before_end(
        &mut self,
        run: &str,
        stream: StreamKind,
        records: Vec<SeqRecord>,
        ended_at_s: f64,
    ) -> Vec<SeqRecord> {
        let end = match self
            .gates
            .reported_end(self.s.store(), &self.robot, run, stream)
            .await
        {
            Ok(end) => end,
            Err(e) => {
                tracing::error!(robot = %self.robot, error = %e, "cannot read a run's record ends");
                return Vec::new();
            }
        };
        let now_s = unix_now_s();
        let (taken, refused): (Vec<SeqRecord>, Vec<SeqRecord>) = records
            .into_iter()
            .partition(|r| taken_after_end(Some(r.seq), end, now_s, ended_at_s));
        if let Some(first) = refused.first().map(|r| r.seq) {
            if end.is_none() {
                self.gates.hold_back(run, stream, first);
            }
            let n = refused.len() as u64;
            self.s.metrics.records_after_end(n);
            self.refuse_n("records", run, "made after the run ended", n);
        }
        taken
    }

    /// A batch of records: stored if this robot is in the run, acknowledged up to the highest
    /// seq stored without a gap once it is on disk.
    pub(super) async fn on_records(
        &mut self,
        run: String,
        stream: StreamKind,
        records: Vec<SeqRecord>,
    ) {
        let records = match self.standing(&run, "records").await {
            None => return,
            Some(Standing::Ended(ended_at_s)) => {
                self.made_before_end(&run, stream, records, ended_at_s)
                    .await
            }
            Some(_) => records,
        };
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
    pub(super) fn take_stored(&mut self) {
        while let Some(Some(done)) = self.storing.next().now_or_never() {
            self.on_stored(done);
        }
    }

    /// Acknowledges each stream up to the highest seq committed since the last call.
    pub(super) fn send_acks(&mut self) {
        for ((run, stream), upto) in self.acks.drain() {
            self.s
                .hub
                .send(&self.robot, ServerMsg::Ack { run, stream, upto });
        }
    }

    /// A batch committed (or not): to be acknowledged up to the highest seq stored without a
    /// gap ([`Self::send_acks`]).
    pub(super) fn on_stored(&mut self, (run, stream, stored): Stored) {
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
    pub(super) fn ask_resends(&mut self) {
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
    pub(super) async fn on_record_ends(&mut self, run: String, ends: Vec<StreamEnd>) {
        if self.standing(&run, "record_ends").await.is_none() {
            return;
        }
        for (stream, from) in self.gates.ends_reported(&run, &ends) {
            tracing::info!(robot = %self.robot, run = %run, stream = stream.as_str(), from,
                "asking again for records held back until the run's end was reported");
            let run = run.clone();
            self.s
                .hub
                .send(&self.robot, ServerMsg::Resend { run, stream, from });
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

    pub(super) async fn on_params_ack(&mut self, run: String, version: u32) {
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
    pub(super) async fn on_route_done(&mut self, run: String) {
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
    pub(super) async fn on_event(&mut self, run: Option<String>, kind: EventKind, detail: String) {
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

    pub(super) async fn event(&self, run: Option<String>, kind: EventKind, detail: String) {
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
