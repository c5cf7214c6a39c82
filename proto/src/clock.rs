//! The one place the wall clock is read as Unix seconds, for the IO edges (uplink, server,
//! benches); pure cores never call it, they are handed their time. And how fast a robot's own
//! clock runs against the wall clock (pure: both times handed in).

/// Seconds since the Unix epoch (0 if the clock is before it).
pub fn unix_now_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// The longest a robot's clock is believed to run ahead of the wall: the simulator's fastest
/// time scale. A measured rate is held to [1, this] where it sets a ceiling.
pub const MAX_CLOCK_RATE: f64 = 50.0;

/// How fast a robot's clock runs against the wall clock: fed pairs of (robot time, wall
/// time), it measures the ratio of their advances over windows of at least
/// [`ClockRate::WINDOW_S`] of wall time. A clock that steps back starts a new window.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ClockRate {
    anchor: Option<(f64, f64)>,
    rate: Option<f64>,
}

impl ClockRate {
    pub const WINDOW_S: f64 = 0.5;

    pub fn observe(&mut self, robot_s: f64, wall_s: f64) {
        let Some((robot0_s, wall0_s)) = self.anchor else {
            self.anchor = Some((robot_s, wall_s));
            return;
        };
        let (robot_dt_s, wall_dt_s) = (robot_s - robot0_s, wall_s - wall0_s);
        if robot_dt_s < 0.0 || wall_dt_s < 0.0 {
            self.anchor = Some((robot_s, wall_s));
        } else if wall_dt_s >= Self::WINDOW_S {
            self.rate = Some(robot_dt_s / wall_dt_s);
            self.anchor = Some((robot_s, wall_s));
        }
    }

    /// Robot seconds per wall second over the last whole window; None before one.
    pub fn rate(&self) -> Option<f64> {
        self.rate
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_clock_four_times_the_wall_reads_four() {
        let mut c = ClockRate::default();
        for k in 0..100 {
            let wall_s = 1000.0 + f64::from(k) * 0.05;
            c.observe(7.0 + 4.0 * f64::from(k) * 0.05, wall_s);
            if wall_s - 1000.0 < ClockRate::WINDOW_S {
                assert_eq!(c.rate(), None);
            }
        }
        assert!((c.rate().unwrap_or_default() - 4.0).abs() < 1e-9);
        // A clock reset (odometry zeroed) starts again instead of reading a negative rate.
        c.observe(0.0, 1005.0);
        assert!((c.rate().unwrap_or_default() - 4.0).abs() < 1e-9);
        c.observe(2.0, 1007.0);
        assert!((c.rate().unwrap_or_default() - 1.0).abs() < 1e-9);
    }
}
