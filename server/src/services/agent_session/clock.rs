//! An agent's clock offset from ping-pong exchanges: the one with the smallest round trip
//! bounds it best.

use std::time::{Duration, Instant};

use convoy_proto::wire::ServerMsg;

/// The agent's clock offset from ping-pong exchanges: the one with the smallest round trip
/// bounds it best.
#[derive(Debug, Default)]
pub(super) struct ClockOffset {
    next_id: u64,
    sent: Vec<(u64, Instant, f64)>,
    best_rtt_s: Option<f64>,
    /// When the last ping went (server clock, Unix s).
    last_ping_s: Option<f64>,
}

impl ClockOffset {
    /// Sent pings kept for matching their pongs.
    const KEEP: usize = 16;
    /// Pings sent quickly after the connection opens, for a good first estimate.
    const FIRST_PINGS: u64 = 8;
    /// A link quiet this long is pinged: the pong keeps it alive, so an agent that stopped
    /// sending telemetry (its LiDAR lost) is not taken for a silent link
    /// ([`crate::rules::alarms::LINK_SILENT_S`]).
    const QUIET_S: f64 = 1.0;
    /// The offset is sampled at least this often.
    const REFRESH_S: f64 = 5.0;

    /// How long until the next look: every 500 ms for the first few pings, then every second.
    pub(super) fn ping_every(&self) -> Duration {
        if self.next_id < Self::FIRST_PINGS {
            Duration::from_millis(500)
        } else {
            Duration::from_secs(1)
        }
    }

    /// Whether to ping now: the first few; then only a link quiet for [`Self::QUIET_S`], or
    /// every [`Self::REFRESH_S`] (a thousand agents' pings and pongs every 500 ms were a tenth
    /// of the server's messages).
    pub(super) fn wants_ping(&self, now_s: f64, quiet_s: f64) -> bool {
        self.next_id < Self::FIRST_PINGS
            || quiet_s >= Self::QUIET_S
            || self
                .last_ping_s
                .is_none_or(|at_s| now_s - at_s >= Self::REFRESH_S)
    }

    pub(super) fn ping(&mut self, server_time_s: f64) -> ServerMsg {
        self.next_id += 1;
        self.last_ping_s = Some(server_time_s);
        self.sent
            .push((self.next_id, Instant::now(), server_time_s));
        if self.sent.len() > Self::KEEP {
            self.sent.remove(0);
        }
        ServerMsg::Ping {
            id: self.next_id,
            server_time_s,
        }
    }

    /// A pong: the new offset (agent minus server clock) if this exchange was the fastest yet.
    pub(super) fn pong(&mut self, id: u64, agent_time_s: f64) -> Option<f64> {
        let pos = self.sent.iter().position(|(i, _, _)| *i == id)?;
        let (_, at, server_t) = self.sent.swap_remove(pos);
        let rtt = at.elapsed().as_secs_f64();
        if self.best_rtt_s.is_some_and(|b| rtt > b) {
            return None;
        }
        self.best_rtt_s = Some(rtt);
        Some(agent_time_s - (server_t + rtt / 2.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_busy_link_is_pinged_for_its_offset_only_and_a_quiet_one_every_second() {
        let mut c = ClockOffset::default();
        for i in 0..ClockOffset::FIRST_PINGS {
            let t = i as f64 * 0.5;
            assert!(c.wants_ping(t, 0.0), "ping {i} of the first few");
            c.ping(t);
        }
        assert_eq!(c.ping_every(), Duration::from_secs(1));
        let last = 3.5;
        assert!(!c.wants_ping(last + 1.0, 0.1), "heard 0.1 s ago");
        assert!(!c.wants_ping(last + 4.9, 0.1), "heard, offset fresh");
        assert!(c.wants_ping(last + 5.0, 0.1), "the offset is 5 s old");
        assert!(c.wants_ping(last + 2.0, 1.0), "quiet for a second");
    }
}
