//! The SMR-CL link to mrc over TCP, speaking through `convoy_proto::smrcl`: odometry
//! interpolation and mrc's clock (pure), and a connection that subscribes to the odometry stream.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use convoy_proto::Pose2;
use convoy_proto::geom::wrap_angle;
use convoy_proto::smrcl::{
    DEADMAN_HOLD_S, LineSplitter, OdoSample, Reply, Request, parse_reply, write_drive, write_stop,
};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::sync::mpsc;

/// Lines from mrc queued for the loop; at 100 Hz odometry that is 10 s.
pub const LINE_QUEUE: usize = 1024;

/// mrc's default port for `mrc -t1`.
pub const DEFAULT_ADDR: &str = "127.0.0.1:31001";

/// A write to mrc that has not gone out in this long fails, and the link with it (it is made
/// again): an mrc that stops reading must not hold the robot's loop, which would then neither
/// read mrc nor steer (the robot's dead-man stops it meanwhile, docs/deadman.md).
pub const WRITE_TIMEOUT: Duration = Duration::from_millis(250);

/// The recent odometry samples, interpolated to any time between them.
#[derive(Debug, Clone, Default)]
pub struct OdometryBuffer {
    samples: VecDeque<OdoSample>,
}

/// Two seconds at 100 Hz.
const ODOMETRY_KEPT: usize = 200;

impl OdometryBuffer {
    pub fn push(&mut self, s: OdoSample) {
        if self.samples.back().is_some_and(|b| s.time_s < b.time_s) {
            // mrc's clock went back (odometry reset or restart): start over.
            self.samples.clear();
        }
        if self.samples.len() == ODOMETRY_KEPT {
            self.samples.pop_front();
        }
        self.samples.push_back(s);
    }

    pub fn latest(&self) -> Option<OdoSample> {
        self.samples.back().copied()
    }

    pub fn clear(&mut self) {
        self.samples.clear();
    }

    /// The pose at `time_s`: interpolated between samples, held at the ends.
    pub fn pose_at(&self, time_s: f64) -> Option<Pose2> {
        let i = self.samples.partition_point(|s| s.time_s < time_s);
        let after = self.samples.get(i);
        let before = i.checked_sub(1).and_then(|j| self.samples.get(j));
        match (before, after) {
            (Some(a), Some(b)) if b.time_s > a.time_s => {
                let f = (time_s - a.time_s) / (b.time_s - a.time_s);
                let lerp = |p: f64, q: f64| p + (q - p) * f;
                Some(Pose2::new(
                    lerp(a.pose.x, b.pose.x),
                    lerp(a.pose.y, b.pose.y),
                    wrap_angle(
                        a.pose.heading_rad
                            + wrap_angle(b.pose.heading_rad - a.pose.heading_rad) * f,
                    ),
                ))
            }
            (_, Some(s)) | (Some(s), None) => Some(s.pose),
            (None, None) => None,
        }
    }
}

/// Maps the LiDAR's 24-bit millisecond clock onto mrc's clock. Each scan is received after
/// it was taken, so `latest mrc time at receipt - sensor time` is the offset plus a delay;
/// the smallest such value seen is the best estimate (allowed to creep up for drift).
#[derive(Debug, Clone, Default)]
pub struct ClockMap {
    offset_s: Option<f64>,
    last_raw_ms: Option<u32>,
    wraps: u64,
}

impl ClockMap {
    /// The sensor time `raw_ms` on mrc's clock, given mrc's latest time when the scan arrived.
    pub fn map(&mut self, raw_ms: u32, mrc_now_s: f64) -> f64 {
        if self
            .last_raw_ms
            .is_some_and(|last| raw_ms < last && last - raw_ms > (1 << 23))
        {
            self.wraps += 1;
        }
        self.last_raw_ms = Some(raw_ms);
        let sensor_s = (self.wraps * (1 << 24) + u64::from(raw_ms)) as f64 / 1000.0;
        let sample = mrc_now_s - sensor_s;
        let offset = match self.offset_s {
            // A jump of more than a second means one of the clocks restarted.
            Some(o) if (sample - o).abs() < 1.0 => (o + 1e-5).min(sample),
            _ => sample,
        };
        self.offset_s = Some(offset);
        sensor_s + offset
    }

    pub fn reset(&mut self) {
        *self = Self::default();
    }
}

/// Why the mrc link failed.
#[derive(Debug, thiserror::Error)]
pub enum MrcError {
    #[error("mrc {0}: connection refused (is mrc running with -t?)")]
    Refused(String),
    #[error("mrc {0}: cannot connect: {1}")]
    Connect(String, String),
    #[error("mrc {0}: connection lost")]
    Lost(String),
}

/// The writing side of a connected mrc; lines from mrc arrive on the channel [`connect`]
/// returns, which closes when the connection is lost.
#[derive(Debug)]
pub struct MrcWriter {
    pub addr: String,
    writer: OwnedWriteHalf,
    /// The line being written, kept so a control step allocates nothing.
    line: String,
}

/// Connects, subscribes to the odometry stream, and starts forwarding mrc's lines.
pub async fn connect(addr: &str) -> Result<(MrcWriter, mpsc::Receiver<Reply>), MrcError> {
    let sock = tokio::time::timeout(Duration::from_secs(2), TcpStream::connect(addr))
        .await
        .map_err(|_| MrcError::Connect(addr.into(), "timed out".into()))?
        .map_err(|e| match e.kind() {
            std::io::ErrorKind::ConnectionRefused => MrcError::Refused(addr.into()),
            _ => MrcError::Connect(addr.into(), e.to_string()),
        })?;
    let _ = sock.set_nodelay(true);
    let (rd, writer) = sock.into_split();
    let (tx, rx) = mpsc::channel(LINE_QUEUE);
    tokio::spawn(forward_lines(rd, tx, addr.to_string()));
    let mut w = MrcWriter {
        addr: addr.to_string(),
        writer,
        line: String::with_capacity(64),
    };
    w.write(&Request::odometry_stream()).await?;
    Ok((w, rx))
}

/// Reads mrc's lines (each at most [`convoy_proto::smrcl::MAX_LINE_BYTES`]) and hands them to the loop; ends, and
/// so closes the channel, when the link fails or mrc sends a line past the cap.
async fn forward_lines(mut rd: OwnedReadHalf, tx: mpsc::Sender<Reply>, addr: String) {
    let mut splitter = LineSplitter::default();
    let mut buf = vec![0u8; 8192];
    let mut lines = Vec::new();
    loop {
        let n = match rd.read(&mut buf).await {
            Ok(0) | Err(_) => return,
            Ok(n) => n,
        };
        if let Err(e) = splitter.push(&buf[..n], |l| lines.push(l)) {
            tracing::error!(mrc = %addr, error = %e, "mrc sent garbage; closing the link");
            return;
        }
        for l in lines.drain(..) {
            // A full queue makes this reader wait, and mrc's socket with it (backpressure).
            if tx.send(parse_reply(&l)).await.is_err() {
                return;
            }
        }
    }
}

impl MrcWriter {
    /// Writes one request, formatted into the kept line buffer (a control step allocates
    /// nothing).
    pub async fn write(&mut self, request: &Request) -> Result<(), MrcError> {
        use std::fmt::Write as _;
        self.send(|line| writeln!(line, "{request}")).await
    }

    /// Writes what `format` puts in the kept line buffer, in one write (mrc reads it as one
    /// packet).
    async fn send(
        &mut self,
        format: impl FnOnce(&mut String) -> std::fmt::Result,
    ) -> Result<(), MrcError> {
        self.line.clear();
        let _ = format(&mut self.line);
        match tokio::time::timeout(WRITE_TIMEOUT, self.writer.write_all(self.line.as_bytes())).await
        {
            Ok(Ok(())) => Ok(()),
            Ok(Err(_)) => Err(MrcError::Lost(self.addr.clone())),
            Err(_) => {
                tracing::error!(mrc = %self.addr, timeout_ms = WRITE_TIMEOUT.as_millis() as u64,
                    "mrc does not take what is written to it; dropping the link");
                Err(MrcError::Lost(self.addr.clone()))
            }
        }
    }

    /// Drives at these wheel speeds for at most [`DEADMAN_HOLD_S`], after which mrc's queued
    /// zero stops the robot unless the next command came first (docs/deadman.md).
    pub async fn drive(&mut self, left_mps: f64, right_mps: f64) -> Result<(), MrcError> {
        self.send(|line| write_drive(line, left_mps, right_mps, DEADMAN_HOLD_S))
            .await
    }

    /// `eval e1;e2;...`: mrc answers at once, untagged; lines that are not the answer (odometry,
    /// queued replies) are handed to `other` meanwhile.
    pub async fn eval(
        &mut self,
        rx: &mut mpsc::Receiver<Reply>,
        expressions: &[&str],
        mut other: impl FnMut(Reply),
    ) -> Result<Vec<f64>, MrcError> {
        let request = Request::Eval(expressions.iter().map(|e| (*e).to_string()).collect());
        self.write(&request).await?;
        let wait = async {
            while let Some(line) = rx.recv().await {
                match line {
                    Reply::Eval(v) => return Ok(v),
                    l => other(l),
                }
            }
            Err(MrcError::Lost(self.addr.clone()))
        };
        tokio::time::timeout(Duration::from_secs(2), wait)
            .await
            .map_err(|_| MrcError::Connect(self.addr.clone(), "no answer to eval".into()))?
    }

    /// Stops the robot: `flushcmds`, then `motorcmds 0 0`, in one write.
    pub async fn stop_robot(&mut self) -> Result<(), MrcError> {
        self.send(write_stop).await
    }
}

/// The mrc link with reconnection: a dead link is retried with backoff, and whatever could not
/// be sent is dropped (a stale wheel command is worse than none).
#[derive(Debug)]
pub struct MrcLink {
    addr: String,
    writer: Option<MrcWriter>,
    rx: Option<mpsc::Receiver<Reply>>,
    next_try: Instant,
    backoff: Duration,
    pub reconnects: u32,
}

impl MrcLink {
    pub async fn connect(addr: &str) -> Result<Self, MrcError> {
        let (w, rx) = connect(addr).await?;
        Ok(Self {
            addr: addr.into(),
            writer: Some(w),
            rx: Some(rx),
            next_try: Instant::now(),
            backoff: Duration::from_millis(50),
            reconnects: 0,
        })
    }

    /// Connected, or reconnected now if the backoff allows.
    pub async fn ensure(&mut self) -> bool {
        if self.writer.is_some() {
            return true;
        }
        if Instant::now() < self.next_try {
            return false;
        }
        match connect(&self.addr).await {
            Ok((mut w, rx)) => {
                // Whatever the robot was doing when the link broke, it starts from standing.
                let stopped = w.stop_robot().await.is_ok();
                self.writer = Some(w);
                self.rx = Some(rx);
                self.reconnects += 1;
                self.backoff = Duration::from_millis(50);
                tracing::info!(mrc = %self.addr, reconnects = self.reconnects, "mrc reconnected");
                stopped
            }
            Err(_) => {
                self.next_try = Instant::now() + self.backoff;
                self.backoff = (self.backoff * 2).min(Duration::from_secs(2));
                false
            }
        }
    }

    /// The connection is gone: reconnect on the next write.
    pub fn lost(&mut self) {
        if self.writer.take().is_some() {
            tracing::warn!(mrc = %self.addr, "mrc connection lost; reconnecting");
        }
        self.rx = None;
        self.next_try = Instant::now();
    }

    /// Writes one request; false (and dropped) while mrc is unreachable.
    pub async fn write(&mut self, request: &Request) -> bool {
        if !self.ensure().await {
            return false;
        }
        let ok = match &mut self.writer {
            Some(w) => w.write(request).await.is_ok(),
            None => false,
        };
        if !ok {
            self.lost();
        }
        ok
    }

    /// A dead-man wheel command ([`MrcWriter::drive`]); false (and dropped) while mrc is
    /// unreachable.
    pub async fn drive(&mut self, left_mps: f64, right_mps: f64) -> bool {
        if !self.ensure().await {
            return false;
        }
        let ok = match &mut self.writer {
            Some(w) => w.drive(left_mps, right_mps).await.is_ok(),
            None => false,
        };
        if !ok {
            self.lost();
        }
        ok
    }

    /// `flushcmds`, then `motorcmds 0 0`.
    pub async fn stop_robot(&mut self) {
        if !self.ensure().await {
            return;
        }
        let ok = match &mut self.writer {
            Some(w) => w.stop_robot().await.is_ok(),
            None => false,
        };
        if !ok {
            self.lost();
        }
    }

    /// The next line, or pending forever while disconnected. None when the link fails: the
    /// robot is told to stop first if mrc can still hear (its reader gave up on garbage),
    /// and the caller calls [`Self::lost`].
    pub async fn recv(&mut self) -> Option<Reply> {
        let line = match &mut self.rx {
            Some(rx) => rx.recv().await,
            None => std::future::pending().await,
        };
        if line.is_none()
            && let Some(w) = &mut self.writer
        {
            let _ = w.stop_robot().await;
        }
        line
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn interpolates_odometry_across_the_angle_wrap() {
        let mut b = OdometryBuffer::default();
        b.push(OdoSample {
            time_s: 1.0,
            pose: Pose2::new(0.0, 0.0, 3.1),
            velocity_mps: 0.0,
        });
        b.push(OdoSample {
            time_s: 1.1,
            pose: Pose2::new(1.0, 0.0, -3.1),
            velocity_mps: 0.0,
        });
        let p = b.pose_at(1.05).unwrap_or_default();
        assert!((p.x - 0.5).abs() < 1e-12);
        assert!(p.heading_rad.abs() > 3.1, "{p:?}");
        assert_eq!(b.pose_at(5.0).map(|p| p.x), Some(1.0));
    }

    proptest! {
        #[test]
        fn clock_map_converges_to_the_smallest_delay(offset in 1.0e6..2.0e6f64, delays in proptest::collection::vec(0.0..0.05f64, 5..50)) {
            let mut c = ClockMap::default();
            let mut last = 0.0;
            for (k, d) in delays.iter().enumerate() {
                let sensor_ms = 1000 + 100 * k as u32;
                last = c.map(sensor_ms, f64::from(sensor_ms) / 1000.0 + offset + d);
            }
            let true_time = f64::from(1000 + 100 * (delays.len() as u32 - 1)) / 1000.0 + offset;
            let min_delay = delays.iter().copied().fold(f64::MAX, f64::min);
            prop_assert!(last - true_time >= min_delay - 1e-6 && last - true_time <= min_delay + 1e-3);
        }
    }
}
