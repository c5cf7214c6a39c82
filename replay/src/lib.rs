//! Open-loop replay: the follower core fed again what a robot fed it, with the recorded
//! parameters (every command must come out the same) or with others (where and how much the
//! commands differ); and the thesis's own follower logs through the thesis preset.
//!
//! # Layout
//! - [`run`]: a convoy recording replayed, per robot, with the recorded or other parameters.
//! - [`thesis`]: the thesis program's full and control logs replayed through the thesis preset.

pub mod run;
pub mod thesis;
