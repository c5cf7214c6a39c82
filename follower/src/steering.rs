//! Look-ahead curvature (docs/thesis.md section 5), its low-pass filter and the wheel-speed split.

use convoy_proto::FollowerParams;

/// `2 sin(theta_err) / L_d`: the pure-pursuit curvature with the look-ahead as chord length.
pub fn raw_curvature(theta_err_rad: f64, lookahead_m: f64) -> f64 {
    2.0 * theta_err_rad.sin() / lookahead_m
}

/// The thesis filter (6.1): raw curvature in sharp turns, a low-pass blend otherwise.
pub fn filtered_curvature(theta_err_rad: f64, previous_per_m: f64, p: &FollowerParams) -> f64 {
    let raw = raw_curvature(theta_err_rad, p.lookahead_m);
    if theta_err_rad.abs() > p.curvature_threshold_deg.to_radians() {
        raw
    } else {
        (1.0 - p.curvature_gain) * previous_per_m + p.curvature_gain * raw
    }
}

/// `(v_L, v_R) = u (1 -+ kappa b / 2)`.
pub fn wheel_speeds(u_mps: f64, curvature_per_m: f64, wheel_base_m: f64) -> (f64, f64) {
    let half = curvature_per_m * wheel_base_m / 2.0;
    (u_mps * (1.0 - half), u_mps * (1.0 + half))
}

#[cfg(test)]
mod tests {
    use super::*;
    use convoy_proto::params::Preset;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn wheel_split_keeps_speed_and_curvature(u in 0.0..0.4f64, k in -5.0..5.0f64, b in 0.1..0.5f64) {
            let (l, r) = wheel_speeds(u, k, b);
            prop_assert!(((l + r) / 2.0 - u).abs() < 1e-12);
            if u > 1e-6 {
                // Differential drive: omega = (r - l) / b = kappa * v.
                prop_assert!(((r - l) / b - k * u).abs() < 1e-9);
            }
        }

        #[test]
        fn curvature_is_odd_and_bounded(theta in -1.5..1.5f64, l in 0.1..3.0f64) {
            let k = raw_curvature(theta, l);
            prop_assert!((k + raw_curvature(-theta, l)).abs() < 1e-12);
            prop_assert!(k.abs() <= 2.0 / l + 1e-12);
            prop_assert!(k * theta >= 0.0);
        }

        #[test]
        fn filter_converges_to_raw(theta in -0.25..0.25f64) {
            let p = Preset::Thesis.params();
            let mut k = 0.0;
            for _ in 0..100 { k = filtered_curvature(theta, k, &p); }
            prop_assert!((k - raw_curvature(theta, p.lookahead_m)).abs() < 1e-9);
        }
    }

    #[test]
    fn sharp_angle_bypasses_filter() {
        let p = Preset::Thesis.params();
        let theta = 20f64.to_radians();
        assert_eq!(
            filtered_curvature(theta, 0.0, &p),
            raw_curvature(theta, 0.8)
        );
    }
}
