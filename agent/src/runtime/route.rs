//! The leader's route played by the agent, pure: mrc's own SMR-CL interpreter run on the
//! odometry stream, its wheel speeds sent as dead-man commands, so the route stops with the
//! agent (docs/deadman.md).

use convoy_proto::smrcl::{Interpreter, OdoSample, ParseError, Sensors, Statement, parse_program};

/// Wheel commands are sent when they change by more than this (m/s)...
const RESEND_DELTA_MPS: f64 = 0.0005;
/// ...and at least this often (mrc seconds), well inside the dead-man's hold.
const RESEND_EVERY_S: f64 = 0.1;
/// The route is done once its last statement ran and the robot stood this long.
const STILL_FOR_S: f64 = 0.5;
/// Below this odometry speed the robot stands (m/s).
const STILL_MPS: f64 = 0.005;
/// mrc must have zeroed the odometry within this long of being asked (mrc seconds).
const RESET_TIMEOUT_S: f64 = 2.0;
/// A pose this close to zero (m, rad) is the reset odometry.
const ZERO_POSE: f64 = 1e-3;

/// What the leader's loop does with one odometry sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum RouteStep {
    /// Nothing to send.
    Hold,
    /// Send these wheel speeds as a dead-man command (left, right, m/s).
    Drive(f64, f64),
    /// The route asked for zero odometry: send the reset; samples are ignored until it shows.
    ResetOdometry,
    /// The route ran to its end and the robot stands.
    Done,
    /// mrc did not zero the odometry in time: stop, the route cannot be laid out.
    ResetFailed,
}

/// Waiting for mrc's odometry to show the reset it was asked for.
#[derive(Debug)]
pub(super) struct ZeroWait {
    /// Since when (mrc time) it waits; None once the reset showed.
    awaiting: Option<Option<f64>>,
}

impl ZeroWait {
    /// Waiting (the caller sends the reset).
    pub(super) fn new() -> Self {
        Self {
            awaiting: Some(None),
        }
    }

    /// Waiting again: a new reset was sent.
    fn again(&mut self) {
        self.awaiting = Some(None);
    }

    /// One sample: what to do while the reset has not shown (hold, or fail after
    /// [`RESET_TIMEOUT_S`]); None once it has, this sample included.
    pub(super) fn on_sample(&mut self, s: &OdoSample) -> Option<RouteStep> {
        let since = self.awaiting.as_mut()?;
        let zero = s.pose.x.abs() < ZERO_POSE
            && s.pose.y.abs() < ZERO_POSE
            && s.pose.heading_rad.abs() < ZERO_POSE;
        if zero {
            self.awaiting = None;
            return None;
        }
        let first = *since.get_or_insert(s.time_s);
        Some(if s.time_s - first > RESET_TIMEOUT_S {
            RouteStep::ResetFailed
        } else {
            RouteStep::Hold
        })
    }

    fn waiting(&self) -> bool {
        self.awaiting.is_some()
    }
}

/// A route being played on the odometry stream.
#[derive(Debug)]
pub(crate) struct RoutePlayer {
    interpreter: Interpreter,
    statements: usize,
    zero: ZeroWait,
    last_time_s: Option<f64>,
    sent: Resender,
    still_since_s: Option<f64>,
}

impl RoutePlayer {
    /// The route's statements, to be started once mrc shows zero odometry (the caller sends
    /// the reset first).
    pub(crate) fn new(route: &str, wheel_base_m: f64) -> Result<Self, ParseError> {
        let program: Vec<Statement> = parse_program(route)?;
        let statements = program.len();
        Ok(Self {
            interpreter: Interpreter::with_program(program, wheel_base_m),
            statements,
            zero: ZeroWait::new(),
            last_time_s: None,
            sent: Resender::default(),
            still_since_s: None,
        })
    }

    /// Statements started so far, and in all.
    pub(crate) fn progress(&self) -> (usize, usize) {
        (self.interpreter.current_statement(), self.statements)
    }

    /// The oldest unread interpreter event (`IDn started`, `IDn stopcond k`).
    pub(crate) fn next_event(&mut self) -> Option<String> {
        self.interpreter.next_event()
    }

    /// One odometry sample from mrc's stream.
    pub(crate) fn on_odometry(&mut self, s: OdoSample) -> RouteStep {
        let was_waiting = self.zero.waiting();
        if let Some(step) = self.zero.on_sample(&s) {
            return step;
        }
        if was_waiting {
            self.last_time_s = None;
        }
        let dt_s = self
            .last_time_s
            .map_or(0.01, |t| (s.time_s - t).clamp(0.0, 0.1));
        self.last_time_s = Some(s.time_s);
        let wheels = self.interpreter.step(
            dt_s,
            Sensors {
                odom: s.pose,
                velocity_mps: s.velocity_mps,
                time_s: s.time_s,
            },
        );
        if self.interpreter.take_odometry_reset() {
            self.zero.again();
            return RouteStep::ResetOdometry;
        }
        if self.interpreter.is_done() && s.velocity_mps.abs() < STILL_MPS {
            let since = *self.still_since_s.get_or_insert(s.time_s);
            if s.time_s - since > STILL_FOR_S {
                return RouteStep::Done;
            }
        } else {
            self.still_since_s = None;
        }
        self.sent.step(wheels, s.time_s)
    }
}

/// Wheel commands as sent: when they change, and at least every [`RESEND_EVERY_S`].
#[derive(Debug, Default)]
pub(super) struct Resender {
    last: Option<((f64, f64), f64)>,
}

impl Resender {
    /// `wheels` (left, right) at mrc time `time_s`: sent, or held back as already sent.
    pub(super) fn step(&mut self, wheels: (f64, f64), time_s: f64) -> RouteStep {
        let due = self.last.is_none_or(|((l, r), at)| {
            (wheels.0 - l).abs() > RESEND_DELTA_MPS
                || (wheels.1 - r).abs() > RESEND_DELTA_MPS
                || time_s - at >= RESEND_EVERY_S - 1e-6
        });
        if due {
            self.last = Some((wheels, time_s));
            RouteStep::Drive(wheels.0, wheels.1)
        } else {
            RouteStep::Hold
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use convoy_proto::Pose2;

    fn sample(t: f64, x: f64, v: f64) -> OdoSample {
        OdoSample {
            time_s: t,
            pose: Pose2::new(x, 0.0, 0.0),
            velocity_mps: v,
        }
    }

    #[test]
    fn waits_for_zero_odometry_then_drives_and_ends_standing() {
        let mut p = RoutePlayer::new("drive @v0.3 :($drivendist > 0.05)\nstop\n", 0.26).unwrap();
        assert_eq!(p.on_odometry(sample(0.0, 1.0, 0.0)), RouteStep::Hold);
        let RouteStep::Drive(l, r) = p.on_odometry(sample(0.01, 0.0, 0.0)) else {
            panic!("no drive after the reset showed");
        };
        assert!(l > 0.0 && (l - r).abs() < 1e-9);
        // Drive 10 cm at 0.3 m/s, then stand still.
        let mut t = 0.02;
        let mut x = 0.0;
        let mut end = RouteStep::Hold;
        for _ in 0..500 {
            let v = if x < 0.1 { 0.3 } else { 0.0 };
            x += v * 0.01;
            end = p.on_odometry(sample(t, x, v));
            t += 0.01;
            if end == RouteStep::Done {
                break;
            }
        }
        assert_eq!(end, RouteStep::Done);
        assert_eq!(p.progress(), (2, 2));
    }

    #[test]
    fn commands_are_resent_at_least_every_tenth_of_a_second() {
        let mut p = RoutePlayer::new("motorcmds 0.2 0.2\ndrive :($drivendist > 100)\n", 0.26)
            .unwrap_or_else(|e| panic!("{e}"));
        let mut sent = Vec::new();
        for k in 0..100 {
            let t = f64::from(k) * 0.01;
            if let RouteStep::Drive(..) = p.on_odometry(sample(t, 0.0, 0.0)) {
                sent.push(t);
            }
        }
        assert!(
            sent.windows(2).all(|w| w[1] - w[0] <= 0.1 + 1e-9),
            "{sent:?}"
        );
    }

    #[test]
    fn odometry_that_never_resets_fails_the_route() {
        let mut p = RoutePlayer::new("stop\n", 0.26).unwrap_or_else(|e| panic!("{e}"));
        let mut last = RouteStep::Hold;
        for k in 0..300 {
            last = p.on_odometry(sample(f64::from(k) * 0.01, 2.0, 0.0));
        }
        assert_eq!(last, RouteStep::ResetFailed);
    }
}
