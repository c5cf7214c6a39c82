//! The laser server of DTU's robots (`ulmsserver`, TCP 24919), both directions: the client's
//! `scanpush cmd='scanget'`, and each pushed scan as XML with the robot's odometry pose and a
//! hex `<bin>` of 16-bit little-endian millimetre ranges (docs/protocols.md, part B).
//!
//! A pushed scan reads:
//! ```text
//! <scanget interval="0.36" count="512" tod="1765900000.123456" unit="mm" min="-90" max="93.96" codec="HEX">
//! <pose x="0.000000" y="0.000000" h="0.000000"/>
//! <bin size="1024" codec="HEX">
//! 8801...
//! </bin>
//! </scanget>
//! ```
//! Attributes missing from a reply take the thesis's layout: 512 beams from -90 deg, 0.36 deg
//! apart (beam i at -90 + 0.36 i deg, counter-clockwise), ranges in mm.

use std::fmt::Write as _;

use crate::geom::Pose2;
use crate::scan::ScanGeometry;

/// ulmsserver's TCP port.
pub const DEFAULT_PORT: u16 = 24919;
/// What a client sends to have every new scan pushed to it.
pub const PUSH_REQUEST: &str = "scanpush cmd='scanget'";
/// The thesis's layout: 512 beams, 0.36 deg apart, from -90 deg.
pub const BEAMS: usize = 512;
pub const FIRST_DEG: f64 = -90.0;
pub const STEP_DEG: f64 = 0.36;
/// A reply longer than this without its end is garbage: it is dropped (bytes).
pub const MAX_REPLY_BYTES: usize = 64 * 1024;

/// One pushed scan.
#[derive(Debug, Clone, PartialEq)]
pub struct UlmsScan {
    /// When the scan was taken (Unix seconds), if the server said.
    pub tod_s: Option<f64>,
    /// The robot's odometry pose (h in rad), if the server sent one.
    pub pose: Option<Pose2>,
    /// Where the beams point.
    pub geometry: ScanGeometry,
    pub ranges_mm: Vec<u32>,
}

/// Why a reply was dropped.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum UlmsError {
    #[error("ulmsserver reply without <bin>")]
    NoBin,
    #[error("ulmsserver <bin> is not hex of 16-bit values: {0}")]
    BadHex(String),
    #[error("ulmsserver reply names {count} beams but carries {got}")]
    Count { count: usize, got: usize },
    #[error("ulmsserver sent {0} bytes without the end of a reply")]
    TooLong(usize),
    #[error("ulmsserver reply attribute {0} is not a number")]
    BadAttribute(&'static str),
}

/// The value of `name="..."` (or `name='...'`) in a tag's text.
fn attribute<'a>(tag: &'a str, name: &str) -> Option<&'a str> {
    let mut rest = tag;
    loop {
        let at = rest.find(name)?;
        let before = rest[..at].chars().last();
        let after = &rest[at + name.len()..];
        rest = after;
        if before.is_some_and(|c| !c.is_whitespace()) {
            continue;
        }
        let Some(after) = after.trim_start().strip_prefix('=') else {
            continue;
        };
        let after = after.trim_start();
        let quote = after.chars().next()?;
        if quote != '"' && quote != '\'' {
            continue;
        }
        let value = &after[1..];
        return value.find(quote).map(|end| &value[..end]);
    }
}

fn number(tag: &str, name: &'static str) -> Result<Option<f64>, UlmsError> {
    attribute(tag, name)
        .map(|v| {
            v.trim()
                .parse::<f64>()
                .map_err(|_| UlmsError::BadAttribute(name))
        })
        .transpose()
}

/// Parses one whole reply, `<scanget ...>` to `</scanget>`.
pub fn parse_scan(reply: &str) -> Result<UlmsScan, UlmsError> {
    let head_end = reply.find('>').unwrap_or(reply.len());
    let head = &reply[..head_end];
    let count = number(head, "count")?;
    let min_deg = number(head, "min")?.unwrap_or(FIRST_DEG);
    let step_deg = number(head, "interval")?.unwrap_or(STEP_DEG);
    let tod_s = number(head, "tod")?;
    let pose = match reply.find("<pose") {
        Some(p) => {
            let tag = &reply[p..reply[p..].find('>').map_or(reply.len(), |e| p + e)];
            match (number(tag, "x")?, number(tag, "y")?, number(tag, "h")?) {
                (Some(x), Some(y), Some(h)) => Some(Pose2::new(x, y, h)),
                _ => None,
            }
        }
        None => None,
    };
    let bin_at = reply.find("<bin").ok_or(UlmsError::NoBin)?;
    let data_from = reply[bin_at..]
        .find('>')
        .map(|e| bin_at + e + 1)
        .ok_or(UlmsError::NoBin)?;
    let data_to = reply[data_from..]
        .find("</bin>")
        .map(|e| data_from + e)
        .ok_or(UlmsError::NoBin)?;
    let hex: Vec<u8> = reply[data_from..data_to]
        .bytes()
        .filter(|b| !b.is_ascii_whitespace())
        .collect();
    let ranges_mm = decode_bin(&hex)?;
    if let Some(c) = count
        && c as usize != ranges_mm.len()
    {
        return Err(UlmsError::Count {
            count: c as usize,
            got: ranges_mm.len(),
        });
    }
    Ok(UlmsScan {
        tod_s,
        pose,
        geometry: ScanGeometry {
            angle_min_rad: min_deg.to_radians(),
            angle_increment_rad: step_deg.to_radians(),
            count: ranges_mm.len(),
        },
        ranges_mm,
    })
}

/// Four hex digits per beam: the low byte, then the high byte.
fn decode_bin(hex: &[u8]) -> Result<Vec<u32>, UlmsError> {
    if !hex.len().is_multiple_of(4) {
        return Err(UlmsError::BadHex(format!(
            "{} digits, not a multiple of 4",
            hex.len()
        )));
    }
    let digit = |c: u8| -> Result<u32, UlmsError> {
        (c as char)
            .to_digit(16)
            .ok_or_else(|| UlmsError::BadHex(format!("{:?} is not a hex digit", c as char)))
    };
    hex.chunks_exact(4)
        .map(|q| {
            let low = digit(q[0])? << 4 | digit(q[1])?;
            let high = digit(q[2])? << 4 | digit(q[3])?;
            Ok(low | high << 8)
        })
        .collect()
}

/// Splits the byte stream from ulmsserver into replies and parses each; anything between
/// replies is skipped, and a reply past [`MAX_REPLY_BYTES`] is dropped.
#[derive(Debug, Default)]
pub struct UlmsDecoder {
    buf: Vec<u8>,
}

impl UlmsDecoder {
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// The next whole reply, parsed; None until one has arrived.
    pub fn next_scan(&mut self) -> Option<Result<UlmsScan, UlmsError>> {
        const OPEN: &[u8] = b"<scanget";
        const CLOSE: &[u8] = b"</scanget>";
        let find = |hay: &[u8], needle: &[u8]| hay.windows(needle.len()).position(|w| w == needle);
        let Some(start) = find(&self.buf, OPEN) else {
            // Keep a tail that may be the start of a reply.
            let keep = self.buf.len().min(OPEN.len() - 1);
            self.buf.drain(..self.buf.len() - keep);
            return None;
        };
        self.buf.drain(..start);
        let Some(end) = find(&self.buf, CLOSE) else {
            if self.buf.len() > MAX_REPLY_BYTES {
                let n = self.buf.len();
                self.buf.clear();
                return Some(Err(UlmsError::TooLong(n)));
            }
            return None;
        };
        let reply: Vec<u8> = self.buf.drain(..end + CLOSE.len()).collect();
        Some(parse_scan(&String::from_utf8_lossy(&reply)))
    }
}

/// Writes one pushed scan as ulmsserver does (see the module's example).
pub fn write_scan(
    out: &mut String,
    tod_s: f64,
    pose: Pose2,
    geometry: &ScanGeometry,
    ranges_mm: &[u32],
) {
    let first = geometry.angle_min_rad.to_degrees();
    let step = geometry.angle_increment_rad.to_degrees();
    let last = first + step * (ranges_mm.len().saturating_sub(1)) as f64;
    let _ = writeln!(
        out,
        "<scanget interval=\"{step:.4}\" count=\"{}\" tod=\"{tod_s:.6}\" unit=\"mm\" min=\"{first:.4}\" max=\"{last:.4}\" codec=\"HEX\">",
        ranges_mm.len()
    );
    let _ = writeln!(
        out,
        "<pose x=\"{:.6}\" y=\"{:.6}\" h=\"{:.6}\"/>",
        pose.x, pose.y, pose.heading_rad
    );
    let _ = writeln!(out, "<bin size=\"{}\" codec=\"HEX\">", ranges_mm.len() * 2);
    for r in ranges_mm {
        let v = (*r).min(0xFFFF);
        let _ = write!(out, "{:02X}{:02X}", v & 0xFF, v >> 8);
    }
    out.push_str("\n</bin>\n</scanget>\n");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_beam_is_low_byte_then_high_byte() {
        // 0x0188 = 392 mm, written 88 01.
        assert_eq!(decode_bin(b"8801"), Ok(vec![392]));
        assert_eq!(decode_bin(b"ffff"), Ok(vec![65535]));
        assert!(decode_bin(b"880").is_err());
        assert!(decode_bin(b"88G1").is_err());
    }

    #[test]
    fn a_written_scan_reads_back_with_pose_time_and_layout() {
        let ranges: Vec<u32> = (0..BEAMS as u32).map(|i| 20 + i * 9).collect();
        let mut s = String::new();
        let pose = Pose2::new(1.25, -0.5, 0.75);
        write_scan(
            &mut s,
            1_765_900_000.123_456,
            pose,
            &ScanGeometry::thesis_512(),
            &ranges,
        );
        let scan = parse_scan(&s).unwrap_or_else(|e| panic!("{e}: {s}"));
        assert_eq!(scan.ranges_mm, ranges);
        assert_eq!(scan.pose, Some(pose));
        assert!((scan.tod_s.unwrap_or_default() - 1_765_900_000.123_456).abs() < 1e-6);
        assert!((scan.geometry.angle_min_rad - (-90f64).to_radians()).abs() < 1e-9);
        assert!((scan.geometry.angle_increment_rad - 0.36f64.to_radians()).abs() < 1e-9);
        assert_eq!(scan.geometry.count, BEAMS);
    }

    #[test]
    fn the_decoder_splits_a_stream_and_drops_bad_replies() {
        let mut one = String::new();
        write_scan(
            &mut one,
            1.0,
            Pose2::default(),
            &ScanGeometry::thesis_512(),
            &[500, 600],
        );
        let mut d = UlmsDecoder::default();
        let stream = format!(
            "junk\n{one}<scanget count=\"3\"><bin>88018801</bin></scanget>\n{}",
            &one[..20]
        );
        d.push(stream.as_bytes());
        assert_eq!(
            d.next_scan().map(|r| r.map(|s| s.ranges_mm)),
            Some(Ok(vec![500, 600]))
        );
        assert_eq!(
            d.next_scan(),
            Some(Err(UlmsError::Count { count: 3, got: 2 }))
        );
        assert_eq!(d.next_scan(), None);
        d.push(&one.as_bytes()[20..]);
        assert!(matches!(d.next_scan(), Some(Ok(_))));
        // A reply that never ends is dropped once it is too long.
        d.push(b"<scanget>");
        d.push(&vec![b'0'; MAX_REPLY_BYTES]);
        assert!(matches!(d.next_scan(), Some(Err(UlmsError::TooLong(_)))));
        assert_eq!(d.next_scan(), None);
    }

    #[test]
    fn attributes_are_matched_whole_and_in_either_quote() {
        let tag = "<scanget xcount=\"9\" count='4' min=\"-90\"";
        assert_eq!(attribute(tag, "count"), Some("4"));
        assert_eq!(attribute(tag, "min"), Some("-90"));
        assert_eq!(attribute(tag, "max"), None);
    }
}
