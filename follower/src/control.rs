//! The discrete speed (spacing) controller and the Tustin transform that designs it.

use convoy_proto::params::{ControllerParams, MAX_CONTROLLER_TAPS};
use convoy_proto::poly;

/// Runs `u[k] = scale * (sum b_i e[k-i] - sum_{i>0} a_i u[k-i]) / a_0`, clamped, with the
/// clamped value entering the history (the thesis's only anti-windup).
#[derive(Debug, Clone, Default)]
pub struct SpeedController {
    /// e[k], e[k-1], ...
    e_hist: [f64; MAX_CONTROLLER_TAPS],
    /// u[k], u[k-1], ... (after the step; before it, u[k-1], u[k-2], ...)
    u_hist: [f64; MAX_CONTROLLER_TAPS],
}

impl SpeedController {
    pub fn new() -> Self {
        Self::default()
    }

    /// Zeroes the history (e-stop, lost target).
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// One control step with error `e` (measured minus desired distance); returns the clamped u[k].
    pub fn step(&mut self, e: f64, p: &ControllerParams) -> f64 {
        self.e_hist.rotate_right(1);
        self.e_hist[0] = e;
        let feed: f64 = p.b.iter().zip(&self.e_hist).map(|(b, e)| b * e).sum();
        // u_hist still holds u[k-1], u[k-2], ... here.
        let back: f64 =
            p.a.iter()
                .skip(1)
                .zip(&self.u_hist)
                .map(|(a, u)| a * u)
                .sum();
        let a0 = p.a.first().copied().unwrap_or(1.0);
        let raw = p.scale * (feed - back) / a0;
        let u = if raw.is_finite() {
            raw.clamp(p.u_min, p.u_max)
        } else {
            0.0
        };
        self.u_hist.rotate_right(1);
        self.u_hist[0] = u;
        u
    }

    /// Sets the history as a log shows it after a step: `u = [u[k], u[k-1]]`,
    /// `e = [e[k], e[k-1]]`, older taps zero (a replay taking over the logged state).
    pub fn seed(&mut self, u: [f64; 2], e: [f64; 2]) {
        *self = Self::default();
        self.u_hist[..2].copy_from_slice(&u);
        self.e_hist[..2].copy_from_slice(&e);
    }

    /// u[k], u[k-1], u[k-2] after the last step.
    pub fn u_history(&self) -> [f64; 3] {
        [self.u_hist[0], self.u_hist[1], self.u_hist[2]]
    }

    /// e[k], e[k-1], e[k-2] after the last step.
    pub fn e_history(&self) -> [f64; 3] {
        [self.e_hist[0], self.e_hist[1], self.e_hist[2]]
    }
}

/// Tustin (bilinear) discretisation of `num(s) / den(s)` at sample time `ts_s`, coefficients
/// highest power first. Returns `(b, a)` of `C(z)`, normalised so that `a[0] = 1`.
pub fn tustin(num_s: &[f64], den_s: &[f64], ts_s: f64) -> (Vec<f64>, Vec<f64>) {
    let n = num_s.len().max(den_s.len()).saturating_sub(1);
    let k = 2.0 / ts_s;
    // Sum of c_j s^j becomes sum of c_j k^j (z-1)^j (z+1)^(n-j), all over (z+1)^n.
    let map = |poly: &[f64]| {
        let mut out = vec![0.0; n + 1];
        let deg = poly.len().saturating_sub(1);
        for (idx, c) in poly.iter().enumerate() {
            let j = deg - idx;
            let mut term = vec![c * k.powi(j as i32)];
            for _ in 0..j {
                term = poly::mul(&term, &[1.0, -1.0]);
            }
            for _ in 0..(n - j) {
                term = poly::mul(&term, &[1.0, 1.0]);
            }
            let offset = out.len() - term.len();
            for (o, t) in out[offset..].iter_mut().zip(&term) {
                *o += t;
            }
        }
        out
    };
    let b = map(num_s);
    let a = map(den_s);
    let a0 = a.first().copied().unwrap_or(1.0);
    (
        b.iter().map(|v| v / a0).collect(),
        a.iter().map(|v| v / a0).collect(),
    )
}

/// DC gain of the implemented recursion: `scale * sum(b) / (a_0 + scale * sum_{i>0} a_i)`;
/// infinite for an integrator.
pub fn dc_gain(p: &ControllerParams) -> f64 {
    let num: f64 = p.scale * p.b.iter().sum::<f64>();
    let den: f64 = p.a.first().copied().unwrap_or(1.0) + p.scale * p.a.iter().skip(1).sum::<f64>();
    num / den
}

#[cfg(test)]
mod tests {
    use super::*;
    use convoy_proto::params::Preset;
    use proptest::prelude::*;

    #[test]
    fn tustin_of_the_pi_lead_gives_thesis_4_5() {
        let (b, a) = tustin(&[0.3255, 2.36, 4.157], &[0.003133, 0.3311, 0.0], 0.1);
        let code_b = [23.0548, -32.0138, 11.0703];
        let code_a = [1.0, -0.3182, -0.6818];
        for (got, want) in b.iter().zip(code_b).chain(a.iter().zip(code_a)) {
            assert!((got - want).abs() < 5e-3, "b {b:?} a {a:?}");
        }
    }

    #[test]
    fn scaled_controller_has_no_integral_action() {
        let p = Preset::Thesis.params().controller;
        assert!((dc_gain(&p) - 0.904).abs() < 2e-3, "{}", dc_gain(&p));
    }

    #[test]
    fn scaled_recursion_matches_the_expanded_form() {
        // u[k] = 0.09546 u[k-1] + 0.20454 u[k-2] + 6.915 e[k] - 9.603 e[k-1] + 3.321 e[k-2]
        let mut p = Preset::Thesis.params().controller;
        p.u_min = -10.0;
        p.u_max = 10.0;
        let mut c = SpeedController::new();
        let (mut u1, mut u2, mut e1, mut e2) = (0.0, 0.0, 0.0, 0.0);
        for k in 0..30 {
            let e = 0.1 * ((k as f64) * 0.7).sin();
            let want = 0.09546 * u1 + 0.20454 * u2 + 6.915 * e - 9.603 * e1 + 3.321 * e2;
            let got = c.step(e, &p);
            assert!(
                (got - want).abs() < 2e-3 * (1.0 + want.abs()),
                "k={k} {got} {want}"
            );
            (u2, u1, e2, e1) = (u1, got, e1, e);
        }
    }

    proptest! {
        #[test]
        fn output_stays_within_clamps(errs in proptest::collection::vec(-5.0..5.0f64, 1..200)) {
            let p = Preset::ThesisUnscaled.params().controller;
            let mut c = SpeedController::new();
            for e in errs {
                let u = c.step(e, &p);
                prop_assert!((p.u_min..=p.u_max).contains(&u));
                prop_assert_eq!(c.u_history()[0], u);
            }
        }

        #[test]
        fn constant_error_settles_at_dc_gain(e in 0.0..0.04f64) {
            // Small errors keep the thesis controller off its clamps, so it settles at dc_gain * e.
            let p = Preset::Thesis.params().controller;
            let mut c = SpeedController::new();
            let mut u = 0.0;
            for _ in 0..200 { u = c.step(e, &p); }
            prop_assert!((u - dc_gain(&p) * e).abs() < 1e-6);
        }
    }
}
