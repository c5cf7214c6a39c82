//! The agent's link to the server (WebSocket, JSON): registration, lossy telemetry, and run
//! logs that are never lost: every record is appended to a spool file on disk first, sent
//! with its sequence number, and resent after any reconnect or restart until acknowledged.

use std::collections::{HashMap, VecDeque};
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::time::Duration;

use convoy_proto::FollowerParams;
use convoy_proto::clock::unix_now_s;

use crate::logs::Logs;
use convoy_proto::wire::{AgentMsg, RecordBody, Role, SeqRecord, ServerMsg, StreamKind, Telemetry};
use futures_util::{SinkExt, StreamExt};
use tokio::sync::mpsc;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

/// What the server asks of the robot.
#[derive(Debug, Clone, PartialEq)]
pub enum Control {
    Start {
        run: String,
        role: Role,
        route: Option<String>,
        params: FollowerParams,
        version: u32,
        resume: bool,
    },
    Params {
        run: String,
        version: u32,
        params: FollowerParams,
    },
    Stop {
        run: String,
    },
    EStop,
    /// Send decimated scans (on) or stop sending them.
    Beams {
        on: bool,
    },
    /// The robot ahead's speed as the server relayed it.
    AheadSpeed {
        speed_mps: f64,
        commanded: bool,
    },
}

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
        let task = tokio::spawn(uplink_task(
            cfg,
            url,
            spools,
            rx,
            ctl_tx,
            logs,
            down_since.clone(),
        ));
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

async fn uplink_task(
    cfg: UplinkConfig,
    url: String,
    mut spools: HashMap<(String, StreamKind), Spool>,
    mut rx: mpsc::Receiver<UpItem>,
    control: mpsc::Sender<Control>,
    mut logs: Logs,
    down_since: std::sync::Arc<std::sync::Mutex<Option<std::time::Instant>>>,
) {
    let set_down = |down: bool| {
        if let Ok(mut d) = down_since.lock() {
            *d = if down {
                Some(d.unwrap_or_else(std::time::Instant::now))
            } else {
                None
            };
        }
    };
    let mut backoff = Duration::from_millis(100);
    let mut telemetry: Option<Telemetry> = None;
    // Set once the runtime has closed: send what is left, wait for the acks, then stop.
    let mut draining = false;
    let mut queued_msgs: VecDeque<AgentMsg> = VecDeque::new();
    loop {
        set_down(true);
        // Disconnected: keep spooling while a connection attempt runs alongside.
        let mut attempt = Box::pin(delayed_connect(&cfg, &url, Duration::ZERO));
        let ws = loop {
            tokio::select! {
                item = rx.recv() => match item {
                    Some(i) => absorb(&cfg, &mut spools, &mut logs, &mut telemetry, &mut queued_msgs, i),
                    None => return,
                },
                ws = &mut attempt => match ws {
                    Some(ws) => break ws,
                    None => {
                        attempt = Box::pin(delayed_connect(&cfg, &url, backoff));
                        backoff = (backoff * 2).min(Duration::from_secs(2));
                    }
                },
            }
        };
        backoff = Duration::from_millis(100);
        let (mut sink, mut stream) = ws.split();
        let hello = AgentMsg::Hello {
            robot: cfg.robot.clone(),
            role: cfg.role,
            version: env!("CARGO_PKG_VERSION").into(),
            lidar: cfg.lidar.clone(),
        };
        if sink.send(text(&hello)).await.is_err() {
            continue;
        }
        set_down(false);
        for sp in spools.values_mut() {
            sp.sent = sp.acked;
        }
        let mut tick = tokio::time::interval(Duration::from_millis(100));
        // Records go out in batches, at most every 100 ms (sooner when a batch is full).
        let mut flush_due = true;
        'connected: loop {
            if flush_due {
                sync_spools(&mut spools).await;
            }
            // Everything not yet sent on this connection goes out, oldest first.
            while let Some(m) = queued_msgs.pop_front() {
                if sink.send(text(&m)).await.is_err() {
                    queued_msgs.push_front(m);
                    break 'connected;
                }
            }
            for ((run, stream), sp) in spools.iter_mut() {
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
                    if sink.send(text(&msg)).await.is_err() {
                        break 'connected;
                    }
                    sp.sent = Some(last);
                }
            }
            if flush_due
                && let Some(t) = telemetry.take()
                && sink
                    .send(text(&AgentMsg::Telemetry { telemetry: t }))
                    .await
                    .is_err()
            {
                break 'connected;
            }
            flush_due = false;
            if draining && queued_msgs.is_empty() && spools.values().all(|sp| sp.pending.is_empty())
            {
                return;
            }
            tokio::select! {
                item = rx.recv(), if !draining => match item {
                    Some(i) => absorb(&cfg, &mut spools, &mut logs, &mut telemetry, &mut queued_msgs, i),
                    None => {
                        draining = true;
                        flush_due = true;
                    }
                },
                msg = stream.next() => {
                    let Some(Ok(msg)) = msg else { break 'connected };
                    let Message::Text(t) = msg else { continue };
                    let Ok(m) = serde_json::from_str::<ServerMsg>(&t) else { continue };
                    match m {
                        ServerMsg::Ack { run, stream, upto } => {
                            if let Some(sp) = spools.get_mut(&(run, stream)) {
                                while sp.pending.front().is_some_and(|r| r.seq <= upto) {
                                    sp.pending.pop_front();
                                }
                                sp.acked = Some(sp.acked.map_or(upto, |a| a.max(upto)));
                                let _ = std::fs::write(&sp.acked_path, format!("{upto}\n"));
                            }
                        }
                        ServerMsg::Ping { id, .. } => {
                            queued_msgs.push_back(AgentMsg::Pong { id, agent_time_s: unix_now_s() });
                        }
                        ServerMsg::StartRun { run, role, route, params, version, resume } => {
                            let _ = control.send(Control::Start { run, role, route, params, version, resume }).await;
                        }
                        ServerMsg::Params { run, version, params } => {
                            let _ = control.send(Control::Params { run, version, params }).await;
                        }
                        ServerMsg::StopRun { run } => {
                            let _ = control.send(Control::Stop { run }).await;
                        }
                        ServerMsg::EStop => {
                            let _ = control.send(Control::EStop).await;
                        }
                        ServerMsg::Beams { on } => {
                            let _ = control.send(Control::Beams { on }).await;
                        }
                        ServerMsg::AheadSpeed { speed_mps, commanded } => {
                            let _ = control.send(Control::AheadSpeed { speed_mps, commanded }).await;
                        }
                    }
                }
                _ = tick.tick() => flush_due = true,
            }
        }
    }
}

/// Takes one item from the runtime: records go to disk before anything else.
fn absorb(
    cfg: &UplinkConfig,
    spools: &mut HashMap<(String, StreamKind), Spool>,
    logs: &mut Logs,
    telemetry: &mut Option<Telemetry>,
    msgs: &mut VecDeque<AgentMsg>,
    item: UpItem,
) {
    match item {
        UpItem::Record { run, stream, rec } => {
            let key = (run.clone(), stream);
            if !spools.contains_key(&key) {
                match open_spool(&cfg.spool_dir, &run, stream) {
                    Ok(sp) => {
                        spools.insert(key.clone(), sp);
                    }
                    Err(e) => {
                        tracing::error!(spool = %cfg.spool_dir.display(), error = %e, run = %run, seq = rec.seq, "spool cannot be opened; record not kept");
                    }
                }
            }
            if let Some(sp) = spools.get_mut(&key) {
                let line = serde_json::to_string(&rec).unwrap_or_default();
                if writeln!(sp.file, "{line}")
                    .and_then(|()| sp.file.flush())
                    .is_err()
                {
                    tracing::error!(run = %run, "spool write failed");
                }
            }
            match &rec.body {
                RecordBody::Step { step } => logs.record(step),
                RecordBody::Odometry { odometry: o } => {
                    logs.odometry(&convoy_proto::smrcl::OdoSample {
                        time_s: o.time_s,
                        pose: o.pose,
                        velocity_mps: o.velocity_mps,
                    });
                }
            }
            if let Some(sp) = spools.get_mut(&key) {
                sp.written = Some(sp.written.map_or(rec.seq, |w| w.max(rec.seq)));
                sp.pending.push_back(rec);
            }
        }
        UpItem::Telemetry(t) => *telemetry = Some(t),
        UpItem::Msg(m) => msgs.push_back(m),
    }
}
