//! The agent's spool on disk: one append-only JSONL file per (run, stream) with its
//! acknowledged watermark, read back after a restart (a torn last line cut off), and the
//! record ends of each run the robot's part in has ended.

use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};

use convoy_proto::wire::{SeqRecord, StreamEnd, StreamKind};
use serde::{Deserialize, Serialize};

/// One stream's spool: an append-only JSONL file and the acknowledged watermark.
pub(super) struct Spool {
    pub(super) file: std::fs::File,
    /// The same file, shared with the blocking thread that fsyncs it.
    pub(super) sync_handle: std::sync::Arc<std::fs::File>,
    pub(super) acked_path: PathBuf,
    pub(super) acked: Option<u64>,
    pub(super) pending: VecDeque<SeqRecord>,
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

/// What a spool file held at startup: its whole records, and what was torn off its end.
#[derive(Debug, Default, PartialEq)]
pub(super) struct SpoolFile {
    pub(super) records: Vec<SeqRecord>,
    /// The highest seq the file ever named: a torn last line's too, if it got that far, so
    /// no seq is given out twice.
    pub(super) last_seq: Option<u64>,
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

/// Reads a spool file's bytes: whole lines are records; an unterminated tail is torn.
pub(super) fn parse_spool(bytes: &[u8]) -> SpoolFile {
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
pub(super) fn open_spool(
    dir: &Path,
    run: &str,
    stream: StreamKind,
) -> std::io::Result<(Spool, u64)> {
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
}
