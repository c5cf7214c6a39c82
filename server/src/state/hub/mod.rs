//! Who is connected right now: each agent's command channels (with a separate one for e-stop
//! that overtakes everything queued) and its latest telemetry; the live feed for browsers.
//!
//! Queues are bounded. An agent's command queue holds [`COMMAND_QUEUE`] messages: an agent that
//! lets it fill is not reading its socket, so it is disconnected (it reconnects and resumes its
//! run with the current parameters). Its e-stop queue holds a few: when full, an e-stop is
//! already on its way. The live feed keeps [`LIVE_QUEUE`] messages per browser: a browser that
//! falls behind skips the oldest (latest wins).

use std::collections::{HashMap, HashSet};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::extract::ws::Utf8Bytes;
use convoy_analysis::BodyDims;
use convoy_proto::Pose2;
use convoy_proto::wire::{ServerMsg, Telemetry};
use tokio::sync::mpsc::error::TrySendError;
use tokio::sync::{Notify, broadcast, mpsc};

use convoy_proto::wire::Role;

use crate::model::LiveMsg;

mod feed;
mod live;
mod stop;

use feed::LiveFeed;
use live::LiveRuns;
use stop::stop;
pub use stop::{FanOut, Stop};

/// Commands queued for one agent before it counts as stalled.
pub const COMMAND_QUEUE: usize = 256;
/// E-stops queued for one agent.
pub const ESTOP_QUEUE: usize = 4;
/// Live messages kept for a browser that reads slowly.
pub const LIVE_QUEUE: usize = 1024;

/// A connected agent.
#[derive(Debug)]
pub struct AgentConn {
    pub conn_id: u64,
    pub role: Role,
    /// The name of the token it connected with: revoking it disconnects the agent.
    pub token_name: String,
    pub tx: mpsc::Sender<ServerMsg>,
    pub priority: mpsc::Sender<Stop>,
    pub telemetry: Option<Telemetry>,
    /// When anything (a pong, telemetry, records) last came from it.
    pub heard_at: Instant,
    /// When its telemetry last came (a follower's: its last scan).
    pub telemetry_at: Option<Instant>,
    pub connected_at: Instant,
    /// Told when the hub drops the connection (stalled, token revoked): its socket closes.
    pub kick: Arc<Notify>,
}

/// An online robot at one moment.
#[derive(Debug, Clone)]
pub struct LiveRobot {
    pub id: String,
    pub role: Role,
    pub telemetry: Option<Telemetry>,
    /// Seconds since anything came from its agent.
    pub link_age_s: f64,
    /// Seconds since its last telemetry, or since it connected if none came yet.
    pub telemetry_age_s: f64,
}

/// What a connection is given when it registers.
#[derive(Debug)]
pub struct Registered {
    pub conn_id: u64,
    /// Resolves when the hub has dropped this connection.
    pub kicked: Arc<Notify>,
}

/// How an agent connection is registered: who, with which token, and its two queues.
#[derive(Debug)]
pub struct Connect {
    pub robot: String,
    pub role: Role,
    pub token_name: String,
    pub tx: mpsc::Sender<ServerMsg>,
    pub priority: mpsc::Sender<Stop>,
}

#[derive(Debug)]
pub struct Hub {
    agents: Mutex<HashMap<String, AgentConn>>,
    /// Each live message encoded once; every browser's copy shares its bytes.
    live: LiveFeed,
    next_conn: Mutex<u64>,
    live_runs: Mutex<LiveRuns>,
    /// Live clients that asked for LiDAR beams.
    beam_viewers: AtomicUsize,
    pub body: BodyDims,
    /// Messages refused per robot (see [`crate::rules::intake`]).
    refused: Mutex<HashMap<String, u64>>,
    /// When each robot last went offline; robots not seen since the start count from then.
    offline_since: Mutex<HashMap<String, Instant>>,
    started: Instant,
    /// Robots connected to other replicas on the same store.
    pub elsewhere: crate::rules::elsewhere::Elsewhere,
    /// Hands a command for a robot on another replica to it (the replicas service, `replicas`).
    forward: std::sync::OnceLock<Forwarder>,
}

/// See [`Hub::set_forward`].
pub type Forward = Box<dyn Fn(&str, &ServerMsg) + Send + Sync>;

struct Forwarder(Forward);

impl std::fmt::Debug for Forwarder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Forwarder")
    }
}

impl Default for Hub {
    fn default() -> Self {
        Self {
            agents: Mutex::new(HashMap::new()),
            live: LiveFeed::new(LIVE_QUEUE),
            next_conn: Mutex::new(1),
            live_runs: Mutex::new(LiveRuns::default()),
            beam_viewers: AtomicUsize::new(0),
            body: BodyDims::default(),
            refused: Mutex::default(),
            offline_since: Mutex::default(),
            started: Instant::now(),
            elsewhere: crate::rules::elsewhere::Elsewhere::default(),
            forward: std::sync::OnceLock::new(),
        }
    }
}

impl Hub {
    fn agents(&self) -> std::sync::MutexGuard<'_, HashMap<String, AgentConn>> {
        self.agents.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Registers a connection (replacing an older one of the same robot, which is kicked).
    pub fn connect(&self, c: Connect) -> Registered {
        let conn_id = {
            let mut n = self.next_conn.lock().unwrap_or_else(|e| e.into_inner());
            *n += 1;
            *n
        };
        let kicked = Arc::new(Notify::new());
        let robot = c.robot.clone();
        let old = self.agents().insert(
            robot.clone(),
            AgentConn {
                conn_id,
                role: c.role,
                token_name: c.token_name,
                tx: c.tx,
                priority: c.priority,
                telemetry: None,
                heard_at: Instant::now(),
                telemetry_at: None,
                connected_at: Instant::now(),
                kick: kicked.clone(),
            },
        );
        if let Some(old) = old {
            old.kick.notify_one();
        }
        tracing::info!(robot, role = c.role.as_str(), "agent connected");
        self.publish(&LiveMsg::Robot {
            robot: robot.clone(),
            online: true,
            role: Some(c.role),
        });
        if self.beam_viewers.load(Ordering::SeqCst) > 0 {
            self.send(&robot, ServerMsg::Beams { on: true });
        }
        Registered { conn_id, kicked }
    }

    /// Drops every connection whose token `valid(token name, robot)` no longer accepts.
    pub fn kick_revoked(&self, valid: impl Fn(&str, &str) -> bool) {
        let gone: Vec<(String, AgentConn)> = {
            let mut a = self.agents();
            let names: Vec<String> = a
                .iter()
                .filter(|(robot, c)| !valid(&c.token_name, robot))
                .map(|(r, _)| r.clone())
                .collect();
            names
                .into_iter()
                .filter_map(|r| a.remove(&r).map(|c| (r, c)))
                .collect()
        };
        for (robot, c) in gone {
            c.kick.notify_one();
            self.went_offline(&robot);
            tracing::warn!(robot, token = %c.token_name, "agent token revoked; disconnected");
            self.publish(&LiveMsg::Robot {
                robot,
                online: false,
                role: None,
            });
        }
    }

    pub fn disconnect(&self, robot: &str, conn_id: u64) {
        let removed = {
            let mut a = self.agents();
            match a.get(robot) {
                Some(c) if c.conn_id == conn_id => a.remove(robot).is_some(),
                _ => false,
            }
        };
        if removed {
            self.went_offline(robot);
            tracing::info!(robot, "agent disconnected");
            self.publish(&LiveMsg::Robot {
                robot: robot.to_string(),
                online: false,
                role: None,
            });
        }
    }

    fn went_offline(&self, robot: &str) {
        self.offline_since
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(robot.to_string(), Instant::now());
    }

    /// Counts `n` refused records of `robot`'s (of one message).
    pub fn refuse_records(&self, robot: &str, n: u64) {
        let mut r = self.refused.lock().unwrap_or_else(|e| e.into_inner());
        *r.entry(robot.to_string()).or_default() += n;
    }

    /// Messages refused from `robot` since the server started.
    pub fn refused(&self, robot: &str) -> u64 {
        let r = self.refused.lock().unwrap_or_else(|e| e.into_inner());
        r.get(robot).copied().unwrap_or(0)
    }

    /// How long `robot` has been offline (since the server started, if it never connected);
    /// None while it is online.
    pub fn offline_for(&self, robot: &str) -> Option<Duration> {
        if self.is_online(robot) {
            return None;
        }
        let now = Instant::now();
        match self.elsewhere.state(robot, now) {
            Some(Ok(())) => return None,
            Some(Err(last_heard)) => return Some(now.duration_since(last_heard)),
            None => {}
        }
        let since = self.offline_since.lock().unwrap_or_else(|e| e.into_inner());
        Some(since.get(robot).copied().unwrap_or(self.started).elapsed())
    }

    /// Connected here, or to another replica that is alive.
    pub fn is_reachable(&self, robot: &str) -> bool {
        self.is_online(robot) || self.elsewhere.state(robot, Instant::now()) == Some(Ok(()))
    }

    /// How commands for robots on other replicas reach them; set once.
    pub fn set_forward(&self, forward: Forward) {
        let _ = self.forward.set(Forwarder(forward));
    }

    /// Where frames about robots here go for the other replicas' viewers; set once.
    pub fn set_to_peers(&self, to_peers: mpsc::Sender<Utf8Bytes>) {
        self.live.set_to_peers(to_peers);
    }

    /// Works out again whether a replica heard from lately has viewers (frames about robots
    /// here are passed on then): after news of one, and every second.
    pub fn note_peers_watching(&self) {
        self.live
            .set_peers_watching(self.elsewhere.anyone_watching(Instant::now()));
    }

    /// The id of `robot`'s current connection (a new one after every reconnect).
    pub fn conn_id(&self, robot: &str) -> Option<u64> {
        self.agents().get(robot).map(|c| c.conn_id)
    }

    pub fn is_online(&self, robot: &str) -> bool {
        self.agents().contains_key(robot)
    }

    /// (role, telemetry) of an online robot.
    pub fn state(&self, robot: &str) -> Option<(Role, Option<Telemetry>)> {
        self.agents().get(robot).map(|c| (c.role, c.telemetry))
    }

    pub fn online(&self) -> Vec<String> {
        self.agents().keys().cloned().collect()
    }

    /// Something came from `robot`'s agent: its link is alive.
    pub fn heard(&self, robot: &str) {
        if let Some(c) = self.agents().get_mut(robot) {
            c.heard_at = Instant::now();
        }
    }

    /// How long since anything came from `robot`'s agent; None when it is not connected here.
    pub fn link_age(&self, robot: &str) -> Option<Duration> {
        self.agents().get(robot).map(|c| c.heard_at.elapsed())
    }

    /// Every online robot as it stands now: for the robots table, the alarms and /metrics.
    pub fn snapshot(&self) -> Vec<LiveRobot> {
        let now = Instant::now();
        self.agents()
            .iter()
            .map(|(id, c)| LiveRobot {
                id: id.clone(),
                role: c.role,
                telemetry: c.telemetry,
                link_age_s: now.saturating_duration_since(c.heard_at).as_secs_f64(),
                telemetry_age_s: now
                    .saturating_duration_since(c.telemetry_at.unwrap_or(c.connected_at))
                    .as_secs_f64(),
            })
            .collect()
    }

    /// Live browsers connected to the feed.
    pub fn live_clients(&self) -> usize {
        self.live.clients()
    }

    pub fn set_telemetry(&self, robot: &str, t: Telemetry) -> Option<Pose2> {
        if let Some(c) = self.agents().get_mut(robot) {
            c.telemetry = Some(t);
            c.telemetry_at = Some(Instant::now());
            c.heard_at = Instant::now();
        }
        self.relay_speed(robot, &t);
        let aligned = self.align_pose(robot, &t);
        self.publish(&LiveMsg::Telemetry {
            robot: robot.to_string(),
            telemetry: Box::new(t),
            aligned_pose: aligned,
            lidar_x_m: self.body.lidar_x_m,
        });
        aligned
    }

    /// Passes a robot's speed on to the robot behind it in the running convoy.
    fn relay_speed(&self, robot: &str, t: &Telemetry) {
        let behind = self.live_runs().behind(robot);
        if let Some(behind) = behind {
            let (speed_mps, commanded) =
                convoy_proto::rawscan::passed_on(t.speed_mps, t.speed_cmd_mps);
            self.send(
                &behind,
                ServerMsg::AheadSpeed {
                    speed_mps,
                    commanded,
                },
            );
        }
    }

    /// A run starts in this order: speeds are relayed down it, and alignment starts over.
    pub fn begin_run(&self, run: &str, order: &[String]) {
        self.live_runs().begin(run, order);
    }

    /// The robot's pose in its convoy's start-line frame, once the robots ahead are placed.
    fn align_pose(&self, robot: &str, t: &Telemetry) -> Option<Pose2> {
        self.live_runs().align(robot, t, &self.body)
    }

    fn live_runs(&self) -> std::sync::MutexGuard<'_, LiveRuns> {
        self.live_runs.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A live client starts (true) or stops wanting LiDAR beams; agents are told when the
    /// first one starts and the last one stops.
    pub fn want_beams(&self, on: bool) {
        let before = if on {
            self.beam_viewers.fetch_add(1, Ordering::SeqCst)
        } else {
            self.beam_viewers
                .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| n.checked_sub(1))
                .unwrap_or(0)
        };
        let changed = if on { before == 0 } else { before == 1 };
        if changed {
            for robot in self.online() {
                self.send(&robot, ServerMsg::Beams { on });
            }
        }
    }

    /// Queues a command; false if the robot is not connected, or stalled (its queue full: it
    /// is disconnected, see the module's policy).
    /// Queues a command for `robot`: here if it is connected here, else handed to the
    /// replica it is on. False if it is on none (or its queue overflowed).
    pub fn send(&self, robot: &str, msg: ServerMsg) -> bool {
        let mut agents = self.agents();
        let Some(c) = agents.get(robot) else {
            drop(agents);
            let elsewhere = self.elsewhere.state(robot, Instant::now()) == Some(Ok(()));
            if let (true, Some(forward)) = (elsewhere, self.forward.get()) {
                (forward.0)(robot, &msg);
                return true;
            }
            return false;
        };
        match c.tx.try_send(msg) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) => {
                tracing::warn!(
                    robot,
                    queue = COMMAND_QUEUE,
                    "agent not reading its commands; disconnected"
                );
                if let Some(c) = agents.remove(robot) {
                    c.kick.notify_one();
                }
                drop(agents);
                self.went_offline(robot);
                self.publish(&LiveMsg::Robot {
                    robot: robot.to_string(),
                    online: false,
                    role: None,
                });
                false
            }
            Err(TrySendError::Closed(_)) => false,
        }
    }

    /// E-stop to every connected agent, ahead of anything queued: the robots in `first` (those
    /// driving a run) before the rest, so that a hall of idle agents does not delay the ones
    /// that move. Returns who got it.
    pub fn estop_all(&self, first: &HashSet<String>) -> Vec<String> {
        // The queues are taken under the lock and sent to after it: each send wakes a writer,
        // a thousand of them take milliseconds, and every session waits on this lock.
        let (mut driving, mut rest): (Vec<_>, Vec<_>) = self
            .agents()
            .iter()
            .map(|(r, c)| (r.clone(), c.priority.clone()))
            .partition(|(r, _)| first.contains(r.as_str()));
        driving.append(&mut rest);
        let fanout = FanOut::new();
        driving
            .into_iter()
            .filter(|(_, q)| stop(q, &fanout))
            .map(|(r, _)| r)
            .collect()
    }

    /// Sends the e-stop to these robots, ahead of anything queued; those connected.
    pub fn estop_these(&self, robots: &[String]) -> Vec<String> {
        let fanout = FanOut::new();
        let agents = self.agents();
        robots
            .iter()
            .filter(|r| {
                agents
                    .get(r.as_str())
                    .is_some_and(|c| stop(&c.priority, &fanout))
            })
            .cloned()
            .collect()
    }

    /// Sends to the live feed and, while they have viewers, to the other replicas ([`feed`]).
    pub fn publish(&self, msg: &LiveMsg) {
        self.live.publish(msg);
    }

    /// Sends a frame already encoded (another replica's) to every viewer.
    pub fn publish_text(&self, text: String) {
        self.live.publish_text(text);
    }

    pub fn subscribe(&self) -> broadcast::Receiver<Utf8Bytes> {
        self.live.subscribe()
    }
}

#[cfg(test)]
mod tests;
