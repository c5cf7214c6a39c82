//! SMR-CL, mrc's command language, both directions: the program statements a route is made
//! of, the lines a client sends on mrc's TCP port and the lines mrc answers (docs/protocols.md
//! part B). The agent's mrc client and the simulator's virtual mrc both use this module; neither
//! parses or formats a line on its own.

mod deadman;
mod fit;
mod interpreter;
mod lines;
mod plan;
mod program;
mod retrace;
mod session;
mod waypoints;

pub use deadman::{DEADMAN_HOLD_S, drive_requests, stop_requests, write_drive, write_stop};
pub use fit::{Misfit, first_misfit};
pub use interpreter::{
    DEFAULT_ACCEL_MPS2, DEFAULT_SPEED_MPS, EVENT_QUEUE_LEN, HeadingHold, Interpreter, LOG_CAPACITY,
    MAX_LOOP_DELAY_S, Sensors,
};
pub use lines::{LineSplitter, LineTooLong, MAX_LINE_BYTES};
pub use plan::{MAX_PLAN_S, Plan, plan};

pub use program::{
    CompareOp, Condition, Motion, ParseError, Statement, THESIS_ROUTE, parse_program,
    parse_statement, statement_text,
};
pub use retrace::{RetraceError, Retraced, retrace};
pub use session::{OdoSample, Reply, Request, STREAM_VARIABLES, parse_reply, parse_request};
pub use waypoints::{
    DrawError, Drawn, MAX_REACH_M, MAX_WAYPOINTS, MIN_RADIUS_M, Piece, SPEED_RANGE_MPS,
    draw as draw_route,
};
