//! Which parameter version is in force on this robot: a pushed version is applied only if it
//! is newer than the one in force (pushes can overtake each other on the way), and each one is
//! acknowledged once.

/// What to do with a pushed version.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Offer {
    /// Newer: apply it and acknowledge it.
    Apply,
    /// The version in force, again: already applied and acknowledged.
    Repeat,
    /// Older than the one in force: ignored.
    Stale { in_force: u32 },
}

/// The version in force in the current run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct VersionGate {
    in_force: Option<u32>,
}

impl VersionGate {
    /// A version arrives (pushed, or with a run's start or resume).
    pub fn offer(&mut self, version: u32) -> Offer {
        match self.in_force {
            Some(v) if version == v => Offer::Repeat,
            Some(v) if version < v => Offer::Stale { in_force: v },
            _ => {
                self.in_force = Some(version);
                Offer::Apply
            }
        }
    }

    /// The run is over: the next run counts from scratch.
    pub fn clear(&mut self) {
        self.in_force = None;
    }

    pub fn in_force(&self) -> Option<u32> {
        self.in_force
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_newer_versions_apply_and_each_is_acknowledged_once() {
        let mut g = VersionGate::default();
        assert_eq!(g.offer(1), Offer::Apply);
        assert_eq!(g.offer(3), Offer::Apply);
        // Version 2 overtaken by 3 on the way: it must not undo 3.
        assert_eq!(g.offer(2), Offer::Stale { in_force: 3 });
        assert_eq!(g.offer(3), Offer::Repeat);
        assert_eq!(g.in_force(), Some(3));
        // A resume with the version already in force is not acknowledged again.
        assert_eq!(g.offer(3), Offer::Repeat);
        assert_eq!(g.offer(4), Offer::Apply);
        g.clear();
        assert_eq!(g.offer(1), Offer::Apply);
    }
}
