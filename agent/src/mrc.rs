//! The SMR-CL link to mrc over TCP: line classification and odometry interpolation (pure),
//! and a connection that subscribes to the odometry stream.

use std::collections::VecDeque;
use std::time::Duration;

use convoy_proto::Pose2;
use convoy_proto::geom::wrap_angle;
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader, Lines};
use tokio::net::TcpStream;
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::sync::mpsc;

/// mrc's default port for `mrc -t1`.
pub const DEFAULT_ADDR: &str = "127.0.0.1:31001";
/// The odometry stream the agent asks for: every sample (100 Hz).
pub const STREAM_COMMAND: &str =
    "stream 1 \"$odox\" \"$odoy\" \"$odoth\" \"$odovelocity\" \"$time\"";

/// One odometry sample from the stream, on mrc's clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdoSample {
    pub time_s: f64,
    pub pose: Pose2,
    pub velocity_mps: f64,
}

/// A line from mrc, classified.
#[derive(Debug, Clone, PartialEq)]
pub enum MrcLine {
    Odometry(OdoSample),
    /// `IDnn queued`.
    Queued(u32),
    /// `IDnn flushed`.
    Flushed(u32),
    /// Anything event-like: `IDnn started`, `IDnn stopcond 1`, `eventtimeout`, `userevent ...`.
    Event(String),
    /// The values of an `eval`.
    Eval(Vec<f64>),
    Other(String),
}

/// Classifies one line (replies are not tagged: numbers are eval results).
pub fn classify(line: &str) -> MrcLine {
    let line = line.trim();
    if let Some(rest) = line.strip_prefix("stream ") {
        let v: Vec<f64> = rest
            .split_whitespace()
            .filter_map(|x| x.parse().ok())
            .collect();
        if let [t, x, y, th, vel, ..] = v[..] {
            return MrcLine::Odometry(OdoSample {
                time_s: t,
                pose: Pose2::new(x, y, th),
                velocity_mps: vel,
            });
        }
        return MrcLine::Other(line.to_string());
    }
    if let Some(rest) = line.strip_prefix("ID") {
        let (num, what) = rest.split_once(' ').unwrap_or((rest, ""));
        if let Ok(id) = num.parse::<u32>() {
            return match what.trim() {
                "queued" => MrcLine::Queued(id),
                "flushed" => MrcLine::Flushed(id),
                _ => MrcLine::Event(line.to_string()),
            };
        }
    }
    if line == "eventtimeout" || line.starts_with("userevent") || line.starts_with("watch") {
        return MrcLine::Event(line.to_string());
    }
    let starts_numeric = line.starts_with(|c: char| c.is_ascii_digit() || c == '-' || c == '.');
    if starts_numeric {
        let v: Result<Vec<f64>, _> = line.split_whitespace().map(str::parse::<f64>).collect();
        if let Ok(v) = v {
            return MrcLine::Eval(v);
        }
    }
    MrcLine::Other(line.to_string())
}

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
/// One line for mrc.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command<'a> {
    Line(&'a str),
    /// `motorcmds vl vr`, m/s with 4 decimals.
    MotorCmds {
        left_mps: f64,
        right_mps: f64,
    },
}

#[derive(Debug)]
pub struct MrcWriter {
    pub addr: String,
    writer: OwnedWriteHalf,
    /// The line being written, kept so a control step allocates nothing.
    line: String,
}

/// Connects, subscribes to the odometry stream, and starts forwarding mrc's lines.
pub async fn connect(
    addr: &str,
) -> Result<(MrcWriter, mpsc::UnboundedReceiver<MrcLine>), MrcError> {
    let sock = tokio::time::timeout(Duration::from_secs(2), TcpStream::connect(addr))
        .await
        .map_err(|_| MrcError::Connect(addr.into(), "timed out".into()))?
        .map_err(|e| match e.kind() {
            std::io::ErrorKind::ConnectionRefused => MrcError::Refused(addr.into()),
            _ => MrcError::Connect(addr.into(), e.to_string()),
        })?;
    let _ = sock.set_nodelay(true);
    let (rd, writer) = sock.into_split();
    let (tx, rx) = mpsc::unbounded_channel();
    tokio::spawn(forward_lines(BufReader::new(rd).lines(), tx));
    let mut w = MrcWriter {
        addr: addr.to_string(),
        writer,
        line: String::with_capacity(64),
    };
    w.send(STREAM_COMMAND).await?;
    Ok((w, rx))
}

async fn forward_lines(
    mut lines: Lines<BufReader<OwnedReadHalf>>,
    tx: mpsc::UnboundedSender<MrcLine>,
) {
    while let Ok(Some(l)) = lines.next_line().await {
        if tx.send(classify(&l)).is_err() {
            return;
        }
    }
}

impl MrcWriter {
    /// Writes one command line.
    pub async fn send(&mut self, line: &str) -> Result<(), MrcError> {
        self.write(Command::Line(line)).await
    }

    /// Writes one command, formatted into the kept line buffer (a control step allocates
    /// nothing).
    pub async fn write(&mut self, command: Command<'_>) -> Result<(), MrcError> {
        use std::fmt::Write as _;
        self.line.clear();
        let _ = match command {
            Command::Line(l) => writeln!(self.line, "{l}"),
            Command::MotorCmds {
                left_mps,
                right_mps,
            } => writeln!(self.line, "motorcmds {left_mps:.4} {right_mps:.4}"),
        };
        self.writer
            .write_all(self.line.as_bytes())
            .await
            .map_err(|_| MrcError::Lost(self.addr.clone()))
    }

    /// `eval e1;e2;...`: mrc answers at once, untagged; lines that are not the answer (odometry,
    /// queued replies) are handed to `other` meanwhile.
    pub async fn eval(
        &mut self,
        rx: &mut mpsc::UnboundedReceiver<MrcLine>,
        expressions: &[&str],
        mut other: impl FnMut(MrcLine),
    ) -> Result<Vec<f64>, MrcError> {
        self.send(&format!("eval {}", expressions.join(";")))
            .await?;
        let wait = async {
            while let Some(line) = rx.recv().await {
                match line {
                    MrcLine::Eval(v) => return Ok(v),
                    l => other(l),
                }
            }
            Err(MrcError::Lost(self.addr.clone()))
        };
        tokio::time::timeout(Duration::from_secs(2), wait)
            .await
            .map_err(|_| MrcError::Connect(self.addr.clone(), "no answer to eval".into()))?
    }

    /// Stops the robot: `motorcmds 0 0`, then `flushcmds`.
    pub async fn stop_robot(&mut self) -> Result<(), MrcError> {
        self.send("motorcmds 0 0").await?;
        self.send("flushcmds").await
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn classifies_mrc_lines() {
        assert_eq!(classify("ID12 queued"), MrcLine::Queued(12));
        assert_eq!(classify("ID3 flushed"), MrcLine::Flushed(3));
        assert_eq!(
            classify("ID4 stopcond 1"),
            MrcLine::Event("ID4 stopcond 1".into())
        );
        assert_eq!(
            classify("0.123456 -0.010000 1.250000 "),
            MrcLine::Eval(vec![0.123456, -0.01, 1.25])
        );
        assert!(
            matches!(classify("stream 10.0 1 2 0.5 0.2 10.0"), MrcLine::Odometry(s) if s.pose.x == 1.0 && s.time_s == 10.0)
        );
        assert_eq!(
            classify("garbage \u{7f}"),
            MrcLine::Other("garbage \u{7f}".into())
        );
        assert_eq!(
            classify("eventtimeout"),
            MrcLine::Event("eventtimeout".into())
        );
    }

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

        #[test]
        fn classify_never_panics(s in ".{0,80}") {
            let _ = classify(&s);
        }
    }
}
