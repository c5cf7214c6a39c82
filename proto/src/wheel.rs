//! A wheel's continuous model, commanded to measured speed: the thesis's G(s) (docs/thesis.md
//! section 2) or a robot's identified one, with its dead time.

/// G(s) = 21.1 / (s^2 + 5.705 s + 20.58): commanded to measured wheel speed.
pub const PLANT_NUM: f64 = 21.1;
pub const PLANT_DEN: [f64; 2] = [5.705, 20.58];

/// A continuous model of one wheel, commanded to measured speed:
/// (b1 s + b0) / (s^2 + a1 s + a0) with a pure dead time (`convoy identify` fits these).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WheelModel {
    /// [b1, b0].
    pub num: [f64; 2],
    /// [a1, a0] (the s^2 coefficient is 1).
    pub den: [f64; 2],
    pub dead_time_s: f64,
}

impl WheelModel {
    /// The thesis's G(s), without dead time (docs/thesis.md section 2).
    pub const THESIS: WheelModel = WheelModel {
        num: [0.0, PLANT_NUM],
        den: PLANT_DEN,
        dead_time_s: 0.0,
    };

    /// How long the wheel takes to follow a ramp, to first order: the dead time plus
    /// a1 / a0 - b1 / b0 (for the thesis's G(s), 5.705 / 20.58 = 0.277 s). A follower that
    /// previews the path should look this far ahead.
    pub fn equivalent_lag_s(&self) -> f64 {
        let zero_s = if self.num[1].abs() > 1e-12 {
            self.num[0] / self.num[1]
        } else {
            0.0
        };
        self.dead_time_s + self.den[0] / self.den[1] - zero_s
    }

    /// DC gain b0 / a0.
    pub fn dc_gain(&self) -> f64 {
        self.num[1] / self.den[1]
    }

    /// Whether the model is one a simulator can run: finite, stable (a1, a0 > 0), a positive
    /// DC gain, a dead time in [0, 1] s.
    pub fn check(&self) -> Result<(), String> {
        let finite = self.num.iter().chain(&self.den).all(|v| v.is_finite());
        if !finite {
            return Err("coefficients must be finite numbers".into());
        }
        if self.den[0] <= 0.0 || self.den[1] <= 0.0 {
            return Err(format!(
                "den [{}, {}] is not a stable second-order denominator (both must be > 0)",
                self.den[0], self.den[1]
            ));
        }
        if self.num[1] <= 0.0 {
            return Err(format!("num's b0 = {} must be > 0", self.num[1]));
        }
        if !(0.0..=1.0).contains(&self.dead_time_s) {
            return Err(format!(
                "dead_time_s = {} is outside [0, 1] s",
                self.dead_time_s
            ));
        }
        Ok(())
    }

    /// The dead time in whole steps of `dt_s`.
    pub fn delay_steps(&self, dt_s: f64) -> usize {
        (self.dead_time_s / dt_s).round().max(0.0) as usize
    }
}
