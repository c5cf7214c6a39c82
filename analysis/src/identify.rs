//! System identification of one wheel from an mrc step log, as the thesis did with MATLAB's
//! tfest: continuous models with 2 poles, 0 or 1 zero, with or without a pure dead time,
//! fitted by least squares on the simulated step response; fit as NRMSE percent.

use serde::Serialize;

/// A step log: mrc's `$odovelocity` against `$time`, from the log's start (where the
/// command went up). The thesis's logs also hold the command going back to zero.
#[derive(Debug, Clone, PartialEq)]
pub struct StepLog {
    pub t_s: Vec<f64>,
    pub v_mps: Vec<f64>,
    /// When the command went back to zero, if it did: estimated from the log, the fall
    /// lagging the command as much as the rise did.
    pub off_s: Option<f64>,
}

/// Why a log could not be read.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum LogError {
    #[error("line {0}: expected the mrc log columns $odox $odovelocity $time")]
    Columns(usize),
    #[error("line {0}: time does not increase")]
    Time(usize),
    #[error("the log has {0} samples; a step response needs at least 20")]
    TooShort(usize),
}

impl StepLog {
    /// Reads mrc's space-separated `%lf` columns `$odox $odovelocity $time` (the thesis's
    /// step logs); time is taken from the first sample.
    pub fn parse(text: &str) -> Result<Self, LogError> {
        let mut t_s = Vec::new();
        let mut v_mps = Vec::new();
        for (i, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let cols: Vec<f64> = line
                .split_whitespace()
                .map(str::parse)
                .collect::<Result<_, _>>()
                .map_err(|_| LogError::Columns(i + 1))?;
            let [_, v, t] = cols[..] else {
                return Err(LogError::Columns(i + 1));
            };
            if t_s.last().is_some_and(|last| t <= *last) {
                return Err(LogError::Time(i + 1));
            }
            t_s.push(t);
            v_mps.push(v);
        }
        if t_s.len() < 20 {
            return Err(LogError::TooShort(t_s.len()));
        }
        let t0 = t_s[0];
        t_s.iter_mut().for_each(|t| *t -= t0);
        let off_s = command_off_s(&t_s, &v_mps);
        Ok(Self { t_s, v_mps, off_s })
    }
}

/// The rise crosses 10 % of the peak at `r`; if the speed later falls back below 90 % of its
/// plateau (the median of the samples above half the peak) at `f` and stays under it, the
/// command went off at about `f - r`.
fn command_off_s(t_s: &[f64], v: &[f64]) -> Option<f64> {
    let peak = v.iter().copied().fold(f64::MIN, f64::max);
    if peak <= 0.0 {
        return None;
    }
    let rise = t_s[v.iter().position(|x| *x >= 0.1 * peak)?];
    let mut high: Vec<f64> = v.iter().copied().filter(|x| *x >= 0.5 * peak).collect();
    high.sort_by(f64::total_cmp);
    let plateau = high[high.len() / 2];
    let last_high = v.iter().rposition(|x| *x >= 0.9 * plateau)?;
    if last_high + 10 >= v.len() {
        return None; // still up at the end: a plain step
    }
    Some(t_s[last_high + 1] - rise)
}

/// Which structure is fitted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Structure {
    pub zero: bool,
    pub dead_time: bool,
}

impl Structure {
    pub const ALL: [Structure; 4] = [
        Structure {
            zero: false,
            dead_time: false,
        },
        Structure {
            zero: true,
            dead_time: false,
        },
        Structure {
            zero: false,
            dead_time: true,
        },
        Structure {
            zero: true,
            dead_time: true,
        },
    ];

    pub fn name(self) -> &'static str {
        match (self.zero, self.dead_time) {
            (false, false) => "2 poles",
            (true, false) => "2 poles, 1 zero",
            (false, true) => "2 poles, dead time",
            (true, true) => "2 poles, 1 zero, dead time",
        }
    }
}

/// G(s) = gain * (1 + zero_s * s) * exp(-dead_time_s * s) / (s^2 / wn^2 + 2 zeta s / wn + 1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Model {
    pub gain: f64,
    pub wn_rad_s: f64,
    pub zeta: f64,
    /// Time constant of the zero (0 without one).
    pub zero_s: f64,
    pub dead_time_s: f64,
}

impl Model {
    /// The thesis's G(s) = 21.1 / (s^2 + 5.705 s + 20.58), no dead time (docs/thesis.md
    /// section 2), for comparison.
    pub fn thesis() -> Self {
        let wn = 20.58f64.sqrt();
        Model {
            gain: 21.1 / 20.58,
            wn_rad_s: wn,
            zeta: 5.705 / (2.0 * wn),
            zero_s: 0.0,
            dead_time_s: 0.0,
        }
    }

    /// The model as the simulator and robot profiles hold it.
    pub fn wheel_model(&self) -> convoy_proto::plant::WheelModel {
        let (num, den) = self.coefficients();
        convoy_proto::plant::WheelModel {
            num,
            den: [den[1], den[2]],
            dead_time_s: self.dead_time_s,
        }
    }

    /// Numerator and denominator in descending powers of s, denominator monic (as tfest prints
    /// them): num = [b1, b0], den = [1, a1, a0].
    pub fn coefficients(&self) -> ([f64; 2], [f64; 3]) {
        let w2 = self.wn_rad_s * self.wn_rad_s;
        (
            [self.gain * self.zero_s * w2, self.gain * w2],
            [1.0, 2.0 * self.zeta * self.wn_rad_s, w2],
        )
    }

    /// The poles (re, im).
    pub fn poles(&self) -> [(f64, f64); 2] {
        let (z, w) = (self.zeta, self.wn_rad_s);
        if z < 1.0 {
            let im = w * (1.0 - z * z).sqrt();
            [(-z * w, im), (-z * w, -im)]
        } else {
            let r = w * (z * z - 1.0).sqrt();
            [(-z * w + r, 0.0), (-z * w - r, 0.0)]
        }
    }

    /// The mean delay of the step response behind the input (the first moment of the impulse
    /// response): what a follower must preview, dead time + 2 zeta / wn - zero.
    pub fn equivalent_lag_s(&self) -> f64 {
        self.dead_time_s + 2.0 * self.zeta / self.wn_rad_s - self.zero_s
    }

    /// The response to `input` from t = 0 (until `off_s`, then zero), sampled at `t_s` (fine
    /// RK4 steps between).
    pub fn response(&self, t_s: &[f64], input: f64, off_s: Option<f64>) -> Vec<f64> {
        let (z, w) = (self.zeta, self.wn_rad_s);
        let mut x = [0.0f64, 0.0];
        let mut t = 0.0;
        let deriv =
            |x: [f64; 2], u: f64| [x[1], w * w * (self.gain * u - x[0]) - 2.0 * z * w * x[1]];
        let off = off_s.unwrap_or(f64::INFINITY) + self.dead_time_s;
        let u_at = |t: f64| {
            if t >= self.dead_time_s && t < off {
                input
            } else {
                0.0
            }
        };
        let mut out = Vec::with_capacity(t_s.len());
        for &target in t_s {
            while t < target - 1e-12 {
                let h = (target - t).min(0.002);
                let (u0, um, u1) = (u_at(t), u_at(t + h / 2.0), u_at(t + h));
                let k1 = deriv(x, u0);
                let k2 = deriv([x[0] + h / 2.0 * k1[0], x[1] + h / 2.0 * k1[1]], um);
                let k3 = deriv([x[0] + h / 2.0 * k2[0], x[1] + h / 2.0 * k2[1]], um);
                let k4 = deriv([x[0] + h * k3[0], x[1] + h * k3[1]], u1);
                for i in 0..2 {
                    x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
                }
                t += h;
            }
            out.push(x[0] + self.zero_s * x[1]);
        }
        out
    }

    /// The response to a step of `input` at t = 0.
    pub fn step_response(&self, t_s: &[f64], input: f64) -> Vec<f64> {
        self.response(t_s, input, None)
    }
}

/// MATLAB's fit: 100 (1 - |y - yhat| / |y - mean(y)|), in percent.
pub fn nrmse_fit_percent(y: &[f64], yhat: &[f64]) -> f64 {
    let mean = y.iter().sum::<f64>() / y.len().max(1) as f64;
    let err: f64 = y.iter().zip(yhat).map(|(a, b)| (a - b).powi(2)).sum();
    let spread: f64 = y.iter().map(|a| (a - mean).powi(2)).sum();
    if spread <= 0.0 {
        return f64::NAN;
    }
    100.0 * (1.0 - (err / spread).sqrt())
}

/// One fitted model and how well it explains the logs.
#[derive(Debug, Clone, Serialize)]
pub struct Fitted {
    pub structure: Structure,
    pub name: &'static str,
    pub model: Model,
    pub fit_percent: f64,
    pub validation_fit_percent: Option<f64>,
}

/// Fits `structure` to the step of `input` in `log` by least squares (Nelder-Mead on
/// log-scaled parameters, so they stay positive).
pub fn fit(log: &StepLog, input: f64, structure: Structure) -> Model {
    let peak = log.v_mps.iter().copied().fold(0.0, f64::max);
    let gain0 = (peak / input).max(1e-3);
    let model_of = |p: &[f64]| Model {
        gain: p[0].exp(),
        wn_rad_s: p[1].exp(),
        zeta: p[2].exp(),
        zero_s: if structure.zero { p[3].exp() } else { 0.0 },
        dead_time_s: if structure.dead_time { p[4].exp() } else { 0.0 },
    };
    let cost = |p: &[f64]| {
        let m = model_of(p);
        m.response(&log.t_s, input, log.off_s)
            .iter()
            .zip(&log.v_mps)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
    };
    let mut start = vec![
        gain0.ln(),
        4.5f64.ln(),
        0.6f64.ln(),
        0.05f64.ln(),
        0.2f64.ln(),
    ];
    let active: Vec<usize> = (0..5)
        .filter(|&i| i < 3 || (i == 3 && structure.zero) || (i == 4 && structure.dead_time))
        .collect();
    // Restarts from the best point found help Nelder-Mead out of flat valleys.
    for _ in 0..3 {
        start = nelder_mead(&start, &active, &cost, 600);
    }
    model_of(&start)
}

/// Minimises `f` over the coordinates in `active` from `x0`.
///
/// Written here rather than taken from `argmin` for a measured reason. argmin 0.10's
/// `NelderMead`, from the same simplex for the same 3 x 600 iterations, was run on the
/// thesis's step logs (`convoy identify training_data --validate test_data`; 2026-12-24). It
/// fits three of the four structures the same to the 4th decimal. On the fourth (2 poles,
/// 1 zero, dead time), which is the lab profile's wheel model, it changes every figure of
/// docs/lab-profile.md at the 3rd or 4th decimal: fit 93.3328 % against 93.3306 %, validation
/// 93.5706 % against 93.5402 %, dead time 0.2751 s against 0.2741 s, zero 0.3161 s against
/// 0.3085 s. It also adds seven crates (argmin, argmin-math, rand, rand_chacha, rand_core,
/// getrandom, instant), and took 3.81 s against 3.60 s for the whole fit. Its optimum is a
/// little lower; taking it is a change to the lab profile, to be made with its fidelity
/// figures, not a change of library.
fn nelder_mead(
    x0: &[f64],
    active: &[usize],
    f: &impl Fn(&[f64]) -> f64,
    iterations: usize,
) -> Vec<f64> {
    let n = active.len();
    let mut simplex: Vec<Vec<f64>> = vec![x0.to_vec()];
    for &i in active {
        let mut p = x0.to_vec();
        p[i] += 0.3;
        simplex.push(p);
    }
    let mut values: Vec<f64> = simplex.iter().map(|p| f(p)).collect();
    for _ in 0..iterations {
        let mut order: Vec<usize> = (0..=n).collect();
        order.sort_by(|a, b| values[*a].total_cmp(&values[*b]));
        simplex = order.iter().map(|&i| simplex[i].clone()).collect();
        values = order.iter().map(|&i| values[i]).collect();
        let centroid: Vec<f64> = (0..x0.len())
            .map(|k| simplex[..n].iter().map(|p| p[k]).sum::<f64>() / n as f64)
            .collect();
        let along = |t: f64| -> Vec<f64> {
            (0..x0.len())
                .map(|k| centroid[k] + t * (simplex[n][k] - centroid[k]))
                .collect()
        };
        let reflected = along(-1.0);
        let fr = f(&reflected);
        if fr < values[0] {
            let expanded = along(-2.0);
            let fe = f(&expanded);
            (simplex[n], values[n]) = if fe < fr {
                (expanded, fe)
            } else {
                (reflected, fr)
            };
        } else if fr < values[n - 1] {
            (simplex[n], values[n]) = (reflected, fr);
        } else {
            let contracted = along(0.5);
            let fc = f(&contracted);
            if fc < values[n] {
                (simplex[n], values[n]) = (contracted, fc);
            } else {
                let best = simplex[0].clone();
                for (p, v) in simplex.iter_mut().zip(values.iter_mut()).skip(1) {
                    for k in 0..x0.len() {
                        p[k] = best[k] + 0.5 * (p[k] - best[k]);
                    }
                    *v = f(p);
                }
            }
        }
    }
    let best = (0..=n)
        .min_by(|a, b| values[*a].total_cmp(&values[*b]))
        .unwrap_or(0);
    simplex[best].clone()
}

/// Every structure fitted to `log`, each scored on it and on `validation` if given.
pub fn identify(log: &StepLog, validation: Option<&StepLog>, input: f64) -> Vec<Fitted> {
    Structure::ALL
        .iter()
        .map(|&structure| {
            let model = fit(log, input, structure);
            let fit_percent =
                nrmse_fit_percent(&log.v_mps, &model.response(&log.t_s, input, log.off_s));
            let validation_fit_percent = validation
                .map(|v| nrmse_fit_percent(&v.v_mps, &model.response(&v.t_s, input, v.off_s)));
            Fitted {
                structure,
                name: structure.name(),
                model,
                fit_percent,
                validation_fit_percent,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn thesis() -> Model {
        Model::thesis()
    }

    #[test]
    fn the_thesis_model_reads_back_its_coefficients_and_lag() {
        let m = thesis();
        let (num, den) = m.coefficients();
        assert!((num[1] - 21.1).abs() < 1e-9 && num[0].abs() < 1e-12);
        assert!((den[1] - 5.705).abs() < 1e-9 && (den[2] - 20.58).abs() < 1e-9);
        assert!((m.equivalent_lag_s() - 5.705 / 20.58).abs() < 1e-9);
        let y = m.step_response(&[10.0], 0.5);
        assert!((y[0] - 0.5 * 21.1 / 20.58).abs() < 1e-6);
    }

    #[test]
    fn a_known_model_with_dead_time_is_recovered_from_its_own_response() {
        let truth = Model {
            dead_time_s: 0.25,
            ..thesis()
        };
        let t: Vec<f64> = (0..600).map(|k| f64::from(k) * 0.01).collect();
        let v = truth.step_response(&t, 0.5);
        let off_s = command_off_s(&t, &v);
        assert_eq!(off_s, None);
        let log = StepLog {
            t_s: t,
            v_mps: v,
            off_s,
        };
        let m = fit(
            &log,
            0.5,
            Structure {
                zero: false,
                dead_time: true,
            },
        );
        assert!((m.dead_time_s - 0.25).abs() < 0.01, "{m:?}");
        assert!((m.wn_rad_s - truth.wn_rad_s).abs() < 0.05, "{m:?}");
        assert!((m.gain - truth.gain).abs() < 0.005, "{m:?}");
        let fitted = m.step_response(&log.t_s, 0.5);
        assert!(nrmse_fit_percent(&log.v_mps, &fitted) > 99.0);
    }

    #[test]
    fn logs_with_wrong_columns_or_time_are_refused() {
        assert_eq!(StepLog::parse("1 2\n"), Err(LogError::Columns(1)));
        assert_eq!(StepLog::parse("0 0 1\n0 0 1\n"), Err(LogError::Time(2)));
        assert_eq!(StepLog::parse("0 0 1\n"), Err(LogError::TooShort(1)));
    }
}
