//! Failed logins throttled (pure: the caller passes the time): per source address and per
//! token name, a token bucket of checks (the first few free, then a steady few a minute), a
//! lockout after many failures, and failures logged as a count per source a minute.

use std::collections::HashMap;

/// How hard guessing is made.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThrottleConfig {
    /// Checks a key may have at once (the first failures cost nothing).
    pub burst: f64,
    /// Checks a key gets back a minute.
    pub per_minute: f64,
    /// Failures (since the last success) after which a key is locked out.
    pub lockout_after: u32,
    /// How long a lockout lasts.
    pub lockout_s: f64,
    /// Failures of one source are logged as one line this often, with their count.
    pub log_every_s: f64,
}

impl Default for ThrottleConfig {
    /// 5 checks at once, then 10 a minute; locked for 15 minutes after 30 failures (OWASP's
    /// authentication cheat sheet: throttle per account and per source, lock out, log).
    fn default() -> Self {
        Self {
            burst: 5.0,
            per_minute: 10.0,
            lockout_after: 30,
            lockout_s: 15.0 * 60.0,
            log_every_s: 60.0,
        }
    }
}

/// Keys remembered at most; past this the ones at rest are forgotten first (a crowd of
/// source addresses cannot grow it without bound).
const KEYS_KEPT: usize = 10_000;

/// One key's bucket and failures.
#[derive(Debug, Clone, Copy)]
struct Entry {
    checks: f64,
    at_s: f64,
    failures: u32,
    locked_until_s: Option<f64>,
    /// Failures not yet logged, and when the last line was.
    unlogged: u64,
    logged_at_s: Option<f64>,
}

/// Whether a login may be checked now.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Check it (one check of each key is taken; a success gives it back).
    Check,
    /// Not now: too many checks lately; the next in this many seconds.
    Wait { retry_after_s: f64 },
    /// Locked out after too many failures, for this many seconds more.
    Locked { retry_after_s: f64 },
}

/// What a failure leaves to be said: the key locked out just now, and per key a log line due
/// with the failures since the last.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Failed {
    pub locked: Vec<String>,
    pub to_log: Vec<(String, u64)>,
}

/// The throttle over every key (`source 10.0.0.7`, `name alice`).
#[derive(Debug, Clone, Default)]
pub struct Throttle {
    cfg: ThrottleConfig,
    keys: HashMap<String, Entry>,
}

impl Throttle {
    pub fn new(cfg: ThrottleConfig) -> Self {
        Self {
            cfg,
            keys: HashMap::new(),
        }
    }

    fn entry(&mut self, key: &str, now_s: f64) -> &mut Entry {
        if self.keys.len() >= KEYS_KEPT && !self.keys.contains_key(key) {
            self.forget_resting(now_s);
        }
        let cfg = self.cfg;
        let e = self.keys.entry(key.to_string()).or_insert(Entry {
            checks: cfg.burst,
            at_s: now_s,
            failures: 0,
            locked_until_s: None,
            unlogged: 0,
            logged_at_s: None,
        });
        let elapsed = (now_s - e.at_s).max(0.0);
        e.checks = (e.checks + elapsed * cfg.per_minute / 60.0).min(cfg.burst);
        e.at_s = now_s;
        if e.locked_until_s.is_some_and(|t| now_s >= t) {
            e.locked_until_s = None;
            e.failures = 0;
        }
        e
    }

    /// Forgets keys with a full bucket, no lockout and nothing to log; if that is not enough,
    /// every key (a flood of addresses then costs the memory of one).
    fn forget_resting(&mut self, now_s: f64) {
        let cfg = self.cfg;
        self.keys.retain(|_, e| {
            let full = e.checks + (now_s - e.at_s).max(0.0) * cfg.per_minute / 60.0 >= cfg.burst;
            !(full && e.locked_until_s.is_none() && e.unlogged == 0)
        });
        if self.keys.len() >= KEYS_KEPT {
            self.keys.clear();
        }
    }

    /// Whether a login of `keys` may be checked now; if so, one check of each is taken.
    pub fn admit(&mut self, keys: &[String], now_s: f64) -> Verdict {
        let per_s = self.cfg.per_minute / 60.0;
        let mut verdict = Verdict::Check;
        for k in keys {
            let e = *self.entry(k, now_s);
            let v = match e.locked_until_s {
                Some(t) => Verdict::Locked {
                    retry_after_s: t - now_s,
                },
                None if e.checks < 1.0 => Verdict::Wait {
                    retry_after_s: (1.0 - e.checks) / per_s,
                },
                None => Verdict::Check,
            };
            verdict = worse(verdict, v);
        }
        if verdict == Verdict::Check {
            for k in keys {
                self.entry(k, now_s).checks -= 1.0;
            }
        }
        verdict
    }

    /// The login checked was right: its checks are given back and its failures forgotten.
    pub fn succeeded(&mut self, keys: &[String], now_s: f64) {
        let burst = self.cfg.burst;
        for k in keys {
            let e = self.entry(k, now_s);
            e.checks = (e.checks + 1.0).min(burst);
            e.failures = 0;
        }
    }

    /// The login checked was wrong: counted against each key; a key past
    /// [`ThrottleConfig::lockout_after`] is locked out.
    pub fn failed(&mut self, keys: &[String], now_s: f64) -> Failed {
        let cfg = self.cfg;
        let mut out = Failed::default();
        for k in keys {
            let e = self.entry(k, now_s);
            e.failures += 1;
            e.unlogged += 1;
            if e.failures >= cfg.lockout_after && e.locked_until_s.is_none() {
                e.locked_until_s = Some(now_s + cfg.lockout_s);
                out.locked.push(k.clone());
            }
            if e.logged_at_s.is_none_or(|t| now_s - t >= cfg.log_every_s) {
                e.logged_at_s = Some(now_s);
                out.to_log
                    .push((k.clone(), std::mem::take(&mut e.unlogged)));
            }
        }
        out
    }
}

/// The stricter of two verdicts (a lockout over a wait, the longer wait).
fn worse(a: Verdict, b: Verdict) -> Verdict {
    use Verdict::{Check, Locked, Wait};
    match (a, b) {
        (Locked { retry_after_s: x }, Locked { retry_after_s: y }) => Locked {
            retry_after_s: x.max(y),
        },
        (l @ Locked { .. }, _) | (_, l @ Locked { .. }) => l,
        (Wait { retry_after_s: x }, Wait { retry_after_s: y }) => Wait {
            retry_after_s: x.max(y),
        },
        (w @ Wait { .. }, Check) | (Check, w @ Wait { .. }) => w,
        (Check, Check) => Check,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn keys(k: &[&str]) -> Vec<String> {
        k.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn five_checks_at_once_then_ten_a_minute_whatever_the_number_asking() {
        let mut t = Throttle::new(ThrottleConfig::default());
        let src = keys(&["source 10.0.0.7"]);
        let mut checked = 0;
        // 1000 attempts a second for two minutes, every one failing.
        for i in 0..120_000 {
            let now = f64::from(i) * 0.001;
            if t.admit(&src, now) == Verdict::Check {
                checked += 1;
                t.failed(&src, now);
            }
        }
        // 5 at once, then one every 6 s until just before 120 s: 5 + 19 (no lockout at 30).
        assert_eq!(checked, 24);
    }

    #[test]
    fn thirty_failures_lock_a_key_out_for_fifteen_minutes_and_others_not() {
        let mut t = Throttle::new(ThrottleConfig::default());
        let k = keys(&["name alice"]);
        let mut now = 0.0;
        let mut locked = Vec::new();
        for _ in 0..30 {
            now += 6.0;
            assert_eq!(t.admit(&k, now), Verdict::Check);
            locked.extend(t.failed(&k, now).locked);
        }
        assert_eq!(locked, k);
        assert!(
            matches!(t.admit(&k, now + 60.0), Verdict::Locked { retry_after_s } if (retry_after_s - 840.0).abs() < 1e-6)
        );
        assert_eq!(t.admit(&keys(&["name bob"]), now + 60.0), Verdict::Check);
        assert_eq!(t.admit(&k, now + 901.0), Verdict::Check, "the lockout ends");
    }

    #[test]
    fn a_success_gives_its_check_back_and_forgets_the_failures() {
        let mut t = Throttle::new(ThrottleConfig::default());
        let k = keys(&["source a"]);
        for _ in 0..4 {
            assert_eq!(t.admit(&k, 0.0), Verdict::Check);
            t.failed(&k, 0.0);
        }
        assert_eq!(t.admit(&k, 0.0), Verdict::Check);
        t.succeeded(&k, 0.0);
        assert_eq!(
            t.admit(&k, 0.0),
            Verdict::Check,
            "the success's check is back"
        );
        assert!(matches!(t.admit(&k, 0.0), Verdict::Wait { .. }));
    }

    #[test]
    fn failures_are_logged_as_one_line_a_minute_with_their_count() {
        let mut t = Throttle::new(ThrottleConfig {
            burst: 1e9,
            lockout_after: u32::MAX,
            ..ThrottleConfig::default()
        });
        let k = keys(&["source a"]);
        let mut lines = Vec::new();
        for i in 0..1200 {
            let now = f64::from(i) * 0.1;
            t.admit(&k, now);
            lines.extend(t.failed(&k, now).to_log);
        }
        let counts: Vec<u64> = lines.iter().map(|(_, n)| *n).collect();
        assert_eq!(
            counts,
            [1, 600],
            "two minutes: the first, then a line a minute"
        );
    }
}
