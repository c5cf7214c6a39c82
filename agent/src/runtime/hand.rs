//! The leader driven by hand, pure: the operator's latest command, held for at most
//! [`HAND_DEADMAN_S`] of the agent's own wall clock, limited and ramped by the run's `hand`
//! parameters, turned into wheel speeds on the odometry stream like a route's.

use convoy_proto::HandParams;
use convoy_proto::smrcl::OdoSample;
use convoy_proto::wire::HAND_DEADMAN_S;

use super::route::{Resender, RouteStep, ZeroWait};

/// Speeds this close to zero are zero (m/s, rad/s).
const STILL: f64 = 1e-9;

/// A hand-driven leader started or stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Change {
    /// It stood, and the operator's command set it going.
    Started,
    /// The operator's stop (a key let go, the controls released, the page gone).
    Operator,
    /// No command for [`HAND_DEADMAN_S`].
    DeadMan,
}

/// A start or stop of the leader, for the run's events (its time is when the wheel command
/// was formed): what changed, and how long before it the last command came (wall s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct HandNote {
    pub(crate) cause: Change,
    pub(crate) silent_s: f64,
}

impl HandNote {
    /// The event's words.
    pub(crate) fn describe(&self) -> String {
        match self.cause {
            Change::Started => format!(
                "started by the operator's command, {:.1} ms after it came",
                self.silent_s * 1000.0
            ),
            Change::Operator => "stopped by the operator's stop command".into(),
            Change::DeadMan => format!(
                "stopped by the dead-man: no operator command for {:.0} ms",
                self.silent_s * 1000.0
            ),
        }
    }
}

/// The hand-driven leader on the odometry stream.
#[derive(Debug)]
pub(crate) struct HandPlayer {
    limits: HandParams,
    wheel_base_m: f64,
    zero: ZeroWait,
    /// The operator's command (v, omega), held to the limits, and when it came (wall s).
    wanted: Option<((f64, f64), f64)>,
    /// The ramped command now (v, omega).
    now: (f64, f64),
    last_time_s: Option<f64>,
    sent: Resender,
    note: Option<HandNote>,
}

impl HandPlayer {
    /// A hand drive that starts once mrc shows zero odometry (the caller sends the reset).
    pub(crate) fn new(limits: HandParams, wheel_base_m: f64) -> Self {
        Self {
            limits,
            wheel_base_m,
            zero: ZeroWait::new(),
            wanted: None,
            now: (0.0, 0.0),
            last_time_s: None,
            sent: Resender::default(),
            note: None,
        }
    }

    /// New limits (a parameter push): the command is held to them from the next sample.
    pub(crate) fn set_limits(&mut self, limits: HandParams) {
        self.limits = limits;
        if let Some(((v, w), at)) = self.wanted {
            self.wanted = Some((self.held(v, w), at));
        }
    }

    /// The command held to the limits: forward only, a turn rate either way; anything not a
    /// finite number is a stop.
    fn held(&self, v_mps: f64, omega_rad_s: f64) -> (f64, f64) {
        let v = if v_mps.is_finite() {
            v_mps.clamp(0.0, self.limits.max_speed_mps)
        } else {
            0.0
        };
        let w = if omega_rad_s.is_finite() && v_mps.is_finite() {
            omega_rad_s.clamp(-self.limits.max_turn_rad_s, self.limits.max_turn_rad_s)
        } else {
            0.0
        };
        (v, w)
    }

    /// The operator's command, come at `wall_s` (the agent's clock).
    pub(crate) fn on_command(&mut self, v_mps: f64, omega_rad_s: f64, wall_s: f64) {
        self.wanted = Some((self.held(v_mps, omega_rad_s), wall_s));
    }

    /// What the dead-man did since the last call.
    pub(crate) fn take_note(&mut self) -> Option<HandNote> {
        self.note.take()
    }

    /// One odometry sample, at `wall_s` on the agent's clock: the wheel speeds to send. A zero
    /// command, or none for [`HAND_DEADMAN_S`], stops the leader at once (no ramp down).
    pub(crate) fn on_odometry(&mut self, s: OdoSample, wall_s: f64) -> RouteStep {
        if let Some(step) = self.zero.on_sample(&s) {
            return step;
        }
        let dt_s = self
            .last_time_s
            .map_or(0.0, |t| (s.time_s - t).clamp(0.0, 0.1));
        self.last_time_s = Some(s.time_s);
        let fresh = self.wanted.filter(|(_, at)| wall_s - at <= HAND_DEADMAN_S);
        let moving = self.now.0.abs() > STILL || self.now.1.abs() > STILL;
        let note = |cause, at: f64| HandNote {
            cause,
            silent_s: wall_s - at,
        };
        match fresh {
            // An explicit stop (a key released, the controls let go): at once.
            Some(((v, w), at)) if v == 0.0 && w == 0.0 => {
                if moving {
                    self.note = Some(note(Change::Operator, at));
                }
                self.now = (0.0, 0.0);
            }
            Some(((v, w), at)) => {
                // The first sample after standing moves by one ramp step of 10 ms at least.
                let dt_s = if moving { dt_s } else { dt_s.max(0.01) };
                let dv = self.limits.accel_mps2 * dt_s;
                let dw = self.limits.turn_accel_rad_s2 * dt_s;
                self.now = (
                    self.now.0 + (v - self.now.0).clamp(-dv, dv),
                    self.now.1 + (w - self.now.1).clamp(-dw, dw),
                );
                if !moving {
                    self.note = Some(note(Change::Started, at));
                }
            }
            None => {
                if moving && let Some((_, at)) = self.wanted {
                    self.note = Some(note(Change::DeadMan, at));
                }
                self.now = (0.0, 0.0);
            }
        }
        let half = self.now.1 * self.wheel_base_m / 2.0;
        let wheels = (self.now.0 - half, self.now.0 + half);
        self.sent.step(wheels, s.time_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use convoy_proto::Pose2;

    fn sample(t: f64) -> OdoSample {
        OdoSample {
            time_s: t,
            pose: Pose2::new(0.0, 0.0, 0.0),
            velocity_mps: 0.0,
        }
    }

    /// Samples every 10 ms from `from_s` for `secs`, robot time equal to wall time; the
    /// operator's command at `cmd_every_s` while `held(t)`; the wheel commands sent.
    fn drive(
        p: &mut HandPlayer,
        from_s: f64,
        secs: f64,
        held: impl Fn(f64) -> Option<(f64, f64)>,
    ) -> Vec<(f64, f64, f64)> {
        let mut sent = Vec::new();
        let n = (secs / 0.01).round() as u32;
        for k in 0..n {
            let t = from_s + f64::from(k) * 0.01;
            // The operator's page sends at 15 Hz.
            if let Some((v, w)) = held(t)
                && (t * 15.0).fract() < 0.15
            {
                p.on_command(v, w, t);
            }
            if let RouteStep::Drive(l, r) = p.on_odometry(sample(t), t) {
                sent.push((t, l, r));
            }
        }
        sent
    }

    #[test]
    fn a_held_key_ramps_to_the_limit_and_a_release_stops_within_the_dead_man() {
        let mut p = HandPlayer::new(HandParams::default(), 0.26);
        // Asked for more than the limit: held to 0.3 m/s, reached by the ramp in 0.6 s.
        let sent = drive(&mut p, 0.0, 2.0, |_| Some((1.0, 0.0)));
        let at = |t: f64| sent.iter().rev().find(|s| s.0 <= t).map_or(0.0, |s| s.1);
        assert!(at(0.3) > 0.1 && at(0.3) < 0.2, "ramping: {}", at(0.3));
        assert!((at(1.9) - 0.3).abs() < 1e-9, "at the limit: {}", at(1.9));
        // Released at 2.0 s: zero at once when 0.3 s have passed without a command.
        let after = drive(&mut p, 2.0, 1.0, |_| None);
        let zero_at = after
            .iter()
            .find(|s| s.1 == 0.0 && s.2 == 0.0)
            .map(|s| s.0)
            .unwrap_or(f64::MAX);
        // The last command came at most 1/15 s before the release.
        assert!(zero_at <= 2.0 + HAND_DEADMAN_S + 0.011, "zero at {zero_at}");
        assert!(zero_at > 2.0 + HAND_DEADMAN_S - 0.07, "zero at {zero_at}");
        let Some(HandNote {
            cause: Change::DeadMan,
            silent_s,
        }) = p.take_note()
        else {
            panic!("no note of the stop");
        };
        assert!(silent_s > HAND_DEADMAN_S && silent_s < HAND_DEADMAN_S + 0.011);
        assert!(
            after
                .iter()
                .all(|s| s.0 < zero_at || (s.1, s.2) == (0.0, 0.0))
        );
    }

    #[test]
    fn a_zero_command_stops_at_once() {
        let mut p = HandPlayer::new(HandParams::default(), 0.26);
        let _ = p.on_odometry(sample(0.0), 0.0);
        p.on_command(0.3, 0.0, 0.004);
        let RouteStep::Drive(l, _) = p.on_odometry(sample(0.01), 0.01) else {
            panic!("no wheel command on the sample after the command");
        };
        assert!(l > 0.0);
        let started = p.take_note();
        assert_eq!(started.map(|n| n.cause), Some(Change::Started));
        assert!(started.is_some_and(|n| (n.silent_s - 0.006).abs() < 1e-9));
        let _ = drive(&mut p, 0.0, 2.0, |_| Some((0.3, 0.5)));
        p.on_command(0.0, 0.0, 2.0);
        assert_eq!(
            p.on_odometry(sample(2.0), 2.0),
            RouteStep::Drive(0.0, 0.0),
            "stopped on the next sample"
        );
        assert_eq!(p.take_note().map(|n| n.cause), Some(Change::Operator));
    }

    #[test]
    fn forward_and_turning_only_within_the_limits() {
        let mut p = HandPlayer::new(HandParams::default(), 0.26);
        let sent = drive(&mut p, 0.0, 3.0, |_| Some((-0.5, 5.0)));
        let (_, l, r) = sent.last().copied().unwrap_or_default();
        // Backwards is a stop; the turn is held to 1 rad/s: wheels -+0.13 m/s.
        assert!(
            (l + 0.13).abs() < 1e-9 && (r - 0.13).abs() < 1e-9,
            "{l} {r}"
        );
        p.on_command(f64::NAN, 0.5, 3.0);
        assert_eq!(
            p.wanted.map(|(c, _)| c),
            Some((0.0, 0.0)),
            "not a number: a stop"
        );
    }

    #[test]
    fn nothing_moves_before_the_first_command_and_commands_are_resent() {
        let mut p = HandPlayer::new(HandParams::default(), 0.26);
        let sent = drive(&mut p, 0.0, 1.0, |_| None);
        assert!(sent.iter().all(|s| s.1 == 0.0 && s.2 == 0.0));
        assert!(
            sent.windows(2).all(|w| w[1].0 - w[0].0 <= 0.1 + 1e-9),
            "{sent:?}"
        );
        assert!(p.take_note().is_none(), "standing is no stop");
    }
}
