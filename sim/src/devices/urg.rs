//! The virtual URG-04LX as a pure state machine: command lines in, reply bytes out, scans in,
//! stream frames out. Powers up in SCIP 1.1, answers VV/PP/II as the real unit, MD/MS/GD/GS,
//! BM/QT/RS/TM. The PTY plumbing lives in [`super`].

use convoy_proto::scip::{
    encode_info_reply, encode_scan_reply, encode_scip1_reply, encode_time_reply,
};

/// VV of the real unit (the capture in proto/tests/fixtures).
const VV: [&str; 5] = [
    "VEND:Hokuyo Automatic Co.,Ltd.",
    "PROD:SOKUIKI Sensor URG-04LX",
    "FIRM:3.1.04(02/Aug./2007)",
    "PROT:SCIP 2.0",
    "SERI:H0706400",
];
/// PP of the real unit.
const PP: [&str; 8] = [
    "MODL:URG-04LX(Hokuyo Automatic Co.,Ltd.)",
    "DMIN:20",
    "DMAX:5600",
    "ARES:1024",
    "AMIN:44",
    "AMAX:725",
    "AFRT:384",
    "SCAN:600",
];
/// First and last measurable step; the simulated scan covers exactly these.
pub const AMIN: u16 = 44;
pub const AMAX: u16 = 725;
const MAX_STEP: u16 = 768;

#[derive(Debug, Clone, PartialEq)]
struct Stream {
    echo_prefix: String,
    start: u16,
    end: u16,
    cluster: u16,
    /// Scans skipped between sends.
    interval: u8,
    skipped: u8,
    /// Scans left; None = endless.
    remaining: Option<u8>,
    width: usize,
    tag: String,
}

/// One sensor's protocol state.
#[derive(Debug, Clone, Default)]
pub struct Urg {
    scip2: bool,
    laser_on: bool,
    stream: Option<Stream>,
    last_scan: Option<(u32, Vec<u32>)>,
}

fn select(scan: &[u32], start: u16, end: u16, cluster: u16) -> Vec<u32> {
    let value_at = |step: u16| -> u32 {
        if (AMIN..=AMAX).contains(&step) {
            scan.get(usize::from(step - AMIN)).copied().unwrap_or(0)
        } else {
            0
        }
    };
    let steps: Vec<u32> = (start..=end).map(value_at).collect();
    steps
        .chunks(usize::from(cluster.max(1)))
        .map(|g| g.iter().copied().filter(|v| *v >= 20).min().unwrap_or(g[0]))
        .collect()
}

impl Urg {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn is_streaming(&self) -> bool {
        self.stream.is_some()
    }

    /// The reply to one command line (without its LF).
    pub fn handle_line(&mut self, line: &str, now_ms: u32) -> Vec<u8> {
        let (body, tag) = match line.split_once(';') {
            Some((b, t)) => (b, t),
            None => (line, ""),
        };
        if !self.scip2 {
            // SCIP 1.1 answers with a bare one-character status.
            if body == "SCIP2.0" {
                self.scip2 = true;
                return encode_scip1_reply(line, '0');
            }
            return encode_scip1_reply(line, 'E');
        }
        let cmd = body.get(..2).unwrap_or(body);
        match cmd {
            _ if body == "SCIP2.0" => encode_info_reply(line, "0E", &[]),
            "VV" => encode_info_reply(line, "00", &VV.map(String::from)),
            "PP" => encode_info_reply(line, "00", &PP.map(String::from)),
            "II" => {
                let lines = [
                    "MODL:URG-04LX(Hokuyo Automatic Co.,Ltd.)".to_string(),
                    format!("LASR:{}", if self.laser_on { "ON" } else { "OFF" }),
                    "SCSP:Initial(600[rpm])<-Default setting by user".to_string(),
                    "MESM:CLASSIC".to_string(),
                    "SBPS:19200[bps]<-Default setting by user".to_string(),
                    format!("TIME:{:06X}", now_ms & 0xFF_FFFF),
                    "STAT:Sensor works well.".to_string(),
                ];
                encode_info_reply(line, "00", &lines)
            }
            "BM" => {
                let status = if self.laser_on { "02" } else { "00" };
                self.laser_on = true;
                encode_info_reply(line, status, &[])
            }
            "QT" => {
                self.laser_on = false;
                self.stream = None;
                encode_info_reply(line, "00", &[])
            }
            "RS" => {
                *self = Self {
                    scip2: true,
                    last_scan: self.last_scan.take(),
                    ..Self::default()
                };
                encode_info_reply(line, "00", &[])
            }
            "TM" => match body.get(2..) {
                Some("0") | Some("2") => encode_info_reply(line, "00", &[]),
                Some("1") => encode_time_reply(line, now_ms),
                _ => encode_info_reply(line, "01", &[]),
            },
            "GD" | "GS" | "MD" | "MS" => self.scan_command(line, body, tag),
            _ => encode_info_reply(line, "0E", &[]),
        }
    }

    fn scan_command(&mut self, line: &str, body: &str, tag: &str) -> Vec<u8> {
        let streaming = body.starts_with('M');
        let width = if body.as_bytes().get(1) == Some(&b'D') {
            3
        } else {
            2
        };
        let field = |r: std::ops::Range<usize>| body.get(r).and_then(|s| s.parse::<u16>().ok());
        let expected_len = if streaming { 15 } else { 12 };
        let (Some(start), Some(end), Some(cluster)) = (field(2..6), field(6..10), field(10..12))
        else {
            let code = if field(2..6).is_none() {
                "01"
            } else if field(6..10).is_none() {
                "02"
            } else {
                "03"
            };
            return encode_info_reply(line, code, &[]);
        };
        if body.len() != expected_len {
            return encode_info_reply(line, "0C", &[]);
        }
        if end > MAX_STEP || start > MAX_STEP {
            return encode_info_reply(line, "04", &[]);
        }
        if end < start {
            return encode_info_reply(line, "05", &[]);
        }
        if !streaming {
            if !self.laser_on {
                return encode_info_reply(line, "10", &[]);
            }
            let Some((ts, scan)) = &self.last_scan else {
                return encode_info_reply(line, "10", &[]);
            };
            return encode_scan_reply(
                line,
                "00",
                *ts,
                &select(scan, start, end, cluster.max(1)),
                width,
            )
            .unwrap_or_else(|| encode_info_reply(line, "50", &[]));
        }
        let (Some(interval), Some(scans)) = (
            body.get(12..13).and_then(|s| s.parse::<u8>().ok()),
            body.get(13..15).and_then(|s| s.parse::<u8>().ok()),
        ) else {
            return encode_info_reply(line, "06", &[]);
        };
        // Streaming switches the laser on by itself.
        self.laser_on = true;
        self.stream = Some(Stream {
            echo_prefix: body[..13].to_string(),
            start,
            end,
            cluster: cluster.max(1),
            interval,
            skipped: 0,
            remaining: (scans > 0).then_some(scans),
            width,
            tag: tag.to_string(),
        });
        encode_info_reply(line, "00", &[])
    }

    /// A new scan from the world; returns the stream frame to send, if streaming.
    pub fn on_scan(&mut self, timestamp_ms: u32, ranges_mm: &[u32]) -> Option<Vec<u8>> {
        self.last_scan = Some((timestamp_ms, ranges_mm.to_vec()));
        let s = self.stream.as_mut()?;
        if s.skipped < s.interval {
            s.skipped += 1;
            return None;
        }
        s.skipped = 0;
        let left = match s.remaining.as_mut() {
            Some(n) => {
                *n -= 1;
                *n
            }
            None => 0,
        };
        let mut echo = format!("{}{left:02}", s.echo_prefix);
        if !s.tag.is_empty() {
            echo.push(';');
            echo.push_str(&s.tag);
        }
        let frame = encode_scan_reply(
            &echo,
            "99",
            timestamp_ms,
            &select(ranges_mm, s.start, s.end, s.cluster),
            s.width,
        );
        if s.remaining == Some(0) {
            self.stream = None;
        }
        frame
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use convoy_proto::scip::Decoder;

    fn decode(
        bytes: &[u8],
    ) -> Vec<Result<convoy_proto::scip::Reply, convoy_proto::scip::FailedReply>> {
        let mut d = Decoder::new();
        d.push(bytes);
        std::iter::from_fn(|| d.next_reply()).collect()
    }

    #[test]
    fn powers_up_in_scip_1_1_then_speaks_2_0() {
        let mut u = Urg::new();
        let r = decode(&u.handle_line("VV", 0));
        assert!(
            matches!(&r[0], Err(f) if f.status.as_deref() == Some("E")),
            "{r:?}"
        );
        let r = decode(&u.handle_line("SCIP2.0", 0));
        assert_eq!(r[0].as_ref().map(|x| x.status.clone()), Ok("0".into()));
        let pp = decode(&u.handle_line("PP", 0));
        let pp = pp[0].as_ref().expect("PP");
        assert_eq!(pp.info("AMAX"), Some("725"));
        let again = decode(&u.handle_line("SCIP2.0", 0));
        assert!(matches!(&again[0], Err(f) if f.status.as_deref() == Some("0E")));
    }

    #[test]
    fn streams_md_frames_that_decode() {
        let mut u = Urg::new();
        u.handle_line("SCIP2.0", 0);
        let ack = decode(&u.handle_line("MD0044072501002;x1", 5));
        assert_eq!(ack[0].as_ref().map(|r| r.status.clone()), Ok("00".into()));
        let scan: Vec<u32> = (0..682).map(|i| 100 + i).collect();
        let frame = u.on_scan(1234, &scan).expect("frame");
        let r = decode(&frame);
        let r = r[0].as_ref().expect("valid");
        assert_eq!(r.command, "MD0044072501001;x1");
        assert_eq!(r.status, "99");
        assert_eq!(r.timestamp, Some(1234));
        assert_eq!(r.values, scan);
        assert!(u.on_scan(1334, &scan).is_some());
        assert!(u.on_scan(1434, &scan).is_none(), "two scans asked for");
    }

    #[test]
    fn merges_clusters_and_refuses_bad_parameters() {
        let mut u = Urg::new();
        u.handle_line("SCIP2.0", 0);
        let mut scan = vec![500u32; 682];
        scan[0] = 3;
        u.on_scan(7, &scan);
        let r = decode(&u.handle_line("GD0044004602", 9));
        assert!(
            matches!(&r[0], Err(f) if f.status.as_deref() == Some("10")),
            "laser off: {r:?}"
        );
        u.handle_line("BM", 9);
        let r = decode(&u.handle_line("GD0044004602", 9));
        assert_eq!(r[0].as_ref().map(|x| x.values.clone()), Ok(vec![500, 500]));
        for (cmd, code) in [
            ("GD0100005001", "05"),
            ("GD0044099901", "04"),
            ("GDxx44072501", "01"),
        ] {
            let r = decode(&u.handle_line(cmd, 9));
            assert!(
                matches!(&r[0], Err(f) if f.status.as_deref() == Some(code)),
                "{cmd}: {r:?}"
            );
        }
    }
}
