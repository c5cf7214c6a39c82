//! The agent's local logs in the thesis formats (full_log.csv, control_log.csv, mrc-style
//! odometry.log), appended to and flushed record by record, from a writer off the control loop.

use std::collections::VecDeque;
use std::io::Write;
use std::path::PathBuf;

use convoy_proto::FollowerRecord;
use convoy_proto::log::{CONTROL_LOG_HEADER, FULL_LOG_HEADER, mrc_log_line};

use convoy_proto::smrcl::OdoSample;

/// A log directory or file that could not be created.
#[derive(Debug, thiserror::Error)]
#[error("log directory {}: {source}", dir.display())]
pub struct LogError {
    pub dir: PathBuf,
    #[source]
    pub source: std::io::Error,
}

/// Thesis-format logs, each record flushed as it comes.
#[derive(Debug)]
pub struct Logs {
    full: Option<std::io::BufWriter<std::fs::File>>,
    control: Option<std::io::BufWriter<std::fs::File>>,
    odometry: Option<std::io::BufWriter<std::fs::File>>,
}

impl Logs {
    pub fn open(dir: Option<&PathBuf>, follower: bool) -> Result<Self, LogError> {
        let Some(dir) = dir else {
            return Ok(Self {
                full: None,
                control: None,
                odometry: None,
            });
        };
        let err = |source| LogError {
            dir: dir.clone(),
            source,
        };
        std::fs::create_dir_all(dir).map_err(err)?;
        // Appended to, so a restarted agent continues its logs instead of erasing them.
        let create = |name: &str, header: Option<&str>| -> Result<_, LogError> {
            let path = dir.join(name);
            let fresh = std::fs::metadata(&path).map_or(true, |m| m.len() == 0);
            let file = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&path)
                .map_err(err)?;
            let mut w = std::io::BufWriter::new(file);
            if let (true, Some(h)) = (fresh, header) {
                writeln!(w, "{h}").and_then(|()| w.flush()).map_err(err)?;
            }
            Ok(Some(w))
        };
        Ok(Self {
            full: if follower {
                create("full_log.csv", Some(FULL_LOG_HEADER))?
            } else {
                None
            },
            control: if follower {
                create("control_log.csv", Some(CONTROL_LOG_HEADER))?
            } else {
                None
            },
            odometry: create("odometry.log", None)?,
        })
    }

    pub fn record(&mut self, r: &FollowerRecord) {
        for (w, row) in [
            (&mut self.full, r.full_log_row()),
            (&mut self.control, r.control_log_row()),
        ] {
            if let Some(f) = w
                && writeln!(f, "{row}").and_then(|()| f.flush()).is_err()
            {
                tracing::error!("local log write failed; this log stops");
                *w = None;
            }
        }
    }

    pub fn odometry(&mut self, s: &OdoSample) {
        if let Some(f) = &mut self.odometry {
            let line = mrc_log_line(
                s.pose.x,
                s.pose.y,
                s.pose.heading_rad,
                s.velocity_mps,
                s.time_s,
            );
            if writeln!(f, "{line}").and_then(|()| f.flush()).is_err() {
                self.odometry = None;
            }
        }
    }

    pub fn flush(&mut self) {
        for f in [&mut self.full, &mut self.control, &mut self.odometry]
            .into_iter()
            .flatten()
        {
            let _ = f.flush();
        }
    }

    /// Moves the files to a writer thread, so disk I/O never sits on the control loop.
    pub(crate) fn spawn(mut self) -> LogSink {
        let (tx, rx) = std::sync::mpsc::sync_channel::<LogItem>(LOG_QUEUE);
        let thread = std::thread::spawn(move || {
            for item in rx {
                match item {
                    LogItem::Record(r) => self.record(&r),
                    LogItem::Odometry(s) => self.odometry(&s),
                }
            }
            self.flush();
        });
        LogSink {
            inner: Some((tx, thread)),
            overflow: VecDeque::new(),
        }
    }
}

/// Items queued for the log writer thread; past this (a stalled disk) they wait in order in
/// the sink's overflow, never dropped, and the control loop never waits.
pub const LOG_QUEUE: usize = 4096;

enum LogItem {
    Record(FollowerRecord),
    Odometry(OdoSample),
}

/// The control loop's end of the log writer thread (disabled when the uplink writes the logs,
/// so the local files and the spool come from one writer and agree record for record).
pub(crate) struct LogSink {
    inner: Option<(
        std::sync::mpsc::SyncSender<LogItem>,
        std::thread::JoinHandle<()>,
    )>,
    overflow: VecDeque<LogItem>,
}

impl std::fmt::Debug for LogSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LogSink")
            .field("enabled", &self.inner.is_some())
            .field("overflow", &self.overflow.len())
            .finish()
    }
}

impl LogSink {
    pub(crate) fn disabled() -> Self {
        Self {
            inner: None,
            overflow: VecDeque::new(),
        }
    }

    pub(crate) fn record(&mut self, r: &FollowerRecord) {
        self.push(LogItem::Record(*r));
    }

    pub(crate) fn odometry(&mut self, s: &OdoSample) {
        self.push(LogItem::Odometry(*s));
    }

    /// Queues without waiting, keeping the order: the overflow drains first.
    fn push(&mut self, item: LogItem) {
        use std::sync::mpsc::TrySendError;
        let Some((tx, _)) = &self.inner else {
            return;
        };
        self.overflow.push_back(item);
        while let Some(next) = self.overflow.pop_front() {
            match tx.try_send(next) {
                Ok(()) => {}
                Err(TrySendError::Full(next)) => {
                    self.overflow.push_front(next);
                    return;
                }
                Err(TrySendError::Disconnected(_)) => {
                    self.overflow.clear();
                    return;
                }
            }
        }
    }

    /// Writes out what is queued and closes the files.
    pub(crate) async fn finish(self) {
        if let Some((tx, thread)) = self.inner {
            let overflow = self.overflow;
            let _ = tokio::task::spawn_blocking(move || {
                for item in overflow {
                    if tx.send(item).is_err() {
                        break;
                    }
                }
                drop(tx);
                thread.join()
            })
            .await;
        }
    }
}
