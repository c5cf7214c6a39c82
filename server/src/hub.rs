//! Who is connected right now: each agent's command channels (with a separate one for e-stop
//! that overtakes everything queued) and its latest telemetry; the live feed for browsers.

use std::collections::HashMap;
use std::sync::Mutex;

use convoy_proto::wire::{ServerMsg, Telemetry};
use serde_json::{Value, json};
use tokio::sync::{broadcast, mpsc};

/// A connected agent.
#[derive(Debug)]
pub struct AgentConn {
    pub conn_id: u64,
    pub role: String,
    pub tx: mpsc::UnboundedSender<ServerMsg>,
    pub priority: mpsc::UnboundedSender<ServerMsg>,
    pub telemetry: Option<Telemetry>,
}

#[derive(Debug)]
pub struct Hub {
    agents: Mutex<HashMap<String, AgentConn>>,
    live: broadcast::Sender<String>,
    next_conn: Mutex<u64>,
}

impl Default for Hub {
    fn default() -> Self {
        Self {
            agents: Mutex::new(HashMap::new()),
            live: broadcast::channel(1024).0,
            next_conn: Mutex::new(1),
        }
    }
}

impl Hub {
    fn agents(&self) -> std::sync::MutexGuard<'_, HashMap<String, AgentConn>> {
        self.agents.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Registers a connection (replacing an older one of the same robot); returns its id.
    pub fn connect(
        &self,
        robot: &str,
        role: &str,
        tx: mpsc::UnboundedSender<ServerMsg>,
        priority: mpsc::UnboundedSender<ServerMsg>,
    ) -> u64 {
        let conn_id = {
            let mut n = self.next_conn.lock().unwrap_or_else(|e| e.into_inner());
            *n += 1;
            *n
        };
        self.agents().insert(
            robot.to_string(),
            AgentConn {
                conn_id,
                role: role.to_string(),
                tx,
                priority,
                telemetry: None,
            },
        );
        self.publish(json!({"type": "robot", "robot": robot, "online": true, "role": role}));
        conn_id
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
            self.publish(json!({"type": "robot", "robot": robot, "online": false}));
        }
    }

    pub fn is_online(&self, robot: &str) -> bool {
        self.agents().contains_key(robot)
    }

    /// (role, telemetry) of an online robot.
    pub fn state(&self, robot: &str) -> Option<(String, Option<Telemetry>)> {
        self.agents()
            .get(robot)
            .map(|c| (c.role.clone(), c.telemetry))
    }

    pub fn online(&self) -> Vec<String> {
        self.agents().keys().cloned().collect()
    }

    pub fn set_telemetry(&self, robot: &str, t: Telemetry) {
        if let Some(c) = self.agents().get_mut(robot) {
            c.telemetry = Some(t);
        }
        self.publish(json!({"type": "telemetry", "robot": robot, "telemetry": t}));
    }

    /// Queues a command; false if the robot is not connected.
    pub fn send(&self, robot: &str, msg: ServerMsg) -> bool {
        self.agents()
            .get(robot)
            .is_some_and(|c| c.tx.send(msg).is_ok())
    }

    /// E-stop to every connected agent, ahead of anything queued; returns who got it.
    pub fn estop_all(&self) -> Vec<String> {
        self.agents()
            .iter()
            .filter(|(_, c)| c.priority.send(ServerMsg::EStop).is_ok())
            .map(|(r, _)| r.clone())
            .collect()
    }

    /// Sends to the live feed (lossy: slow browsers miss messages, never block anyone).
    pub fn publish(&self, v: Value) {
        let _ = self.live.send(v.to_string());
    }

    pub fn subscribe(&self) -> broadcast::Receiver<String> {
        self.live.subscribe()
    }
}
