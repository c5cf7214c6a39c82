//! What a client asks ulmsserver: `scanget [pose] [codec=HEX|BIN]` for one scan,
//! `scanpush cmd='scanget ...'` for every new scan, `scanpush flush` to stop the pushes.

use super::Codec;

/// How a client wants its scans.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ScanRequest {
    pub codec: Codec,
    /// With the robot's pose and the sensor's mount (`pose` in the request).
    pub pose: bool,
}

impl ScanRequest {
    /// The `scanget` line that asks for these scans.
    pub fn scanget(self) -> String {
        let mut s = String::from("scanget");
        if self.pose {
            s.push_str(" pose");
        }
        s.push_str(" codec=");
        s.push_str(self.codec.name());
        s
    }

    /// The line that has every new scan pushed this way.
    pub fn push_line(self) -> String {
        format!("scanpush cmd='{}'", self.scanget())
    }
}

/// One client line, read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Request {
    /// The next scan, once.
    Get(ScanRequest),
    /// Every scan from now on.
    Push(ScanRequest),
    /// No more pushed scans.
    Flush,
    /// A scan request asking for what the server does not write (named).
    Unsupported(String),
    /// Not a scan request.
    Other,
}

/// The words of a line, each `key` or `key=value` (value quoted with ' or " or bare).
fn words(line: &str) -> Vec<(String, Option<String>)> {
    let mut out = Vec::new();
    let mut chars = line.trim().chars().peekable();
    loop {
        while chars.next_if(|c| c.is_whitespace()).is_some() {}
        if chars.peek().is_none() {
            return out;
        }
        let mut key = String::new();
        while let Some(c) = chars.next_if(|c| !c.is_whitespace() && *c != '=') {
            key.push(c);
        }
        if chars.next_if_eq(&'=').is_none() {
            out.push((key, None));
            continue;
        }
        let mut value = String::new();
        match chars.next_if(|c| *c == '\'' || *c == '"') {
            Some(quote) => {
                for c in chars.by_ref() {
                    if c == quote {
                        break;
                    }
                    value.push(c);
                }
            }
            None => {
                while let Some(c) = chars.next_if(|c| !c.is_whitespace()) {
                    value.push(c);
                }
            }
        }
        out.push((key, Some(value)));
    }
}

/// The options of a `scanget` (the words after it).
fn scanget_options(options: &[(String, Option<String>)]) -> Result<ScanRequest, String> {
    let mut req = ScanRequest::default();
    for (key, value) in options {
        if key.eq_ignore_ascii_case("pose") {
            req.pose = true;
        } else if key.eq_ignore_ascii_case("codec") {
            let name = value.as_deref().unwrap_or_default();
            req.codec = Codec::parse(name).ok_or_else(|| format!("codec={name}"))?;
        }
    }
    Ok(req)
}

/// Reads one client line.
pub fn parse_request(line: &str) -> Request {
    let w = words(line);
    let Some((command, rest)) = w.split_first() else {
        return Request::Other;
    };
    let scanget = |rest: &[(String, Option<String>)]| match scanget_options(rest) {
        Ok(r) => Ok(r),
        Err(what) => Err(Request::Unsupported(what)),
    };
    if command.0.eq_ignore_ascii_case("scanget") {
        return scanget(rest).map_or_else(|e| e, Request::Get);
    }
    if !command.0.eq_ignore_ascii_case("scanpush") {
        return Request::Other;
    }
    if rest.iter().any(|(k, _)| k.eq_ignore_ascii_case("flush")) {
        return Request::Flush;
    }
    let Some(cmd) = rest
        .iter()
        .find(|(k, _)| k.eq_ignore_ascii_case("cmd"))
        .and_then(|(_, v)| v.as_deref())
    else {
        return Request::Unsupported("scanpush without cmd='scanget ...'".into());
    };
    let inner = words(cmd);
    match inner.split_first() {
        Some((c, opts)) if c.0.eq_ignore_ascii_case("scanget") => {
            scanget(opts).map_or_else(|e| e, Request::Push)
        }
        _ => Request::Unsupported(format!("scanpush cmd='{cmd}'")),
    }
}
