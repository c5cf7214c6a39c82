//! The agent's link to the server (WebSocket, JSON): registration, lossy telemetry, and run
//! logs that are never lost: every record is appended to a spool file on disk first, sent
//! with its sequence number, and resent after any reconnect or restart until acknowledged.

use std::collections::{HashMap, VecDeque};
use std::io::Write;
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
    current_run: CurrentRun,
}

/// The run in progress, shared between the runtime and the uplink task.
type CurrentRun = std::sync::Arc<std::sync::Mutex<Option<String>>>;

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

/// What a spool file held at startup: its whole records, and what was torn off its end.
#[derive(Debug, Default, PartialEq)]
struct SpoolFile {
    records: Vec<SeqRecord>,
    /// The highest seq the file ever named: a torn last line's too, if it got that far, so
    /// no seq is given out twice.
    last_seq: Option<u64>,
    /// Bytes past the last whole line (a write cut short by a crash), dropped.
    torn_bytes: usize,
    /// Whole lines that did not parse, skipped.
    bad_lines: usize,
}

/// The seq a record line starts with (`{"seq":N,...`), even when the rest of it is torn off.
fn leading_seq(line: &[u8]) -> Option<u64> {
    let rest = line.strip_prefix(br#"{"seq":"#)?;
    let digits = rest.iter().take_while(|b| b.is_ascii_digit()).count();
    std::str::from_utf8(&rest[..digits]).ok()?.parse().ok()
}

/// Reads a spool file's bytes: whole lines are records; an unterminated tail is torn.
fn parse_spool(bytes: &[u8]) -> SpoolFile {
    let whole_len = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    let (whole, tail) = bytes.split_at(whole_len);
    let mut out = SpoolFile {
        torn_bytes: tail.len(),
        last_seq: leading_seq(tail),
        ..SpoolFile::default()
    };
    for line in whole.split(|&b| b == b'\n').filter(|l| !l.is_empty()) {
        match serde_json::from_slice::<SeqRecord>(line) {
            Ok(rec) => {
                out.last_seq = out.last_seq.max(Some(rec.seq));
                out.records.push(rec);
            }
            Err(_) => {
                out.bad_lines += 1;
                out.last_seq = out.last_seq.max(leading_seq(line));
            }
        }
    }
    out
}

/// Opens a stream's spool: reads what it holds, cuts a torn last line off (reported), keeps
/// what the server has not acknowledged, and makes it all durable before any is sent again.
/// Also returns the next seq to give out: past every seq the file or the server has seen.
fn open_spool(dir: &Path, run: &str, stream: StreamKind) -> std::io::Result<(Spool, u64)> {
    let (data, acked_path) = spool_paths(dir, run, stream);
    let acked: Option<u64> = std::fs::read_to_string(&acked_path)
        .ok()
        .and_then(|t| t.trim().parse().ok());
    let bytes = match std::fs::read(&data) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
        Err(e) => return Err(e),
    };
    let found = parse_spool(&bytes);
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&data)?;
    if found.torn_bytes > 0 {
        tracing::warn!(spool = %data.display(), torn_bytes = found.torn_bytes,
            seq = ?found.last_seq, "spool ends in a torn line (a write cut short); dropped");
        file.set_len((bytes.len() - found.torn_bytes) as u64)?;
    }
    if found.bad_lines > 0 {
        tracing::warn!(spool = %data.display(), lines = found.bad_lines, "spool lines that do not parse; skipped");
    }
    file.sync_data()?;
    let pending: VecDeque<SeqRecord> = found
        .records
        .into_iter()
        .filter(|r| acked.is_none_or(|a| r.seq > a))
        .collect();
    let next_seq = found.last_seq.max(acked).map_or(0, |s| s + 1);
    let last = pending.back().map(|r| r.seq);
    let spool = Spool {
        sync_handle: std::sync::Arc::new(file.try_clone()?),
        file,
        acked_path,
        acked,
        pending,
        sent: None,
        written: last,
        durable: last,
    };
    Ok((spool, next_seq))
}

/// Which (run, stream) spools exist in `dir`.
fn existing_spools(dir: &Path) -> Vec<(String, StreamKind)> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    entries
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let stem = name.strip_suffix(".jsonl")?.to_string();
            let (run, stream) = stem.rsplit_once('.')?;
            Some((run.to_string(), StreamKind::from_name(stream)?))
        })
        .collect()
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
    /// The server's addresses (its replicas), tried in turn.
    urls: Vec<String>,
    /// The one to try first: the last that answered.
    at: usize,
    spools: HashMap<(String, StreamKind), Spool>,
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
            if !flush_due && sp.pending.iter().filter(sendable).take(batch).count() < batch {
                continue;
            }
            let unsent: Vec<SeqRecord> = sp
                .pending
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
            t.spool_records = self.spools.values().map(|sp| sp.pending.len() as u64).sum();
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
                    while sp.pending.front().is_some_and(|r| r.seq <= upto) {
                        sp.pending.pop_front();
                    }
                    sp.acked = Some(sp.acked.map_or(upto, |a| a.max(upto)));
                    let _ = std::fs::write(&sp.acked_path, format!("{upto}\n"));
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
        if let Some(sp) = self.spools.get_mut(&key) {
            // The line is built whole and written with one call (the file is in append mode),
            // so a crash leaves it whole or torn at the end, never two records interleaved.
            let mut line = serde_json::to_vec(&rec).unwrap_or_default();
            line.push(b'\n');
            if let Err(e) = sp.file.write_all(&line) {
                tracing::error!(run = %key.0, error = %e, "spool write failed");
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
            // The local logs are the thesis's CSVs; raw scans and events live in the spool
            // and on the server only.
            RecordBody::Scan { .. } | RecordBody::Event { .. } => {}
        }
        if let Some(sp) = self.spools.get_mut(&key) {
            sp.written = Some(sp.written.map_or(rec.seq, |w| w.max(rec.seq)));
            sp.pending.push_back(rec);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use convoy_proto::wire::OdometryRecord;

    fn rec(seq: u64) -> SeqRecord {
        SeqRecord {
            seq,
            param_version: 1,
            body: RecordBody::Odometry {
                odometry: OdometryRecord {
                    time_s: 0.1,
                    pose: convoy_proto::Pose2::default(),
                    velocity_mps: 0.0,
                },
            },
        }
    }

    fn line(seq: u64) -> Vec<u8> {
        let mut l = serde_json::to_vec(&rec(seq)).unwrap_or_default();
        l.push(b'\n');
        l
    }

    #[test]
    fn a_torn_last_line_is_cut_off_and_its_seq_is_never_given_out_again() {
        let dir = std::env::temp_dir().join(format!("convoy-spool-torn-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
        let (data, _) = spool_paths(&dir, "run-1", StreamKind::Odometry);
        let mut bytes: Vec<u8> = (0..3).flat_map(line).collect();
        let torn = line(3);
        bytes.extend_from_slice(&torn[..torn.len() / 2]);
        std::fs::write(&data, &bytes).unwrap_or_else(|e| panic!("{e}"));

        let (spool, next) =
            open_spool(&dir, "run-1", StreamKind::Odometry).unwrap_or_else(|e| panic!("{e}"));
        let seqs: Vec<u64> = spool.pending.iter().map(|r| r.seq).collect();
        assert_eq!(seqs, [0, 1, 2]);
        assert_eq!(next, 4, "seq 3 was torn, but it was given out once");
        // The file was repaired: the next record lands on a line of its own.
        let mut file = spool.file;
        file.write_all(&line(4)).unwrap_or_else(|e| panic!("{e}"));
        let again = parse_spool(&std::fs::read(&data).unwrap_or_default());
        let seqs: Vec<u64> = again.records.iter().map(|r| r.seq).collect();
        assert_eq!(
            (seqs, again.torn_bytes, again.bad_lines),
            (vec![0, 1, 2, 4], 0, 0)
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_last_seq_counts_torn_and_unreadable_lines_too() {
        let f = parse_spool(&[line(0), line(1)].concat());
        assert_eq!(f.last_seq, Some(1));
        let torn = parse_spool(br#"{"seq":17,"param_ver"#);
        assert_eq!((torn.last_seq, torn.records.len()), (Some(17), 0));
        assert_eq!(parse_spool(b"").last_seq, None);
        assert_eq!(parse_spool(b"garbage").last_seq, None);
    }
}
