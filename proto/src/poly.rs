//! Roots of real polynomials (Durand-Kerner), for the controller's pole check.

/// A complex number, only as much as root finding needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Complex {
    pub re: f64,
    pub im: f64,
}

impl Complex {
    pub const fn new(re: f64, im: f64) -> Self {
        Self { re, im }
    }
    pub fn abs(self) -> f64 {
        self.re.hypot(self.im)
    }
    fn mul(self, o: Self) -> Self {
        Self::new(
            self.re * o.re - self.im * o.im,
            self.re * o.im + self.im * o.re,
        )
    }
    fn div(self, o: Self) -> Self {
        let d = o.re * o.re + o.im * o.im;
        Self::new(
            (self.re * o.re + self.im * o.im) / d,
            (self.im * o.re - self.re * o.im) / d,
        )
    }
    fn sub(self, o: Self) -> Self {
        Self::new(self.re - o.re, self.im - o.im)
    }
}

/// The product of two polynomials (coefficients in the same order, either order).
pub fn mul(p: &[f64], q: &[f64]) -> Vec<f64> {
    if p.is_empty() || q.is_empty() {
        return Vec::new();
    }
    let mut out = vec![0.0; p.len() + q.len() - 1];
    for (i, a) in p.iter().enumerate() {
        for (j, b) in q.iter().enumerate() {
            out[i + j] += a * b;
        }
    }
    out
}

/// Roots of `c[0] z^n + c[1] z^(n-1) + ... + c[n]`. Leading zeros are dropped;
/// returns an empty vector for a constant polynomial.
pub fn roots(coeffs_high_first: &[f64]) -> Vec<Complex> {
    let start = coeffs_high_first
        .iter()
        .position(|c| *c != 0.0)
        .unwrap_or(coeffs_high_first.len());
    let c = &coeffs_high_first[start..];
    if c.len() < 2 {
        return Vec::new();
    }
    let n = c.len() - 1;
    let lead = c[0];
    let monic: Vec<f64> = c.iter().map(|v| v / lead).collect();
    let eval = |z: Complex| {
        monic.iter().fold(Complex::new(0.0, 0.0), |acc, &k| {
            let m = acc.mul(z);
            Complex::new(m.re + k, m.im)
        })
    };
    // Initial guesses on a circle that bounds every root (Cauchy bound).
    let bound = 1.0 + monic[1..].iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let mut z: Vec<Complex> = (0..n)
        .map(|k| {
            let a = 0.4 + std::f64::consts::TAU * k as f64 / n as f64;
            Complex::new(bound * a.cos(), bound * a.sin())
        })
        .collect();
    for _ in 0..500 {
        let mut delta = 0.0f64;
        for i in 0..n {
            let mut den = Complex::new(1.0, 0.0);
            for j in 0..n {
                if i != j {
                    den = den.mul(z[i].sub(z[j]));
                }
            }
            if den.abs() == 0.0 {
                den = Complex::new(1e-12, 0.0);
            }
            let step = eval(z[i]).div(den);
            z[i] = z[i].sub(step);
            delta = delta.max(step.abs());
        }
        if delta < 1e-14 {
            break;
        }
    }
    z
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn quadratic_with_integrator() {
        // (z - 1)(z + 0.6818)
        let mut r: Vec<f64> = roots(&[1.0, -0.3182, -0.6818])
            .iter()
            .map(|c| c.re)
            .collect();
        r.sort_by(f64::total_cmp);
        assert!((r[0] + 0.6818).abs() < 1e-9 && (r[1] - 1.0).abs() < 1e-9);
    }

    proptest! {
        #[test]
        fn recovers_real_roots(a in -2.0..2.0f64, b in -2.0..2.0f64, c in -2.0..2.0f64) {
            // (z-a)(z-b)(z-c)
            let p = [1.0, -(a + b + c), a * b + b * c + a * c, -a * b * c];
            let found = roots(&p);
            for want in [a, b, c] {
                let best = found.iter().map(|z| Complex::new(z.re - want, z.im).abs()).fold(f64::MAX, f64::min);
                // Repeated roots converge slowly; 1e-4 is ample for a stability check.
                prop_assert!(best < 1e-4, "root {want} not found in {found:?}");
            }
        }
    }
}
