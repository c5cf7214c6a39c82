//! The lines of an mrc TCP session: what a client sends ([`Request`]) and what mrc answers
//! ([`Reply`]), each parsed and formatted here.

use std::fmt;

use super::program::{Motion, Statement, parse_statement};
use crate::Pose2;

/// The odometry stream the agent subscribes to, in the order of [`OdoSample`]'s fields after
/// the leading time stamp that `stream` adds itself.
pub const STREAM_VARIABLES: [&str; 5] = ["$odox", "$odoy", "$odoth", "$odovelocity", "$time"];

/// One line a client sends to mrc.
#[derive(Debug, Clone, PartialEq)]
pub enum Request {
    /// A blank line: mrc ignores it.
    Empty,
    /// `eval e1;e2;...`: mrc answers at once with the values, untagged.
    Eval(Vec<String>),
    /// `getevent [timeout]`: the next event, or `eventtimeout` after `timeout_s` (mrc seconds).
    GetEvent { timeout_s: f64 },
    /// `stream n "$v" ...`: push `stream <time> v1 v2 ...` every `every` samples.
    Stream { every: u32, variables: Vec<String> },
    /// `flushcmds`: empty the command queue.
    FlushCmds,
    /// `logoff` or `exit`: mrc says `ok` and closes.
    Logoff,
    /// `control "savelog" "file"` and mrc's other control words, taken at once.
    Control(Vec<String>),
    /// `motorcmds vl vr`, the follower's one command per control step (m/s).
    MotorCmds { left_mps: f64, right_mps: f64 },
    /// Any other statement for the command queue (`drive`, `turnr`, `set`, ...), with the text
    /// it was parsed from, which is what goes on the wire.
    Statement { line: String, statement: Statement },
    /// A queue line that does not parse: mrc queues it and reports a syntax error as an event.
    Invalid { line: String, reason: String },
}

/// Parses one client line as mrc reads it. Never fails: an unknown line is [`Request::Invalid`].
pub fn parse_request(line: &str) -> Request {
    let line = line.trim();
    let (word, rest) = line.split_once(char::is_whitespace).unwrap_or((line, ""));
    match word {
        "" => Request::Empty,
        "eval" => Request::Eval(
            rest.split(';')
                .map(|e| e.trim().trim_matches('"').to_string())
                .collect(),
        ),
        "getevent" => Request::GetEvent {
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
                Some(every) if !variables.is_empty() => Request::Stream { every, variables },
                _ => Request::Invalid {
                    line: line.to_string(),
                    reason: "stream n \"$var\" ...".into(),
                },
            }
        }
        "flushcmds" => Request::FlushCmds,
        "logoff" | "exit" => Request::Logoff,
        "control" => Request::Control(
            rest.split_whitespace()
                .map(|a| a.trim_matches('"').to_string())
                .collect(),
        ),
        _ => match parse_statement(line) {
            Ok(Statement::Move {
                motion:
                    Motion::MotorCmds {
                        left_mps,
                        right_mps,
                    },
                speed_mps: None,
                accel_mps2: None,
                conditions,
            }) if conditions.is_empty() => Request::MotorCmds {
                left_mps,
                right_mps,
            },
            Ok(statement) => Request::Statement {
                line: line.to_string(),
                statement,
            },
            Err(reason) => Request::Invalid {
                line: line.to_string(),
                reason,
            },
        },
    }
}

impl Request {
    /// A queue statement from its text, validated; the reason names what is wrong.
    pub fn statement(line: &str) -> Result<Self, String> {
        let line = line.trim();
        parse_statement(line).map(|statement| Request::Statement {
            line: line.to_string(),
            statement,
        })
    }

    /// The subscription to [`STREAM_VARIABLES`] on every sample.
    pub fn odometry_stream() -> Self {
        Self::Stream {
            every: 1,
            variables: STREAM_VARIABLES.iter().map(|v| (*v).to_string()).collect(),
        }
    }
}

/// Formats the line without its newline; wheel speeds with 4 decimals (0.1 mm/s).
impl fmt::Display for Request {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Request::Empty => Ok(()),
            Request::Eval(e) => write!(f, "eval {}", e.join(";")),
            Request::GetEvent { timeout_s } => write!(f, "getevent {timeout_s}"),
            Request::Stream { every, variables } => {
                write!(f, "stream {every}")?;
                variables.iter().try_for_each(|v| write!(f, " \"{v}\""))
            }
            Request::FlushCmds => f.write_str("flushcmds"),
            Request::Logoff => f.write_str("logoff"),
            Request::Control(args) => {
                f.write_str("control")?;
                args.iter().try_for_each(|a| write!(f, " \"{a}\""))
            }
            Request::MotorCmds {
                left_mps,
                right_mps,
            } => write!(f, "motorcmds {left_mps:.4} {right_mps:.4}"),
            Request::Statement { line, .. } | Request::Invalid { line, .. } => f.write_str(line),
        }
    }
}

/// One odometry sample from the stream, on mrc's clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdoSample {
    pub time_s: f64,
    pub pose: Pose2,
    pub velocity_mps: f64,
}

/// A line from mrc.
#[derive(Debug, Clone, PartialEq)]
pub enum Reply {
    /// A `stream` line carrying [`STREAM_VARIABLES`].
    Odometry(OdoSample),
    /// `IDnn queued`.
    Queued(u32),
    /// `IDnn flushed`.
    Flushed(u32),
    /// Anything event-like: `IDnn started`, `IDnn stopcond 1`, `eventtimeout`, `userevent ...`.
    Event(String),
    /// The values of an `eval` (`nan` where a variable is unknown).
    Eval(Vec<f64>),
    /// `ok`, the answer to `logoff`.
    Ok,
    /// A line this client does not know.
    Other(String),
}

/// Classifies one line from mrc (replies are not tagged: a line of numbers is an eval result).
/// Never fails: garbage is [`Reply::Other`].
pub fn parse_reply(line: &str) -> Reply {
    let line = line.trim();
    if let Some(rest) = line.strip_prefix("stream ") {
        let v: Vec<f64> = rest
            .split_whitespace()
            .filter_map(|x| x.parse().ok())
            .collect();
        if let [t, x, y, th, vel, ..] = v[..] {
            return Reply::Odometry(OdoSample {
                time_s: t,
                pose: Pose2::new(x, y, th),
                velocity_mps: vel,
            });
        }
        return Reply::Other(line.to_string());
    }
    if let Some(rest) = line.strip_prefix("ID") {
        let (num, what) = rest.split_once(' ').unwrap_or((rest, ""));
        if let Ok(id) = num.parse::<u32>() {
            return match what.trim() {
                "queued" => Reply::Queued(id),
                "flushed" => Reply::Flushed(id),
                _ => Reply::Event(line.to_string()),
            };
        }
    }
    if line == "ok" {
        return Reply::Ok;
    }
    if line == "eventtimeout" || line.starts_with("userevent") || line.starts_with("watch") {
        return Reply::Event(line.to_string());
    }
    let starts_numeric = line.starts_with(|c: char| c.is_ascii_digit() || c == '-' || c == '.');
    if starts_numeric || line.starts_with("nan") {
        let v: Result<Vec<f64>, _> = line.split_whitespace().map(str::parse::<f64>).collect();
        if let Ok(v) = v {
            return Reply::Eval(v);
        }
    }
    Reply::Other(line.to_string())
}

impl Reply {
    /// A `stream` line: the time stamp, then each value, 6 decimals as mrc prints them.
    pub fn stream_line(time_s: f64, values: impl IntoIterator<Item = f64>) -> String {
        let mut s = format!("stream {time_s:.6}");
        for v in values {
            s.push(' ');
            let _ = write_value(&mut s, v);
        }
        s
    }
}

/// Formats the line without its newline, as mrc prints it.
impl fmt::Display for Reply {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Reply::Odometry(o) => f.write_str(&Reply::stream_line(
                o.time_s,
                [
                    o.pose.x,
                    o.pose.y,
                    o.pose.heading_rad,
                    o.velocity_mps,
                    o.time_s,
                ],
            )),
            Reply::Queued(id) => write!(f, "ID{id} queued"),
            Reply::Flushed(id) => write!(f, "ID{id} flushed"),
            Reply::Event(e) | Reply::Other(e) => f.write_str(e),
            Reply::Eval(v) => v.iter().try_for_each(|x| {
                write_value(f, *x)?;
                f.write_str(" ")
            }),
            Reply::Ok => f.write_str("ok"),
        }
    }
}

/// One value as mrc's C `printf("%f")` prints it: 6 decimals, `nan` for an unknown variable.
fn write_value(out: &mut impl fmt::Write, v: f64) -> fmt::Result {
    if v.is_nan() {
        out.write_str("nan")
    } else {
        write!(out, "{v:.6}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn classifies_mrc_lines() {
        assert_eq!(parse_reply("ID12 queued"), Reply::Queued(12));
        assert_eq!(parse_reply("ID3 flushed"), Reply::Flushed(3));
        assert_eq!(
            parse_reply("ID4 stopcond 1"),
            Reply::Event("ID4 stopcond 1".into())
        );
        assert_eq!(
            parse_reply("0.123456 -0.010000 1.250000 "),
            Reply::Eval(vec![0.123456, -0.01, 1.25])
        );
        assert!(
            matches!(parse_reply("stream 10.0 1 2 0.5 0.2 10.0"), Reply::Odometry(s) if s.pose.x == 1.0 && s.time_s == 10.0)
        );
        assert_eq!(
            parse_reply("garbage \u{7f}"),
            Reply::Other("garbage \u{7f}".into())
        );
        assert_eq!(
            parse_reply("eventtimeout"),
            Reply::Event("eventtimeout".into())
        );
    }

    #[test]
    fn requests_round_trip() {
        for line in [
            "motorcmds 0.1000 -0.2500",
            "flushcmds",
            "eval $odox;$odoy",
            "stream 1 \"$odox\" \"$odoy\" \"$odoth\" \"$odovelocity\" \"$time\"",
            "getevent 0.5",
        ] {
            assert_eq!(parse_request(line).to_string(), line);
        }
        assert_eq!(
            Request::odometry_stream().to_string(),
            "stream 1 \"$odox\" \"$odoy\" \"$odoth\" \"$odovelocity\" \"$time\""
        );
        assert!(matches!(
            parse_request("drive @v0.3 :($drivendist > 1.2)"),
            Request::Statement { .. }
        ));
        assert_eq!(
            parse_request("motorcmds 0.1 0.2"),
            Request::MotorCmds {
                left_mps: 0.1,
                right_mps: 0.2
            }
        );
        assert!(matches!(parse_request("flarp 7"), Request::Invalid { .. }));
    }

    proptest! {
        #[test]
        fn parsing_never_panics(s in ".{0,80}") {
            let _ = parse_reply(&s);
            let _ = parse_request(&s);
        }

        #[test]
        fn replies_round_trip(id in 0u32..100_000, x in -100.0..100.0f64, t in 0.0..1.0e6f64) {
            prop_assert_eq!(parse_reply(&Reply::Queued(id).to_string()), Reply::Queued(id));
            prop_assert_eq!(parse_reply(&Reply::Flushed(id).to_string()), Reply::Flushed(id));
            let line = Reply::stream_line(t, [x, -x, 0.5, 0.1, t]);
            prop_assert!(matches!(parse_reply(&line), Reply::Odometry(o) if (o.pose.x - x).abs() < 1e-6));
            let eval = Reply::Eval(vec![x, f64::NAN]).to_string();
            prop_assert!(matches!(parse_reply(&eval), Reply::Eval(v) if v.len() == 2 && (v[0] - x).abs() < 1e-6 && v[1].is_nan()), "{}", eval);
        }
    }
}
