//! What the store's API speaks: its error, and the rows it gives and takes (both backends write the same).

use convoy_proto::FollowerParams;
use convoy_proto::wire::{EventKind, Role, StreamKind};
use serde::{Deserialize, Serialize};

use super::postgres_errors;

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("store: {0}")]
    Sql(#[from] rusqlite::Error),
    #[error("store (PostgreSQL): {0}")]
    Pg(tokio_postgres::Error),
    /// PostgreSQL cannot take writes now (unreachable, disk full, read-only): why, in the
    /// operator's words, and what it said.
    #[error("store (PostgreSQL): {reason}: {detail}")]
    PgUnavailable {
        reason: &'static str,
        detail: String,
    },
    #[error("store: its thread has stopped")]
    Closed,
    #[error("store: cannot start its thread: {0}")]
    Thread(std::io::Error),
    /// The group's commit failed (the same failure given to every call of the group).
    #[error("store: the commit failed: {0}")]
    Commit(String),
    /// The database's schema is not one this convoy can use.
    #[error("store: {0}")]
    Schema(String),
    /// A stored value this convoy cannot read.
    #[error("store: {0}")]
    Corrupt(String),
}

/// A named route as stored: an SMR-CL program under its name.
#[derive(Debug, Clone, PartialEq)]
pub struct RouteRow {
    pub name: String,
    /// SMR-CL.
    pub program: String,
    /// When, and by whom (a token's name), it was saved.
    pub saved_s: f64,
    pub saved_by: String,
}

/// A named token as stored: its scope as JSON and the SHA-256 digest of the token (hex), never
/// the token itself.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TokenRow {
    pub name: String,
    pub scope: String,
    pub token_sha256: String,
}

/// A browser session as stored: its id's SHA-256 digest (hex; the id itself is only in the
/// browser's cookie), its token's name and when it ends.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct SessionRow {
    pub id_sha256: String,
    pub name: String,
    pub expires_at: f64,
}

/// A robot another run holds: the answer to a start that needs it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Held {
    pub robot: String,
    pub run: String,
}

impl From<tokio_postgres::Error> for StoreError {
    fn from(e: tokio_postgres::Error) -> Self {
        match postgres_errors::unavailable(&e) {
            Some(reason) => Self::PgUnavailable {
                reason,
                detail: e.to_string(),
            },
            None => Self::Pg(e),
        }
    }
}

impl StoreError {
    /// The same failure for another caller of a group (the cause kept, so [`unwritable`]
    /// still tells a full disk).
    pub(super) fn again(&self) -> Self {
        match self {
            Self::Sql(rusqlite::Error::SqliteFailure(f, m)) => {
                Self::Sql(rusqlite::Error::SqliteFailure(*f, m.clone()))
            }
            Self::PgUnavailable { reason, detail } => Self::PgUnavailable {
                reason,
                detail: detail.clone(),
            },
            other => Self::Commit(other.to_string()),
        }
    }
}

/// Why the store could not write, in the operator's words, if the failure is the storage's
/// (full, failing, read-only, unreachable) rather than the request's.
pub fn unwritable(e: &StoreError) -> Option<&'static str> {
    match e {
        StoreError::Sql(rusqlite::Error::SqliteFailure(f, _)) => sqlite_unwritable(f.code),
        StoreError::PgUnavailable { reason, .. } => Some(reason),
        _ => None,
    }
}

/// A robot as registered: the role it said in its last hello, its clock's offset.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotRow {
    pub id: String,
    pub role: Option<Role>,
    pub clock_offset_s: Option<f64>,
}

/// One robot's stream of a run as the store holds it: how many records its agent reported
/// giving out (None until it has reported) and how many are stored.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StreamTally {
    pub robot: String,
    pub stream: StreamKind,
    pub produced: Option<u64>,
    pub stored: u64,
}

/// Joins a run's reported ends and stored counts into one tally per robot and stream.
pub(super) fn tally(
    ends: Vec<(String, StreamKind, u64)>,
    counts: Vec<(String, StreamKind, u64)>,
) -> Vec<StreamTally> {
    let mut out: std::collections::BTreeMap<(String, &'static str), StreamTally> =
        std::collections::BTreeMap::new();
    for (robot, stream, stored) in counts {
        out.insert(
            (robot.clone(), stream.as_str()),
            StreamTally {
                robot,
                stream,
                produced: None,
                stored,
            },
        );
    }
    for (robot, stream, produced) in ends {
        out.entry((robot.clone(), stream.as_str()))
            .or_insert(StreamTally {
                robot,
                stream,
                produced: None,
                stored: 0,
            })
            .produced = Some(produced);
    }
    out.into_values().collect()
}

/// Where a page of a stream's records starts and how many it holds at most.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Page {
    /// The first seq the page may hold.
    pub from_seq: u64,
    pub limit: u32,
}

impl Page {
    /// Records a page holds at most when a caller reads a whole stream page by page.
    pub const LIMIT: u32 = 512;

    /// The first page of a stream.
    pub fn first() -> Self {
        Self {
            from_seq: 0,
            limit: Self::LIMIT,
        }
    }

    /// The page after one whose last record had seq `last`.
    pub fn after(last: u64) -> Self {
        Self {
            from_seq: last + 1,
            limit: Self::LIMIT,
        }
    }

    /// `from_seq` as the store's INTEGER column holds seqs.
    pub(super) fn first_seq_i64(self) -> i64 {
        i64::try_from(self.from_seq).unwrap_or(i64::MAX)
    }
}

/// A page of a stream's records, and the page after it if there may be one.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordsPage {
    pub records: Vec<convoy_proto::wire::SeqRecord>,
    pub next: Option<Page>,
}

impl RecordsPage {
    /// The page of rows `(seq, param_version, body)` read for `page`: a full page has a next.
    pub(super) fn of_rows(page: Page, rows: Vec<(i64, u32, String)>) -> Self {
        let next = (rows.len() >= page.limit as usize)
            .then(|| rows.last().map(|(seq, _, _)| Page::after(*seq as u64)))
            .flatten();
        Self {
            records: rows
                .iter()
                .filter_map(|(seq, v, body)| seq_record(*seq, *v, body))
                .collect(),
            next,
        }
    }
}

/// A stored row as a record: None, with a warning, if its body does not parse (a corrupt row
/// is left out of a download rather than failing all of it).
fn seq_record(seq: i64, param_version: u32, body: &str) -> Option<convoy_proto::wire::SeqRecord> {
    match serde_json::from_str(body) {
        Ok(body) => Some(convoy_proto::wire::SeqRecord {
            seq: seq as u64,
            param_version,
            body,
        }),
        Err(e) => {
            tracing::warn!(seq, error = %e, "a stored record does not parse; left out");
            None
        }
    }
}

/// One event: of a run, or of the hall (`run` None: a login, an e-stop cleared, a token
/// added).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EventRow {
    pub t: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub run: Option<String>,
    pub robot: Option<String>,
    pub kind: EventKind,
    pub detail: String,
    /// The person whose action this was (the token's name): the audit trail.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub by: Option<String>,
}

impl EventRow {
    /// An event of `run` (or the hall) now, by nobody in particular.
    pub fn new(run: Option<String>, kind: EventKind, detail: impl Into<String>) -> Self {
        Self {
            t: convoy_proto::clock::unix_now_s(),
            run,
            robot: None,
            kind,
            detail: detail.into(),
            by: None,
        }
    }

    pub fn robot(self, robot: impl Into<String>) -> Self {
        Self {
            robot: Some(robot.into()),
            ..self
        }
    }

    pub fn at(self, t: f64) -> Self {
        Self { t, ..self }
    }

    pub fn by(self, by: impl Into<String>) -> Self {
        Self {
            by: Some(by.into()),
            ..self
        }
    }
}

/// One parameter version of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParamVersion {
    pub version: u32,
    /// The robot it was pushed to, or None for all.
    pub robot: Option<String>,
    pub params: FollowerParams,
    pub created_at: f64,
}

/// The store cannot write: why (short, for the operator), and since when.
#[derive(Debug, Clone, PartialEq)]
pub struct Degraded {
    pub reason: String,
    pub since_s: f64,
}

/// The runs table's column that a move to `state` sets the time of.
pub(super) fn state_time_column(state: crate::model::RunState) -> &'static str {
    use crate::model::RunState;
    match state {
        RunState::Created | RunState::Running => "started_at",
        RunState::Finished | RunState::Aborted => "finished_at",
    }
}

/// The answer to a queued batch of records.
pub(super) type RecordsAnswer = tokio::sync::oneshot::Receiver<Result<Option<u64>, StoreError>>;

/// Why SQLite could not write, in the operator's words, if the failure is the disk's.
fn sqlite_unwritable(code: rusqlite::ErrorCode) -> Option<&'static str> {
    use rusqlite::ErrorCode as C;
    match code {
        C::DiskFull => Some("disk full"),
        C::SystemIoFailure => Some("disk I/O error"),
        C::ReadOnly => Some("database is read-only"),
        C::CannotOpen => Some("cannot open the database file"),
        C::DatabaseCorrupt => Some("database file is corrupt"),
        _ => None,
    }
}
