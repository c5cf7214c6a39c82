//! The agent's spool on disk: one append-only JSONL file per (run, stream) with its
//! acknowledged watermark, read back after a restart (a torn last line cut off), and the
//! record ends of each run the robot's part in has ended.

use std::collections::{HashMap, VecDeque};
use std::io::{BufRead as _, Read as _, Seek as _, Write as _};
use std::path::{Path, PathBuf};

use convoy_proto::wire::{SeqRecord, StreamEnd, StreamKind};
use serde::{Deserialize, Serialize};

/// One stream's spool: an append-only JSONL file and the acknowledged watermark.
pub(super) struct Spool {
    pub(super) file: std::fs::File,
    /// The same file, shared with the blocking thread that fsyncs it.
    pub(super) sync_handle: std::sync::Arc<std::fs::File>,
    pub(super) acked_path: PathBuf,
    /// The file, to read records back from.
    data_path: PathBuf,
    pub(super) acked: Option<u64>,
    /// The first unacknowledged records, at most [`memory_window`] of them: an agent cut off
    /// from the server for hours keeps the rest on disk only and reads them back as these go.
    pending: VecDeque<SeqRecord>,
    /// Unacknowledged records past `pending` are in the file only, from this byte on.
    spilled_at: Option<u64>,
    /// The file's length: where the next record goes.
    len: u64,
    window: usize,
    /// Highest seq sent on the current connection.
    pub(super) sent: Option<u64>,
    /// Highest seq written to the file, and highest known to be on the disk (fsynced). Only
    /// durable records are sent, so whatever the server acknowledged, the agent could resend.
    pub(super) written: Option<u64>,
    pub(super) durable: Option<u64>,
}

/// A run's name as a file name: anything but letters, digits, `-` and `_` becomes `_`.
fn safe_name(run: &str) -> String {
    run.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

pub(super) fn spool_paths(dir: &Path, run: &str, stream: StreamKind) -> (PathBuf, PathBuf) {
    let safe = safe_name(run);
    (
        dir.join(format!("{safe}.{}.jsonl", stream.as_str())),
        dir.join(format!("{safe}.{}.acked", stream.as_str())),
    )
}

/// How many unacknowledged records of a stream a spool keeps in memory: four times what may be
/// in flight (five batches), so sending never waits on the disk; 800 scans (about 2.5 MB),
/// 4000 steps or odometry samples.
pub(super) fn memory_window(stream: StreamKind) -> usize {
    stream.batch_len() * 20
}

/// What a spool file held at startup: the first unacknowledged records (up to the window)
/// and where the rest begin, and what was torn off its end.
#[derive(Debug, Default, PartialEq)]
pub(super) struct SpoolFile {
    pub(super) records: VecDeque<SeqRecord>,
    /// The byte where the first unacknowledged record past `records` begins, if there is one.
    pub(super) spilled_at: Option<u64>,
    /// The highest seq the file ever named: a torn last line's too, if it got that far, so
    /// no seq is given out twice.
    pub(super) last_seq: Option<u64>,
    /// The highest seq of a whole record in the file.
    pub(super) last_whole: Option<u64>,
    /// The bytes of whole lines (where a torn tail begins).
    pub(super) whole_len: u64,
    /// Bytes past the last whole line (a write cut short by a crash), dropped.
    pub(super) torn_bytes: usize,
    /// Whole lines that did not parse, skipped.
    pub(super) bad_lines: usize,
}

/// The seq a record line starts with (`{"seq":N,...`), even when the rest of it is torn off.
fn leading_seq(line: &[u8]) -> Option<u64> {
    let rest = line.strip_prefix(br#"{"seq":"#)?;
    let digits = rest.iter().take_while(|b| b.is_ascii_digit()).count();
    std::str::from_utf8(&rest[..digits]).ok()?.parse().ok()
}

/// Reads a spool file line by line (never whole into memory): whole lines are records, an
/// unterminated tail is torn; the first `window` records past `acked` are kept.
pub(super) fn scan_spool(
    mut r: impl std::io::BufRead,
    acked: Option<u64>,
    window: usize,
) -> std::io::Result<SpoolFile> {
    let mut out = SpoolFile::default();
    let mut line = Vec::new();
    loop {
        line.clear();
        let n = r.read_until(b'\n', &mut line)?;
        if n == 0 {
            return Ok(out);
        }
        if line.last() != Some(&b'\n') {
            out.torn_bytes = n;
            out.last_seq = out.last_seq.max(leading_seq(&line));
            return Ok(out);
        }
        let at = out.whole_len;
        out.whole_len += n as u64;
        let body = &line[..n - 1];
        if body.is_empty() {
            continue;
        }
        match serde_json::from_slice::<SeqRecord>(body) {
            Ok(rec) => {
                out.last_seq = out.last_seq.max(Some(rec.seq));
                out.last_whole = out.last_whole.max(Some(rec.seq));
                if acked.is_some_and(|a| rec.seq <= a) {
                    continue;
                }
                if out.spilled_at.is_none() && out.records.len() < window {
                    out.records.push_back(rec);
                } else if out.spilled_at.is_none() {
                    out.spilled_at = Some(at);
                }
            }
            Err(_) => {
                out.bad_lines += 1;
                out.last_seq = out.last_seq.max(leading_seq(body));
            }
        }
    }
}

/// Opens a stream's spool: reads what it holds, cuts a torn last line off (reported), keeps
/// the first of what the server has not acknowledged in memory (the rest stays on disk), and
/// makes it all durable before any is sent again. Also returns the next seq to give out: past
/// every seq the file or the server has seen.
pub(super) fn open_spool(
    dir: &Path,
    run: &str,
    stream: StreamKind,
) -> std::io::Result<(Spool, u64)> {
    let (data, acked_path) = spool_paths(dir, run, stream);
    let acked: Option<u64> = std::fs::read_to_string(&acked_path)
        .ok()
        .and_then(|t| t.trim().parse().ok());
    let window = memory_window(stream);
    let found = match std::fs::File::open(&data) {
        Ok(f) => scan_spool(std::io::BufReader::new(f), acked, window)?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => SpoolFile::default(),
        Err(e) => return Err(e),
    };
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&data)?;
    if found.torn_bytes > 0 {
        tracing::warn!(spool = %data.display(), torn_bytes = found.torn_bytes,
            seq = ?found.last_seq, "spool ends in a torn line (a write cut short); dropped");
        file.set_len(found.whole_len)?;
    }
    if found.bad_lines > 0 {
        tracing::warn!(spool = %data.display(), lines = found.bad_lines, "spool lines that do not parse; skipped");
    }
    file.sync_data()?;
    let next_seq = found.last_seq.max(acked).map_or(0, |s| s + 1);
    let last = found.last_whole.filter(|&l| acked.is_none_or(|a| l > a));
    let spool = Spool {
        sync_handle: std::sync::Arc::new(file.try_clone()?),
        file,
        acked_path,
        data_path: data,
        acked,
        pending: found.records,
        spilled_at: found.spilled_at,
        len: found.whole_len,
        window,
        sent: None,
        written: last,
        durable: last,
    };
    Ok((spool, next_seq))
}

impl Spool {
    /// Appends a record: its line is written to the file (one call, append mode, so a crash
    /// leaves it whole or torn at the end), and it is kept in memory if the window has room
    /// and nothing before it waits on disk.
    /// A record the file could not take stays in memory (it is still sent), whatever the
    /// window; the error is returned for the caller to report.
    pub(super) fn append(&mut self, rec: SeqRecord) -> std::io::Result<()> {
        let mut line = serde_json::to_vec(&rec).unwrap_or_default();
        line.push(b'\n');
        let at = self.len;
        self.written = Some(self.written.map_or(rec.seq, |w| w.max(rec.seq)));
        if let Err(e) = self.file.write_all(&line) {
            // What part of the line went out is skipped when the file is read back (a line
            // that does not parse); the offsets follow the file as it is.
            self.len = self.file.metadata().map_or(self.len, |m| m.len());
            self.pending.push_back(rec);
            return Err(e);
        }
        self.len += line.len() as u64;
        if self.spilled_at.is_none() && self.pending.len() < self.window {
            self.pending.push_back(rec);
        } else if self.spilled_at.is_none() {
            self.spilled_at = Some(at);
        }
        Ok(())
    }

    /// The records in memory, from the first unacknowledged on.
    pub(super) fn pending(&self) -> &VecDeque<SeqRecord> {
        &self.pending
    }

    /// Nothing is left to acknowledge.
    pub(super) fn is_drained(&self) -> bool {
        self.pending.is_empty() && self.spilled_at.is_none()
    }

    /// Records written and not yet acknowledged.
    pub(super) fn unacked(&self) -> u64 {
        let next = |s: Option<u64>| s.map_or(0, |s| s + 1);
        next(self.written).saturating_sub(next(self.acked))
    }

    /// Everything up to `upto` is stored: it leaves memory (and the acknowledged watermark
    /// is written), and records waiting on disk are read back into the window.
    pub(super) fn ack(&mut self, upto: u64) {
        while self.pending.front().is_some_and(|r| r.seq <= upto) {
            self.pending.pop_front();
        }
        self.acked = Some(self.acked.map_or(upto, |a| a.max(upto)));
        let refill = self.spilled_at.is_some() && self.pending.len() <= self.window / 2;
        off_the_runtime(|| {
            let _ = std::fs::write(&self.acked_path, format!("{upto}\n"));
            if refill {
                self.refill();
            }
        });
    }

    /// Reads records from the disk back into the window, from where memory stopped.
    fn refill(&mut self) {
        let Some(at) = self.spilled_at else { return };
        let result = (|| -> std::io::Result<()> {
            let mut f = std::fs::File::open(&self.data_path)?;
            f.seek(std::io::SeekFrom::Start(at))?;
            let mut r = std::io::BufReader::new(f.take(self.len - at));
            let mut line = Vec::new();
            let mut pos = at;
            while self.pending.len() < self.window {
                line.clear();
                let n = r.read_until(b'\n', &mut line)?;
                if n == 0 || line.last() != Some(&b'\n') {
                    break;
                }
                pos += n as u64;
                if let Ok(rec) = serde_json::from_slice::<SeqRecord>(&line[..n - 1])
                    && self.acked.is_none_or(|a| rec.seq > a)
                {
                    self.pending.push_back(rec);
                }
            }
            self.spilled_at = (pos < self.len).then_some(pos);
            Ok(())
        })();
        if let Err(e) = result {
            tracing::error!(error = %e, "spool cannot be read back; its records wait for the next start");
        }
    }
}

/// Runs `f`, which blocks on the disk, so that the runtime's other tasks (the follower's loop
/// among them) move to another worker meanwhile; on a single-threaded runtime it just runs.
fn off_the_runtime<R>(f: impl FnOnce() -> R) -> R {
    let multi = tokio::runtime::Handle::try_current()
        .is_ok_and(|h| h.runtime_flavor() == tokio::runtime::RuntimeFlavor::MultiThread);
    if multi {
        tokio::task::block_in_place(f)
    } else {
        f()
    }
}

/// Which (run, stream) spools exist in `dir`.
pub(super) fn existing_spools(dir: &Path) -> Vec<(String, StreamKind)> {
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

/// A run's record ends as the spool keeps them: written when the robot's part in the run ends,
/// `stored` once the server has them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(super) struct EndsFile {
    pub(super) run: String,
    pub(super) ends: Vec<StreamEnd>,
    pub(super) stored: bool,
}

const ENDS_SUFFIX: &str = ".ends.json";

/// Writes a run's ends whole (a temporary file renamed over the old), so a crash leaves the
/// old or the new, never half of one.
pub(super) fn write_ends(dir: &Path, file: &EndsFile) -> std::io::Result<()> {
    let path = dir.join(format!("{}{ENDS_SUFFIX}", safe_name(&file.run)));
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, serde_json::to_vec(file).unwrap_or_default())?;
    std::fs::rename(&tmp, &path)
}

/// The ends of every run the server has not confirmed: those written when a run ended, and
/// for each spooled run without ends (the agent stopped during it) what its spool reached,
/// from `next_seq` (a run resumed later sends its true ends when it ends).
pub(super) fn unstored_ends(
    dir: &Path,
    next_seq: &HashMap<(String, StreamKind), u64>,
) -> HashMap<String, Vec<StreamEnd>> {
    let mut written: HashMap<String, EndsFile> = HashMap::new();
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            if !e.file_name().to_string_lossy().ends_with(ENDS_SUFFIX) {
                continue;
            }
            match std::fs::read(e.path()).map(|b| serde_json::from_slice::<EndsFile>(&b)) {
                Ok(Ok(f)) => {
                    written.insert(f.run.clone(), f);
                }
                _ => {
                    tracing::warn!(file = %e.path().display(), "record ends file unreadable; skipped")
                }
            }
        }
    }
    let mut out: HashMap<String, Vec<StreamEnd>> = HashMap::new();
    for (run, _) in next_seq.keys() {
        if written.contains_key(run) || out.contains_key(run) {
            continue;
        }
        let ends = StreamKind::ALL
            .into_iter()
            .map(|stream| StreamEnd {
                stream,
                last_seq: next_seq
                    .get(&(run.clone(), stream))
                    .and_then(|n| n.checked_sub(1)),
            })
            .collect();
        out.insert(run.clone(), ends);
    }
    for (run, f) in written {
        if !f.stored {
            out.insert(run, f.ends);
        }
    }
    out
}

/// Makes every record written so far durable (fsync) on a blocking thread, so neither the
/// uplink's socket nor the control loop waits on the disk. Called once per flush tick (100 ms):
/// that is the batch interval of the fsyncs.
pub(super) async fn sync_spools(spools: &mut HashMap<(String, StreamKind), Spool>) {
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

#[cfg(test)]
mod tests {
    use super::*;
    use convoy_proto::wire::{OdometryRecord, RecordBody};
    use std::io::Write;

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

    fn parse(bytes: &[u8]) -> SpoolFile {
        scan_spool(bytes, None, usize::MAX).unwrap_or_default()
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
        let again = parse(&std::fs::read(&data).unwrap_or_default());
        let seqs: Vec<u64> = again.records.iter().map(|r| r.seq).collect();
        assert_eq!(
            (seqs, again.torn_bytes, again.bad_lines),
            (vec![0, 1, 2, 4], 0, 0)
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_last_seq_counts_torn_and_unreadable_lines_too() {
        let f = parse(&[line(0), line(1)].concat());
        assert_eq!(f.last_seq, Some(1));
        let torn = parse(br#"{"seq":17,"param_ver"#);
        assert_eq!((torn.last_seq, torn.records.len()), (Some(17), 0));
        assert_eq!(parse(b"").last_seq, None);
        assert_eq!(parse(b"garbage").last_seq, None);
    }

    #[test]
    fn ends_not_yet_stored_are_sent_again_and_a_cut_off_run_ends_where_its_spool_does() {
        let dir = std::env::temp_dir().join(format!("convoy-spool-ends-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
        let end = |last| {
            StreamKind::ALL
                .into_iter()
                .map(|stream| StreamEnd {
                    stream,
                    last_seq: (stream == StreamKind::Step).then_some(last),
                })
                .collect::<Vec<_>>()
        };
        for (run, stored) in [("run-a", false), ("run-b", true)] {
            let f = EndsFile {
                run: run.into(),
                ends: end(9),
                stored,
            };
            write_ends(&dir, &f).unwrap_or_else(|e| panic!("{e}"));
        }
        let next: HashMap<(String, StreamKind), u64> = [
            (("run-a".to_string(), StreamKind::Step), 10),
            (("run-b".to_string(), StreamKind::Step), 10),
            (("run-c".to_string(), StreamKind::Step), 5),
        ]
        .into();
        let mut got: Vec<(String, Vec<StreamEnd>)> =
            unstored_ends(&dir, &next).into_iter().collect();
        got.sort_by(|a, b| a.0.cmp(&b.0));
        assert_eq!(
            got,
            vec![("run-a".to_string(), end(9)), ("run-c".to_string(), end(4))]
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn past_its_window_a_spool_keeps_records_on_disk_and_reads_them_back_in_order() {
        let dir = std::env::temp_dir().join(format!("convoy-spool-window-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
        let (mut sp, _) =
            open_spool(&dir, "run-w", StreamKind::Odometry).unwrap_or_else(|e| panic!("{e}"));
        let window = memory_window(StreamKind::Odometry);
        let n = window as u64 * 3 + 17;
        for seq in 0..n {
            sp.append(rec(seq)).unwrap_or_else(|e| panic!("{e}"));
        }
        assert_eq!(sp.pending().len(), window, "only the window in memory");
        assert_eq!(sp.unacked(), n);
        // Acknowledging in steps brings every record back, once, in order.
        let mut seen = Vec::new();
        while !sp.is_drained() {
            let got: Vec<u64> = sp.pending().iter().map(|r| r.seq).collect();
            assert!(got.len() <= window);
            let upto = got[got.len() / 2];
            seen.extend(got.iter().copied().filter(|&s| s <= upto));
            sp.ack(upto);
        }
        assert_eq!(seen, (0..n).collect::<Vec<_>>());
        // A restart keeps only the window of what is unacknowledged in memory too.
        let (sp, next) =
            open_spool(&dir, "run-w", StreamKind::Odometry).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((sp.pending().len(), next), (0, n));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
