//! The virtual URG-04LX as a pure state machine: command lines in, reply bytes out, scans in,
//! stream frames out. Powers up in SCIP 1.1, answers VV/PP/II as the real unit (firmware
//! 3.1.04), MD/MS/GD/GS, BM/QT/RS, TM with its adjust mode, SS and CR, with the status codes of
//! the SCIP 2.0 specification (docs/protocols.md part A). The PTY plumbing lives in [`super`].

use convoy_proto::scip::{
    encode_info_reply, encode_scan_reply, encode_scip1_reply, encode_time_reply,
};

/// The URG's millisecond timer when simulated wall time is `wall_s` and the engine, which
/// steps 10 ms at a time and runs up to a step ahead of the wall or behind it, is at
/// `engine_s`: the wall's time to the millisecond, kept within one step of the engine's.
pub fn timer_ms(engine_s: f64, wall_s: f64) -> u32 {
    const STEP_S: f64 = 0.01;
    let t_s = wall_s.clamp(engine_s - STEP_S, engine_s + STEP_S).max(0.0);
    // Whole microseconds first: 1.001 s is 1000.9999... ms in binary.
    let us = (t_s * 1e6).round() as u64;
    ((us / 1000) & 0xFF_FFFF) as u32
}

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

/// The largest value the 2-character encoding (MS/GS) carries: 12 bits.
pub const TWO_CHAR_MAX: u32 = 4095;

/// The bit rates SS accepts (SCIP 2.0 section 8.7); 38.4 kbps is not one the URG-04LX has.
const BIT_RATES: [u32; 6] = [19_200, 57_600, 115_200, 250_000, 500_000, 750_000];
const DEFAULT_BIT_RATE: u32 = 19_200;

/// One sensor's protocol state.
#[derive(Debug, Clone)]
pub struct Urg {
    scip2: bool,
    laser_on: bool,
    stream: Option<Stream>,
    last_scan: Option<(u32, Vec<u32>)>,
    /// TM's adjust mode: the laser is off and no measurement is taken until TM2.
    adjusting: bool,
    bit_rate: u32,
    /// CR's speed level: 0 the default (600 rpm), 1 to 10 slower.
    motor_level: u8,
}

impl Default for Urg {
    fn default() -> Self {
        Self {
            scip2: false,
            laser_on: false,
            stream: None,
            last_scan: None,
            adjusting: false,
            bit_rate: DEFAULT_BIT_RATE,
            motor_level: 0,
        }
    }
}

/// Readings that do not fit the 2-character encoding's 12 bits are sent as its largest
/// value: a far wall is far, never a fault of the whole reply.
fn fit_width(values: Vec<u32>, width: usize) -> Vec<u32> {
    if width == 2 {
        values.into_iter().map(|v| v.min(TWO_CHAR_MAX)).collect()
    } else {
        values
    }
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
                    if self.motor_level == 0 {
                        "SCSP:Initial(600[rpm])<-Default setting by user".to_string()
                    } else {
                        format!("SCSP:Level {}", self.motor_level)
                    },
                    "MESM:CLASSIC".to_string(),
                    if self.bit_rate == DEFAULT_BIT_RATE {
                        "SBPS:19200[bps]<-Default setting by user".to_string()
                    } else {
                        format!("SBPS:{}[bps]", self.bit_rate)
                    },
                    format!("TIME:{:06X}", now_ms & 0xFF_FFFF),
                    "STAT:Sensor works well.".to_string(),
                ];
                encode_info_reply(line, "00", &lines)
            }
            // In TM's adjust mode the laser stays off and nothing is measured.
            "BM" | "GD" | "GS" | "MD" | "MS" if self.adjusting => {
                encode_info_reply(line, "10", &[])
            }
            "BM" => {
                let status = if self.laser_on { "02" } else { "00" };
                self.laser_on = true;
                encode_info_reply(line, status, &[])
            }
            // In the adjust mode the real unit answers QT with 0E, and urg_c takes that
            // answer as "the sensor is in time-adjust mode" and sends TM2.
            "QT" if self.adjusting => encode_info_reply(line, "0E", &[]),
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
            "TM" => self.time_command(line, body, now_ms),
            "SS" => self.bit_rate_command(line, body),
            "CR" => self.motor_command(line, body),
            "GD" | "GS" | "MD" | "MS" => self.scan_command(line, body, tag),
            _ => encode_info_reply(line, "0E", &[]),
        }
    }

    /// TM0 enters the adjust mode (the laser goes off, a stream ends), TM1 reads the timer
    /// (only in the adjust mode), TM2 leaves it (SCIP 2.0 section 8.6).
    fn time_command(&mut self, line: &str, body: &str, now_ms: u32) -> Vec<u8> {
        let status = match (body.get(2..), self.adjusting) {
            (Some("0"), true) => "02",
            (Some("0"), false) => {
                self.adjusting = true;
                self.laser_on = false;
                self.stream = None;
                "00"
            }
            (Some("1"), true) => return encode_time_reply(line, now_ms),
            (Some("1"), false) => "04",
            (Some("2"), true) => {
                self.adjusting = false;
                "00"
            }
            (Some("2"), false) => "03",
            _ => "01",
        };
        encode_info_reply(line, status, &[])
    }

    /// SSbbbbbb: the RS-232 bit rate (section 8.7). Over USB it changes nothing but is
    /// accepted all the same.
    fn bit_rate_command(&mut self, line: &str, body: &str) -> Vec<u8> {
        let digits = body
            .get(2..8)
            .filter(|d| body.len() == 8 && d.bytes().all(|b| b.is_ascii_digit()));
        let status = match digits.and_then(|d| d.parse::<u32>().ok()) {
            None => "01",
            Some(38_400) => "04",
            Some(rate) if !BIT_RATES.contains(&rate) => "02",
            Some(rate) if rate == self.bit_rate => "03",
            Some(rate) => {
                self.bit_rate = rate;
                "00"
            }
        };
        encode_info_reply(line, status, &[])
    }

    /// CRnn: the motor's speed level, 00 the default, 01 to 10 slower, 99 back to the
    /// initial speed (section 8.8); the level already in force answers 03, as the real unit
    /// answers `CR00` at its default speed.
    fn motor_command(&mut self, line: &str, body: &str) -> Vec<u8> {
        let digits = body
            .get(2..4)
            .filter(|d| body.len() == 4 && d.bytes().all(|b| b.is_ascii_digit()));
        let status = match digits.and_then(|d| d.parse::<u8>().ok()) {
            None => "01",
            Some(level) if level > 10 && level != 99 => "02",
            Some(level) => {
                let level = if level == 99 { 0 } else { level };
                if level == self.motor_level {
                    "03"
                } else {
                    self.motor_level = level;
                    "00"
                }
            }
        };
        encode_info_reply(line, status, &[])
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
            let values = fit_width(select(scan, start, end, cluster.max(1)), width);
            return encode_scan_reply(line, "00", *ts, &values, width)
                .unwrap_or_else(|| encode_info_reply(line, "50", &[]));
        }
        let number = |r: std::ops::Range<usize>| {
            body.get(r)
                .filter(|d| d.bytes().all(|b| b.is_ascii_digit()))
                .and_then(|d| d.parse::<u8>().ok())
        };
        let Some(interval) = number(12..13) else {
            return encode_info_reply(line, "06", &[]);
        };
        let Some(scans) = number(13..15) else {
            return encode_info_reply(line, "07", &[]);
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
        let values = fit_width(select(ranges_mm, s.start, s.end, s.cluster), s.width);
        let frame = encode_scan_reply(&echo, "99", timestamp_ms, &values, s.width);
        if s.remaining == Some(0) {
            // A finite MD switches the laser off when its last scan is sent.
            self.stream = None;
            self.laser_on = false;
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

    fn scip2() -> Urg {
        let mut u = Urg::new();
        u.handle_line("SCIP2.0", 0);
        u
    }

    #[test]
    fn cr_and_ss_answer_as_the_real_unit() {
        let mut u = scip2();
        // The capture of firmware 3.1.04: the default speed is already in force.
        assert_eq!(u.handle_line("CR00", 0), b"CR00\n03S\n\n");
        assert_eq!(u.handle_line("CR05", 0), b"CR05\n00P\n\n");
        assert_eq!(u.handle_line("CR99", 0), b"CR99\n00P\n\n");
        assert_eq!(u.handle_line("CR42", 0), b"CR42\n02R\n\n");
        assert_eq!(u.handle_line("CRx1", 0), b"CRx1\n01Q\n\n");
        assert_eq!(u.handle_line("SS115200", 0), b"SS115200\n00P\n\n");
        assert_eq!(u.handle_line("SS115200", 0), b"SS115200\n03S\n\n");
        assert_eq!(u.handle_line("SS038400", 0), b"SS038400\n04T\n\n");
        assert_eq!(u.handle_line("SS012345", 0), b"SS012345\n02R\n\n");
        assert_eq!(u.handle_line("SS11520x", 0), b"SS11520x\n01Q\n\n");
        let ii = decode(&u.handle_line("II", 0));
        assert_eq!(
            ii[0].as_ref().ok().and_then(|r| r.info("SBPS")),
            Some("115200[bps]")
        );
    }

    #[test]
    fn the_timer_counts_every_millisecond_while_the_engine_steps_ten() {
        // The engine leads the wall by up to a step (it steps until it has passed it), or
        // lags it on a busy machine; 40 readings 1 ms apart give 40 times 1 ms apart.
        let ahead = |wall_s: f64| (wall_s * 100.0).ceil() / 100.0;
        let behind = |wall_s: f64| (wall_s * 100.0).floor() / 100.0;
        for (name, engine) in [
            ("ahead", &ahead as &dyn Fn(f64) -> f64),
            ("behind", &behind),
        ] {
            let times: Vec<u32> = (0..40)
                .map(|k| {
                    let wall_s = 12.0 + f64::from(k) * 0.001;
                    timer_ms(engine(wall_s), wall_s)
                })
                .collect();
            let want: Vec<u32> = (12_000..12_040).collect();
            assert_eq!(times, want, "engine {name} of the wall");
        }
        // Never more than a step from the engine, whatever the wall says.
        assert_eq!(timer_ms(5.0, 9.0), 5010);
        assert_eq!(timer_ms(5.0, 0.0), 4990);
        assert_eq!(timer_ms(0.0, -1.0), 0);
    }

    #[test]
    fn tm_has_an_adjust_mode_with_the_laser_off_and_a_millisecond_timer() {
        let mut u = scip2();
        assert_eq!(u.handle_line("TM1", 0), b"TM1\n04T\n\n");
        assert_eq!(u.handle_line("TM2", 0), b"TM2\n03S\n\n");
        u.handle_line("BM", 0);
        assert_eq!(u.handle_line("TM0", 0), b"TM0\n00P\n\n");
        assert_eq!(u.handle_line("TM0", 0), b"TM0\n02R\n\n");
        let r = decode(&u.handle_line("II", 0));
        assert_eq!(r[0].as_ref().ok().and_then(|r| r.info("LASR")), Some("OFF"));
        // Measurements are refused while adjusting.
        u.on_scan(5, &[500; 682]);
        for cmd in ["GD0044072501", "MD0044072501000", "BM"] {
            let r = decode(&u.handle_line(cmd, 0));
            assert!(
                matches!(&r[0], Err(f) if f.status.as_deref() == Some("10")),
                "{cmd}: {r:?}"
            );
        }
        // The timer counts milliseconds.
        let t = |u: &mut Urg, ms| {
            decode(&u.handle_line("TM1", ms))[0]
                .as_ref()
                .ok()
                .and_then(|r| r.timestamp)
        };
        assert_eq!(t(&mut u, 1001), Some(1001));
        assert_eq!(t(&mut u, 1002), Some(1002));
        // The reply bytes of TM1, as urg_c reads them: 1001 ms is 00?Y, sum h.
        assert_eq!(u.handle_line("TM1", 1001), b"TM1\n00P\n00?Yh\n\n");
        assert_eq!(u.handle_line("TM1", 1002), b"TM1\n00P\n00?Zi\n\n");
        // QT in the adjust mode: 0E, as urg_c expects of the real unit, and still adjusting.
        assert_eq!(u.handle_line("QT", 0), b"QT\n0Ee\n\n");
        assert_eq!(t(&mut u, 1003), Some(1003));
        assert_eq!(u.handle_line("TM2", 0), b"TM2\n00P\n\n");
        assert_eq!(u.handle_line("QT", 0), b"QT\n00P\n\n");
        assert_eq!(u.handle_line("TM3", 0), b"TM3\n01Q\n\n");
    }

    #[test]
    fn far_readings_fit_the_two_character_encoding_instead_of_failing() {
        let mut u = scip2();
        u.handle_line("BM", 0);
        let mut scan = vec![1000u32; 682];
        scan[10] = 5600;
        scan[11] = 4096;
        u.on_scan(3, &scan);
        let r = decode(&u.handle_line("GS0044072501", 4));
        let r = r[0].as_ref().expect("GS with far walls");
        assert_eq!(r.status, "00");
        assert_eq!(
            (r.values[10], r.values[11], r.values[12]),
            (TWO_CHAR_MAX, TWO_CHAR_MAX, 1000)
        );
        // MD carries them as they are; MS streams frames with far walls too.
        let r = decode(&u.handle_line("GD0044072501", 4));
        assert_eq!(r[0].as_ref().map(|r| r.values[10]), Ok(5600));
        let ack = decode(&u.handle_line("MS0044072501001", 5));
        assert_eq!(ack[0].as_ref().map(|r| r.status.clone()), Ok("00".into()));
        let frame = u.on_scan(103, &scan).expect("an MS frame");
        assert_eq!(
            decode(&frame)[0].as_ref().map(|r| r.values[10]),
            Ok(TWO_CHAR_MAX)
        );
    }

    #[test]
    fn a_finite_md_switches_the_laser_off_and_a_bad_scan_count_is_07() {
        let mut u = scip2();
        assert_eq!(
            u.handle_line("MD00440725010x1", 0),
            b"MD00440725010x1\n07W\n\n"
        );
        assert_eq!(
            u.handle_line("MD0044072501x01", 0),
            b"MD0044072501x01\n06V\n\n"
        );
        u.handle_line("MD0044072501001", 0);
        assert!(u.on_scan(100, &[700; 682]).is_some());
        assert!(!u.is_streaming());
        let r = decode(&u.handle_line("GD0044072501", 0));
        assert!(
            matches!(&r[0], Err(f) if f.status.as_deref() == Some("10")),
            "laser still on: {r:?}"
        );
    }
}
