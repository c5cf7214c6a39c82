//! What one agent connection may put into the store, and what it still owes: a ceiling on
//! records per second (a token bucket), per stream the highest seq seen against the highest
//! acknowledged (so a hole is asked for again), and refusals counted and logged at most once
//! a second. Pure: the caller passes the time.

use std::collections::HashMap;

use convoy_proto::wire::StreamKind;

/// LiDAR scans per second (URG-04LX, 100 ms a scan, docs/thesis.md part 1): a follower
/// writes one step record per scan and odometry at mrc's 100 Hz, about 110 records a second.
pub const SCAN_HZ: f64 = 10.0;

/// The ceiling on an agent's records.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IntakeConfig {
    /// Sustained records per second.
    pub records_per_s: f64,
    /// Records that may come at once beyond the rate (a backlog after a reconnect).
    pub burst: f64,
}

impl IntakeConfig {
    /// `multiple` times the scan rate, with two seconds of it as the burst.
    pub fn scan_multiple(multiple: f64) -> Self {
        let records_per_s = multiple * SCAN_HZ;
        Self {
            records_per_s,
            burst: 2.0 * records_per_s,
        }
    }
}

impl Default for IntakeConfig {
    /// 30 times the scan rate: 300 records/s, under three times what a follower writes, so a
    /// backlog drains at about twice real time and a runaway agent writes at most 300 a second.
    fn default() -> Self {
        Self::scan_multiple(30.0)
    }
}

/// A token bucket: `take(n)` succeeds while the bucket holds n.
#[derive(Debug, Clone)]
struct Bucket {
    cfg: IntakeConfig,
    tokens: f64,
    at_s: Option<f64>,
}

impl Bucket {
    fn take(&mut self, n: f64, now_s: f64) -> bool {
        let elapsed = self.at_s.map_or(0.0, |t| (now_s - t).max(0.0));
        self.tokens = (self.tokens + elapsed * self.cfg.records_per_s).min(self.cfg.burst);
        self.at_s = Some(now_s);
        if self.tokens >= n {
            self.tokens -= n;
            true
        } else {
            false
        }
    }
}

/// One stream's marks on this connection.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Marks {
    /// Highest seq stored without a gap (acknowledged).
    acked: Option<u64>,
    /// Highest seq the agent has sent.
    seen: Option<u64>,
    /// When a resend was last asked for.
    asked_at_ms: Option<u64>,
    /// Batches handed to the store and not yet committed: while any are, what was seen is
    /// not missing, only on its way.
    storing: u32,
}

/// How often a resend of the same stream may be asked for: the agent gets half a second to
/// answer.
pub const RESEND_EVERY_S: f64 = 0.5;

/// A run that is over still takes, for this long after its end (server clock), what its
/// agents send before they have said where their records end: the flush of what they made
/// before the end. After it, only records up to the ends they reported are taken.
pub const END_GRACE_S: f64 = 3.0;

/// Whether a record (or event) of a run that ended at `ended_at_s` is still taken: one at or
/// before the end its agent reported for the stream (`reported_end`, None while it has not
/// said) always; without a reported end, only within [`END_GRACE_S`] of the end. Everything
/// else was made after the end and is refused.
pub fn taken_after_end(
    seq: Option<u64>,
    reported_end: Option<u64>,
    arrived_s: f64,
    ended_at_s: f64,
) -> bool {
    match (seq, reported_end) {
        (Some(seq), Some(end)) => seq <= end,
        _ => arrived_s <= ended_at_s + END_GRACE_S,
    }
}

/// Counts refusals and says when one should be logged: the first, then at most once a second
/// with the number refused since.
#[derive(Debug, Clone, Default)]
pub struct Refusals {
    pub total: u64,
    since_log: u64,
    logged_at_s: Option<f64>,
}

impl Refusals {
    /// One more refusal; Some(refused since the last log line) when it is time to log.
    pub fn refuse(&mut self, now_s: f64) -> Option<u64> {
        self.refuse_n(1, now_s)
    }

    /// `n` more refusals (the records of one message), as [`Self::refuse`].
    pub fn refuse_n(&mut self, n: u64, now_s: f64) -> Option<u64> {
        self.total += n;
        self.since_log += n;
        if self.logged_at_s.is_some_and(|t| now_s - t < 1.0) {
            return None;
        }
        self.logged_at_s = Some(now_s);
        Some(std::mem::take(&mut self.since_log))
    }
}

/// One agent connection's intake.
#[derive(Debug, Clone)]
pub struct Intake {
    /// The ceiling at a robot clock running at wall speed.
    base: IntakeConfig,
    bucket: Bucket,
    marks: HashMap<(String, StreamKind), Marks>,
}

/// `rate` held to what a robot's clock can run at: [1, MAX_CLOCK_RATE] (1 for nonsense).
pub fn held_clock_rate(rate: Option<f64>) -> f64 {
    rate.filter(|r| r.is_finite())
        .map_or(1.0, |r| r.clamp(1.0, convoy_proto::clock::MAX_CLOCK_RATE))
}

impl Intake {
    pub fn new(cfg: IntakeConfig) -> Self {
        Self {
            base: cfg,
            bucket: Bucket {
                cfg,
                tokens: cfg.burst,
                at_s: None,
            },
            marks: HashMap::new(),
        }
    }

    /// The robot's clock runs `rate` times the wall's (its telemetry says so): the ceiling is
    /// that many times the base, since the robot writes that many times the records a wall
    /// second. Held to [1, MAX_CLOCK_RATE], so no agent claims more than the fastest world.
    pub fn set_clock_rate(&mut self, rate: Option<f64>) {
        let k = held_clock_rate(rate);
        self.bucket.cfg = IntakeConfig {
            records_per_s: self.base.records_per_s * k,
            burst: self.base.burst * k,
        };
    }

    /// Whether a batch of `n` records is within the ceiling; past it, it is not stored (and
    /// not acknowledged: the agent's spool keeps it, and it is asked for again).
    pub fn admit(&mut self, n: usize, now_s: f64) -> bool {
        self.bucket.take(n as f64, now_s)
    }

    /// The agent sent records up to `last` of a stream.
    pub fn seen(&mut self, run: &str, stream: StreamKind, last: u64) {
        let m = self.marks.entry((run.to_string(), stream)).or_default();
        m.seen = m.seen.max(Some(last));
    }

    /// A batch of the stream was handed to the store.
    pub fn storing(&mut self, run: &str, stream: StreamKind) {
        let m = self.marks.entry((run.to_string(), stream)).or_default();
        m.storing += 1;
    }

    /// A batch handed to the store is done with: the store holds the stream without a gap up
    /// to `upto` (None: it failed, or holds no new seq in order).
    pub fn stored(&mut self, run: &str, stream: StreamKind, upto: Option<u64>) {
        let m = self.marks.entry((run.to_string(), stream)).or_default();
        m.storing = m.storing.saturating_sub(1);
        m.acked = m.acked.max(upto);
    }

    /// Streams with records sent but not stored, and the seq to resend from; each stream at
    /// most once per [`RESEND_EVERY_S`].
    pub fn resends_due(&mut self, now_s: f64) -> Vec<(String, StreamKind, u64)> {
        let now_ms = (now_s * 1000.0) as u64;
        let every_ms = (RESEND_EVERY_S * 1000.0) as u64;
        let mut due = Vec::new();
        for ((run, stream), m) in &mut self.marks {
            let behind = m.seen.is_some() && m.seen > m.acked && m.storing == 0;
            let quiet = m
                .asked_at_ms
                .is_none_or(|t| now_ms.saturating_sub(t) >= every_ms);
            if behind && quiet {
                m.asked_at_ms = Some(now_ms);
                due.push((run.clone(), *stream, m.acked.map_or(0, |a| a + 1)));
            }
        }
        due.sort_by(|a, b| (&a.0, a.1.as_str()).cmp(&(&b.0, b.1.as_str())));
        due
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_that_is_over_takes_the_flush_and_nothing_made_after() {
        let end = 100.0;
        assert!(
            taken_after_end(Some(5), None, end + 1.0, end),
            "within the grace"
        );
        assert!(
            !taken_after_end(Some(5), None, end + 5.0, end),
            "5 s after, no ends said"
        );
        assert!(
            taken_after_end(Some(5), Some(5), end + 600.0, end),
            "at the end it said"
        );
        assert!(
            !taken_after_end(Some(6), Some(5), end + 0.5, end),
            "after the end it said"
        );
        assert!(
            taken_after_end(None, Some(5), end + 2.0, end),
            "an event in the grace"
        );
        assert!(
            !taken_after_end(None, Some(5), end + 4.0, end),
            "an event after it"
        );
    }

    #[test]
    fn the_ceiling_lets_the_rate_and_a_burst_through_and_no_more() {
        let cfg = IntakeConfig {
            records_per_s: 100.0,
            burst: 200.0,
        };
        let mut i = Intake::new(cfg);
        // 20 s of 1000 records a second in batches of 100: 200 at once, then 100 a second.
        let mut admitted = 0;
        for k in 0..200 {
            if i.admit(100, f64::from(k) * 0.1) {
                admitted += 100;
            }
        }
        let allowed = 200 + 100 * 20;
        assert!((allowed - 100..=allowed).contains(&admitted), "{admitted}");
    }

    #[test]
    fn the_ceiling_follows_the_robots_clock_and_no_further_than_the_fastest_world() {
        let cfg = IntakeConfig {
            records_per_s: 100.0,
            burst: 200.0,
        };
        let admitted = |rate: Option<f64>| {
            let mut i = Intake::new(cfg);
            i.set_clock_rate(rate);
            // 10 s of 100 000 records a second in batches of 100.
            (0..10_000)
                .filter(|k| i.admit(100, f64::from(*k) * 0.001))
                .count()
                * 100
        };
        let near = |got: usize, want: f64| (got as f64 - want).abs() <= 100.0;
        // A clock at 4x: four times the rate (the bucket starts with the base's burst); at
        // wall speed (or unknown): the base.
        assert!(
            near(admitted(Some(4.0)), 200.0 + 4.0 * 1000.0),
            "{}",
            admitted(Some(4.0))
        );
        assert!(near(admitted(None), 1200.0), "{}", admitted(None));
        assert_eq!(admitted(Some(0.1)), admitted(None));
        assert_eq!(admitted(Some(f64::NAN)), admitted(None));
        // An agent claiming a clock a thousand times the wall's gets the fastest world's 50x.
        assert_eq!(admitted(Some(1000.0)), admitted(Some(50.0)));
        assert!(
            near(admitted(Some(50.0)), 200.0 + 50.0 * 1000.0),
            "{}",
            admitted(Some(50.0))
        );
    }

    #[test]
    fn a_hole_is_asked_for_from_the_acknowledged_seq_twice_a_second() {
        let mut i = Intake::new(IntakeConfig::default());
        i.seen("r", StreamKind::Step, 99);
        i.storing("r", StreamKind::Step);
        assert!(i.resends_due(0.0).is_empty(), "on its way to the disk");
        i.stored("r", StreamKind::Step, Some(99));
        assert!(i.resends_due(0.0).is_empty());
        // 100..199 were refused (disk full), 200..299 stored past the hole.
        i.seen("r", StreamKind::Step, 299);
        assert_eq!(
            i.resends_due(1.0),
            vec![("r".into(), StreamKind::Step, 100)]
        );
        assert!(i.resends_due(1.2).is_empty(), "asked a moment ago");
        assert_eq!(
            i.resends_due(1.5).len(),
            1,
            "still missing half a second later"
        );
        i.storing("r", StreamKind::Step);
        i.stored("r", StreamKind::Step, Some(299));
        assert!(i.resends_due(5.0).is_empty());
        // Nothing acknowledged yet: from the start.
        i.seen("r", StreamKind::Odometry, 10);
        assert_eq!(
            i.resends_due(6.0),
            vec![("r".into(), StreamKind::Odometry, 0)]
        );
    }

    #[test]
    fn refusals_are_logged_at_most_once_a_second_with_the_count() {
        let mut r = Refusals::default();
        assert_eq!(r.refuse(0.0), Some(1));
        assert_eq!(r.refuse(0.2), None);
        assert_eq!(r.refuse(0.9), None);
        assert_eq!(r.refuse(1.0), Some(3));
        assert_eq!(r.total, 4);
    }
}
