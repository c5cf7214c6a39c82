//! The hall's e-stop latch (pure): when and how it was pressed, by whom, and each robot's
//! confirmation that its wheels are at zero.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// A robot measuring less than this (m/s, from its own odometry) has its wheels at zero.
pub const STILL_MPS: f64 = 0.005;

/// Where an e-stop came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum EstopSource {
    /// The dashboard's E-STOP button.
    Button,
    /// The dashboard's Escape key.
    Key,
    /// Any other client of the API.
    Api,
    /// A follower stopped itself: something within its emergency-stop zone.
    Robot,
}

impl EstopSource {
    pub fn as_str(self) -> &'static str {
        match self {
            EstopSource::Button => "button",
            EstopSource::Key => "key",
            EstopSource::Api => "api",
            EstopSource::Robot => "robot",
        }
    }
}

/// One robot's side of an e-stop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Confirmation {
    /// When the stop was sent to it (Unix s).
    pub sent_s: f64,
    /// When it first reported its wheels at zero after that (Unix s, server clock).
    pub stopped_s: Option<f64>,
}

/// The e-stop in force.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Latch {
    /// When it was pressed (Unix s).
    pub since_s: f64,
    pub source: EstopSource,
    /// The person who pressed it (their token's name), or the robot that stopped itself.
    pub by: String,
    /// The runs it aborted.
    pub runs: Vec<String>,
    /// Every robot it was sent to (those online then, and any that connected since).
    pub robots: BTreeMap<String, Confirmation>,
    /// Presses since the first (the latch keeps the first's time and source).
    #[serde(default)]
    pub again: u32,
}

impl Latch {
    pub fn new(since_s: f64, source: EstopSource, by: &str) -> Self {
        Self {
            since_s,
            source,
            by: by.to_string(),
            runs: Vec::new(),
            robots: BTreeMap::new(),
            again: 0,
        }
    }

    /// The stop was sent to `robot` at `now_s` (again: the first send's time is kept, and a
    /// confirmation stays).
    pub fn sent(&mut self, robot: &str, now_s: f64) {
        self.robots
            .entry(robot.to_string())
            .or_insert(Confirmation {
                sent_s: now_s,
                stopped_s: None,
            });
    }

    /// A report of `robot`'s speed: confirms it if it was sent the stop, is not yet
    /// confirmed, and stands still. True when this confirmed it.
    pub fn observe(&mut self, robot: &str, speed_mps: f64, now_s: f64) -> bool {
        match self.robots.get_mut(robot) {
            Some(c) if c.stopped_s.is_none() && speed_mps.abs() < STILL_MPS => {
                c.stopped_s = Some(now_s);
                true
            }
            _ => false,
        }
    }

    /// Takes in what another replica's latch says (its first press's time and its robots'
    /// sends and confirmations): the earliest press, each robot's first send and first
    /// confirmation. True when this changed anything. Merging is order-free and idempotent,
    /// so replicas telling each other in any order agree.
    pub fn merge(&mut self, since_s: f64, robots: &BTreeMap<String, Confirmation>) -> bool {
        let mut changed = false;
        if since_s < self.since_s {
            self.since_s = since_s;
            changed = true;
        }
        for (robot, theirs) in robots {
            let Some(mine) = self.robots.get_mut(robot) else {
                self.robots.insert(robot.clone(), *theirs);
                changed = true;
                continue;
            };
            if theirs.sent_s < mine.sent_s {
                mine.sent_s = theirs.sent_s;
                changed = true;
            }
            let stopped = match (mine.stopped_s, theirs.stopped_s) {
                (Some(a), Some(b)) => Some(a.min(b)),
                (a, b) => a.or(b),
            };
            if stopped != mine.stopped_s {
                mine.stopped_s = stopped;
                changed = true;
            }
        }
        changed
    }

    /// The robots whose entries differ from `told` (what was last told to, or heard from,
    /// the other replicas).
    pub fn changed_since(
        &self,
        told: &BTreeMap<String, Confirmation>,
    ) -> BTreeMap<String, Confirmation> {
        self.robots
            .iter()
            .filter(|(r, c)| told.get(*r) != Some(c))
            .map(|(r, c)| (r.clone(), *c))
            .collect()
    }

    /// Every robot it was sent to has confirmed.
    pub fn all_confirmed(&self) -> bool {
        self.robots.values().all(|c| c.stopped_s.is_some())
    }

    /// "since 12:00:01, button, by alice" for messages.
    pub fn describe(&self) -> String {
        format!(
            "e-stopped at {:.3} (Unix s) from the {} by {}",
            self.since_s,
            self.source.as_str(),
            self.by
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_robot_confirms_once_when_still_and_only_if_sent_the_stop() {
        let mut l = Latch::new(10.0, EstopSource::Key, "alice");
        l.sent("smr8", 10.0);
        l.sent("smr6", 10.0);
        assert!(!l.observe("smr8", 0.2, 10.1), "still moving");
        assert!(!l.observe("smr11", 0.0, 10.1), "never sent the stop");
        assert!(l.observe("smr8", 0.001, 10.3));
        assert!(!l.observe("smr8", 0.0, 10.4), "confirmed once");
        assert_eq!(l.robots["smr8"].stopped_s, Some(10.3));
        assert!(!l.all_confirmed());
        assert!(l.observe("smr6", -0.002, 10.5));
        assert!(l.all_confirmed());
        // Sent again (a second press): the first send and the confirmation stay.
        l.sent("smr8", 11.0);
        assert_eq!(l.robots["smr8"].sent_s, 10.0);
        assert_eq!(l.robots["smr8"].stopped_s, Some(10.3));
    }

    #[test]
    fn replicas_latches_merged_in_either_order_agree() {
        let mut a = Latch::new(10.0, EstopSource::Button, "ana");
        a.sent("smr8", 10.0);
        a.sent("smr6", 10.0);
        assert!(a.observe("smr8", 0.0, 10.4));
        let mut b = Latch::new(10.02, EstopSource::Button, "ana");
        b.sent("smr11", 10.02);
        b.sent("smr6", 10.03);
        assert!(b.observe("smr11", 0.0, 10.2));
        assert!(b.observe("smr6", 0.0, 10.3));
        let told = a.changed_since(&BTreeMap::new());
        let (mut ab, mut ba) = (a.clone(), b.clone());
        assert!(ab.merge(b.since_s, &b.robots));
        assert!(ba.merge(a.since_s, &told));
        assert_eq!(ab.robots, ba.robots);
        assert_eq!((ab.since_s, ba.since_s), (10.0, 10.0), "the first press");
        assert_eq!(ab.robots["smr6"].sent_s, 10.0, "the first send");
        assert_eq!(ab.robots["smr6"].stopped_s, Some(10.3));
        assert!(ab.all_confirmed());
        assert!(
            !ab.merge(b.since_s, &b.robots),
            "merging again changes nothing"
        );
        assert!(ab.changed_since(&ab.robots.clone()).is_empty());
        let mut told = ab.robots.clone();
        told.remove("smr11");
        assert_eq!(
            ab.changed_since(&told).keys().collect::<Vec<_>>(),
            ["smr11"]
        );
    }
}
