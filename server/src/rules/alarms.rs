//! Alarms (pure): conditions seen now (a link silent, a LiDAR lost, a follower in fallback
//! or lost, the hall e-stopped, a spool growing) become alarms with their raise and clear
//! times; an alarm clears only after its condition has been gone a while, so a flickering
//! condition is one alarm, not many. Acknowledging is an operator's action on one alarm.

use std::collections::{HashMap, HashSet, VecDeque};

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// A condition gone for this long clears its alarm.
pub const CLEAR_AFTER_S: f64 = 2.0;
/// A link with nothing for this long is silent (the server pings a link quiet for a second).
pub const LINK_SILENT_S: f64 = 2.5;
/// A follower whose link is alive but that sent no telemetry (no scan) for this long has lost
/// its LiDAR.
pub const LIDAR_LOST_S: f64 = 1.0;
/// A spool above this many records, and larger than 5 s before, is growing.
pub const SPOOL_GROWING_RECORDS: u64 = 200;
/// Alarms kept once cleared (newest first in the list).
const KEPT: usize = 200;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum AlarmKind {
    LinkSilent,
    LidarLost,
    Fallback,
    LostTrack,
    Estop,
    SpoolGrowing,
    /// A robot's collision guard holds it back.
    Guard,
    /// A run is held: its convoy stopped together.
    Held,
}

impl AlarmKind {
    pub fn as_str(self) -> &'static str {
        match self {
            AlarmKind::LinkSilent => "link_silent",
            AlarmKind::LidarLost => "lidar_lost",
            AlarmKind::Fallback => "fallback",
            AlarmKind::LostTrack => "lost_track",
            AlarmKind::Estop => "estop",
            AlarmKind::SpoolGrowing => "spool_growing",
            AlarmKind::Guard => "guard",
            AlarmKind::Held => "held",
        }
    }
}

/// One condition as seen now: what, on which robot (None: the hall), and a line for people.
#[derive(Debug, Clone, PartialEq)]
pub struct Condition {
    pub kind: AlarmKind,
    pub robot: Option<String>,
    pub detail: String,
}

/// One alarm, raised and perhaps cleared and acknowledged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Alarm {
    pub id: u64,
    pub kind: AlarmKind,
    pub robot: Option<String>,
    pub detail: String,
    /// Unix s.
    pub raised_s: f64,
    pub cleared_s: Option<f64>,
    pub acked_by: Option<String>,
    pub acked_s: Option<f64>,
    /// When its condition was last seen (Unix s).
    #[serde(skip)]
    seen_s: f64,
}

/// What changed in one evaluation.
#[derive(Debug, Clone, PartialEq)]
pub enum Change {
    Raised(Alarm),
    Cleared(Alarm),
}

/// Every alarm: the active ones, and the last [`KEPT`] cleared.
#[derive(Debug, Default)]
pub struct Alarms {
    next_id: u64,
    list: VecDeque<Alarm>,
}

impl Alarms {
    /// Raises an alarm for each condition not already active, clears each active alarm whose
    /// condition has been gone [`CLEAR_AFTER_S`]; what changed.
    pub fn evaluate(&mut self, now: &[Condition], now_s: f64) -> Vec<Change> {
        let mut changes = Vec::new();
        let (seen, new) = self.match_active(now);
        for i in seen {
            if let Some(a) = self.list.get_mut(i) {
                a.seen_s = now_s;
            }
        }
        for c in new {
            self.next_id += 1;
            let a = Alarm {
                id: self.next_id,
                kind: c.kind,
                robot: c.robot.clone(),
                detail: c.detail.clone(),
                raised_s: now_s,
                cleared_s: None,
                acked_by: None,
                acked_s: None,
                seen_s: now_s,
            };
            changes.push(Change::Raised(a.clone()));
            self.list.push_front(a);
        }
        for a in self.list.iter_mut().filter(|a| a.cleared_s.is_none()) {
            if now_s - a.seen_s >= CLEAR_AFTER_S {
                a.cleared_s = Some(now_s);
                changes.push(Change::Cleared(a.clone()));
            }
        }
        self.forget_oldest_cleared();
        changes
    }

    /// The active alarms (their places in the list) that conditions now still hold, and the
    /// conditions that have none (each once). Matched through a map, in one pass: a scan of
    /// the list for each condition was a million comparisons every evaluation in a hall of a
    /// thousand robots with an alarm each.
    fn match_active<'c>(&self, now: &'c [Condition]) -> (Vec<usize>, Vec<&'c Condition>) {
        let active: HashMap<(AlarmKind, Option<&str>), usize> = self
            .list
            .iter()
            .enumerate()
            .filter(|(_, a)| a.cleared_s.is_none())
            .map(|(i, a)| ((a.kind, a.robot.as_deref()), i))
            .collect();
        let mut raised = HashSet::new();
        let (mut seen, mut new) = (Vec::new(), Vec::new());
        for c in now {
            let key = (c.kind, c.robot.as_deref());
            match active.get(&key) {
                Some(&i) => seen.push(i),
                None if raised.insert(key) => new.push(c),
                None => {}
            }
        }
        (seen, new)
    }

    /// Past [`KEPT`], the oldest cleared alarms go (in one pass over the list).
    fn forget_oldest_cleared(&mut self) {
        let excess = self.list.len().saturating_sub(KEPT);
        if excess == 0 {
            return;
        }
        let cleared = self.list.iter().filter(|a| a.cleared_s.is_some()).count();
        let keep = cleared.saturating_sub(excess);
        let mut kept = 0;
        // Newest first: the first `keep` cleared ones stay.
        self.list.retain(|a| {
            if a.cleared_s.is_none() {
                return true;
            }
            kept += 1;
            kept <= keep
        });
    }

    /// Acknowledges alarm `id`; the alarm, or None if there is no such alarm.
    pub fn ack(&mut self, id: u64, by: &str, now_s: f64) -> Option<Alarm> {
        let a = self.list.iter_mut().find(|a| a.id == id)?;
        if a.acked_s.is_none() {
            a.acked_by = Some(by.to_string());
            a.acked_s = Some(now_s);
        }
        Some(a.clone())
    }

    /// Newest first.
    pub fn list(&self) -> Vec<Alarm> {
        self.list.iter().cloned().collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(kind: AlarmKind, robot: &str) -> Condition {
        Condition {
            kind,
            robot: Some(robot.into()),
            detail: String::new(),
        }
    }

    #[test]
    fn a_flickering_condition_is_one_alarm_cleared_after_it_is_gone() {
        let mut a = Alarms::default();
        let fb = c(AlarmKind::Fallback, "smr8");
        assert!(matches!(
            a.evaluate(std::slice::from_ref(&fb), 10.0)[..],
            [Change::Raised(_)]
        ));
        assert!(a.evaluate(&[], 10.5).is_empty(), "gone 0.5 s: still active");
        assert!(
            a.evaluate(std::slice::from_ref(&fb), 11.0).is_empty(),
            "back: the same alarm"
        );
        assert!(a.evaluate(&[], 12.9).is_empty());
        let cleared = a.evaluate(&[], 13.0);
        assert!(
            matches!(&cleared[..], [Change::Cleared(x)] if x.cleared_s == Some(13.0) && x.raised_s == 10.0)
        );
        // A new occurrence is a new alarm.
        assert!(matches!(&a.evaluate(&[fb], 20.0)[..], [Change::Raised(x)] if x.id == 2));
        assert_eq!(a.list().len(), 2);
    }

    #[test]
    fn a_thousand_robots_conditions_each_hold_their_own_alarm() {
        let mut a = Alarms::default();
        let names: Vec<String> = (0..1000).map(|i| format!("load{i}")).collect();
        let all: Vec<Condition> = names.iter().map(|r| c(AlarmKind::LidarLost, r)).collect();
        // The same condition twice in one look is one alarm.
        let mut twice = all.clone();
        twice.push(c(AlarmKind::LidarLost, "load7"));
        assert_eq!(a.evaluate(&twice, 1.0).len(), 1000);
        assert!(
            a.evaluate(&all, 2.0).is_empty(),
            "still held: nothing changes"
        );
        // Half go away and clear; the other half stay, each still its own alarm.
        let half = &all[..500];
        assert!(a.evaluate(half, 3.0).is_empty());
        let cleared = a.evaluate(half, 4.0);
        assert_eq!(cleared.len(), 500);
        assert!(cleared.iter().all(|ch| matches!(ch,
            Change::Cleared(x) if x.robot.as_deref().is_some_and(|r| names[500..].iter().any(|n| n == r)))));
        // Past KEPT alarms the cleared ones go, never an active one: with 500 active, none
        // of the cleared stays.
        assert_eq!(a.list().len(), 500);
        assert!(a.list().iter().all(|x| x.cleared_s.is_none()));
    }

    #[test]
    fn past_the_limit_the_oldest_cleared_alarms_are_forgotten() {
        let mut a = Alarms::default();
        let many: Vec<Condition> = (0..300)
            .map(|i| c(AlarmKind::Fallback, &format!("r{i}")))
            .collect();
        a.evaluate(&many, 1.0);
        a.evaluate(&[], 3.0);
        let ids: Vec<u64> = a.list().iter().map(|x| x.id).collect();
        assert_eq!(ids.len(), KEPT);
        // Newest first: ids 300 down to 101 stay.
        assert_eq!(ids.first(), Some(&300));
        assert_eq!(ids.last(), Some(&101));
    }

    #[test]
    fn acknowledging_keeps_who_and_when_once() {
        let mut a = Alarms::default();
        a.evaluate(&[c(AlarmKind::LinkSilent, "smr6")], 1.0);
        assert_eq!(
            a.ack(1, "olga", 2.0).and_then(|x| x.acked_by),
            Some("olga".into())
        );
        assert_eq!(a.ack(1, "ada", 3.0).and_then(|x| x.acked_s), Some(2.0));
        assert!(a.ack(9, "olga", 2.0).is_none());
    }
}
