//! Whether a run's record is whole: every robot's agent has said how many records it gave
//! out in each stream ([`convoy_proto::wire::AgentMsg::RecordEnds`]) and all are stored
//! (`complete`); else they are still coming (`arriving`), or a robot that owes some is offline
//! (`incomplete`). Downloads say which, in run.json and the `X-Convoy-Records` header.

use std::collections::BTreeMap;

use serde::Serialize;
use utoipa::ToSchema;

use crate::model::RunRow;
use crate::services::runs::RunError;
use crate::state::Shared;
use crate::store::StreamTally;

/// The `X-Convoy-Records` header of a download.
pub const HEADER: &str = "x-convoy-records";

/// The longest `?wait=S` a download may ask for.
pub const WAIT_MAX_S: f64 = 120.0;

/// The longest a download is held for its record: every answer comes within the server's
/// request timeout (`layers::REQUEST_TIMEOUT`, 30 s), and building the files takes some of it.
pub const HOLD_MAX_S: f64 = 20.0;

/// What a run's stored record holds.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
#[serde(tag = "state", rename_all = "snake_case")]
pub enum RecordsState {
    /// Every robot has reported its ends and every record up to them is stored.
    Complete,
    /// Records are still on their way: `missing` of those reported are not stored yet, and
    /// the robots of `waiting_for` have not reported their ends (a run still going, or one
    /// that just ended).
    Arriving {
        missing: u64,
        waiting_for: Vec<String>,
    },
    /// `robot` owes records (or its ends) and has been offline since `offline_since_s`
    /// (server time, Unix seconds): they arrive when it is back.
    Incomplete {
        robot: String,
        offline_since_s: f64,
        missing: u64,
        waiting_for: Vec<String>,
    },
}

/// One robot of a run: has it reported its ends, how many of its records are not stored,
/// since when it is offline (None while online).
#[derive(Debug, Clone, PartialEq)]
pub struct RobotTally {
    pub robot: String,
    pub reported: bool,
    pub missing: u64,
    pub offline_since_s: Option<f64>,
}

impl RecordsState {
    /// The state of a run from its robots' tallies; `over` once the run is finished or
    /// aborted (before, no robot is done giving out records).
    pub fn of(over: bool, robots: &[RobotTally]) -> Self {
        let missing = robots.iter().map(|r| r.missing).sum();
        let waiting_for: Vec<String> = robots
            .iter()
            .filter(|r| !over || !r.reported)
            .map(|r| r.robot.clone())
            .collect();
        let owing = |r: &&RobotTally| !over || !r.reported || r.missing > 0;
        if over && missing == 0 && waiting_for.is_empty() {
            return Self::Complete;
        }
        match robots
            .iter()
            .filter(owing)
            .find_map(|r| Some((r, r.offline_since_s?)))
        {
            Some((r, since)) => Self::Incomplete {
                robot: r.robot.clone(),
                offline_since_s: since,
                missing,
                waiting_for,
            },
            None => Self::Arriving {
                missing,
                waiting_for,
            },
        }
    }

    /// The robots' tallies of a run from the store's per-stream tally.
    pub fn robots(
        order: &[String],
        tally: &[StreamTally],
        offline_since_s: impl Fn(&str) -> Option<f64>,
    ) -> Vec<RobotTally> {
        let mut by_robot: BTreeMap<&str, (bool, u64)> = BTreeMap::new();
        for t in tally {
            let e = by_robot.entry(t.robot.as_str()).or_default();
            if let Some(produced) = t.produced {
                e.0 = true;
                e.1 += produced.saturating_sub(t.stored);
            }
        }
        order
            .iter()
            .map(|robot| {
                let (reported, missing) = by_robot.get(robot.as_str()).copied().unwrap_or_default();
                RobotTally {
                    robot: robot.clone(),
                    reported,
                    missing,
                    offline_since_s: offline_since_s(robot),
                }
            })
            .collect()
    }

    pub fn is_complete(&self) -> bool {
        matches!(self, Self::Complete)
    }

    /// The header's value: `complete`, `arriving; missing=N`, or
    /// `incomplete; missing=N; robot=R; offline_since=T`, with `; waiting_for=A,B` while
    /// some robot has not reported.
    pub fn header_value(&self) -> String {
        let waiting = |w: &[String]| listed("; waiting_for=", w, ",");
        match self {
            Self::Complete => "complete".into(),
            Self::Arriving {
                missing,
                waiting_for,
            } => format!("arriving; missing={missing}{}", waiting(waiting_for)),
            Self::Incomplete {
                robot,
                offline_since_s,
                missing,
                waiting_for,
            } => format!(
                "incomplete; missing={missing}; robot={robot}; offline_since={offline_since_s:.0}{}",
                waiting(waiting_for)
            ),
        }
    }
}

/// `prefix` and the names joined by `sep`; nothing for none.
fn listed(prefix: &str, names: &[String], sep: &str) -> String {
    if names.is_empty() {
        String::new()
    } else {
        format!("{prefix}{}", names.join(sep))
    }
}

impl std::fmt::Display for RecordsState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let waiting = |w: &[String]| listed(", ends not yet reported by ", w, ", ");
        match self {
            Self::Complete => f.write_str("complete"),
            Self::Arriving {
                missing,
                waiting_for,
            } => write!(f, "arriving ({missing} missing{})", waiting(waiting_for)),
            Self::Incomplete {
                robot,
                offline_since_s,
                missing,
                ..
            } => write!(
                f,
                "incomplete ({missing} missing, {robot} offline since Unix time {offline_since_s:.0})"
            ),
        }
    }
}

/// A run's records state as a view: the state and its words.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct RecordsView {
    #[serde(flatten)]
    pub state: RecordsState,
    /// `complete`, `arriving (5 missing)`, `incomplete (… offline since …)`.
    pub text: String,
}

impl From<RecordsState> for RecordsView {
    fn from(state: RecordsState) -> Self {
        Self {
            text: state.to_string(),
            state,
        }
    }
}

/// A run as the API shows it: its row, and whether its stored record is whole
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct RunView {
    #[serde(flatten)]
    pub run: RunRow,
    pub records: RecordsView,
}

impl RunView {
    pub async fn of(s: &Shared, run: RunRow) -> Result<Self, RunError> {
        let records = of_run(s, &run).await?.into();
        Ok(Self { run, records })
    }
}

/// The records state of a run now: from the store's tally and the robots' links; a run once
/// complete is remembered and not counted again.
pub async fn of_run(s: &Shared, run: &RunRow) -> Result<RecordsState, RunError> {
    if s.recorded
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .contains(&run.id)
    {
        return Ok(RecordsState::Complete);
    }
    // A run that never started gave no robot anything to record.
    if run.started_at.is_none() && run.state.is_over() {
        return Ok(RecordsState::Complete);
    }
    let tally = s.store.record_tally(run.id.clone()).await?;
    let now = convoy_proto::clock::unix_now_s();
    let robots = RecordsState::robots(&run.order, &tally, |r| {
        s.hub.offline_for(r).map(|d| now - d.as_secs_f64())
    });
    let state = RecordsState::of(run.state.is_over(), &robots);
    if state.is_complete() {
        s.recorded
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(run.id.clone());
    }
    Ok(state)
}

/// Waits up to `wait_s` (at most [`HOLD_MAX_S`]) for the record of a finished or aborted run
/// to be complete (a run still going is answered at once),
/// looking again every 100 ms; the state at the end either way.
pub async fn wait_complete(
    s: &Shared,
    run: &RunRow,
    wait_s: f64,
) -> Result<RecordsState, RunError> {
    let deadline = tokio::time::Instant::now()
        + std::time::Duration::from_secs_f64(wait_s.clamp(0.0, HOLD_MAX_S));
    loop {
        let run = crate::services::runs::find_run(s.store(), &run.id).await?;
        let state = of_run(s, &run).await?;
        // A run still going (or never started) is not whole within a hold: answered at once.
        if state.is_complete() || !run.state.is_over() || tokio::time::Instant::now() >= deadline {
            return Ok(state);
        }
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use convoy_proto::wire::StreamKind;

    fn tally(robot: &str, stream: StreamKind, produced: Option<u64>, stored: u64) -> StreamTally {
        StreamTally {
            robot: robot.into(),
            stream,
            produced,
            stored,
        }
    }

    fn order() -> Vec<String> {
        vec!["lead".into(), "f1".into()]
    }

    #[test]
    fn a_run_is_complete_once_every_robot_reported_and_all_is_stored() {
        let t = [
            tally("lead", StreamKind::Odometry, Some(700), 700),
            tally("lead", StreamKind::Step, Some(0), 0),
            tally("f1", StreamKind::Scan, Some(699), 699),
            tally("f1", StreamKind::Step, Some(699), 699),
        ];
        let robots = RecordsState::robots(&order(), &t, |_| None);
        assert_eq!(RecordsState::of(true, &robots), RecordsState::Complete);
        // The same tally while the run still goes: nobody is done.
        let going = RecordsState::of(false, &robots);
        assert!(
            matches!(going, RecordsState::Arriving { ref waiting_for, .. } if waiting_for.len() == 2)
        );
    }

    #[test]
    fn missing_records_and_unreported_robots_say_arriving_with_the_count() {
        let t = [
            tally("lead", StreamKind::Odometry, Some(700), 700),
            tally("f1", StreamKind::Scan, Some(699), 687),
            tally("f1", StreamKind::Step, Some(699), 694),
        ];
        let robots = RecordsState::robots(&order(), &t, |_| None);
        let s = RecordsState::of(true, &robots);
        assert_eq!(
            s,
            RecordsState::Arriving {
                missing: 17,
                waiting_for: vec![]
            }
        );
        assert_eq!(s.header_value(), "arriving; missing=17");
        assert_eq!(s.to_string(), "arriving (17 missing)");
        // f1 stored everything it has but never reported its ends.
        let t = [
            tally("lead", StreamKind::Odometry, Some(700), 700),
            tally("f1", StreamKind::Scan, None, 699),
        ];
        let robots = RecordsState::robots(&order(), &t, |_| None);
        let s = RecordsState::of(true, &robots);
        assert_eq!(s.header_value(), "arriving; missing=0; waiting_for=f1");
    }

    #[test]
    fn a_robot_that_owes_records_and_is_offline_makes_the_run_incomplete() {
        let t = [
            tally("lead", StreamKind::Odometry, Some(700), 700),
            tally("f1", StreamKind::Scan, Some(699), 600),
        ];
        let offline = |r: &str| (r == "f1").then_some(1_800_000_000.0);
        let robots = RecordsState::robots(&order(), &t, offline);
        let s = RecordsState::of(true, &robots);
        assert!(
            matches!(s, RecordsState::Incomplete { ref robot, missing: 99, .. } if robot == "f1")
        );
        assert!(
            s.header_value()
                .starts_with("incomplete; missing=99; robot=f1; offline_since=1800000000")
        );
        // An offline robot that owes nothing does not matter.
        let t = [
            tally("lead", StreamKind::Odometry, Some(700), 700),
            tally("f1", StreamKind::Scan, Some(699), 699),
        ];
        let robots = RecordsState::robots(&order(), &t, offline);
        assert_eq!(RecordsState::of(true, &robots), RecordsState::Complete);
    }
}
