//! Each robot's log files of a run (`full_log.csv`, `control_log.csv`, `odometry.log`): their
//! lines, and a download's copies written to unlinked temporary files as the records pass.

use std::fs::File;
use std::io::{self, BufWriter, Seek, Write};

use convoy_proto::FollowerRecord;
use convoy_proto::log::{CONTROL_LOG_HEADER, FULL_LOG_HEADER, mrc_log_line};
use convoy_proto::wire::OdometryRecord;
use convoy_record::Versioned;

/// A robot's log files, in the order a download holds them.
pub const FILES: [LogFile; 3] = [LogFile::Full, LogFile::Control, LogFile::Odometry];

/// One of a robot's log files.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogFile {
    /// The thesis's full log columns, then `seq` and `param_version`.
    Full,
    /// The thesis's control log columns, then `seq` and `param_version`.
    Control,
    /// mrc's log format, one odometry sample a line.
    Odometry,
}

impl LogFile {
    pub fn name(self) -> &'static str {
        match self {
            Self::Full => "full_log.csv",
            Self::Control => "control_log.csv",
            Self::Odometry => "odometry.log",
        }
    }

    pub fn parse(name: &str) -> Option<Self> {
        FILES.into_iter().find(|f| f.name() == name)
    }

    /// The file's first line, if it has one.
    pub fn header(self) -> Option<String> {
        match self {
            Self::Full => Some(format!("{FULL_LOG_HEADER},seq,param_version\n")),
            Self::Control => Some(format!("{CONTROL_LOG_HEADER},seq,param_version\n")),
            Self::Odometry => None,
        }
    }

    /// The file's line of a step (None for the odometry log).
    pub fn step_line(self, r: &Versioned<FollowerRecord>) -> Option<String> {
        let row = match self {
            Self::Full => r.value.full_log_row(),
            Self::Control => r.value.control_log_row(),
            Self::Odometry => return None,
        };
        Some(format!("{row},{},{}\n", r.seq, r.param_version))
    }

    /// The odometry log's line of a sample.
    pub fn odometry_line(o: &OdometryRecord) -> String {
        let mut line = mrc_log_line(
            o.pose.x,
            o.pose.y,
            o.pose.heading_rad,
            o.velocity_mps,
            o.time_s,
        );
        line.push('\n');
        line
    }

    /// The whole file from a robot's steps or odometry.
    pub fn text(self, steps: &[Versioned<FollowerRecord>], odometry: &[OdometryRecord]) -> String {
        let mut out = self.header().unwrap_or_default();
        match self {
            Self::Full | Self::Control => {
                steps
                    .iter()
                    .filter_map(|s| self.step_line(s))
                    .for_each(|l| out.push_str(&l));
            }
            Self::Odometry => odometry
                .iter()
                .for_each(|o| out.push_str(&Self::odometry_line(o))),
        }
        out
    }
}

/// A file that no directory names: it is gone once closed, whatever happens to the download.
fn unnamed_file() -> io::Result<File> {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let path = std::env::temp_dir().join(format!(
        "convoy-download-{}-{n}-{}",
        std::process::id(),
        convoy_proto::clock::unix_now_s().to_bits()
    ));
    let file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create_new(true)
        .open(&path)?;
    std::fs::remove_file(&path)?;
    Ok(file)
}

/// Every robot's log files of one download, written line by line as the run's records pass
/// (on disk, in unnamed files: the memory stays a buffer a file however long the run).
#[derive(Debug)]
pub struct Spill {
    /// Per robot in convoy order: its id and its files in [`FILES`] order.
    robots: Vec<(String, [BufWriter<File>; 3])>,
}

impl Spill {
    pub fn new(robots: &[String]) -> io::Result<Self> {
        let file = |f: LogFile| -> io::Result<BufWriter<File>> {
            let mut w = BufWriter::new(unnamed_file()?);
            if let Some(h) = f.header() {
                w.write_all(h.as_bytes())?;
            }
            Ok(w)
        };
        let robots = robots
            .iter()
            .map(|id| {
                Ok((
                    id.clone(),
                    [file(FILES[0])?, file(FILES[1])?, file(FILES[2])?],
                ))
            })
            .collect::<io::Result<_>>()?;
        Ok(Self { robots })
    }

    /// Robot `k`'s step, on its full and control logs.
    pub fn step(&mut self, k: usize, s: &Versioned<FollowerRecord>) -> io::Result<()> {
        let Some((_, files)) = self.robots.get_mut(k) else {
            return Ok(());
        };
        for (f, w) in FILES.iter().zip(files.iter_mut()) {
            if let Some(line) = f.step_line(s) {
                w.write_all(line.as_bytes())?;
            }
        }
        Ok(())
    }

    /// Robot `k`'s odometry sample, on its odometry log.
    pub fn odometry(&mut self, k: usize, o: &OdometryRecord) -> io::Result<()> {
        if let Some((_, [_, _, w])) = self.robots.get_mut(k) {
            w.write_all(LogFile::odometry_line(o).as_bytes())?;
        }
        Ok(())
    }

    /// Each file with its path in the download (`ROBOT/NAME`), rewound to be read.
    pub fn into_files(self) -> io::Result<Vec<(String, File)>> {
        let mut out = Vec::new();
        for (id, files) in self.robots {
            for (f, w) in FILES.iter().zip(files) {
                let mut file = w.into_inner().map_err(io::IntoInnerError::into_error)?;
                file.rewind()?;
                out.push((format!("{id}/{}", f.name()), file));
            }
        }
        Ok(out)
    }
}
