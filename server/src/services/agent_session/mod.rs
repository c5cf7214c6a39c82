//! One agent's session on the uplink: its hello (checked against its token), then each
//! message it sends, taken only for runs its robot is in and only within its intake ceiling;
//! records acknowledged once durable and holes asked for again; pings for its clock offset.

use std::time::Duration;

use axum::extract::ws::{Message, WebSocket};
use convoy_proto::clock::unix_now_s;
use convoy_proto::wire::{AgentMsg, Role, ServerMsg};

use futures_util::stream::{SplitSink, SplitStream};
use futures_util::{SinkExt, StreamExt};
use tokio::sync::mpsc;

use crate::state::Shared;
use crate::state::hub::{COMMAND_QUEUE, Connect, ESTOP_QUEUE, Stop};

mod clock;
mod gate;
mod session;

use clock::ClockOffset;
use session::Session;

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

/// Messages queued for an agent that go out in one flush, at most.
const WRITE_BATCH: usize = 32;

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
