//! Logins and other token guesses at work: the throttle (`rules::throttle`) asked before a
//! token is looked up and told how it went, its refusals counted and logged a line a minute.

use crate::rules::throttle::Verdict;
use crate::state::AppState;

/// A guess not checked: too many failures lately, or locked out; what to tell the client.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{message}")]
pub struct Throttled {
    pub message: String,
    pub retry_after_s: f64,
}

impl From<Throttled> for crate::error::ApiError {
    fn from(t: Throttled) -> Self {
        crate::error::ApiError::TooMany {
            message: t.message,
            retry_after_s: t.retry_after_s,
        }
    }
}

/// The throttle's keys of a login: its source address, and the token name it gives.
pub fn keys(source: Option<std::net::IpAddr>, name: Option<&str>) -> Vec<String> {
    let source = source.map_or_else(|| "source unknown".to_string(), |ip| format!("source {ip}"));
    let mut keys = vec![source];
    keys.extend(name.map(|n| format!("name {n}")));
    keys
}

/// Whether a guess of `keys` may be checked now (one check of each is taken).
pub fn admit(s: &AppState, keys: &[String]) -> Result<(), Throttled> {
    let now = convoy_proto::clock::unix_now_s();
    let verdict = s
        .logins
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .admit(keys, now);
    let (message, retry_after_s) = match verdict {
        Verdict::Check => return Ok(()),
        Verdict::Wait { retry_after_s } => (
            format!(
                "too many failed logins lately: try again in {:.0} s",
                retry_after_s.ceil()
            ),
            retry_after_s,
        ),
        Verdict::Locked { retry_after_s } => (
            format!(
                "locked out after too many failed logins: try again in {:.0} min, or ask an \
                 admin for a new token",
                (retry_after_s / 60.0).ceil()
            ),
            retry_after_s,
        ),
    };
    s.metrics.logins_throttled.inc();
    Err(Throttled {
        message,
        retry_after_s,
    })
}

/// How a checked guess went: a success gives its checks back; a failure is counted, and
/// logged as one line per key a minute with the failures since (never the token).
pub fn checked(s: &AppState, keys: &[String], ok: bool) {
    let now = convoy_proto::clock::unix_now_s();
    let mut throttle = s.logins.lock().unwrap_or_else(|e| e.into_inner());
    if ok {
        throttle.succeeded(keys, now);
        return;
    }
    let failed = throttle.failed(keys, now);
    drop(throttle);
    s.metrics.logins_refused.inc();
    for (key, failures) in failed.to_log {
        tracing::warn!(target: "convoy::audit", key = %key, failures, "logins refused: not a person's token");
    }
    for key in failed.locked {
        tracing::warn!(target: "convoy::audit", key = %key, "locked out after too many failed logins");
    }
}
