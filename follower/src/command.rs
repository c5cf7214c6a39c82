//! What a follower step takes besides the scan and gives back: the relayed speed of the robot
//! ahead, and the wheel command.

/// The robot ahead's own speed as the server relayed it: its commanded forward speed (a
/// follower) or its measured one (the leader, whose mrc does not report what it commands), and
/// when it arrived (the follower's clock).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Relayed {
    pub speed_mps: f64,
    pub commanded: bool,
    pub received_s: f64,
}

/// Wheel speeds for `motorcmds vl vr`, m/s.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WheelCommand {
    pub left_mps: f64,
    pub right_mps: f64,
}

impl WheelCommand {
    pub const STOP: Self = Self {
        left_mps: 0.0,
        right_mps: 0.0,
    };
}
