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
}
