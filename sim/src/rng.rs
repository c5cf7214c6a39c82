//! The simulation's seeded generator: SplitMix64 (`rand_xoshiro`, the very stream this file
//! once computed itself: every `convoy sim` figure stayed the same) with uniform and Gaussian
//! samples; same seed, same run. The Gaussian is this file's own ziggurat (128 layers), not
//! `rand_distr`'s `StandardNormal` (256 layers, its float built otherwise): on the same stream
//! that changed 56 to 67 of the 83 figures of each `convoy sim --json` run at the 4th decimal
//! (the thesis route, thesis and v2 presets, seeds 1-3, and the thesis lab), e.g. the thesis
//! preset's first follower's mean cross-track error at seed 1 from 0.05172 to 0.05229 m.

use rand_xoshiro::SplitMix64;
use rand_xoshiro::rand_core::{Rng as _, SeedableRng};

/// SplitMix64: fast, well mixed, and stable across platforms and versions.
#[derive(Debug, Clone)]
pub struct Rng {
    inner: SplitMix64,
}

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self {
            inner: SplitMix64::seed_from_u64(seed ^ 0x5DEE_CE66_D1CE_4E5B),
        }
    }

    /// An independent stream derived from this seed and a label (one per robot, per sensor).
    pub fn derive(seed: u64, stream: u64) -> Self {
        let mut r = Self::new(seed.wrapping_add(stream.wrapping_mul(0x9E37_79B9_7F4A_7C15)));
        r.next_u64();
        r
    }

    pub fn next_u64(&mut self) -> u64 {
        self.inner.next_u64()
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal, by the ziggurat method (Marsaglia and Tsang 2000, in Doornik's 2005
    /// formulation with 128 layers): one 64-bit draw and a comparison for 98.8 % of samples,
    /// the exponential wedge test or the tail beyond R for the rest.
    pub fn normal(&mut self) -> f64 {
        let z = ziggurat();
        loop {
            let bits = self.next_u64();
            let u = 2.0 * ((bits >> 11) as f64 / (1u64 << 53) as f64) - 1.0;
            let i = (bits & 0x7F) as usize;
            if u.abs() < z.ratio[i] {
                return u * z.x[i];
            }
            if i == 0 {
                return self.normal_tail(u < 0.0);
            }
            let x = u * z.x[i];
            let f0 = (-0.5 * (z.x[i] * z.x[i] - x * x)).exp();
            let f1 = (-0.5 * (z.x[i + 1] * z.x[i + 1] - x * x)).exp();
            if f1 + self.uniform() * (f0 - f1) < 1.0 {
                return x;
            }
        }
    }

    /// A normal sample beyond the ziggurat's base, |z| > R (Marsaglia 1964).
    fn normal_tail(&mut self, negative: bool) -> f64 {
        loop {
            let x = -(1.0 - self.uniform()).ln() / ZIG_R;
            let y = -(1.0 - self.uniform()).ln();
            if 2.0 * y > x * x {
                return if negative { -(ZIG_R + x) } else { ZIG_R + x };
            }
        }
    }
}

/// Layers of the ziggurat, where its base begins, and each layer's area.
const ZIG_LAYERS: usize = 128;
const ZIG_R: f64 = 3.442_619_855_899;
const ZIG_AREA: f64 = 9.912_563_035_262_17e-3;

/// The ziggurat's layer edges x[0..=128] and the ratios x[i+1] / x[i].
#[derive(Debug)]
struct Ziggurat {
    x: [f64; ZIG_LAYERS + 1],
    ratio: [f64; ZIG_LAYERS],
}

fn ziggurat() -> &'static Ziggurat {
    static TABLE: std::sync::OnceLock<Ziggurat> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let f = |x: f64| (-0.5 * x * x).exp();
        let mut x = [0.0; ZIG_LAYERS + 1];
        x[0] = ZIG_AREA / f(ZIG_R);
        x[1] = ZIG_R;
        for i in 2..ZIG_LAYERS {
            x[i] = (-2.0 * (ZIG_AREA / x[i - 1] + f(x[i - 1])).ln()).sqrt();
        }
        let mut ratio = [0.0; ZIG_LAYERS];
        for i in 0..ZIG_LAYERS {
            ratio[i] = x[i + 1] / x[i];
        }
        Ziggurat { x, ratio }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_has_unit_variance() {
        let mut r = Rng::new(7);
        let n = 20000;
        let xs: Vec<f64> = (0..n).map(|_| r.normal()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "{mean} {var}"
        );
        assert_eq!(Rng::new(3).next_u64(), Rng::new(3).next_u64());
    }

    #[test]
    fn normal_tails_have_the_gaussian_mass() {
        let mut r = Rng::new(11);
        let n = 400_000;
        let xs: Vec<f64> = (0..n).map(|_| r.normal()).collect();
        let beyond = |k: f64| xs.iter().filter(|x| x.abs() > k).count() as f64 / n as f64;
        // P(|z| > 1) = 0.3173, > 2 = 0.0455, > 3 = 0.0027, > 3.5 (the base's tail) = 4.65e-4.
        for (k, p) in [(1.0, 0.3173), (2.0, 0.0455), (3.0, 0.0027), (3.5, 4.65e-4)] {
            let got = beyond(k);
            let sd = (p * (1.0 - p) / n as f64).sqrt();
            assert!((got - p).abs() < 5.0 * sd, "P(|z| > {k}) = {got}, want {p}");
        }
        let below = xs.iter().filter(|x| **x < 0.0).count() as f64 / n as f64;
        assert!((below - 0.5).abs() < 0.005, "{below}");
    }
}
