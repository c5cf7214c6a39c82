//! What a follower step takes besides the scan and gives back: the relayed speed of the robot
//! ahead, and the wheel command.

pub use convoy_proto::Relayed;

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
