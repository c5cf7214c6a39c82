//! SMR-CL statements as the leader's route uses them, and their parser (mrc's command language).

/// The released leader program (docs/thesis.md section 6).
pub const THESIS_ROUTE: &str = "ignoreobstacles
log \"$odox\" \"$odoy\" \"$odoth\" \"$odovelocity\" \"$time\"
drive @v0.3 :($drivendist > 1.2)
turnr 0.5 90
drive @v0.3 :($drivendist > 3)
turnr 0.5 -180
drive @v0.4 :($drivendist > 1)
drive @v0.3 :($drivendist > 0.5)
turnr 0.5 90
turnr 0.5 -180
turnr 0.5 180
drive @v0.3 :($drivendist > 0.5)
turnr 0.5 90
drive @v0.2 :($drivendist > 2)
turnr 0.3 90
drive @v0.2 :($drivendist > 1)
drive @v0.4 :($drivendist > 1.5)
stop
";

/// A comparison in a stop condition, e.g. `($drivendist > 1.2)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Condition {
    pub variable: String,
    pub op: CompareOp,
    pub value: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CompareOp {
    Greater,
    GreaterEq,
    Less,
    LessEq,
}

/// One motion command.
#[derive(Debug, Clone, PartialEq)]
pub enum Motion {
    /// `drive [x y th]`: follow a line until a condition holds.
    Drive {
        line: Option<(f64, f64, f64)>,
    },
    /// `fwd d`: straight, stopping at the end.
    Fwd {
        dist_m: f64,
    },
    /// `turn deg`: on the spot.
    Turn {
        angle_rad: f64,
    },
    /// `turnr r deg`: on an arc of radius r.
    TurnR {
        radius_m: f64,
        angle_rad: f64,
    },
    Stop,
    Idle,
    Wait {
        seconds: f64,
    },
    /// `motorcmds vl vr`: direct wheel speeds.
    MotorCmds {
        left_mps: f64,
        right_mps: f64,
    },
}

/// A parsed line that does something.
#[derive(Debug, Clone, PartialEq)]
pub enum Statement {
    Move {
        motion: Motion,
        speed_mps: Option<f64>,
        accel_mps2: Option<f64>,
        conditions: Vec<Condition>,
    },
    IgnoreObstacles,
    /// `log "$odox" ...`: variables to record.
    Log(Vec<String>),
    /// `set "$odox" 0` and similar.
    Set {
        name: String,
        value: f64,
    },
}

impl Statement {
    /// The `motorcmds vl vr` statement (m/s), with no speed, ramp or condition.
    pub fn motor_cmds(left_mps: f64, right_mps: f64) -> Self {
        Statement::Move {
            motion: Motion::MotorCmds {
                left_mps,
                right_mps,
            },
            speed_mps: None,
            accel_mps2: None,
            conditions: Vec::new(),
        }
    }
}

/// A route that could not be parsed: line number (1-based) and reason.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("line {line}: {message}")]
pub struct ParseError {
    pub line: usize,
    pub message: String,
}

/// Parses a whole SMR-CL program (one statement per line; `%` and `#` start comments).
pub fn parse_program(text: &str) -> Result<Vec<Statement>, ParseError> {
    statement_lines(text)
        .map(|(line, text)| parse_statement(text).map_err(|message| ParseError { line, message }))
        .collect()
}

/// Statement `n` (1-based) of a program's text: its line number and text.
pub fn statement_text(text: &str, n: usize) -> Option<(usize, &str)> {
    statement_lines(text).nth(n.checked_sub(1)?)
}

/// The lines of a program that hold a statement, comments dropped: (1-based number, text).
pub(super) fn statement_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines().enumerate().filter_map(|(i, raw)| {
        let line = raw.split(['%', '#']).next().unwrap_or("").trim();
        (!line.is_empty()).then_some((i + 1, line))
    })
}

/// Parses one statement.
pub fn parse_statement(line: &str) -> Result<Statement, String> {
    let (body, cond_text) = match line.split_once(':') {
        Some((b, c)) => (b.trim(), Some(c.trim())),
        None => (line.trim(), None),
    };
    let mut words = Vec::new();
    let mut speed = None;
    let mut accel = None;
    let mut tokens = tokenize(body)?.into_iter();
    while let Some(tok) = tokens.next() {
        // `@v0.3` and `@v 0.3` both occur in SMR programs.
        let mut value = |rest: &str, what: &str| -> Result<f64, String> {
            if rest.is_empty() {
                let next = tokens
                    .next()
                    .ok_or_else(|| format!("{what} needs a value"))?;
                number(&next, what)
            } else {
                number(rest, what)
            }
        };
        if let Some(v) = tok.strip_prefix("@v") {
            speed = Some(value(v, "@v")?);
        } else if let Some(a) = tok.strip_prefix("@a") {
            accel = Some(value(a, "@a")?);
        } else {
            words.push(tok);
        }
    }
    let Some((name, args)) = words.split_first() else {
        return Err("empty command".into());
    };
    match name.as_str() {
        "ignoreobstacles" => return Ok(Statement::IgnoreObstacles),
        "log" => {
            return Ok(Statement::Log(
                args.iter()
                    .map(|a| a.trim_matches('"').to_string())
                    .collect(),
            ));
        }
        "set" => {
            let [n, v] = args else {
                return Err("set takes a name and a value".into());
            };
            return Ok(Statement::Set {
                name: n.trim_matches('"').to_string(),
                value: number(v, "set")?,
            });
        }
        _ => {}
    }
    let motion = parse_motion(name, args)?;
    if let Some(v) = speed
        && !(0.0..=2.0).contains(&v)
    {
        return Err(format!("@v{v} is outside [0, 2] m/s"));
    }
    if let Some(a) = accel
        && !(a > 0.0 && a <= 10.0)
    {
        return Err(format!("@a{a} is outside (0, 10] m/s^2"));
    }
    let conditions = match cond_text {
        Some(c) => parse_conditions(c)?,
        None => Vec::new(),
    };
    Ok(Statement::Move {
        motion,
        speed_mps: speed,
        accel_mps2: accel,
        conditions,
    })
}

/// A motion command's name and arguments (angles in degrees on the wire).
fn parse_motion(name: &str, args: &[String]) -> Result<Motion, String> {
    let nums = |n: usize| -> Result<Vec<f64>, String> {
        if args.len() != n {
            return Err(format!("{name} takes {n} argument(s), got {}", args.len()));
        }
        args.iter().map(|a| number(a, name)).collect()
    };
    Ok(match name {
        "drive" => match args.len() {
            0 => Motion::Drive { line: None },
            3 => {
                let v = nums(3)?;
                Motion::Drive {
                    line: Some((v[0], v[1], v[2].to_radians())),
                }
            }
            n => return Err(format!("drive takes 0 or 3 arguments, got {n}")),
        },
        "fwd" => Motion::Fwd {
            dist_m: nums(1)?[0],
        },
        "turn" => Motion::Turn {
            angle_rad: nums(1)?[0].to_radians(),
        },
        "turnr" => {
            let v = nums(2)?;
            if v[0] <= 0.0 {
                return Err(format!("turnr radius must be positive, got {}", v[0]));
            }
            Motion::TurnR {
                radius_m: v[0],
                angle_rad: v[1].to_radians(),
            }
        }
        "stop" => Motion::Stop,
        "idle" => Motion::Idle,
        "wait" => Motion::Wait {
            seconds: nums(1)?[0],
        },
        "motorcmds" => {
            let v = nums(2)?;
            Motion::MotorCmds {
                left_mps: v[0],
                right_mps: v[1],
            }
        }
        other => return Err(format!("unknown command {other:?}")),
    })
}

fn tokenize(s: &str) -> Result<Vec<String>, String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut quoted = false;
    for ch in s.chars() {
        match ch {
            '"' => {
                quoted = !quoted;
                cur.push(ch);
            }
            c if c.is_whitespace() && !quoted => {
                if !cur.is_empty() {
                    out.push(std::mem::take(&mut cur));
                }
            }
            c => cur.push(c),
        }
    }
    if quoted {
        return Err("unterminated string".into());
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    Ok(out)
}

fn number(s: &str, what: &str) -> Result<f64, String> {
    s.trim()
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| format!("{what}: {s:?} is not a number"))
}

fn parse_conditions(text: &str) -> Result<Vec<Condition>, String> {
    text.split('|')
        .map(|part| {
            let inner = part
                .trim()
                .trim_start_matches('(')
                .trim_end_matches(')')
                .trim();
            let ops = [
                (">=", CompareOp::GreaterEq),
                ("<=", CompareOp::LessEq),
                (">", CompareOp::Greater),
                ("<", CompareOp::Less),
            ];
            let (sym, op) = ops
                .iter()
                .find(|(sym, _)| inner.contains(sym))
                .ok_or_else(|| format!("condition {inner:?} has no comparison"))?;
            let (var, val) = inner.split_once(sym).ok_or("bad condition")?;
            let variable = var.trim().to_string();
            if !variable.starts_with('$') {
                return Err(format!("condition needs a $variable, got {variable:?}"));
            }
            Ok(Condition {
                variable,
                op: *op,
                value: number(val, "condition")?,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_thesis_route() {
        assert_eq!(
            parse_statement("fwd 1 @v 0.3 @a 0.2"),
            parse_statement("fwd 1 @v0.3 @a0.2")
        );
        assert!(parse_statement("fwd 1 @v").is_err());
        let prog = parse_program(THESIS_ROUTE).unwrap();
        assert_eq!(prog.len(), 18);
        assert_eq!(
            prog[2],
            Statement::Move {
                motion: Motion::Drive { line: None },
                speed_mps: Some(0.3),
                accel_mps2: None,
                conditions: vec![Condition {
                    variable: "$drivendist".into(),
                    op: CompareOp::Greater,
                    value: 1.2
                }],
            }
        );
        assert!(
            matches!(prog[3], Statement::Move { motion: Motion::TurnR { radius_m, .. }, .. } if radius_m == 0.5)
        );
    }

    #[test]
    fn rejects_garbage_with_line_numbers() {
        let e = parse_program("fwd 1\nflyto 3 4\n").unwrap_err();
        assert_eq!(e.line, 2);
        assert!(e.message.contains("flyto"));
        assert!(parse_program("drive @vfast").is_err());
        assert!(parse_program("turnr -1 90").is_err());
        assert!(parse_program("drive :($drivendist ~ 2)").is_err());
        assert!(parse_program("log \"$odox").is_err());
    }
}
