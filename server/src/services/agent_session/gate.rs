//! Which runs one agent connection may write to: its robot's runs, and of a run that is over
//! only what its agent made before the end (`rules::intake::taken_after_end`).

use crate::store::Store;
use std::collections::{HashMap, HashSet};

use convoy_proto::wire::{StreamEnd, StreamKind};

use crate::state::Shared;
use crate::store::StoreError;

/// Runs a session remembers; past this it forgets them all (a forged agent naming new run
/// ids cannot grow it).
const RUNS_KEPT: usize = 64;

/// A run not running here is asked about in the store again after this long (it may have
/// ended on another replica).
const RECHECK_S: f64 = 1.0;

/// What a session knows of one run it was sent something for.
#[derive(Debug, Clone, Copy)]
struct Known {
    /// Whether this connection's robot is in it.
    mine: bool,
    /// When it ended (server clock); None while it is not over.
    ended_at_s: Option<f64>,
    /// When this was learnt.
    checked_s: f64,
}

/// How a run stands for this robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Standing {
    /// No such run, or the robot is not in it: why, for the refusal.
    Refused(&'static str),
    /// The robot's run, not over.
    Live,
    /// The robot's run, over since this time (server clock).
    Ended(f64),
}

/// The runs one connection named, and the record ends its agent reported for those over.
#[derive(Debug, Default)]
pub(super) struct RunGates {
    known: HashMap<String, Known>,
    /// The last seq the agent reported per run and stream.
    ends: HashMap<(String, StreamKind), u64>,
    /// Runs whose reported ends were read from the store.
    ends_read: HashSet<String>,
    /// Per run and stream, the first seq refused for want of a reported end: asked for again
    /// once the end says it was made before it.
    held_back: HashMap<(String, StreamKind), u64>,
}

impl RunGates {
    /// How `run` stands for `robot`: this server's running runs answer first, then what was
    /// learnt lately, then the store.
    pub(super) async fn standing(
        &mut self,
        s: &Shared,
        robot: &str,
        run: &str,
        now_s: f64,
    ) -> Result<Standing, StoreError> {
        let running = s
            .running
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(run)
            .map(|order| order.iter().any(|r| r == robot));
        let fresh = |k: &Known| k.ended_at_s.is_some() || now_s - k.checked_s < RECHECK_S;
        let known = match (running, self.known.get(run).copied()) {
            (Some(mine), _) => Known {
                mine,
                ended_at_s: None,
                checked_s: now_s,
            },
            (None, Some(k)) if fresh(&k) => k,
            (None, _) => {
                let Some(row) = s.store.run(run.to_string()).await? else {
                    return Ok(Standing::Refused("no such run"));
                };
                Known {
                    mine: row.order.iter().any(|r| r == robot),
                    ended_at_s: row
                        .state
                        .is_over()
                        .then(|| row.finished_at.unwrap_or(now_s)),
                    checked_s: now_s,
                }
            }
        };
        if self.known.len() >= RUNS_KEPT && !self.known.contains_key(run) {
            *self = Self::default();
        }
        self.known.insert(run.to_string(), known);
        Ok(match known {
            Known { mine: false, .. } => Standing::Refused("robot not in the run"),
            Known {
                ended_at_s: Some(t),
                ..
            } => Standing::Ended(t),
            Known { .. } => Standing::Live,
        })
    }

    /// Whether `run` is known to be this robot's and not over (no store read).
    pub(super) fn known_live(&self, run: &str) -> bool {
        self.known
            .get(run)
            .is_some_and(|k| k.mine && k.ended_at_s.is_none())
    }

    /// The end `robot`'s agent reported for `stream` of `run` (read from the store once a
    /// run).
    pub(super) async fn reported_end(
        &mut self,
        store: &Store,
        robot: &str,
        run: &str,
        stream: StreamKind,
    ) -> Result<Option<u64>, StoreError> {
        if !self.ends_read.contains(run) {
            for t in store.record_tally(run.to_string()).await? {
                if let (true, Some(end)) = (t.robot == robot, t.produced) {
                    self.ends.insert((run.to_string(), t.stream), end);
                }
            }
            self.ends_read.insert(run.to_string());
        }
        Ok(self.ends.get(&(run.to_string(), stream)).copied())
    }

    /// Notes that records of `stream` from `first` on were refused for want of a reported end.
    pub(super) fn hold_back(&mut self, run: &str, stream: StreamKind, first: u64) {
        let at = self
            .held_back
            .entry((run.to_string(), stream))
            .or_insert(first);
        *at = (*at).min(first);
    }

    /// The agent reported where its records of `run` end: each stream held back whose refused
    /// records now fall within it, with the seq to ask for again.
    pub(super) fn ends_reported(
        &mut self,
        run: &str,
        ends: &[StreamEnd],
    ) -> Vec<(StreamKind, u64)> {
        let mut ask = Vec::new();
        for e in ends {
            let Some(last) = e.last_seq else { continue };
            let key = (run.to_string(), e.stream);
            self.ends.insert(key.clone(), last);
            if let Some(first) = self.held_back.remove(&key)
                && first <= last
            {
                ask.push((e.stream, first));
            }
        }
        ask
    }
}
