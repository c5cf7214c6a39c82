//! The convoy live in Foxglove: the Foxglove SDK's WebSocket server, on a loopback port only
//! the guarded Foxglove port reaches (`http::foxglove_port`), carries the same channels as
//! run.mcap, fed from the agents' records and telemetry as they arrive. The running runs'
//! parameters are the protocol's parameters (`RUN.field`, numbers), read-only until the
//! client sets the parameter `operator_token` to an operator token (guesses throttled like
//! logins).

use std::collections::HashMap;
use std::net::{Ipv4Addr, SocketAddr};
use std::sync::{Arc, Mutex, Weak};

use convoy_proto::wire::{OdometryRecord, RecordBody, SeqRecord, StreamKind, Telemetry};
use convoy_proto::{FollowerParams, Pose2};
use convoy_record::Versioned;
use convoy_record::channels::Channels;
use convoy_record::mcap_out::SAMPLES_PER_MESSAGE;
use convoy_record::model::seconds_to_ns;
use foxglove::websocket::{
    AnyClient, Capability, ClientId, GetParametersResponder, Parameter, ParameterHandler,
    ParameterValue, SetParametersResponder,
};
use foxglove::{Context, WebSocketServer, WebSocketServerHandle};
use serde_json::Value;

use crate::state::{AppState, LiveMirror};

/// The parameter a client sets to an operator token to be allowed to change parameters.
pub const TOKEN_PARAMETER: &str = "operator_token";

/// The live feed: its channels, and each robot's clock offset (agent minus server).
#[derive(Debug)]
pub struct FoxgloveLive {
    channels: Mutex<Channels>,
    offsets_s: Mutex<HashMap<String, f64>>,
    server: Mutex<Option<WebSocketServerHandle>>,
}

/// A random loopback address other than 127.0.0.1 (from the OS's entropy; 127.0.0.1 if
/// there is none).
fn hidden_loopback() -> Ipv4Addr {
    let Ok(hex) = crate::rules::tokens::generate() else {
        return Ipv4Addr::LOCALHOST;
    };
    let byte =
        |i: usize| u8::from_str_radix(hex.get(2 * i..2 * i + 2).unwrap_or("01"), 16).unwrap_or(1);
    Ipv4Addr::new(127, byte(0).max(1), byte(1), byte(2).clamp(1, 254))
}

/// Messages the SDK queues for one client at most; past it the oldest data are dropped. The
/// guarded port reads each client's messages as soon as its socket takes them and drops a
/// client that stops reading (`http::foxglove_port`), so this queue fills only behind a slow
/// client, and bounds what it costs until it is dropped.
pub const CLIENT_BACKLOG: usize = 32;

impl FoxgloveLive {
    /// Serves the live channels on a loopback address and port of their own; that address.
    /// Ground-truth channels only in a simulation (`convoy demo`).
    pub async fn start(
        state: &Arc<AppState>,
    ) -> Result<(Arc<Self>, SocketAddr), foxglove::FoxgloveError> {
        let ctx = Context::new();
        let truth = state.sim_reset.is_some();
        let channels = Channels::new(&ctx, &[], state.hub.body.lidar_x_m, truth)?;
        let handler = Arc::new(LiveParameters {
            state: Arc::downgrade(state),
            operators: Mutex::new(HashMap::new()),
            runtime: tokio::runtime::Handle::current(),
        });
        let server = |host: std::net::Ipv4Addr| {
            WebSocketServer::new()
                .name("convoy")
                .context(&ctx)
                .bind(host.to_string(), 0)
                .message_backlog_size(CLIENT_BACKLOG)
                .capabilities([Capability::Parameters])
                .parameter_handler(handler.clone())
        };
        // A random address of 127/8 (Linux answers on all of it) and a random port: a web page
        // cannot find it by trying ports on 127.0.0.1; elsewhere, 127.0.0.1.
        let hidden = hidden_loopback();
        let (handle, host) = match server(hidden).start().await {
            Ok(h) => (h, hidden),
            Err(_) => (
                server(Ipv4Addr::LOCALHOST).start().await?,
                Ipv4Addr::LOCALHOST,
            ),
        };
        let bound = SocketAddr::from((host, handle.port()));
        let live = Arc::new(Self {
            channels: Mutex::new(channels),
            offsets_s: Mutex::new(HashMap::new()),
            server: Mutex::new(Some(handle)),
        });
        Ok((live, bound))
    }

    /// Stops the WebSocket server (clients are disconnected).
    pub fn stop(&self) {
        let handle = self.server.lock().ok().and_then(|mut s| s.take());
        if let Some(h) = handle {
            drop(h.stop());
        }
    }

    /// A robot's time on the server's clock, in nanoseconds.
    fn log_ns(&self, robot: &str, time_s: f64) -> u64 {
        let offset = self
            .offsets_s
            .lock()
            .ok()
            .and_then(|o| o.get(robot).copied())
            .unwrap_or(0.0);
        seconds_to_ns(time_s - offset)
    }
}

impl LiveMirror for FoxgloveLive {
    fn set_clock_offset(&self, robot: &str, offset_s: f64) {
        if let Ok(mut o) = self.offsets_s.lock() {
            o.insert(robot.to_string(), offset_s);
        }
    }

    /// A batch of records as it arrives: scans, steps and operator commands on their
    /// channels, odometry too.
    fn records(&self, robot: &str, stream: StreamKind, records: &[SeqRecord]) {
        let Ok(mut ch) = self.channels.lock() else {
            return;
        };
        let Ok(k) = ch.index(robot) else { return };
        for r in records {
            match &r.body {
                RecordBody::Scan { scan } => {
                    let t = self.log_ns(robot, scan.time_s);
                    let v = Versioned {
                        seq: r.seq,
                        param_version: r.param_version,
                        value: (**scan).clone(),
                    };
                    ch.scan(k, t, &v);
                }
                RecordBody::Step { step } => {
                    let t = self.log_ns(robot, step.time_s);
                    let v = Versioned {
                        seq: r.seq,
                        param_version: r.param_version,
                        value: *step,
                    };
                    ch.step(k, t, &v);
                }
                // The batch's odometry goes ten samples to a message, as in run.mcap.
                RecordBody::Odometry { .. } => {}
                RecordBody::Event { event } => {
                    let e = convoy_record::RecordedEvent {
                        time_s: event.time_s,
                        robot: Some(robot.to_string()),
                        kind: event.kind,
                        detail: event.detail.clone(),
                    };
                    ch.event(self.log_ns(robot, event.time_s), &e);
                }
                RecordBody::Teleop { teleop } => {
                    let t = self.log_ns(robot, teleop.robot_clock_s());
                    let v = Versioned {
                        seq: r.seq,
                        param_version: r.param_version,
                        value: teleop.clone(),
                    };
                    ch.teleop(k, t, &v);
                }
            }
        }
        if stream == StreamKind::Odometry {
            let samples: Vec<OdometryRecord> = records
                .iter()
                .filter_map(|r| match &r.body {
                    RecordBody::Odometry { odometry } => Some(*odometry),
                    _ => None,
                })
                .collect();
            for batch in samples.chunks(SAMPLES_PER_MESSAGE) {
                if let Some(last) = batch.last() {
                    ch.odometry(k, self.log_ns(robot, last.time_s), batch);
                }
            }
        }
    }

    /// A robot's telemetry (agent's clock), and its transforms from the pose the hub placed
    /// at the start line.
    fn telemetry(&self, robot: &str, t: &Telemetry, aligned: Option<Pose2>) {
        let Ok(mut ch) = self.channels.lock() else {
            return;
        };
        let Ok(k) = ch.index(robot) else { return };
        let ns = self.log_ns(robot, t.time_s);
        ch.telemetry(k, ns, t);
        if let Some(p) = aligned {
            ch.transforms(k, ns, p);
        }
    }
}

/// Starts the live feed for this server (once), on a loopback address; that address, for the
/// guarded Foxglove port to pass its clients to.
pub async fn start(state: &Arc<AppState>) -> Result<SocketAddr, String> {
    let (live, bound) = FoxgloveLive::start(state)
        .await
        .map_err(|e| format!("foxglove server: {e}"))?;
    state
        .foxglove
        .set(live)
        .map_err(|_| "the foxglove server was started already".to_string())?;
    Ok(bound)
}

/// Foxglove's parameter-setting clients share one throttle key: the SDK does not say where a
/// client connects from.
const TOKEN_GUESS_KEY: &str = "foxglove operator_token";

/// The protocol's parameters: the running runs' parameters, numbers by dotted name.
#[derive(Debug)]
struct LiveParameters {
    state: Weak<AppState>,
    /// Clients that gave an operator token.
    operators: Mutex<HashMap<ClientId, crate::rules::tokens::Principal>>,
    runtime: tokio::runtime::Handle,
}

/// Every number in `v` by its dotted path under `prefix`.
fn flatten(prefix: &str, v: &Value, out: &mut Vec<Parameter>) {
    match v {
        Value::Object(m) => m
            .iter()
            .for_each(|(k, x)| flatten(&format!("{prefix}.{k}"), x, out)),
        Value::Number(n) => {
            if let Some(f) = n.as_f64() {
                out.push(Parameter::float64(prefix, f));
            }
        }
        _ => {}
    }
}

/// The running runs' parameters in force, flattened.
async fn current(state: &Arc<AppState>) -> Vec<Parameter> {
    let mut out = Vec::new();
    let Ok(runs) = crate::services::runs::running_runs(state.store()).await else {
        return out;
    };
    for run in runs {
        if let Ok((_, p)) =
            crate::services::runs::current_params(state.store(), &run.id, None).await
        {
            let v: Value = serde_json::to_value::<&FollowerParams>(&p).unwrap_or(Value::Null);
            flatten(&run.id, &v, &mut out);
        }
    }
    out
}

/// A set request's numbers as one partial FollowerParams per run.
fn patches(params: &[Parameter]) -> HashMap<String, Value> {
    let mut by_run: HashMap<String, Value> = HashMap::new();
    for p in params {
        let Some(ParameterValue::Float64(x)) = &p.value else {
            continue;
        };
        let mut parts = p.name.split('.');
        let Some(run) = parts.next() else { continue };
        let path: Vec<&str> = parts.collect();
        let Some((last, parents)) = path.split_last() else {
            continue;
        };
        let mut node = by_run
            .entry(run.to_string())
            .or_insert_with(|| Value::Object(serde_json::Map::new()));
        for part in parents {
            node = &mut node[*part];
        }
        node[*last] = serde_json::json!(x);
    }
    by_run
}

impl ParameterHandler for LiveParameters {
    fn get(
        &self,
        _client: AnyClient,
        names: Vec<String>,
        _request_id: Option<String>,
        responder: GetParametersResponder,
    ) {
        let Some(state) = self.state.upgrade() else {
            responder.respond(Vec::new());
            return;
        };
        self.runtime.spawn(async move {
            let mut all = current(&state).await;
            if !names.is_empty() {
                all.retain(|p| names.contains(&p.name));
            }
            responder.respond(all);
        });
    }

    fn set(
        &self,
        client: AnyClient,
        parameters: Vec<Parameter>,
        _request_id: Option<String>,
        responder: SetParametersResponder,
    ) {
        let Some(state) = self.state.upgrade() else {
            responder.respond(Vec::new());
            return;
        };
        let id = client.id();
        let token = parameters.iter().find(|p| p.name == TOKEN_PARAMETER);
        if let Some(Parameter {
            value: Some(ParameterValue::String(t)),
            ..
        }) = token
        {
            let keys = [TOKEN_GUESS_KEY.to_string()];
            match crate::services::logins::admit(&state, &keys) {
                Err(e) => {
                    tracing::debug!(client = ?id, why = %e, "foxglove operator token not checked");
                }
                Ok(()) => {
                    let person = state.tokens().person(t);
                    let operator =
                        person.filter(|p| p.role >= crate::rules::tokens::Role::Operator);
                    crate::services::logins::checked(&state, &keys, operator.is_some());
                    if let Some(who) = operator
                        && let Ok(mut ops) = self.operators.lock()
                    {
                        ops.insert(id, who);
                        tracing::info!(client = ?id, "foxglove client gave an operator token");
                    }
                }
            }
        }
        let allowed = self.operators.lock().ok().and_then(|o| o.get(&id).cloned());
        let patches = patches(&parameters);
        self.runtime.spawn(async move {
            if let Some(who) = &allowed {
                for (run, patch) in patches {
                    if let Err(e) =
                        crate::services::runs::params::push_params(&state, &run, None, &patch, who).await
                    {
                        tracing::warn!(run = %run, error = %e, "foxglove parameter change refused");
                    }
                }
            } else if !patches.is_empty() {
                tracing::warn!(client = ?id, "foxglove parameters are read-only without an operator token");
            }
            // What is in force now, changed or not.
            let now = current(&state).await;
            let asked: Vec<&str> = parameters.iter().map(|p| p.name.as_str()).collect();
            responder.respond(now.into_iter().filter(|p| asked.contains(&p.name.as_str())).collect());
        });
    }
}
