//! The virtual mrc's SMR-CL session: one client line in, what mrc answers out (protocols.md B).

use crate::engine::Engine;
use crate::smrcl::{Statement, parse_statement};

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
    let line = line.trim();
    let (word, rest) = line.split_once(char::is_whitespace).unwrap_or((line, ""));
    match word {
        "" => Action::Reply(Vec::new()),
        "eval" => {
            let values: Vec<String> = rest
                .split(';')
                .map(|e| {
                    let e = e.trim().trim_matches('"');
                    value(engine, i, e, epoch_s)
                        .or_else(|| e.parse::<f64>().ok())
                        .map_or_else(|| "nan ".to_string(), |v| format!("{v:.6} "))
                })
                .collect();
            Action::Reply(vec![values.concat()])
        }
        "getevent" => Action::GetEvent {
            timeout_s: rest.trim().parse().unwrap_or(0.0),
        },
        "stream" => {
            let mut parts = rest.split_whitespace();
            let every = parts
                .next()
                .and_then(|n| n.parse::<u32>().ok())
                .filter(|n| *n > 0);
            let variables: Vec<String> = parts.map(|v| v.trim_matches('"').to_string()).collect();
            match every {
                Some(every) if !variables.is_empty() => Action::Stream { every, variables },
                _ => Action::Reply(vec!["syntaxerror stream n \"$var\" ...".into()]),
            }
        }
        "flushcmds" => {
            let Some(mrc) = engine.mrc.get_mut(i) else {
                return Action::Reply(Vec::new());
            };
            mrc.flush();
            let id = mrc.push(Statement::IgnoreObstacles);
            Action::Reply(vec![format!("ID{id} flushed")])
        }
        "logoff" | "exit" => Action::Close("ok".into()),
        _ => {
            let Some(mrc) = engine.mrc.get_mut(i) else {
                return Action::Reply(Vec::new());
            };
            match parse_statement(line) {
                Ok(st) => {
                    let id = mrc.push(st);
                    Action::Reply(vec![format!("ID{id} queued")])
                }
                Err(_) => {
                    // mrc queues the line and reports the error as an event.
                    let id = mrc.push(Statement::IgnoreObstacles);
                    mrc.push_event(format!("ID{id} syntaxerror"));
                    Action::Reply(vec![format!("ID{id} queued")])
                }
            }
        }
    }
}

/// The `stream` line for the given variables, now.
pub fn stream_line(engine: &Engine, i: usize, variables: &[String], epoch_s: f64) -> String {
    let mut s = format!("stream {:.6}", epoch_s + engine.time_s());
    for v in variables {
        s.push_str(&format!(
            " {:.6}",
            value(engine, i, v, epoch_s).unwrap_or(f64::NAN)
        ));
    }
    s
}
