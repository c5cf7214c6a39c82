//! The dead-man wheel command: each `motorcmds` goes out with a `wait` and a zero queued
//! behind it, so mrc itself stops the robot when no newer command flushes them (docs/deadman.md).

use std::fmt::{self, Write};

use super::program::{Motion, Statement};
use super::session::Request;

/// How long a wheel command runs before mrc's queued zero stops it: over two 10 Hz control
/// periods, so one late or lost command does not jerk the robot, and short enough that a dead
/// agent's robot is commanded to stop within a quarter of a second.
pub const DEADMAN_HOLD_S: f64 = 0.25;

/// The four requests of a dead-man wheel command: `flushcmds` (drops the previous command's
/// wait and zero), `motorcmds vl vr`, `wait hold_s`, `motorcmds 0 0`. What the agent writes
/// ([`write_drive`]) and what the lockstep simulator's mrc is given, one definition.
pub fn drive_requests(left_mps: f64, right_mps: f64, hold_s: f64) -> [Request; 4] {
    [
        Request::FlushCmds,
        Request::MotorCmds {
            left_mps,
            right_mps,
        },
        Request::Statement {
            line: format!("wait {hold_s}"),
            statement: Statement::Move {
                motion: Motion::Wait { seconds: hold_s },
                speed_mps: None,
                accel_mps2: None,
                conditions: Vec::new(),
            },
        },
        ZERO,
    ]
}

/// The requests of a stop: `flushcmds`, `motorcmds 0 0`.
pub fn stop_requests() -> [Request; 2] {
    [Request::FlushCmds, ZERO]
}

const ZERO: Request = Request::MotorCmds {
    left_mps: 0.0,
    right_mps: 0.0,
};

/// Writes the four lines of a dead-man wheel command ([`drive_requests`], which the tests
/// hold it to), each ending in LF, for one write; nothing is allocated (the robot's
/// scan-to-command path).
pub fn write_drive(
    out: &mut impl Write,
    left_mps: f64,
    right_mps: f64,
    hold_s: f64,
) -> fmt::Result {
    writeln!(out, "{}", Request::FlushCmds)?;
    writeln!(
        out,
        "{}",
        Request::MotorCmds {
            left_mps,
            right_mps
        }
    )?;
    writeln!(out, "wait {hold_s}")?;
    writeln!(out, "{ZERO}")
}

/// Writes a stop ([`stop_requests`]): the queue flushed, the wheels commanded to zero.
pub fn write_stop(out: &mut impl Write) -> fmt::Result {
    stop_requests()
        .iter()
        .try_for_each(|r| writeln!(out, "{r}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::smrcl::{Motion, Statement, parse_request};

    #[test]
    fn the_written_drive_is_the_drive_requests() {
        let mut s = String::new();
        write_drive(&mut s, 0.2512, -0.1, DEADMAN_HOLD_S).unwrap();
        let parsed: Vec<Request> = s.lines().map(parse_request).collect();
        let mut want = drive_requests(0.2512, -0.1, DEADMAN_HOLD_S).to_vec();
        // What goes on the wire carries four decimals.
        want[1] = Request::MotorCmds {
            left_mps: 0.2512,
            right_mps: -0.1,
        };
        assert_eq!(parsed, want);
    }

    #[test]
    fn a_drive_is_four_lines_mrc_parses_back() {
        let mut s = String::new();
        write_drive(&mut s, 0.25, -0.1, DEADMAN_HOLD_S).unwrap();
        assert_eq!(
            s,
            "flushcmds\nmotorcmds 0.2500 -0.1000\nwait 0.25\nmotorcmds 0.0000 0.0000\n"
        );
        let parsed: Vec<Request> = s.lines().map(parse_request).collect();
        assert_eq!(parsed[0], Request::FlushCmds);
        assert!(matches!(
            &parsed[2],
            Request::Statement {
                statement: Statement::Move {
                    motion: Motion::Wait { seconds },
                    ..
                },
                ..
            } if (*seconds - 0.25).abs() < 1e-12
        ));
        assert_eq!(
            parsed[3],
            Request::MotorCmds {
                left_mps: 0.0,
                right_mps: 0.0
            }
        );
    }
}
