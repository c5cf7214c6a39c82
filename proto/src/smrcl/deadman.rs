//! The dead-man wheel command: each `motorcmds` goes out with a `wait` and a zero queued
//! behind it, so mrc itself stops the robot when no newer command flushes them (docs/deadman.md).

use std::fmt::{self, Write};

use super::session::Request;

/// How long a wheel command runs before mrc's queued zero stops it: over two 10 Hz control
/// periods, so one late or lost command does not jerk the robot, and short enough that a dead
/// agent's robot is commanded to stop within a quarter of a second.
pub const DEADMAN_HOLD_S: f64 = 0.25;

/// Writes the four lines of a dead-man wheel command, each ending in LF, for one write:
/// `flushcmds` (drops the previous command's wait and zero), `motorcmds vl vr`,
/// `wait hold_s`, `motorcmds 0 0`.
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
    write_zero(out)
}

fn write_zero(out: &mut impl Write) -> fmt::Result {
    writeln!(
        out,
        "{}",
        Request::MotorCmds {
            left_mps: 0.0,
            right_mps: 0.0
        }
    )
}

/// Writes a stop for one write: `flushcmds` first (so nothing queued runs after it), then
/// `motorcmds 0 0` (so the wheels are commanded to zero whatever `flushcmds` does to them).
pub fn write_stop(out: &mut impl Write) -> fmt::Result {
    writeln!(out, "{}", Request::FlushCmds)?;
    write_zero(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::smrcl::{Motion, Statement, parse_request};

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
