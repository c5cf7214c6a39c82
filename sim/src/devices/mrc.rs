//! The virtual mrc's SMR-CL session: one client line in, what mrc answers out (docs/protocols.md part B).

use crate::engine::Engine;
use convoy_proto::smrcl::{Reply, Request, Statement, parse_request};

/// What a line asks the connection to do.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Send these lines now.
    Reply(Vec<String>),
    /// `getevent [timeout]`: the next event, or `eventtimeout` after `timeout_s` (mrc seconds).
    GetEvent { timeout_s: f64 },
    /// `stream n "$v" ...`: push `stream <time> v1 v2 ...` every `every` samples.
    Stream { every: u32, variables: Vec<String> },
    /// `logoff` / `exit`: say this and close.
    Close(String),
    /// `control "savelog" "file"`: write this text to the file (relative to where the
    /// simulator runs, as mrc writes relative to where it runs).
    SaveLog { path: String, text: String },
}

/// Evaluates an mrc variable of robot `i`; `$time` is `epoch_s` plus simulated time.
pub fn value(engine: &Engine, i: usize, name: &str, epoch_s: f64) -> Option<f64> {
    if name == "$time" {
        return Some(epoch_s + engine.time_s());
    }
    engine.mrc.get(i)?.variable(name, engine.sensors(i))
}

/// One line from the client of robot `i`.
pub fn handle_line(line: &str, engine: &mut Engine, i: usize, epoch_s: f64) -> Action {
    match parse_request(line) {
        Request::Empty => Action::Reply(Vec::new()),
        Request::Eval(expressions) => {
            let values = expressions
                .iter()
                .map(|e| {
                    value(engine, i, e, epoch_s)
                        .or_else(|| e.parse::<f64>().ok())
                        .unwrap_or(f64::NAN)
                })
                .collect();
            Action::Reply(vec![Reply::Eval(values).to_string()])
        }
        Request::GetEvent { timeout_s } => Action::GetEvent { timeout_s },
        Request::Stream { every, variables } => Action::Stream { every, variables },
        Request::FlushCmds => {
            let Some(mrc) = engine.mrc.get_mut(i) else {
                return Action::Reply(Vec::new());
            };
            let id = mrc.flush_cmds();
            Action::Reply(vec![Reply::Flushed(id).to_string()])
        }
        Request::Logoff => Action::Close(Reply::Ok.to_string()),
        Request::Control(args) => match (args.first().map(String::as_str), args.get(1)) {
            (Some("savelog"), Some(path)) => match engine.mrc.get(i) {
                Some(mrc) => Action::SaveLog {
                    path: path.clone(),
                    text: mrc.saved_log(),
                },
                None => Action::Reply(Vec::new()),
            },
            _ => Action::Reply(Vec::new()),
        },
        Request::MotorCmds {
            left_mps,
            right_mps,
        } => queue(engine, i, Ok(Statement::motor_cmds(left_mps, right_mps))),
        Request::Statement { statement, .. } => queue(engine, i, Ok(statement)),
        // mrc answers a malformed command of its own at once; a bad queue line is queued.
        Request::Invalid { line, reason } if line.starts_with("stream") => {
            Action::Reply(vec![format!("syntaxerror {reason}")])
        }
        Request::Invalid { line, .. } => queue(engine, i, Err(line)),
    }
}

/// Queues a statement, or, for a line that did not parse, a placeholder and a syntax-error
/// event, as mrc does.
fn queue(engine: &mut Engine, i: usize, statement: Result<Statement, String>) -> Action {
    let Some(mrc) = engine.mrc.get_mut(i) else {
        return Action::Reply(Vec::new());
    };
    let id = match statement {
        Ok(st) => mrc.push(st),
        Err(_) => {
            let id = mrc.push(Statement::IgnoreObstacles);
            mrc.push_event(format!("ID{id} syntaxerror"));
            id
        }
    };
    Action::Reply(vec![Reply::Queued(id).to_string()])
}

/// The `stream` line for the given variables, now.
pub fn stream_line(engine: &Engine, i: usize, variables: &[String], epoch_s: f64) -> String {
    Reply::stream_line(
        epoch_s + engine.time_s(),
        variables
            .iter()
            .map(|v| value(engine, i, v, epoch_s).unwrap_or(f64::NAN)),
    )
}
