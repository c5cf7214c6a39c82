//! The agent's link to the server (WebSocket, JSON): registration, lossy telemetry, and run
//! logs that are never lost: every record is appended to a spool file on disk first, sent
//! with its sequence number, and resent after any reconnect or restart until acknowledged.

use std::collections::{HashMap, VecDeque};
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::time::Duration;

use convoy_proto::clock::unix_now_s;

use crate::logs::Logs;
use convoy_proto::wire::{AgentMsg, RecordBody, Role, SeqRecord, ServerMsg, StreamKind, Telemetry};
use futures_util::{SinkExt, StreamExt};
use tokio::sync::mpsc;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

/// What the server asks of the robot: its orders, as they came (acknowledgements and pings
/// are the uplink's own business and never reach the runtime).
pub type Control = ServerMsg;

/// How to reach the server.
#[derive(Debug, Clone)]
pub struct UplinkConfig {
    /// `ws://HOST:PORT` (the path `/api/agents/ws` is added).
    pub url: String,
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
    pub control: mpsc::Receiver<Control>,
    next_seq: HashMap<(String, StreamKind), u64>,
    task: tokio::task::JoinHandle<()>,
    /// Since when the server has been unreachable (None while connected).
    down_since: std::sync::Arc<std::sync::Mutex<Option<std::time::Instant>>>,
}

impl std::fmt::Debug for UpItem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("UpItem")
    }
}

fn stream_name(s: StreamKind) -> &'static str {
    s.as_str()
}

/// One stream's spool: an append-only JSONL file and the acknowledged watermark.
struct Spool {
    file: std::fs::File,
    /// The same file, shared with the blocking thread that fsyncs it.
    sync_handle: std::sync::Arc<std::fs::File>,
    acked_path: PathBuf,
    acked: Option<u64>,
    pending: VecDeque<SeqRecord>,
    /// Highest seq sent on the current connection.
    sent: Option<u64>,
    /// Highest seq written to the file, and highest known to be on the disk (fsynced). Only
    /// durable records are sent, so whatever the server acknowledged, the agent could resend.
    written: Option<u64>,
    durable: Option<u64>,
}

fn spool_paths(dir: &Path, run: &str, stream: StreamKind) -> (PathBuf, PathBuf) {
    let safe: String = run
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    (
        dir.join(format!("{safe}.{}.jsonl", stream_name(stream))),
        dir.join(format!("{safe}.{}.acked", stream_name(stream))),
    )
}

fn open_spool(dir: &Path, run: &str, stream: StreamKind) -> std::io::Result<Spool> {
    let (data, acked_path) = spool_paths(dir, run, stream);
    let acked = std::fs::read_to_string(&acked_path)
        .ok()
        .and_then(|t| t.trim().parse().ok());
    let mut pending = VecDeque::new();
    if let Ok(f) = std::fs::File::open(&data) {
        for line in std::io::BufReader::new(f).lines() {
            // A torn last line (crash mid-write) is skipped; its record is re-made by nobody,
            // but it was never sent either, so the server has no hole past what it acknowledged.
            if let Ok(rec) = serde_json::from_str::<SeqRecord>(&line?)
                && acked.is_none_or(|a| rec.seq > a)
            {
                pending.push_back(rec);
            }
        }
    }
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&data)?;
    // What survived a restart is made durable before any of it is sent again.
    file.sync_data()?;
    let last = pending.back().map(|r| r.seq);
    Ok(Spool {
        sync_handle: std::sync::Arc::new(file.try_clone()?),
        file,
        acked_path,
        acked,
        pending,
        sent: None,
        written: last,
        durable: last,
    })
}

/// Which (run, stream) spools exist in `dir`, with their last seq.
fn existing_spools(dir: &Path) -> Vec<(String, StreamKind, Option<u64>)> {
    let mut out = Vec::new();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return out;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(stem) = name.strip_suffix(".jsonl") else {
            continue;
        };
        let (run, stream) = match stem.rsplit_once('.') {
            Some((r, "step")) => (r, StreamKind::Step),
            Some((r, "odometry")) => (r, StreamKind::Odometry),
            _ => continue,
        };
        let last = std::fs::File::open(e.path()).ok().and_then(|f| {
            std::io::BufReader::new(f)
                .lines()
                .map_while(Result::ok)
                .filter_map(|l| serde_json::from_str::<SeqRecord>(&l).ok())
                .map(|r| r.seq)
                .max()
        });
        out.push((run.to_string(), stream, last));
    }
    out
}

impl Uplink {
    /// Loads the spool and starts talking to the server in the background.
    /// `logs` are the local thesis-format logs: written here, right after the spool, so both
    /// hold the same records.
    pub fn start(cfg: UplinkConfig, logs: Logs) -> Result<Self, UplinkError> {
        std::fs::create_dir_all(&cfg.spool_dir)
            .map_err(|e| UplinkError::Spool(cfg.spool_dir.display().to_string(), e))?;
        let url = format!("{}/api/agents/ws", cfg.url.trim_end_matches('/'));
        url.as_str()
            .into_client_request()
            .map_err(|e| UplinkError::Url(cfg.url.clone(), e.to_string()))?;
        let mut spools = HashMap::new();
        let mut next_seq = HashMap::new();
        for (run, stream, last) in existing_spools(&cfg.spool_dir) {
            let sp = open_spool(&cfg.spool_dir, &run, stream)
                .map_err(|e| UplinkError::Spool(run.clone(), e))?;
            next_seq.insert((run.clone(), stream), last.map_or(0, |l| l + 1));
            spools.insert((run, stream), sp);
        }
        let (tx, rx) = mpsc::channel(ITEM_QUEUE);
        let (ctl_tx, control) = mpsc::channel(CONTROL_QUEUE);
        let down_since =
            std::sync::Arc::new(std::sync::Mutex::new(Some(std::time::Instant::now())));
        let task = tokio::spawn(
            UplinkTask {
                cfg,
                url,
                spools,
                rx,
                control: ctl_tx,
                logs,
                down_since: down_since.clone(),
                telemetry: None,
                draining: false,
                queued_msgs: VecDeque::new(),
            }
            .run(),
        );
        Ok(Self {
            tx,
            overflow: VecDeque::new(),
            control,
            next_seq,
            task,
            down_since,
        })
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
        use mpsc::error::TrySendError;
        self.overflow.push_back(item);
        while let Some(next) = self.overflow.pop_front() {
            match self.tx.try_send(next) {
                Ok(()) => {}
                Err(TrySendError::Full(next)) => {
                    if self.overflow.is_empty() {
                        tracing::warn!(
                            queue = ITEM_QUEUE,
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

type WsStream =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn connect(cfg: &UplinkConfig, url: &str) -> Option<WsStream> {
    let mut req = url.into_client_request().ok()?;
    let auth = format!("Bearer {}", cfg.token).parse().ok()?;
    req.headers_mut().insert("authorization", auth);
    let (ws, _) = tokio::time::timeout(
        Duration::from_secs(3),
        tokio_tungstenite::connect_async_with_config(req, None, true),
    )
    .await
    .ok()?
    .ok()?;
    Some(ws)
}

async fn delayed_connect(cfg: &UplinkConfig, url: &str, delay: Duration) -> Option<WsStream> {
    tokio::time::sleep(delay).await;
    connect(cfg, url).await
}

fn text(m: &AgentMsg) -> Message {
    Message::Text(serde_json::to_string(m).unwrap_or_default().into())
}

/// Records per message.
const BATCH: usize = 200;

/// Makes every record written so far durable (fsync) on a blocking thread, so neither the
/// uplink's socket nor the control loop waits on the disk. Called once per flush tick (100 ms):
/// that is the batch interval of the fsyncs.
async fn sync_spools(spools: &mut HashMap<(String, StreamKind), Spool>) {
    let dirty: Vec<((String, StreamKind), std::sync::Arc<std::fs::File>, u64)> = spools
        .iter()
        .filter(|(_, sp)| sp.written > sp.durable)
        .filter_map(|(k, sp)| Some((k.clone(), sp.sync_handle.clone(), sp.written?)))
        .collect();
    if dirty.is_empty() {
        return;
    }
    let synced = tokio::task::spawn_blocking(move || {
        dirty
            .into_iter()
            .filter_map(|(k, f, upto)| match f.sync_data() {
                Ok(()) => Some((k, upto)),
                Err(e) => {
                    tracing::error!(run = %k.0, error = %e, "spool fsync failed; its records wait");
                    None
                }
            })
            .collect::<Vec<_>>()
    })
    .await
    .unwrap_or_default();
    for (k, upto) in synced {
        if let Some(sp) = spools.get_mut(&k) {
            sp.durable = Some(upto);
        }
    }
}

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
    url: String,
    spools: HashMap<(String, StreamKind), Spool>,
    rx: mpsc::Receiver<UpItem>,
    control: mpsc::Sender<Control>,
    logs: Logs,
    down_since: std::sync::Arc<std::sync::Mutex<Option<std::time::Instant>>>,
    /// The newest telemetry not yet sent.
    telemetry: Option<Telemetry>,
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
        let (cfg, url) = (self.cfg.clone(), self.url.clone());
        let mut attempt = Box::pin(delayed_connect(&cfg, &url, Duration::ZERO));
        loop {
            tokio::select! {
                item = self.rx.recv() => self.absorb(item?),
                ws = &mut attempt => match ws {
                    Some(ws) => return Some(ws),
                    None => {
                        attempt = Box::pin(delayed_connect(&cfg, &url, *backoff));
                        *backoff = (*backoff * 2).min(Duration::from_secs(2));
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
        };
        if sink.send(text(&hello)).await.is_err() {
            return Ended::Lost;
        }
        self.set_down(false);
        for sp in self.spools.values_mut() {
            sp.sent = sp.acked;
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
                self.queued_msgs.is_empty() && self.spools.values().all(|sp| sp.pending.is_empty());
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
            // A full batch goes at once (a backlog after a reconnect drains fast).
            if !flush_due && sp.pending.iter().filter(sendable).take(BATCH).count() < BATCH {
                continue;
            }
            let unsent: Vec<SeqRecord> = sp
                .pending
                .iter()
                .filter(sendable)
                .take(BATCH)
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
        if flush_due && let Some(t) = self.telemetry.take() {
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
                    while sp.pending.front().is_some_and(|r| r.seq <= upto) {
                        sp.pending.pop_front();
                    }
                    sp.acked = Some(sp.acked.map_or(upto, |a| a.max(upto)));
                    let _ = std::fs::write(&sp.acked_path, format!("{upto}\n"));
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
            UpItem::Telemetry(t) => self.telemetry = Some(t),
            UpItem::Msg(m) => self.queued_msgs.push_back(m),
        }
    }

    /// Appends a record to its spool file (fsynced on the next flush tick) and the local logs.
    fn spool(&mut self, run: String, stream: StreamKind, rec: SeqRecord) {
        let key = (run, stream);
        if !self.spools.contains_key(&key) {
            match open_spool(&self.cfg.spool_dir, &key.0, stream) {
                Ok(sp) => {
                    self.spools.insert(key.clone(), sp);
                }
                Err(e) => {
                    tracing::error!(spool = %self.cfg.spool_dir.display(), error = %e, run = %key.0, seq = rec.seq, "spool cannot be opened; record not kept");
                }
            }
        }
        if let Some(sp) = self.spools.get_mut(&key) {
            let line = serde_json::to_string(&rec).unwrap_or_default();
            if writeln!(sp.file, "{line}")
                .and_then(|()| sp.file.flush())
                .is_err()
            {
                tracing::error!(run = %key.0, "spool write failed");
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
        }
        if let Some(sp) = self.spools.get_mut(&key) {
            sp.written = Some(sp.written.map_or(rec.seq, |w| w.max(rec.seq)));
            sp.pending.push_back(rec);
        }
    }
}
