//! The server's pure rules, no I/O and no clock of their own: the e-stop latch, alarms, an
//! agent's intake ceiling, who drives a hand-driven leader, which robots another replica holds, login throttling, and tokens.

pub mod alarms;
pub mod controls;
pub mod elsewhere;
pub mod intake;
pub mod latch;
pub mod throttle;
pub mod tokens;
