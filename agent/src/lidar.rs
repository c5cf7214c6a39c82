//! The LiDAR link: a URG speaking SCIP 2.0 over a serial port (tokio-serial) or TCP
//! (`tcp:HOST:PORT`), with power-up handshake, sensor description, MD streaming and QT on the
//! way out; or the lab's laser server (`ulms:HOST:PORT`) pushing its XML scans.

use std::io;
use std::path::PathBuf;
use std::pin::Pin;
use std::time::{Duration, Instant};

use convoy_proto::ScanGeometry;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::sync::{mpsc, watch};
use tokio_serial::SerialPortBuilderExt;

use convoy_proto::scip::{Command, Decoder, Encoding, Reply, ScanRange};
use convoy_proto::ulms::{Codec, ScanRequest, UlmsDecoder};

/// Where the LiDAR is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LidarSource {
    /// A serial device, `/dev/ttyACM0` on an SMR.
    Serial(PathBuf),
    /// An Ethernet model (SCIP 2.2, port 10940), or anything speaking SCIP over TCP.
    Tcp(String),
    /// DTU's `ulmsserver` (TCP 24919), which owns the sensor and pushes scans in this codec.
    Ulms(String, Codec),
}

impl LidarSource {
    /// `/dev/ttyACM0`, `tcp:HOST:PORT`, `ulms:HOST:PORT` or `ulms:HOST:PORT?codec=BIN`.
    pub fn parse(s: &str) -> Result<Self, String> {
        if let Some(addr) = s.strip_prefix("tcp:") {
            return Ok(LidarSource::Tcp(addr.to_string()));
        }
        let Some(rest) = s.strip_prefix("ulms:") else {
            return Ok(LidarSource::Serial(PathBuf::from(s)));
        };
        let Some((addr, query)) = rest.split_once('?') else {
            return Ok(LidarSource::Ulms(rest.to_string(), Codec::Hex));
        };
        query
            .strip_prefix("codec=")
            .and_then(Codec::parse)
            .map(|c| LidarSource::Ulms(addr.to_string(), c))
            .ok_or_else(|| format!("--lidar {s}: after `?` expected codec=HEX or codec=BIN"))
    }
}

impl std::fmt::Display for LidarSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LidarSource::Serial(p) => write!(f, "{}", p.display()),
            LidarSource::Tcp(a) => write!(f, "tcp:{a}"),
            LidarSource::Ulms(a, Codec::Hex) => write!(f, "ulms:{a}"),
            LidarSource::Ulms(a, c) => write!(f, "ulms:{a}?codec={}", c.name()),
        }
    }
}

/// Why the LiDAR link failed; each reads as one clear line.
#[derive(Debug, thiserror::Error)]
pub enum LidarError {
    #[error("LiDAR {0}: no such device")]
    NotFound(String),
    #[error("LiDAR {0}: busy, another process holds it")]
    Busy(String),
    #[error("LiDAR {0}: cannot open: {1}")]
    Open(String, String),
    #[error("LiDAR {device}: no answer to {command} within {ms} ms")]
    Timeout {
        device: String,
        command: String,
        ms: u64,
    },
    #[error("LiDAR {device}: {command} answered with status {status}")]
    Status {
        device: String,
        command: String,
        status: String,
    },
    #[error("LiDAR {0}: stays in SCIP 1.1 (answered SCIP2.0 with {1:?})")]
    Scip11(String, String),
    #[error("LiDAR {0}: PP reply lacks {1}")]
    Description(String, &'static str),
    #[error("LiDAR {0}: disconnected")]
    Disconnected(String),
    #[error("LiDAR {0}: {1}")]
    Io(String, io::Error),
    #[error("LiDAR {0}: {1}")]
    Ulms(String, convoy_proto::ulms::UlmsError),
}

/// What the sensor says about itself.
#[derive(Debug, Clone, Default)]
pub struct SensorInfo {
    pub vv: Vec<(String, String)>,
    pub pp: Vec<(String, String)>,
    pub ii: Vec<(String, String)>,
    pub first_step: u16,
    pub last_step: u16,
    pub geometry: Option<ScanGeometry>,
}

/// One scan as received.
#[derive(Debug, Clone)]
pub struct Scan {
    /// The sensor's 24-bit millisecond clock.
    pub timestamp_ms: u32,
    pub ranges_mm: Vec<u32>,
    pub received: Instant,
}

trait Stream: AsyncRead + AsyncWrite + Send + Unpin {}
impl<T: AsyncRead + AsyncWrite + Send + Unpin> Stream for T {}

/// An open, described LiDAR.
pub struct LidarLink {
    source: String,
    io: Pin<Box<dyn Stream>>,
    decoder: Decoder,
    /// Set for an ulmsserver source: its replies are XML, not SCIP.
    ulms: Option<UlmsDecoder>,
    /// A scan read during the handshake, handed out first.
    pending: Option<Scan>,
    buf: Vec<u8>,
    /// Replies that failed their checksum or framing and were dropped.
    pub dropped_frames: u64,
    pub info: SensorInfo,
}

impl std::fmt::Debug for LidarLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LidarLink")
            .field("source", &self.source)
            .field("info", &self.info)
            .finish()
    }
}

const REPLY_TIMEOUT: Duration = Duration::from_millis(1000);

fn kv(reply: &Reply) -> Vec<(String, String)> {
    reply.info.clone()
}

impl LidarLink {
    /// Opens the device, switches it to SCIP 2.0 and reads VV, PP and II.
    pub async fn open(source: &LidarSource) -> Result<Self, LidarError> {
        let name = source.to_string();
        let io: Pin<Box<dyn Stream>> = match source {
            LidarSource::Serial(path) => {
                if !path.exists() {
                    return Err(LidarError::NotFound(name));
                }
                let port = tokio_serial::new(path.to_string_lossy(), 115_200)
                    .open_native_async()
                    .map_err(|e| match e.kind {
                        tokio_serial::ErrorKind::NoDevice if e.description.contains("lock") => {
                            LidarError::Busy(name.clone())
                        }
                        tokio_serial::ErrorKind::Io(io::ErrorKind::NotFound) => {
                            LidarError::NotFound(name.clone())
                        }
                        _ => LidarError::Open(name.clone(), e.description.clone()),
                    })?;
                Box::pin(port)
            }
            LidarSource::Tcp(addr) | LidarSource::Ulms(addr, _) => {
                let sock =
                    tokio::time::timeout(REPLY_TIMEOUT, tokio::net::TcpStream::connect(addr))
                        .await
                        .map_err(|_| LidarError::Open(name.clone(), "connection timed out".into()))?
                        .map_err(|e| LidarError::Open(name.clone(), e.to_string()))?;
                let _ = sock.set_nodelay(true);
                Box::pin(sock)
            }
        };
        let ulms = match source {
            LidarSource::Ulms(_, codec) => Some(*codec),
            _ => None,
        };
        let mut link = Self {
            source: name,
            io,
            decoder: Decoder::new(),
            ulms: ulms.map(|_| UlmsDecoder::default()),
            pending: None,
            buf: vec![0; 8192],
            dropped_frames: 0,
            info: SensorInfo::default(),
        };
        if let Some(codec) = ulms {
            link.ulms_handshake(codec).await?;
        } else {
            link.handshake().await?;
        }
        Ok(link)
    }

    /// Asks ulmsserver to push every scan in `codec` and takes the beam layout from the first.
    async fn ulms_handshake(&mut self, codec: Codec) -> Result<(), LidarError> {
        let request = ScanRequest { codec, pose: false };
        self.write_line(&request.push_line()).await?;
        let first = self.next_ulms_scan(Instant::now() + REPLY_TIMEOUT).await?;
        self.info.pp = vec![("MODL".into(), "ulmsserver".into())];
        self.info.first_step = 0;
        self.info.last_step = first.1.count.saturating_sub(1) as u16;
        self.info.geometry = Some(first.1);
        self.pending = Some(first.0);
        Ok(())
    }

    /// The next scan ulmsserver pushed, and its layout; broken replies are counted and skipped.
    async fn next_ulms_scan(
        &mut self,
        deadline: Instant,
    ) -> Result<(Scan, ScanGeometry), LidarError> {
        loop {
            let parsed = self.ulms.as_mut().and_then(UlmsDecoder::next_scan);
            match parsed {
                Some(Ok(u)) => {
                    let received = Instant::now();
                    let tod_s = u.tod_s.unwrap_or_else(convoy_proto::clock::unix_now_s);
                    // The 24-bit millisecond clock the rest of the agent maps onto mrc's.
                    let timestamp_ms = ((tod_s * 1000.0) as u64 & 0xFF_FFFF) as u32;
                    let scan = Scan {
                        timestamp_ms,
                        ranges_mm: u.ranges_mm,
                        received,
                    };
                    return Ok((scan, u.geometry));
                }
                Some(Err(e)) => {
                    self.dropped_frames += 1;
                    tracing::debug!(lidar = %self.source, error = %LidarError::Ulms(self.source.clone(), e), "reply dropped");
                }
                None => {
                    let left = deadline.saturating_duration_since(Instant::now());
                    let n = tokio::time::timeout(left, self.io.read(&mut self.buf))
                        .await
                        .map_err(|_| LidarError::Timeout {
                            device: self.source.clone(),
                            command: "scanget".into(),
                            ms: left.as_millis() as u64,
                        })?;
                    match n {
                        Ok(0) => return Err(LidarError::Disconnected(self.source.clone())),
                        Err(e) => return Err(self.io_err(e)),
                        Ok(n) => {
                            if let Some(d) = self.ulms.as_mut() {
                                d.push(&self.buf[..n]);
                            }
                        }
                    }
                }
            }
        }
    }

    pub fn source(&self) -> &str {
        &self.source
    }

    async fn handshake(&mut self) -> Result<(), LidarError> {
        // SCIP 1.1 answers with a one-character status "0" once switched; a sensor already in
        // 2.0 (or in time-adjust mode) answers 0E, and TM2 leaves time-adjust mode.
        let r = self.request_raw(&Command::Scip20.line()).await?;
        match r.status.as_str() {
            "0" | "00" => {}
            "0E" => {
                let _ = self.request_raw(&Command::Tm(2).line()).await?;
            }
            other => return Err(LidarError::Scip11(self.source.clone(), other.to_string())),
        }
        // A sensor left streaming by an earlier session stops here; one left in time-adjust
        // mode answers QT with 0E (as urg_c reads it) and leaves the mode with TM2.
        if self.request_raw(&Command::Qt.line()).await?.status == "0E" {
            self.request(&Command::Tm(2)).await?;
        }
        self.request(&Command::Qt).await?;
        self.info.vv = kv(&self.request(&Command::Vv).await?);
        let pp = self.request(&Command::Pp).await?;
        self.info.ii = kv(&self.request(&Command::Ii).await?);
        let num = |k: &'static str| -> Result<u32, LidarError> {
            pp.info(k)
                .and_then(|v| v.trim().parse().ok())
                .ok_or_else(|| LidarError::Description(self.source.clone(), k))
        };
        let (amin, amax, afrt, ares) = (num("AMIN")?, num("AMAX")?, num("AFRT")?, num("ARES")?);
        self.info.first_step = amin as u16;
        self.info.last_step = amax as u16;
        self.info.geometry = Some(ScanGeometry::from_pp(amin, amax, afrt, ares));
        self.info.pp = kv(&pp);
        Ok(())
    }

    /// The scan geometry from PP.
    pub fn geometry(&self) -> ScanGeometry {
        self.info.geometry.unwrap_or_else(ScanGeometry::urg04lx)
    }

    async fn write_line(&mut self, line: &str) -> Result<(), LidarError> {
        let bytes = format!("{line}\n");
        self.io
            .write_all(bytes.as_bytes())
            .await
            .map_err(|e| self.io_err(e))?;
        self.io.flush().await.map_err(|e| self.io_err(e))
    }

    fn io_err(&self, e: io::Error) -> LidarError {
        LidarError::Io(self.source.clone(), e)
    }

    /// The next reply from the sensor, counting and skipping broken ones.
    async fn next_reply(
        &mut self,
        deadline: Instant,
        what: &str,
    ) -> Result<Result<Reply, convoy_proto::scip::FailedReply>, LidarError> {
        loop {
            if let Some(r) = self.decoder.next_reply() {
                return Ok(r);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            let n = tokio::time::timeout(left, self.io.read(&mut self.buf))
                .await
                .map_err(|_| LidarError::Timeout {
                    device: self.source.clone(),
                    command: what.to_string(),
                    ms: REPLY_TIMEOUT.as_millis() as u64,
                })?;
            match n {
                Ok(0) => return Err(LidarError::Disconnected(self.source.clone())),
                // A pseudo-terminal whose other side went away reads EIO.
                Err(e) if e.raw_os_error() == Some(5) => {
                    return Err(LidarError::Disconnected(self.source.clone()));
                }
                Err(e) => return Err(self.io_err(e)),
                Ok(n) => self.decoder.push(&self.buf[..n]),
            }
        }
    }

    /// Sends a command line and waits for the reply that echoes it (older stream frames are
    /// skipped). The reply comes back whatever its status.
    async fn request_raw(&mut self, line: &str) -> Result<Reply, LidarError> {
        self.write_line(line).await?;
        let deadline = Instant::now() + REPLY_TIMEOUT;
        loop {
            match self.next_reply(deadline, line).await? {
                Ok(r) if r.command == line => return Ok(r),
                Err(f) if f.command == line => {
                    if let Some(status) = f.status {
                        return Ok(Reply {
                            command: f.command,
                            status,
                            ..Reply::default()
                        });
                    }
                    self.dropped_frames += 1;
                }
                Ok(_) => {}
                Err(_) => self.dropped_frames += 1,
            }
        }
    }

    /// A command that must succeed (00, 99, or BM's 02 "already on").
    async fn request(&mut self, cmd: &Command) -> Result<Reply, LidarError> {
        let line = cmd.line();
        let r = self.request_raw(&line).await?;
        if r.is_success() || (matches!(cmd, Command::Bm) && r.status == "02") {
            Ok(r)
        } else {
            Err(LidarError::Status {
                device: self.source.clone(),
                command: line,
                status: r.status,
            })
        }
    }

    /// Starts endless MD streaming of every measurable step (ulmsserver already pushes).
    pub async fn start_streaming(&mut self) -> Result<(), LidarError> {
        if self.ulms.is_some() {
            return Ok(());
        }
        self.request(&Command::Bm).await?;
        let range = ScanRange {
            start: self.info.first_step,
            end: self.info.last_step,
            cluster: 1,
        };
        self.request(&Command::Stream {
            encoding: Encoding::ThreeChar,
            range,
            interval: 0,
            scans: 0,
        })
        .await?;
        Ok(())
    }

    /// The next streamed scan; broken frames are counted in `dropped_frames` and skipped.
    pub async fn next_scan(&mut self, timeout: Duration) -> Result<Scan, LidarError> {
        let deadline = Instant::now() + timeout;
        let expected = self.geometry().count;
        if let Some(scan) = self.pending.take() {
            return Ok(scan);
        }
        if self.ulms.is_some() {
            loop {
                let (scan, geometry) = self.next_ulms_scan(deadline).await?;
                if geometry.count == expected {
                    return Ok(scan);
                }
                // The layout changed under the agent: the scan cannot be read as the others.
                self.dropped_frames += 1;
            }
        }
        loop {
            match self.next_reply(deadline, "MD scan").await? {
                Ok(r) if r.status == "99" && r.values.len() == expected => {
                    if let Some(ts) = r.timestamp {
                        return Ok(Scan {
                            timestamp_ms: ts,
                            ranges_mm: r.values,
                            received: Instant::now(),
                        });
                    }
                    self.dropped_frames += 1;
                }
                Ok(r) if r.command.starts_with("MD") && r.status == "99" => {
                    self.dropped_frames += 1
                }
                Ok(_) => {}
                Err(_) => self.dropped_frames += 1,
            }
        }
    }

    /// Laser off and streaming stopped (best effort).
    pub async fn stop(&mut self) {
        if self.ulms.is_some() {
            return; // ulmsserver owns the sensor; closing the socket ends the push.
        }
        let _ = tokio::time::timeout(Duration::from_millis(300), self.write_line("QT")).await;
    }
}

/// What the LiDAR task reports to the loop.
#[derive(Debug)]
pub enum LidarEvent {
    /// A scan, and the frames dropped so far.
    Scan(Scan, u64),
    /// The sensor went silent or away; it is being reopened.
    Lost,
    /// It streams again.
    Back,
}

/// Owns the LiDAR: streams scans, reopens with backoff when it vanishes, QT at the end.
pub async fn stream_scans(
    mut link: LidarLink,
    source: LidarSource,
    tx: mpsc::Sender<LidarEvent>,
    mut stop: watch::Receiver<bool>,
) {
    let mut dropped_before = 0u64;
    loop {
        let result = tokio::select! {
            r = link.next_scan(Duration::from_millis(500)) => r,
            _ = stop.changed() => {
                link.stop().await;
                return;
            }
        };
        match result {
            Ok(scan) => {
                if tx
                    .send(LidarEvent::Scan(scan, dropped_before + link.dropped_frames))
                    .await
                    .is_err()
                {
                    link.stop().await;
                    return;
                }
            }
            Err(e) => {
                dropped_before += link.dropped_frames;
                tracing::warn!(lidar = %source, error = %e, "LiDAR lost; reopening");
                let _ = tx.send(LidarEvent::Lost).await;
                // The old link closed first: a serial port is opened exclusively (TIOCEXCL),
                // and a LiDAR that only stalled (still there, not answering) could not be
                // opened again while this process held it.
                drop(link);
                let mut backoff = Duration::from_millis(50);
                link = loop {
                    tokio::select! {
                        _ = tokio::time::sleep(backoff) => {}
                        _ = stop.changed() => return,
                    }
                    match LidarLink::open(&source).await {
                        Ok(mut l) => match l.start_streaming().await {
                            Ok(()) => break l,
                            Err(e) => {
                                tracing::debug!(lidar = %source, error = %e, "LiDAR not streaming yet")
                            }
                        },
                        Err(e) if backoff >= Duration::from_secs(1) => {
                            tracing::debug!(lidar = %source, error = %e, "LiDAR still gone")
                        }
                        Err(_) => {}
                    }
                    backoff = (backoff * 2).min(Duration::from_secs(2));
                };
                tracing::info!(lidar = %source, "LiDAR is back");
                let _ = tx.send(LidarEvent::Back).await;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_source_names_its_link_and_ulmsservers_codec() {
        let parse = |s: &str| LidarSource::parse(s);
        assert_eq!(
            parse("/dev/ttyACM0"),
            Ok(LidarSource::Serial("/dev/ttyACM0".into()))
        );
        assert_eq!(parse("tcp:h:1"), Ok(LidarSource::Tcp("h:1".into())));
        assert_eq!(
            parse("ulms:h:24919"),
            Ok(LidarSource::Ulms("h:24919".into(), Codec::Hex))
        );
        let bin = parse("ulms:h:24919?codec=bin");
        assert_eq!(bin, Ok(LidarSource::Ulms("h:24919".into(), Codec::Bin)));
        assert_eq!(
            bin.map(|s| s.to_string()),
            Ok("ulms:h:24919?codec=BIN".into())
        );
        assert!(parse("ulms:h:24919?codec=TAG").is_err());
    }
}
