//! Virtual devices: per robot a URG-04LX on a pseudo-terminal (SCIP 2.0), or the lab's laser
//! server (`ulmsserver`) on TCP owning it, and an mrc on a TCP port (SMR-CL), all driven by the
//! [`Engine`] running in real time multiplied by a time scale. An agent cannot tell them from a
//! robot.

pub mod mrc;
pub mod ulms;
pub mod urg;

use std::io;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::mpsc;
use tokio::task::{AbortHandle, JoinHandle};
use tokio_serial::{SerialPort, SerialStream};

use crate::engine::{Engine, EngineConfig};
use mrc::Action;

/// How the virtual world is set up.
#[derive(Debug, Clone)]
pub struct DeviceConfig {
    pub engine: EngineConfig,
    /// Simulated seconds per wall-clock second.
    pub time_scale: f64,
    /// Where the stable LiDAR links (`ROBOT-lidar` -> `/dev/pts/N`) are made.
    pub link_dir: PathBuf,
    /// How the LiDAR is reached.
    pub lidar_via: LidarVia,
    /// Robots whose devices listen at given addresses (an endpoints file); the others on
    /// free ports of 127.0.0.1.
    pub binds: Vec<RobotBind>,
}

/// Where one robot's virtual mrc and virtual ulmsserver listen, as on the real robot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RobotBind {
    pub robot: String,
    pub host: std::net::IpAddr,
    pub mrc: u16,
    /// With a port, the robot's LiDAR is served by ulmsserver there (no pseudo-terminal).
    pub ulms: Option<u16>,
}

async fn bind(addr: SocketAddr, robot: &str, what: &str) -> io::Result<TcpListener> {
    TcpListener::bind(addr).await.map_err(|e| {
        io::Error::new(
            e.kind(),
            format!(
                "{robot}'s {what} cannot listen on {addr}: {e} (is the address on this machine, or \
                 in the namespace scripts/smr-netns.sh made?)"
            ),
        )
    })
}

/// How a robot's LiDAR is reached.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum LidarVia {
    /// The URG-04LX itself on a pseudo-terminal, as on `/dev/ttyACM0`.
    #[default]
    Pty,
    /// A virtual ulmsserver on TCP owns the sensor (no pseudo-terminal).
    Ulms,
}

/// Where an agent finds one robot's devices.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Endpoint {
    pub robot: String,
    /// A symlink to the LiDAR's pseudo-terminal; it survives unplug and replug.
    pub lidar: PathBuf,
    pub pty: PathBuf,
    pub mrc: SocketAddr,
    /// The virtual ulmsserver, with [`LidarVia::Ulms`].
    pub ulms: Option<SocketAddr>,
}

/// `stream` lines queued for one mrc client (10 s at 100 Hz).
const STREAM_QUEUE: usize = 1024;

/// A scan for a virtual LiDAR: sensor timestamp (ms) and the 682 readings.
type ScanFrame = (u32, Vec<u32>);

struct StreamSub {
    every: u32,
    variables: Vec<String>,
    tx: mpsc::Sender<String>,
}

/// How one robot came to rest after a moment (the dead-man measurement of `--kill-agent`),
/// on simulated time, to the 10 ms sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopWatch {
    pub robot: usize,
    /// When the watch started (the kill).
    pub from_s: f64,
    /// The first sample from then on whose wheel command was zero.
    pub zero_commanded_s: Option<f64>,
    /// The first sample from then on with both wheels below [`STOPPED_MPS`].
    pub stopped_s: Option<f64>,
    /// The fastest wheel after that (it should stay near zero).
    pub max_after_stop_mps: f64,
}

/// Both wheels below this speed: the robot has stopped (m/s).
pub const STOPPED_MPS: f64 = 0.01;

impl StopWatch {
    fn sample(&mut self, t_s: f64, command: (f64, f64), wheels: (f64, f64)) {
        let fastest = wheels.0.abs().max(wheels.1.abs());
        if self.zero_commanded_s.is_none() && command == (0.0, 0.0) {
            self.zero_commanded_s = Some(t_s);
        }
        match self.stopped_s {
            None if fastest < STOPPED_MPS => self.stopped_s = Some(t_s),
            None => {}
            Some(_) => self.max_after_stop_mps = self.max_after_stop_mps.max(fastest),
        }
    }
}

struct State {
    engine: Engine,
    watches: Vec<StopWatch>,
    /// Simulated time given up because the machine could not keep up: simulated time runs at
    /// wall time times the scale, minus this.
    dilation_s: f64,
    urg_tx: Vec<Option<mpsc::Sender<ScanFrame>>>,
    /// A stalled LiDAR's scans, held back ([`VirtualWorld::stall_lidar`]).
    stalled_tx: Vec<Option<mpsc::Sender<ScanFrame>>>,
    urg_tasks: Vec<Option<JoinHandle<()>>>,
    streams: Vec<Vec<StreamSub>>,
    /// Per robot, the ulmsserver clients, each with how it wants its scans.
    ulms_subs: Vec<Vec<ulms::Subscriber>>,
    /// Per robot, the serial number of ulmsserver's last scan.
    ulms_serial: Vec<u64>,
    /// Per robot, a silent ulmsserver: connected, pushing nothing (a sensor that died under it).
    ulms_muted: Vec<bool>,
    ulms_conns: Vec<Vec<AbortHandle>>,
    mrc_conns: Vec<Vec<AbortHandle>>,
    ptys: Vec<PathBuf>,
}

struct Shared {
    state: Mutex<State>,
    /// mrc's `$time` at simulated time zero (Unix seconds).
    epoch_s: f64,
    /// When simulated time zero was, and how fast simulated time runs: the URG's timer reads
    /// it to the millisecond, between the engine's 10 ms steps.
    started: Instant,
    time_scale: f64,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        // A panic elsewhere must not take the devices down with it.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The URG's timer (ms, 24 bits) now: simulated time to the millisecond, never behind the
    /// engine nor more than one step ahead of it.
    fn sensor_ms(&self) -> u32 {
        let (engine_s, dilation_s) = {
            let st = self.lock();
            (st.engine.time_s(), st.dilation_s)
        };
        let wall_s = self.started.elapsed().as_secs_f64() * self.time_scale - dilation_s;
        urg::timer_ms(engine_s, wall_s)
    }
}

/// The running virtual world; dropping it stops every device.
pub struct VirtualWorld {
    shared: Arc<Shared>,
    endpoints: Vec<Endpoint>,
    link_dir: PathBuf,
    tasks: Vec<JoinHandle<()>>,
}

impl std::fmt::Debug for VirtualWorld {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VirtualWorld")
            .field("endpoints", &self.endpoints)
            .finish()
    }
}

fn timestamp_ms(engine: &Engine) -> u32 {
    ((engine.time_s() * 1000.0).round() as u64 & 0xFF_FFFF) as u32
}

impl VirtualWorld {
    /// Opens every device and starts the clock.
    pub async fn start(cfg: DeviceConfig) -> io::Result<Self> {
        std::fs::create_dir_all(&cfg.link_dir)?;
        let ids = cfg.engine.ids.clone();
        let n = ids.len();
        let epoch_s = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64());
        let shared = Arc::new(Shared {
            state: Mutex::new(State {
                watches: Vec::new(),
                engine: Engine::new(cfg.engine),
                dilation_s: 0.0,
                urg_tx: (0..n).map(|_| None).collect(),
                stalled_tx: (0..n).map(|_| None).collect(),
                urg_tasks: (0..n).map(|_| None).collect(),
                streams: (0..n).map(|_| Vec::new()).collect(),
                ulms_subs: (0..n).map(|_| Vec::new()).collect(),
                ulms_serial: vec![0; n],
                ulms_muted: vec![false; n],
                ulms_conns: (0..n).map(|_| Vec::new()).collect(),
                mrc_conns: (0..n).map(|_| Vec::new()).collect(),
                ptys: vec![PathBuf::new(); n],
            }),
            epoch_s,
            started: Instant::now(),
            time_scale: cfg.time_scale,
        });
        let mut me = Self {
            shared: shared.clone(),
            endpoints: Vec::new(),
            link_dir: cfg.link_dir.clone(),
            tasks: Vec::new(),
        };
        let loopback = SocketAddr::from(([127, 0, 0, 1], 0));
        for (i, id) in ids.iter().enumerate() {
            let lidar = cfg.link_dir.join(format!("{id}-lidar"));
            let fixed = cfg.binds.iter().find(|b| &b.robot == id);
            let ulms_at = match (fixed, cfg.lidar_via) {
                (Some(b), _) if b.ulms.is_some() => {
                    Some(SocketAddr::new(b.host, b.ulms.unwrap_or_default()))
                }
                (_, LidarVia::Ulms) => Some(loopback),
                (_, LidarVia::Pty) => None,
            };
            let ulms = match ulms_at {
                None => {
                    me.plug_lidar(i)?;
                    None
                }
                Some(at) => {
                    let listener = bind(at, id, "ulmsserver").await?;
                    let addr = listener.local_addr()?;
                    me.tasks
                        .push(tokio::spawn(ulms_server(listener, shared.clone(), i)));
                    Some(addr)
                }
            };
            let mrc_at = fixed.map_or(loopback, |b| SocketAddr::new(b.host, b.mrc));
            let listener = bind(mrc_at, id, "mrc").await?;
            let mrc = listener.local_addr()?;
            me.tasks
                .push(tokio::spawn(mrc_server(listener, shared.clone(), i)));
            let pty = shared.lock().ptys[i].clone();
            me.endpoints.push(Endpoint {
                robot: id.clone(),
                lidar,
                pty,
                mrc,
                ulms,
            });
        }
        me.tasks.push(tokio::spawn(stepper(shared, cfg.time_scale)));
        Ok(me)
    }

    pub fn endpoints(&self) -> &[Endpoint] {
        &self.endpoints
    }

    /// Runs `f` on the engine (briefly: the clock waits meanwhile).
    pub fn with_engine<R>(&self, f: impl FnOnce(&mut Engine) -> R) -> R {
        f(&mut self.shared.lock().engine)
    }

    /// mrc's `$time` at simulated time zero: subtract it from agent record times.
    pub fn epoch_s(&self) -> f64 {
        self.shared.epoch_s
    }

    /// Simulated time now.
    pub fn time_s(&self) -> f64 {
        self.with_engine(|e| e.time_s())
    }

    /// Pulls the LiDAR's plug: its pseudo-terminal closes and its link disappears.
    pub fn unplug_lidar(&self, i: usize) {
        let mut st = self.shared.lock();
        if let Some(task) = st.urg_tasks.get_mut(i).and_then(Option::take) {
            task.abort();
        }
        if let Some(tx) = st.urg_tx.get_mut(i) {
            *tx = None;
        }
        if let Some(id) = st.engine.runs.get(i).map(|r| r.id.clone()) {
            let _ = std::fs::remove_file(self.link_dir.join(format!("{id}-lidar")));
        }
    }

    /// Stalls the LiDAR (`on`) or lets it go on: plugged in and answering commands, it sends
    /// no scan while stalled, as a URG that hangs on its USB link.
    pub fn stall_lidar(&self, i: usize, on: bool) {
        let mut st = self.shared.lock();
        let st = &mut *st;
        let (Some(live), Some(held)) = (st.urg_tx.get_mut(i), st.stalled_tx.get_mut(i)) else {
            return;
        };
        if on {
            *held = live.take().or(held.take());
        } else if let Some(tx) = held.take() {
            *live = Some(tx);
        }
    }

    /// Plugs the LiDAR (back) in: a new pseudo-terminal behind the same link, powering up in SCIP 1.1.
    pub fn plug_lidar(&self, i: usize) -> io::Result<()> {
        let (master, slave) = SerialStream::pair().map_err(io::Error::other)?;
        let pty = PathBuf::from(
            slave
                .name()
                .ok_or_else(|| io::Error::other("pseudo-terminal without a name"))?,
        );
        let (tx, rx) = mpsc::channel(4);
        let mut st = self.shared.lock();
        let Some(id) = st.engine.runs.get(i).map(|r| r.id.clone()) else {
            return Err(io::Error::other(format!("no robot {i}")));
        };
        let link = self.link_dir.join(format!("{id}-lidar"));
        let _ = std::fs::remove_file(&link);
        std::os::unix::fs::symlink(&pty, &link)?;
        st.urg_tx[i] = Some(tx);
        st.ptys[i] = pty;
        st.urg_tasks[i] = Some(tokio::spawn(urg_task(
            master,
            slave,
            rx,
            self.shared.clone(),
        )));
        Ok(())
    }

    /// Drops every open connection to robot `i`'s mrc (the listener stays).
    pub fn drop_mrc_connections(&self, i: usize) {
        let mut st = self.shared.lock();
        abort_all(st.mrc_conns.get_mut(i));
        if let Some(subs) = st.streams.get_mut(i) {
            subs.clear();
        }
    }

    /// Starts timing how robot `i` comes to rest from now; returns the watch's number.
    pub fn watch_stop(&self, i: usize) -> usize {
        let mut st = self.shared.lock();
        let from_s = st.engine.time_s();
        st.watches.push(StopWatch {
            robot: i,
            from_s,
            zero_commanded_s: None,
            stopped_s: None,
            max_after_stop_mps: 0.0,
        });
        st.watches.len() - 1
    }

    /// What watch `k` has seen so far.
    pub fn stop_watch(&self, k: usize) -> Option<StopWatch> {
        self.shared.lock().watches.get(k).copied()
    }

    /// Robot `i`'s ulmsserver stops (or resumes) pushing scans, its clients still connected.
    pub fn mute_ulms(&self, i: usize, muted: bool) {
        if let Some(m) = self.shared.lock().ulms_muted.get_mut(i) {
            *m = muted;
        }
    }

    /// Drops every open connection to robot `i`'s ulmsserver (the listener stays).
    pub fn drop_ulms_connections(&self, i: usize) {
        let mut st = self.shared.lock();
        abort_all(st.ulms_conns.get_mut(i));
        if let Some(subs) = st.ulms_subs.get_mut(i) {
            subs.clear();
        }
    }

    /// The current link directory.
    pub fn link_dir(&self) -> &Path {
        &self.link_dir
    }
}

impl Drop for VirtualWorld {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
        let mut st = self.shared.lock();
        for t in st.urg_tasks.iter_mut().filter_map(Option::take) {
            t.abort();
        }
        for c in st.mrc_conns.iter_mut().flat_map(std::mem::take) {
            c.abort();
        }
        for e in &self.endpoints {
            let _ = std::fs::remove_file(&e.lidar);
        }
    }
}

/// Aborts every connection task in the list and empties it.
fn abort_all(conns: Option<&mut Vec<AbortHandle>>) {
    for c in conns.map(std::mem::take).unwrap_or_default() {
        c.abort();
    }
}

/// How far simulated time may fall behind its wall-clock target before the world slows down
/// instead of catching up.
const MAX_BEHIND_S: f64 = 0.05;

/// Keeps simulated time at wall time times `time_scale`, stepping the engine and feeding the
/// devices: a scan to every plugged LiDAR each 100 ms, stream lines to mrc clients. On a
/// machine too busy to keep up the world runs slower (time dilation) rather than jumping ahead
/// in bursts the agents never see: what a real robot would never do.
async fn stepper(shared: Arc<Shared>, time_scale: f64) {
    let started = shared.started;
    let mut ranges = Vec::new();
    let resample = ulms::resample_indices(
        &convoy_proto::ScanGeometry::urg04lx(),
        &convoy_proto::ScanGeometry::thesis_512(),
    );
    loop {
        {
            let mut st = shared.lock();
            let st = &mut *st;
            let mut target_s = started.elapsed().as_secs_f64() * time_scale - st.dilation_s;
            let behind_s = target_s - st.engine.time_s();
            if behind_s > MAX_BEHIND_S {
                st.dilation_s += behind_s - MAX_BEHIND_S;
                target_s -= behind_s - MAX_BEHIND_S;
            }
            // Catch up, but never hold the lock for long.
            let mut budget = 200;
            while st.engine.time_s() < target_s && budget > 0 {
                budget -= 1;
                if st.engine.is_scan_tick() {
                    let ts = timestamp_ms(&st.engine);
                    for i in 0..st.urg_tx.len() {
                        let urg = st.urg_tx[i].is_some();
                        if !urg && st.ulms_subs[i].is_empty() {
                            continue;
                        }
                        st.engine.scan(i, &mut ranges);
                        if let Some(tx) = &st.urg_tx[i] {
                            let _ = tx.try_send((ts, ranges.clone()));
                        }
                        if !st.ulms_subs[i].is_empty() && !st.ulms_muted[i] {
                            st.ulms_serial[i] += 1;
                            ulms::publish(
                                &st.engine,
                                i,
                                &ranges,
                                &resample,
                                st.ulms_serial[i],
                                shared.epoch_s,
                                &mut st.ulms_subs[i],
                            );
                        }
                    }
                }
                st.engine.step();
                let t_s = st.engine.time_s();
                for w in &mut st.watches {
                    if let Some(r) = st.engine.robots.get(w.robot) {
                        w.sample(t_s, r.command(), r.wheel_speeds_mps());
                    }
                }
                let tick = st.engine.tick();
                for (i, subs) in st.streams.iter_mut().enumerate() {
                    subs.retain(|s| {
                        if !tick.is_multiple_of(u64::from(s.every)) {
                            return true;
                        }
                        let line = mrc::stream_line(&st.engine, i, &s.variables, shared.epoch_s);
                        // A client that stops reading loses stream lines, as a full socket
                        // buffer would lose them for it; a closed one is unsubscribed.
                        !matches!(
                            s.tx.try_send(line),
                            Err(mpsc::error::TrySendError::Closed(_))
                        )
                    });
                }
            }
        }
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
}

async fn urg_task(
    master: SerialStream,
    _slave: SerialStream,
    mut scans: mpsc::Receiver<ScanFrame>,
    shared: Arc<Shared>,
) {
    let (mut rd, mut wr) = tokio::io::split(master);
    let mut urg = urg::Urg::new();
    let mut pending: Vec<u8> = Vec::new();
    let mut buf = [0u8; 512];
    loop {
        tokio::select! {
            n = rd.read(&mut buf) => {
                match n {
                    Ok(0) | Err(_) => {
                        tokio::time::sleep(Duration::from_millis(5)).await;
                        continue;
                    }
                    Ok(n) => pending.extend_from_slice(&buf[..n]),
                }
                while let Some(pos) = pending.iter().position(|b| *b == b'\n' || *b == b'\r') {
                    let line: Vec<u8> = pending.drain(..=pos).collect();
                    let line = String::from_utf8_lossy(&line[..line.len() - 1]).into_owned();
                    if line.is_empty() {
                        continue;
                    }
                    let reply = urg.handle_line(&line, shared.sensor_ms());
                    if wr.write_all(&reply).await.is_err() {
                        break;
                    }
                }
                if pending.len() > 4096 {
                    pending.clear();
                }
            }
            Some((ts, scan)) = scans.recv() => {
                if let Some(frame) = urg.on_scan(ts, &scan) {
                    let _ = wr.write_all(&frame).await;
                }
            }
        }
    }
}

async fn ulms_server(listener: TcpListener, shared: Arc<Shared>, i: usize) {
    loop {
        let Ok((sock, _)) = listener.accept().await else {
            tokio::time::sleep(Duration::from_millis(10)).await;
            continue;
        };
        let _ = sock.set_nodelay(true);
        let task = tokio::spawn(ulms_connection(sock, shared.clone(), i));
        shared.lock().ulms_conns[i].push(task.abort_handle());
    }
}

/// One ulmsserver client: its requests in, the scans it asked for out.
async fn ulms_connection(sock: TcpStream, shared: Arc<Shared>, i: usize) {
    let (rd, mut wr) = sock.into_split();
    let (line_tx, mut batches) = mpsc::channel::<Vec<String>>(16);
    let reader = tokio::spawn(read_capped_lines(rd, line_tx));
    let _reader = AbortOnDrop(reader.abort_handle());
    let (scan_tx, mut scans) = mpsc::channel::<std::sync::Arc<[u8]>>(8);
    loop {
        tokio::select! {
            batch = batches.recv() => {
                let Some(batch) = batch else { return };
                for line in batch {
                    if let Some(answer) = ulms_request(&shared, i, &scan_tx, &line)
                        && wr.write_all(answer.as_bytes()).await.is_err()
                    {
                        return;
                    }
                }
            }
            Some(scan) = scans.recv() => {
                if wr.write_all(&scan).await.is_err() {
                    return;
                }
            }
        }
    }
}

/// Takes one line of a client of robot `i`'s ulmsserver: subscribes it (a new `scanpush`
/// replaces its last), unsubscribes it, or answers what it asked that is not written here.
fn ulms_request(
    shared: &Shared,
    i: usize,
    tx: &mpsc::Sender<std::sync::Arc<[u8]>>,
    line: &str,
) -> Option<String> {
    use convoy_proto::ulms::Request;
    let mut st = shared.lock();
    let subs = &mut st.ulms_subs[i];
    let mine = |s: &ulms::Subscriber| s.push && s.tx.same_channel(tx);
    match convoy_proto::ulms::parse_request(line) {
        Request::Get(req) => subs.push(ulms::Subscriber {
            tx: tx.clone(),
            push: false,
            req,
        }),
        Request::Push(req) => {
            subs.retain(|s| !mine(s));
            subs.push(ulms::Subscriber {
                tx: tx.clone(),
                push: true,
                req,
            });
        }
        Request::Flush => subs.retain(|s| !mine(s)),
        Request::Unsupported(what) => {
            return Some(format!(
                "<scanget warning=\"{what} is not served by convoy's virtual ulmsserver (codec=HEX or codec=BIN)\"/>\n"
            ));
        }
        Request::Other => {}
    }
    None
}

async fn mrc_server(listener: TcpListener, shared: Arc<Shared>, i: usize) {
    loop {
        let Ok((sock, _)) = listener.accept().await else {
            tokio::time::sleep(Duration::from_millis(10)).await;
            continue;
        };
        let _ = sock.set_nodelay(true);
        let task = tokio::spawn(mrc_connection(sock, shared.clone(), i));
        shared.lock().mrc_conns[i].push(task.abort_handle());
    }
}

/// Aborts a task when dropped.
struct AbortOnDrop(tokio::task::AbortHandle);

impl Drop for AbortOnDrop {
    fn drop(&mut self) {
        self.0.abort();
    }
}

/// A client's lines, each at most [`convoy_proto::smrcl::MAX_LINE_BYTES`], handed on as the
/// batches one read brought; the channel closes when the client goes or sends a line past the
/// cap.
async fn read_capped_lines(mut rd: tokio::net::tcp::OwnedReadHalf, tx: mpsc::Sender<Vec<String>>) {
    let mut splitter = convoy_proto::smrcl::LineSplitter::default();
    let mut buf = vec![0u8; 4096];
    loop {
        let n = match rd.read(&mut buf).await {
            Ok(0) | Err(_) => return,
            Ok(n) => n,
        };
        let mut lines = Vec::new();
        if splitter.push(&buf[..n], |l| lines.push(l)).is_err() {
            return;
        }
        if !lines.is_empty() && tx.send(lines).await.is_err() {
            return;
        }
    }
}

/// One client of robot `i`'s virtual mrc. The lines of one read are taken in within one
/// sample, as mrc reads a packet: the dead-man's `flushcmds` / `motorcmds` / `wait` /
/// `motorcmds 0 0` (docs/deadman.md) never leaves a sample between the flush and the new
/// speeds.
async fn mrc_connection(sock: TcpStream, shared: Arc<Shared>, i: usize) {
    let (rd, mut wr) = sock.into_split();
    // Lines are capped like the agent's: a client that sends no newline is disconnected.
    let (line_tx, mut batches) = mpsc::channel::<Vec<String>>(STREAM_QUEUE);
    let reader = tokio::spawn(read_capped_lines(rd, line_tx));
    let _reader = AbortOnDrop(reader.abort_handle());
    let (stream_tx, mut stream_rx) = mpsc::channel::<String>(STREAM_QUEUE);
    loop {
        tokio::select! {
            batch = batches.recv() => {
                let Some(batch) = batch else { return };
                let actions: Vec<Action> = {
                    let mut st = shared.lock();
                    batch.iter().map(|l| mrc::handle_line(l, &mut st.engine, i, shared.epoch_s)).collect()
                };
                for action in actions {
                    let out: Vec<String> = match action {
                        Action::Reply(v) => v,
                        Action::Close(msg) => {
                            let _ = wr.write_all(format!("{msg}\n").as_bytes()).await;
                            return;
                        }
                        Action::Stream { every, variables } => {
                            shared.lock().streams[i].push(StreamSub { every, variables, tx: stream_tx.clone() });
                            Vec::new()
                        }
                        Action::GetEvent { timeout_s } => vec![next_event(&shared, i, timeout_s).await],
                        Action::SaveLog { path, text } => {
                            if let Err(e) = std::fs::write(&path, text) {
                                tracing::warn!(robot = i, path = %path, error = %e, "savelog failed");
                            }
                            Vec::new()
                        }
                    };
                    let mut bytes = String::new();
                    for l in out {
                        bytes.push_str(&l);
                        bytes.push('\n');
                    }
                    if !bytes.is_empty() && wr.write_all(bytes.as_bytes()).await.is_err() {
                        return;
                    }
                }
            }
            Some(l) = stream_rx.recv() => {
                if wr.write_all(format!("{l}\n").as_bytes()).await.is_err() {
                    return;
                }
            }
        }
    }
}

async fn next_event(shared: &Shared, i: usize, timeout_s: f64) -> String {
    let until = shared.lock().engine.time_s() + timeout_s.max(0.0);
    loop {
        {
            let mut st = shared.lock();
            if let Some(e) = st.engine.mrc[i].next_event() {
                return e;
            }
            if st.engine.time_s() >= until {
                return "eventtimeout".into();
            }
        }
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
}
