//! Who drives the leader of a hand-driven run: one operator at a time, on one live
//! connection (a dashboard page), taken and released explicitly; released when that page's
//! connection closes or the run ends. Pure: the caller passes the time.

use std::collections::HashMap;

use serde::Serialize;
use utoipa::ToSchema;

/// One live connection (a browser's `/api/live/ws`), numbered by this server.
pub type ConnId = u64;

/// The operator driving a run's leader.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct Holder {
    pub run: String,
    /// The run's leader, which the commands go to.
    pub leader: String,
    /// The operator's name (their token's).
    pub operator: String,
    /// Since when (Unix s).
    pub since_s: f64,
    #[serde(skip)]
    pub conn: ConnId,
}

/// Why the controls were not given.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TakeError {
    #[error("{operator} holds the controls of run {run} (since Unix time {since_s:.0})")]
    Held {
        run: String,
        operator: String,
        since_s: f64,
    },
}

/// Every hand-driven run's holder.
#[derive(Debug, Default)]
pub struct Controls {
    held: HashMap<String, Holder>,
}

impl Controls {
    /// `operator` on connection `conn` takes the controls of `run`; refused while another
    /// connection holds them (the same connection taking again keeps them).
    pub fn take(
        &mut self,
        run: &str,
        leader: &str,
        operator: &str,
        conn: ConnId,
        now_s: f64,
    ) -> Result<Holder, TakeError> {
        if let Some(h) = self.held.get(run)
            && h.conn != conn
        {
            return Err(TakeError::Held {
                run: run.to_string(),
                operator: h.operator.clone(),
                since_s: h.since_s,
            });
        }
        let h = self.held.entry(run.to_string()).or_insert_with(|| Holder {
            run: run.to_string(),
            leader: leader.to_string(),
            operator: operator.to_string(),
            since_s: now_s,
            conn,
        });
        Ok(h.clone())
    }

    /// Connection `conn` lets go of `run`'s controls; the holder it was, if it held them.
    pub fn release(&mut self, run: &str, conn: ConnId) -> Option<Holder> {
        if self.held.get(run).is_some_and(|h| h.conn == conn) {
            self.held.remove(run)
        } else {
            None
        }
    }

    /// Connection `conn` closed: every control it held, released.
    pub fn drop_conn(&mut self, conn: ConnId) -> Vec<Holder> {
        let runs: Vec<String> = self
            .held
            .values()
            .filter(|h| h.conn == conn)
            .map(|h| h.run.clone())
            .collect();
        runs.iter().filter_map(|r| self.held.remove(r)).collect()
    }

    /// The run is over: its controls, released.
    pub fn end_run(&mut self, run: &str) -> Option<Holder> {
        self.held.remove(run)
    }

    /// The leader connection `conn` may drive in `run` now, if it holds the controls.
    pub fn may_drive(&self, run: &str, conn: ConnId) -> Option<&str> {
        self.held
            .get(run)
            .filter(|h| h.conn == conn)
            .map(|h| h.leader.as_str())
    }

    /// Whether connection `conn` holds any controls.
    pub fn holds_any(&self, conn: ConnId) -> bool {
        self.held.values().any(|h| h.conn == conn)
    }

    /// Every holder, oldest first.
    pub fn holders(&self) -> Vec<Holder> {
        let mut all: Vec<Holder> = self.held.values().cloned().collect();
        all.sort_by(|a, b| a.since_s.total_cmp(&b.since_s).then(a.run.cmp(&b.run)));
        all
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_operator_at_a_time_until_released_or_gone() {
        let mut c = Controls::default();
        assert!(c.take("r1", "smr11", "ada", 1, 10.0).is_ok());
        assert!(
            c.take("r1", "smr11", "ada", 1, 11.0).is_ok(),
            "taken again: kept"
        );
        let err = c.take("r1", "smr11", "bob", 2, 12.0).unwrap_err();
        assert_eq!(
            err.to_string(),
            "ada holds the controls of run r1 (since Unix time 10)"
        );
        assert_eq!(c.may_drive("r1", 1), Some("smr11"));
        assert!(c.may_drive("r1", 2).is_none());
        assert!(c.release("r1", 2).is_none(), "only the holder releases");
        assert!(c.release("r1", 1).is_some());
        assert!(c.take("r1", "smr11", "bob", 2, 13.0).is_ok());
        assert!(c.take("r2", "smr1", "bob", 2, 14.0).is_ok());
        let gone = c.drop_conn(2);
        assert_eq!(gone.len(), 2);
        assert!(!c.holds_any(2) && c.holders().is_empty());
        assert!(c.take("r3", "smr1", "ada", 1, 15.0).is_ok());
        assert_eq!(c.end_run("r3").map(|h| h.operator), Some("ada".into()));
    }
}
