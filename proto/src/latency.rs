//! Latency summaries, one definition for the agent, the simulator's report and the benches:
//! samples go into an HDR histogram (microsecond resolution, 3 significant digits), and the
//! summary reads its percentiles.

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// Latency percentiles in milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct LatencyMs {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

/// Collects latencies; memory stays fixed however many are recorded.
#[derive(Debug, Clone)]
pub struct LatencyRecorder {
    us: Histogram<u64>,
}

impl Default for LatencyRecorder {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyRecorder {
    pub fn new() -> Self {
        // Three significant digits never fail to construct.
        let us = Histogram::new(3).unwrap_or_else(|_| unreachable!("3 significant figures"));
        Self { us }
    }

    /// Records one latency; negative or non-finite values count as zero.
    pub fn record_ms(&mut self, ms: f64) {
        let us = if ms.is_finite() && ms > 0.0 {
            (ms * 1000.0).round() as u64
        } else {
            0
        };
        // The histogram grows to fit; should it ever refuse, the value counts as its largest.
        if self.us.record(us).is_err() {
            self.us.saturating_record(us);
        }
    }

    pub fn len(&self) -> u64 {
        self.us.len()
    }

    pub fn is_empty(&self) -> bool {
        self.us.is_empty()
    }

    /// p50, p99 and max in milliseconds; `None` when nothing was recorded (no figure is
    /// better than a zero that looks like a fast one).
    pub fn summary(&self) -> Option<LatencyMs> {
        if self.us.is_empty() {
            return None;
        }
        let ms = |us: u64| us as f64 / 1000.0;
        Some(LatencyMs {
            p50: ms(self.us.value_at_quantile(0.5)),
            p99: ms(self.us.value_at_quantile(0.99)),
            max: ms(self.us.max()),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_uniform_ramp() {
        let mut r = LatencyRecorder::new();
        for k in 1..=1000 {
            r.record_ms(f64::from(k) / 10.0);
        }
        let s = r.summary().unwrap_or_default();
        assert!((s.p50 - 50.0).abs() < 0.1, "{s:?}");
        assert!((s.p99 - 99.0).abs() < 0.1, "{s:?}");
        assert!((s.max - 100.0).abs() < 0.1, "{s:?}");
        assert_eq!(LatencyRecorder::new().summary(), None);
    }
}
