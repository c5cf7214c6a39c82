//! Which robots are connected to another replica, whether that replica is still heard from (a robot on a live replica counts as reachable, one whose replica went silent as offline since it was last heard) and whether it has viewers.

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// A replica not heard from for this long (it says it is alive every second) is gone, and
/// its robots offline since it was last heard.
pub const PEER_SILENT: Duration = Duration::from_secs(3);

/// The other replicas' robots.
#[derive(Debug, Default)]
pub struct Elsewhere {
    /// Robot to the replica it is connected to.
    robots: Mutex<HashMap<String, u64>>,
    /// Replica to when it was last heard.
    heard: Mutex<HashMap<u64, Instant>>,
    /// Replicas that said they have viewers.
    watching: Mutex<HashMap<u64, bool>>,
}

impl Elsewhere {
    /// A replica said something now.
    pub fn heard(&self, replica: u64, now: Instant) {
        self.heard
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(replica, now);
    }

    /// `replica` said whether it has viewers of the live feed.
    pub fn watched(&self, replica: u64, viewers: bool) {
        self.watching
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(replica, viewers);
    }

    /// Whether a replica heard from lately has viewers.
    pub fn anyone_watching(&self, now: Instant) -> bool {
        let heard = self.heard.lock().unwrap_or_else(|e| e.into_inner());
        self.watching
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
            .any(|(r, &v)| {
                v && heard
                    .get(r)
                    .is_some_and(|&t| now.duration_since(t) < PEER_SILENT)
            })
    }

    /// `robot` connected to `replica` (or, with `online` false, left it).
    pub fn note(&self, robot: &str, replica: u64, online: bool) {
        let mut robots = self.robots.lock().unwrap_or_else(|e| e.into_inner());
        if online {
            robots.insert(robot.to_string(), replica);
        } else if robots.get(robot) == Some(&replica) {
            robots.remove(robot);
        }
    }

    /// `robot` connected here: it is on no other replica.
    pub fn forget(&self, robot: &str) {
        self.robots
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .remove(robot);
    }

    /// Whether `robot` is on another replica: Ok(()) if that replica is alive, Err(since)
    /// with when it was last heard if it went silent; None if it is on none.
    pub fn state(&self, robot: &str, now: Instant) -> Option<Result<(), Instant>> {
        let replica = *self
            .robots
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(robot)?;
        let heard = self
            .heard
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(&replica)
            .copied()?;
        Some(if now.duration_since(heard) < PEER_SILENT {
            Ok(())
        } else {
            Err(heard)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_robot_on_a_silent_replica_is_offline_since_it_was_last_heard() {
        let e = Elsewhere::default();
        let t0 = Instant::now();
        assert_eq!(e.state("smr8", t0), None);
        e.heard(7, t0);
        e.note("smr8", 7, true);
        assert_eq!(e.state("smr8", t0 + Duration::from_secs(1)), Some(Ok(())));
        assert_eq!(e.state("smr8", t0 + PEER_SILENT), Some(Err(t0)));
        e.note("smr8", 9, false);
        assert!(
            e.state("smr8", t0).is_some(),
            "another replica's leaving is not this one's"
        );
        e.note("smr8", 7, false);
        assert_eq!(e.state("smr8", t0), None);
        e.note("smr8", 7, true);
        e.forget("smr8");
        assert_eq!(e.state("smr8", t0), None);
    }

    #[test]
    fn frames_go_out_while_a_replica_heard_lately_has_viewers() {
        let e = Elsewhere::default();
        let t0 = Instant::now();
        assert!(!e.anyone_watching(t0));
        e.heard(7, t0);
        e.watched(7, false);
        assert!(!e.anyone_watching(t0));
        e.watched(7, true);
        assert!(e.anyone_watching(t0 + Duration::from_secs(1)));
        assert!(!e.anyone_watching(t0 + PEER_SILENT), "gone silent");
        e.heard(9, t0 + PEER_SILENT);
        e.watched(9, true);
        assert!(e.anyone_watching(t0 + PEER_SILENT));
    }
}
