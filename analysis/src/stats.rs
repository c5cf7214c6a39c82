//! Summary statistics as the thesis reports them (MATLAB conventions: sample std, linear quantiles).

use serde::{Deserialize, Serialize};

/// mean, std, min, max, median, Q1, Q3 of a sample.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Summary {
    pub mean: f64,
    pub std: f64,
    pub min: f64,
    pub max: f64,
    pub median: f64,
    pub q1: f64,
    pub q3: f64,
}

pub fn mean(xs: &[f64]) -> f64 {
    if xs.is_empty() {
        return 0.0;
    }
    xs.iter().sum::<f64>() / xs.len() as f64
}

/// Share of speed commands at a controller's limits `lo` or `hi` (within 0.5 mm/s), 0 for none.
pub fn share_at_limits(u_mps: &[f64], lo: f64, hi: f64) -> f64 {
    const TOL_MPS: f64 = 5e-4;
    let at = u_mps
        .iter()
        .filter(|u| **u <= lo + TOL_MPS || **u >= hi - TOL_MPS)
        .count();
    at as f64 / u_mps.len().max(1) as f64
}

/// Sample standard deviation (N - 1), 0 for fewer than two values.
pub fn std(xs: &[f64]) -> f64 {
    if xs.len() < 2 {
        return 0.0;
    }
    let m = mean(xs);
    (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (xs.len() - 1) as f64).sqrt()
}

/// Linear-interpolated quantile of sorted data (numpy's default), q in [0, 1].
pub fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    match sorted.len() {
        0 => 0.0,
        1 => sorted[0],
        n => {
            let pos = q.clamp(0.0, 1.0) * (n - 1) as f64;
            let lo = pos.floor() as usize;
            let hi = (lo + 1).min(n - 1);
            sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
        }
    }
}

/// MATLAB's `quantile` (numpy's "hazen"): sorted values at positions (i - 0.5) / n, linear
/// between them, clamped at the ends.
pub fn quantile_hazen(sorted: &[f64], q: f64) -> f64 {
    let n = sorted.len();
    if n == 0 {
        return 0.0;
    }
    let pos = (q * n as f64 - 0.5).clamp(0.0, (n - 1) as f64);
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(n - 1);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

pub fn sorted(xs: &[f64]) -> Vec<f64> {
    let mut v: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    v
}

pub fn summarize(xs: &[f64]) -> Summary {
    let s = sorted(xs);
    Summary {
        mean: mean(&s),
        std: std(&s),
        min: s.first().copied().unwrap_or(0.0),
        max: s.last().copied().unwrap_or(0.0),
        median: quantile_sorted(&s, 0.5),
        q1: quantile_sorted(&s, 0.25),
        q3: quantile_sorted(&s, 0.75),
    }
}

/// Rounds half away from zero to 3 decimals, as the thesis tables do.
pub fn round3(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}

impl Summary {
    pub fn rounded(self) -> Self {
        Self {
            mean: round3(self.mean),
            std: round3(self.std),
            min: round3(self.min),
            max: round3(self.max),
            median: round3(self.median),
            q1: round3(self.q1),
            q3: round3(self.q3),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn known_values() {
        let s = summarize(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(s.mean, 2.5);
        assert!((s.std - 1.2909944).abs() < 1e-6);
        assert_eq!(
            (s.min, s.max, s.median, s.q1, s.q3),
            (1.0, 4.0, 2.5, 1.75, 3.25)
        );
    }

    proptest! {
        #[test]
        fn order_of_statistics(xs in proptest::collection::vec(-100.0..100.0f64, 1..100)) {
            let s = summarize(&xs);
            prop_assert!(s.min <= s.q1 && s.q1 <= s.median && s.median <= s.q3 && s.q3 <= s.max);
            prop_assert!(s.min <= s.mean + 1e-9 && s.mean <= s.max + 1e-9);
        }
    }
}
