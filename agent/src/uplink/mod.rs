//! The agent's link to the server (WebSocket, JSON): registration, lossy telemetry, and run
//! logs that are never lost: every record is appended to a spool file on disk first, sent
//! with its sequence number, and resent after any reconnect or restart until acknowledged.

use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;
use std::time::Duration;

use convoy_proto::clock::unix_now_s;

use crate::logs::Logs;
use convoy_proto::wire::{
    AgentMsg, RecordBody, Role, SeqRecord, ServerMsg, StreamEnd, StreamKind, Telemetry,
};
use futures_util::{SinkExt, StreamExt};
use tokio::sync::mpsc;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

mod spool;

use spool::{EndsFile, Spool, existing_spools, open_spool, sync_spools};

/// What the server asks of the robot: its orders, as they came (acknowledgements and pings
/// are the uplink's own business and never reach the runtime).
pub type Control = ServerMsg;

/// How to reach the server.
#[derive(Debug, Clone)]
pub struct UplinkConfig {
    /// `ws://HOST:PORT` (the path `/api/agents/ws` is added).
    pub url: String,
    /// Other replicas of the same server, `ws://HOST:PORT` each: when a connection fails the
    /// next address is tried at once, and a round of failures waits out the backoff.
    pub also: Vec<String>,
    pub token: String,
    pub robot: String,
    pub role: Role,
    pub lidar: serde_json::Value,
    pub spool_dir: PathBuf,
}

#[derive(Debug, thiserror::Error)]
pub enum UplinkError {
    #[error("spool {0}: {1}")]
    Spool(String, std::io::Error),
    #[error("server URL {0}: {1}")]
    Url(String, String),
}

enum UpItem {
    Record {
        run: String,
        stream: StreamKind,
        rec: SeqRecord,
    },
    Telemetry(Telemetry),
    Msg(AgentMsg),
    /// The robot's part in `run` ended: the last seq of each of its streams.
    RunEnd {
        run: String,
        ends: Vec<StreamEnd>,
    },
}

/// Items queued from the loop to the uplink task. The task drains them to the spool file at
/// disk speed, network or not; past this (a stalled disk) records and messages wait in order
/// in [`Uplink`]'s overflow, never dropped, and the loop never waits. Telemetry is the
/// exception: latest wins, so a full queue drops it.
pub const ITEM_QUEUE: usize = 4096;
/// Orders from the server queued for the loop; the socket reader waits when it is full.
pub const CONTROL_QUEUE: usize = 256;

/// The runtime's end of the uplink.
#[derive(Debug)]
pub struct Uplink {
    tx: mpsc::Sender<UpItem>,
    /// What did not fit in the queue, oldest first.
    overflow: VecDeque<UpItem>,
    /// When the log last said the spool writer is behind.
    behind_said: Option<std::time::Instant>,
    pub control: mpsc::Receiver<Control>,
    next_seq: HashMap<(String, StreamKind), u64>,
    task: tokio::task::JoinHandle<()>,
    /// Since when the server has been unreachable (None while connected).
    down_since: std::sync::Arc<std::sync::Mutex<Option<std::time::Instant>>>,
    current_run: CurrentRun,
}

/// The run in progress, shared between the runtime and the uplink task.
type CurrentRun = std::sync::Arc<std::sync::Mutex<Option<String>>>;

impl std::fmt::Debug for UpItem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("UpItem")
    }
}

impl Uplink {
    /// Loads the spool and starts talking to the server in the background.
    /// `logs` are the local thesis-format logs: written here, right after the spool, so both
    /// hold the same records.
    pub fn start(cfg: UplinkConfig, logs: Logs) -> Result<Self, UplinkError> {
        std::fs::create_dir_all(&cfg.spool_dir)
            .map_err(|e| UplinkError::Spool(cfg.spool_dir.display().to_string(), e))?;
        let mut urls = Vec::new();
        for server in std::iter::once(&cfg.url).chain(&cfg.also) {
            let url = agent_socket_url(server);
            url.as_str()
                .into_client_request()
                .map_err(|e| UplinkError::Url(server.clone(), e.to_string()))?;
            urls.push(url);
        }
        let mut spools = HashMap::new();
        let mut next_seq = HashMap::new();
        for (run, stream) in existing_spools(&cfg.spool_dir) {
            let (sp, next) = open_spool(&cfg.spool_dir, &run, stream)
                .map_err(|e| UplinkError::Spool(run.clone(), e))?;
            next_seq.insert((run.clone(), stream), next);
            spools.insert((run, stream), sp);
        }
        let ends = spool::unstored_ends(&cfg.spool_dir, &next_seq);
        let (tx, rx) = mpsc::channel(ITEM_QUEUE);
        let (ctl_tx, control) = mpsc::channel(CONTROL_QUEUE);
        let down_since =
            std::sync::Arc::new(std::sync::Mutex::new(Some(std::time::Instant::now())));
        let current_run = CurrentRun::default();
        let task = tokio::spawn(
            UplinkTask {
                cfg,
                urls,
                at: 0,
                spools,
                ends,
                rx,
                control: ctl_tx,
                logs,
                down_since: down_since.clone(),
                telemetry: None,
                clock: convoy_proto::clock::ClockRate::default(),
                current_run: current_run.clone(),
                draining: false,
                queued_msgs: VecDeque::new(),
            }
            .run(),
        );
        Ok(Self {
            tx,
            overflow: VecDeque::new(),
            behind_said: None,
            control,
            next_seq,
            task,
            down_since,
            current_run,
        })
    }

    /// The run the robot is carrying out now (None when idle), told to the server in every
    /// hello.
    pub fn set_current_run(&self, run: Option<&str>) {
        if let Ok(mut r) = self.current_run.lock() {
            *r = run.map(String::from);
        }
    }

    /// The robot's part in `run` is over: no more records of it. The server is told the last
    /// seq of each stream, so it knows when the run's record is whole.
    pub fn end_run(&mut self, run: &str) {
        let ends = StreamKind::ALL
            .into_iter()
            .map(|stream| StreamEnd {
                stream,
                last_seq: self
                    .next_seq
                    .get(&(run.to_string(), stream))
                    .and_then(|n| n.checked_sub(1)),
            })
            .collect();
        self.push(UpItem::RunEnd {
            run: run.to_string(),
            ends,
        });
    }

    /// Queues a log record of `run`; it gets the next seq of its stream.
    pub fn record(&mut self, run: &str, stream: StreamKind, param_version: u32, body: RecordBody) {
        let seq = self.next_seq.entry((run.to_string(), stream)).or_insert(0);
        let rec = SeqRecord {
            seq: *seq,
            param_version,
            body,
        };
        *seq += 1;
        self.push(UpItem::Record {
            run: run.to_string(),
            stream,
            rec,
        });
    }

    /// The newest telemetry (older unsent telemetry is dropped, and so is this one if the
    /// queue is full).
    pub fn telemetry(&self, t: Telemetry) {
        let _ = self.tx.try_send(UpItem::Telemetry(t));
    }

    /// Queues a message for the server; it is sent in order, never dropped.
    pub fn send(&mut self, m: AgentMsg) {
        self.push(UpItem::Msg(m));
    }

    /// Queues an item without waiting, keeping the order: the overflow drains first.
    fn push(&mut self, item: UpItem) {
        self.overflow.push_back(item);
        self.flush_backlog();
    }

    /// Hands what waits in memory on to the spool writer, as far as its queue takes it.
    pub fn flush_backlog(&mut self) {
        use mpsc::error::TrySendError;
        while let Some(next) = self.overflow.pop_front() {
            match self.tx.try_send(next) {
                Ok(()) => {}
                Err(TrySendError::Full(next)) => {
                    // Said at most every ten seconds: a slow disk must not flood the log.
                    if self
                        .behind_said
                        .is_none_or(|t| t.elapsed() >= Duration::from_secs(10))
                    {
                        self.behind_said = Some(std::time::Instant::now());
                        tracing::warn!(
                            queue = ITEM_QUEUE,
                            waiting = self.overflow.len() + 1,
                            "the spool writer is behind; records wait in memory"
                        );
                    }
                    self.overflow.push_front(next);
                    return;
                }
                Err(TrySendError::Closed(_)) => {
                    self.overflow.clear();
                    return;
                }
            }
        }
    }

    /// Items waiting in memory for the spool writer (it fell behind the loop).
    pub fn backlog(&self) -> usize {
        self.overflow.len()
    }

    /// How long the server has been unreachable, if it is.
    pub fn disconnected_for(&self) -> Option<Duration> {
        self.down_since
            .lock()
            .ok()
            .and_then(|d| d.map(|t| t.elapsed()))
    }

    /// Gives queued messages and records up to `grace` to reach the server and be acknowledged;
    /// whatever is still unacknowledged stays in the spool for the next start.
    pub async fn close(self, grace: Duration) {
        let Self {
            tx, overflow, task, ..
        } = self;
        let abort = task.abort_handle();
        let drain = async move {
            for item in overflow {
                if tx.send(item).await.is_err() {
                    break;
                }
            }
            drop(tx);
            let _ = task.await;
        };
        if tokio::time::timeout(grace, drain).await.is_err() {
            abort.abort();
            tracing::warn!("uplink closed before everything was acknowledged; the spool keeps it");
        }
    }
}

/// The agent's WebSocket to the server.
pub type WsStream =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn connect(cfg: &UplinkConfig, url: &str) -> Option<WsStream> {
    open_socket(url, &cfg.token).await.ok()
}

/// The agent's WebSocket under the server's `ws://HOST:PORT`.
pub fn agent_socket_url(server: &str) -> String {
    format!("{}/api/agents/ws", server.trim_end_matches('/'))
}

/// Why the agent's WebSocket could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum SocketError {
    /// The server answered the upgrade with this HTTP status (401: the token).
    #[error("the server refused with HTTP {0}")]
    Refused(u16),
    #[error("{0}")]
    Unreachable(String),
}

/// Opens the agent's WebSocket at `url` with the token as a bearer header (3 s at most).
pub async fn open_socket(url: &str, token: &str) -> Result<WsStream, SocketError> {
    let mut req = url
        .into_client_request()
        .map_err(|e| SocketError::Unreachable(e.to_string()))?;
    let auth = format!("Bearer {token}")
        .parse()
        .map_err(|_| SocketError::Unreachable("the token is not a valid header value".into()))?;
    req.headers_mut().insert("authorization", auth);
    let connecting = tokio_tungstenite::connect_async_with_config(req, Some(ws_config()), true);
    match tokio::time::timeout(Duration::from_secs(3), connecting).await {
        Err(_) => Err(SocketError::Unreachable("no answer within 3 s".into())),
        Ok(Err(tokio_tungstenite::tungstenite::Error::Http(r))) => {
            Err(SocketError::Refused(r.status().as_u16()))
        }
        Ok(Err(e)) => Err(SocketError::Unreachable(e.to_string())),
        Ok(Ok((ws, _))) => Ok(ws),
    }
}

/// The longest message the server may send (a start with its route is a few KB); a longer
/// one fails the connection, which is then made again.
pub const SERVER_MESSAGE_MAX_BYTES: usize = 1024 * 1024;

/// Bytes read from the socket at a time. The server's messages are small (an e-stop 16 B,
/// an acknowledgement ~60 B, a start with its route a few KB, which grows the buffer and
/// takes several reads); tungstenite zeroes this much on every read, including the one that
/// finds nothing more: with tungstenite's default of 128 KiB, memset was a third of the bench's
/// load agents' CPU samples (`perf`, 1000 agents at 0.2 Hz), and each held 128 KiB.
pub const READ_BUFFER_BYTES: usize = 2 * 1024;

/// The uplink's WebSocket settings (also the bench's load agents', which stand in for it).
pub fn ws_config() -> tokio_tungstenite::tungstenite::protocol::WebSocketConfig {
    tokio_tungstenite::tungstenite::protocol::WebSocketConfig::default()
        .max_message_size(Some(SERVER_MESSAGE_MAX_BYTES))
        .max_frame_size(Some(SERVER_MESSAGE_MAX_BYTES))
        .read_buffer_size(READ_BUFFER_BYTES)
}

async fn delayed_connect(cfg: &UplinkConfig, url: &str, delay: Duration) -> Option<WsStream> {
    tokio::time::sleep(delay).await;
    connect(cfg, url).await
}

fn text(m: &AgentMsg) -> Message {
    Message::Text(serde_json::to_string(m).unwrap_or_default().into())
}

/// Records sent and not yet acknowledged, at most, in batches of the stream
/// ([`StreamKind::batch_len`]): past it the uplink waits for acknowledgements, or for the
/// server to ask again.
const WINDOW_BATCHES: usize = 5;

type WsSink = futures_util::stream::SplitSink<WsStream, Message>;

/// Why the connection ended.
enum Ended {
    /// The socket failed: reconnect.
    Lost,
    /// Everything was sent and acknowledged after the runtime closed: stop.
    Drained,
}

/// The uplink task's state: the spools, what waits to be sent, and the way to the runtime.
struct UplinkTask {
    cfg: UplinkConfig,
    /// The server's addresses (its replicas), tried in turn.
    urls: Vec<String>,
    /// The one to try first: the last that answered.
    at: usize,
    spools: HashMap<(String, StreamKind), Spool>,
    /// The record ends of runs the server has not confirmed yet, sent on every connection.
    ends: HashMap<String, Vec<StreamEnd>>,
    rx: mpsc::Receiver<UpItem>,
    control: mpsc::Sender<Control>,
    logs: Logs,
    down_since: std::sync::Arc<std::sync::Mutex<Option<std::time::Instant>>>,
    /// The newest telemetry not yet sent.
    telemetry: Option<Telemetry>,
    /// How fast the robot's clock runs, from the telemetry's robot times (sent with it).
    clock: convoy_proto::clock::ClockRate,
    /// The run the robot is carrying out, for the hello.
    current_run: CurrentRun,
    /// Set once the runtime has closed: send what is left, wait for the acks, then stop.
    draining: bool,
    queued_msgs: VecDeque<AgentMsg>,
}

impl UplinkTask {
    /// Connects (spooling meanwhile), then serves the connection, until the runtime has
    /// closed and everything is acknowledged.
    async fn run(mut self) {
        let mut backoff = Duration::from_millis(100);
        loop {
            self.set_down(true);
            let Some(ws) = self.connect(&mut backoff).await else {
                return;
            };
            backoff = Duration::from_millis(100);
            if let Ended::Drained = self.connected(ws).await {
                return;
            }
        }
    }

    fn set_down(&self, down: bool) {
        if let Ok(mut d) = self.down_since.lock() {
            *d = if down {
                Some(d.unwrap_or_else(std::time::Instant::now))
            } else {
                None
            };
        }
    }

    /// Disconnected: keeps spooling while connection attempts run alongside, with backoff.
    /// None once the runtime has closed.
    async fn connect(&mut self, backoff: &mut Duration) -> Option<WsStream> {
        // The attempts hold their own copy, so the spool can be written meanwhile.
        let (cfg, urls) = (self.cfg.clone(), self.urls.clone());
        let mut at = self.at % urls.len().max(1);
        let mut failed = 0usize;
        let mut attempt = Box::pin(delayed_connect(&cfg, &urls[at], Duration::ZERO));
        loop {
            tokio::select! {
                item = self.rx.recv() => self.absorb(item?),
                ws = &mut attempt => match ws {
                    Some(ws) => {
                        if at != self.at {
                            tracing::info!(server = %urls[at], "connected to another of the server's addresses");
                        }
                        self.at = at;
                        return Some(ws);
                    }
                    None => {
                        failed += 1;
                        at = (at + 1) % urls.len();
                        // The next address at once; after a round of failures, the backoff.
                        let delay = if failed.is_multiple_of(urls.len()) {
                            let d = *backoff;
                            *backoff = (*backoff * 2).min(Duration::from_secs(2));
                            d
                        } else {
                            Duration::ZERO
                        };
                        attempt = Box::pin(delayed_connect(&cfg, &urls[at], delay));
                    }
                },
            }
        }
    }

    /// One connection: hello, then records in batches, messages and telemetry, until it fails
    /// or everything is drained.
    async fn connected(&mut self, ws: WsStream) -> Ended {
        let (mut sink, mut stream) = ws.split();
        let hello = AgentMsg::Hello {
            robot: self.cfg.robot.clone(),
            role: self.cfg.role,
            version: env!("CARGO_PKG_VERSION").into(),
            lidar: self.cfg.lidar.clone(),
            run: self.current_run.lock().ok().and_then(|r| r.clone()),
        };
        if sink.send(text(&hello)).await.is_err() {
            return Ended::Lost;
        }
        self.set_down(false);
        for sp in self.spools.values_mut() {
            sp.sent = sp.acked;
        }
        for (run, ends) in &self.ends {
            self.queued_msgs.push_back(AgentMsg::RecordEnds {
                run: run.clone(),
                ends: ends.clone(),
            });
        }
        let mut tick = tokio::time::interval(Duration::from_millis(100));
        // Records go out in batches, at most every 100 ms (sooner when a batch is full).
        let mut flush_due = true;
        loop {
            if self.send_pending(&mut sink, flush_due).await.is_err() {
                return Ended::Lost;
            }
            flush_due = false;
            let drained =
                self.queued_msgs.is_empty() && self.spools.values().all(Spool::is_drained);
            if self.draining && drained {
                return Ended::Drained;
            }
            tokio::select! {
                item = self.rx.recv(), if !self.draining => match item {
                    Some(i) => self.absorb(i),
                    None => {
                        self.draining = true;
                        flush_due = true;
                    }
                },
                msg = stream.next() => {
                    let Some(Ok(msg)) = msg else { return Ended::Lost };
                    let Message::Text(t) = msg else { continue };
                    // Bad input changes nothing.
                    let Ok(m) = serde_json::from_str::<ServerMsg>(&t) else { continue };
                    self.on_server(m).await;
                }
                _ = tick.tick() => flush_due = true,
            }
        }
    }

    /// Sends what is due: queued messages, then durable unsent records (every spool on a
    /// flush tick, a spool with a full batch at once), then the newest telemetry.
    async fn send_pending(&mut self, sink: &mut WsSink, flush_due: bool) -> Result<(), ()> {
        if flush_due {
            sync_spools(&mut self.spools).await;
        }
        while let Some(m) = self.queued_msgs.pop_front() {
            if sink.send(text(&m)).await.is_err() {
                self.queued_msgs.push_front(m);
                return Err(());
            }
        }
        for ((run, stream), sp) in self.spools.iter_mut() {
            let sendable = |r: &&SeqRecord| {
                sp.sent.is_none_or(|s| r.seq > s) && sp.durable.is_some_and(|d| r.seq <= d)
            };
            // At most a window of records waits for its acknowledgement: a server holding this
            // agent to its ceiling is not sent more than it will take.
            let next_unsent = sp.sent.map_or(0, |s| s + 1);
            let next_unacked = sp.acked.map_or(0, |a| a + 1);
            let in_flight = next_unsent.saturating_sub(next_unacked);
            let batch = stream.batch_len();
            if in_flight >= (WINDOW_BATCHES * batch) as u64 {
                continue;
            }
            // A full batch goes at once (a backlog after a reconnect drains fast).
            if !flush_due && sp.pending().iter().filter(sendable).take(batch).count() < batch {
                continue;
            }
            let unsent: Vec<SeqRecord> = sp
                .pending()
                .iter()
                .filter(sendable)
                .take(batch)
                .cloned()
                .collect();
            if let Some(last) = unsent.last().map(|r| r.seq) {
                let msg = AgentMsg::Records {
                    run: run.clone(),
                    stream: *stream,
                    records: unsent,
                };
                sink.send(text(&msg)).await.map_err(|_| ())?;
                sp.sent = Some(last);
            }
        }
        if flush_due && let Some(mut t) = self.telemetry.take() {
            t.spool_records = self.spools.values().map(Spool::unacked).sum();
            t.clock_rate = self.clock.rate();
            let msg = AgentMsg::Telemetry { telemetry: t };
            sink.send(text(&msg)).await.map_err(|_| ())?;
        }
        Ok(())
    }

    /// A message from the server: acknowledgements trim the spools, pings are answered, orders
    /// go to the runtime (waiting while its queue is full).
    async fn on_server(&mut self, m: ServerMsg) {
        match m {
            ServerMsg::Ack { run, stream, upto } => {
                if let Some(sp) = self.spools.get_mut(&(run, stream)) {
                    sp.ack(upto);
                }
            }
            ServerMsg::Resend { run, stream, from } => {
                // Sent again from `from` on the next flush; what is acknowledged is gone.
                if let Some(sp) = self.spools.get_mut(&(run.clone(), stream)) {
                    let before = from.checked_sub(1).max(sp.acked);
                    // Only ever back: what was not sent yet goes out anyway.
                    if let Some(sent) = sp.sent
                        && before.is_none_or(|b| b < sent)
                    {
                        sp.sent = before;
                    }
                    tracing::info!(run = %run, stream = stream.as_str(), from, "server asked to resend");
                }
            }
            ServerMsg::EndsStored { run } => {
                if let Some(ends) = self.ends.remove(&run) {
                    let file = EndsFile {
                        run,
                        ends,
                        stored: true,
                    };
                    if let Err(e) = spool::write_ends(&self.cfg.spool_dir, &file) {
                        tracing::warn!(run = %file.run, error = %e, "cannot note the record ends as stored");
                    }
                }
            }
            ServerMsg::Ping { id, .. } => {
                let pong = AgentMsg::Pong {
                    id,
                    agent_time_s: unix_now_s(),
                };
                self.queued_msgs.push_back(pong);
            }
            order => {
                let _ = self.control.send(order).await;
            }
        }
    }

    /// Takes one item from the runtime: records go to disk before anything else.
    fn absorb(&mut self, item: UpItem) {
        match item {
            UpItem::Record { run, stream, rec } => self.spool(run, stream, rec),
            UpItem::Telemetry(t) => {
                if let Some(robot_s) = t.robot_time_s {
                    self.clock
                        .observe(robot_s, convoy_proto::clock::unix_now_s());
                }
                self.telemetry = Some(t);
            }
            UpItem::Msg(m) => self.queued_msgs.push_back(m),
            UpItem::RunEnd { run, ends } => {
                let file = EndsFile {
                    run,
                    ends,
                    stored: false,
                };
                if let Err(e) = spool::write_ends(&self.cfg.spool_dir, &file) {
                    tracing::error!(run = %file.run, error = %e, "cannot write the record ends; they are sent anyway");
                }
                self.queued_msgs.push_back(AgentMsg::RecordEnds {
                    run: file.run.clone(),
                    ends: file.ends.clone(),
                });
                self.ends.insert(file.run, file.ends);
            }
        }
    }

    /// Appends a record to its spool file (fsynced on the next flush tick) and the local logs.
    fn spool(&mut self, run: String, stream: StreamKind, rec: SeqRecord) {
        let key = (run, stream);
        if !self.spools.contains_key(&key) {
            match open_spool(&self.cfg.spool_dir, &key.0, stream) {
                Ok((sp, _)) => {
                    self.spools.insert(key.clone(), sp);
                }
                Err(e) => {
                    tracing::error!(spool = %self.cfg.spool_dir.display(), error = %e, run = %key.0, seq = rec.seq, "spool cannot be opened; record not kept");
                }
            }
        }
        match &rec.body {
            RecordBody::Step { step } => self.logs.record(step),
            RecordBody::Odometry { odometry: o } => {
                self.logs.odometry(&convoy_proto::smrcl::OdoSample {
                    time_s: o.time_s,
                    pose: o.pose,
                    velocity_mps: o.velocity_mps,
                });
            }
            // The local logs are the thesis's CSVs; raw scans, events and operator commands
            // live in the spool and on the server only.
            RecordBody::Scan { .. } | RecordBody::Event { .. } | RecordBody::Teleop { .. } => {}
        }
        if let Some(sp) = self.spools.get_mut(&key)
            && let Err(e) = sp.append(rec)
        {
            tracing::error!(run = %key.0, error = %e, "spool write failed");
        }
    }
}
