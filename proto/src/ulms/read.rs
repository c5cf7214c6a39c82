//! ulmsserver's replies read back: the real layout, the whitespace an older server put around
//! the hex, HEX and BIN, flagged beams as no return; the byte stream split into replies.

use super::{Codec, FIRST_DEG, MAX_REPLY_BYTES, STEP_DEG, beam_range_mm};
use crate::geom::Pose2;
use crate::scan::ScanGeometry;

/// One scan reply.
#[derive(Debug, Clone, PartialEq)]
pub struct UlmsScan {
    /// The server's scan number, if it said.
    pub serial: Option<u64>,
    /// When the scan was taken (Unix seconds), if the server said.
    pub tod_s: Option<f64>,
    /// The robot's odometry pose (h in rad), if the server sent one.
    pub pose: Option<Pose2>,
    pub codec: Codec,
    /// Where the beams point.
    pub geometry: ScanGeometry,
    /// Per beam, mm; a beam the server flagged invalid reads below 20 (no return).
    pub ranges_mm: Vec<u32>,
}

/// Why a reply was dropped.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum UlmsError {
    #[error("ulmsserver reply without <bin>")]
    NoBin,
    #[error("ulmsserver <bin> is not hex of 16-bit values: {0}")]
    BadHex(String),
    #[error("ulmsserver BIN <bin> without a size")]
    NoSize,
    #[error("ulmsserver <bin> says size {size} but {got} follow before </bin>")]
    Size { size: usize, got: usize },
    #[error("ulmsserver <bin> in codec {0:?}, which is neither HEX nor BIN")]
    Codec(String),
    #[error("ulmsserver reply names {count} beams but carries {got}")]
    Count { count: usize, got: usize },
    #[error("ulmsserver sent {0} bytes without the end of a reply")]
    TooLong(usize),
    #[error("ulmsserver reply attribute {0} is not a number")]
    BadAttribute(&'static str),
    #[error("ulmsserver answered without a scan: {0}")]
    NoScan(String),
}

/// The value of `name="..."` (or `name='...'`) in a tag's text, `name` matched whole.
pub(super) fn attribute<'a>(tag: &'a str, name: &str) -> Option<&'a str> {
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

fn find(hay: &[u8], needle: &[u8], from: usize) -> Option<usize> {
    hay.get(from..)?
        .windows(needle.len())
        .position(|w| w == needle)
        .map(|p| p + from)
}

/// A tag's text from its `<` to its `>` (exclusive), and the index after the `>`.
fn tag_at(reply: &[u8], at: usize) -> Option<(String, usize)> {
    let end = find(reply, b">", at)?;
    Some((
        String::from_utf8_lossy(&reply[at..end]).into_owned(),
        end + 1,
    ))
}

/// The robot's pose: the `<pose name="robot" .../>`, or an older server's unnamed `<pose>`.
fn robot_pose(reply: &[u8], from: usize, to: usize) -> Result<Option<Pose2>, UlmsError> {
    let mut at = from;
    let mut unnamed = None;
    while let Some(p) = find(&reply[..to], b"<pose", at) {
        let Some((tag, next)) = tag_at(reply, p) else {
            break;
        };
        at = next;
        match attribute(&tag, "name") {
            Some("robot") => return pose_of(&tag),
            None if unnamed.is_none() => unnamed = Some(tag),
            _ => {}
        }
    }
    unnamed.map_or(Ok(None), |t| pose_of(&t))
}

fn pose_of(tag: &str) -> Result<Option<Pose2>, UlmsError> {
    Ok(
        match (number(tag, "x")?, number(tag, "y")?, number(tag, "h")?) {
            (Some(x), Some(y), Some(h)) => Some(Pose2::new(x, y, h)),
            _ => None,
        },
    )
}

/// The `<bin>` tag at `at`: its codec (the header's when it names none) and size.
fn bin_tag(
    reply: &[u8],
    at: usize,
    header_codec: Option<&str>,
) -> Result<(Codec, Option<usize>, usize), UlmsError> {
    let (tag, data_from) = tag_at(reply, at).ok_or(UlmsError::NoBin)?;
    let name = attribute(&tag, "codec").or(header_codec).unwrap_or("HEX");
    let codec = Codec::parse(name).ok_or_else(|| UlmsError::Codec(name.to_string()))?;
    let size = number(&tag, "size")?.map(|s| s.max(0.0) as usize);
    Ok((codec, size, data_from))
}

/// The 16-bit values in a `<bin>`'s data.
fn values(
    reply: &[u8],
    codec: Codec,
    size: Option<usize>,
    from: usize,
) -> Result<Vec<u16>, UlmsError> {
    let close = find(reply, b"</bin>", from);
    match codec {
        Codec::Bin => {
            let size = size.ok_or(UlmsError::NoSize)?;
            let end = from + size;
            if !size.is_multiple_of(2)
                || !reply.get(end..).is_some_and(|r| r.starts_with(b"</bin>"))
            {
                let got = close.map_or(reply.len() - from, |c| c - from);
                return Err(UlmsError::Size { size, got });
            }
            Ok(reply[from..end]
                .chunks_exact(2)
                .map(|b| u16::from_le_bytes([b[0], b[1]]))
                .collect())
        }
        Codec::Hex => {
            let close = close.ok_or(UlmsError::NoBin)?;
            let hex: Vec<u8> = reply[from..close]
                .iter()
                .copied()
                .filter(|b| !b.is_ascii_whitespace())
                .collect();
            decode_hex(&hex)
        }
    }
}

/// Four hex digits per beam: the low byte, then the high byte.
pub(super) fn decode_hex(hex: &[u8]) -> Result<Vec<u16>, UlmsError> {
    if !hex.len().is_multiple_of(4) {
        return Err(UlmsError::BadHex(format!(
            "{} digits, not a multiple of 4",
            hex.len()
        )));
    }
    let digit = |c: u8| -> Result<u16, UlmsError> {
        (c as char)
            .to_digit(16)
            .map(|d| d as u16)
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

/// Parses one whole reply, `<scanget ...>` to `</scanget>`.
pub fn parse_scan(reply: &[u8]) -> Result<UlmsScan, UlmsError> {
    let (head, body_from) = tag_at(reply, 0)
        .unwrap_or_else(|| (String::from_utf8_lossy(reply).into_owned(), reply.len()));
    if head.ends_with('/') {
        return Err(UlmsError::NoScan(format!("{head}>")));
    }
    let count = number(&head, "count")?;
    let min_deg = number(&head, "min")?.unwrap_or(FIRST_DEG);
    let step_deg = number(&head, "interval")?.unwrap_or(STEP_DEG);
    let bin_at = find(reply, b"<bin", body_from).ok_or(UlmsError::NoBin)?;
    let pose = robot_pose(reply, body_from, bin_at)?;
    let (codec, size, data_from) = bin_tag(reply, bin_at, attribute(&head, "codec"))?;
    let ranges_mm: Vec<u32> = values(reply, codec, size, data_from)?
        .into_iter()
        .map(beam_range_mm)
        .collect();
    if let Some(c) = count
        && c as usize != ranges_mm.len()
    {
        return Err(UlmsError::Count {
            count: c as usize,
            got: ranges_mm.len(),
        });
    }
    Ok(UlmsScan {
        serial: number(&head, "serial")?.map(|s| s as u64),
        tod_s: number(&head, "tod")?,
        pose,
        codec,
        geometry: ScanGeometry {
            angle_min_rad: min_deg.to_radians(),
            angle_increment_rad: step_deg.to_radians(),
            count: ranges_mm.len(),
        },
        ranges_mm,
    })
}

/// How long the reply at the start of `buf` is, once all of it is there: to `</scanget>`,
/// past a BIN `<bin>`'s `size` bytes (which may hold anything); a self-closed `<scanget .../>`
/// is a reply of its own.
fn reply_len(buf: &[u8]) -> Option<usize> {
    const CLOSE: &[u8] = b"</scanget>";
    let (head, body_from) = tag_at(buf, 0)?;
    if head.ends_with('/') {
        return Some(body_from);
    }
    let close = find(buf, CLOSE, body_from);
    let bin = find(buf, b"<bin", body_from).filter(|b| close.is_none_or(|c| *b < c));
    let data_end = match bin {
        Some(b) => match bin_tag(buf, b, attribute(&head, "codec")) {
            Ok((Codec::Bin, Some(size), from)) => from + size,
            Ok(_) | Err(_) => find(buf, b">", b)? + 1,
        },
        None => body_from,
    };
    if buf.len() < data_end {
        return None;
    }
    find(buf, CLOSE, data_end).map(|c| c + CLOSE.len())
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
        let Some(start) = find(&self.buf, OPEN, 0) else {
            // Keep a tail that may be the start of a reply.
            let keep = self.buf.len().min(OPEN.len() - 1);
            self.buf.drain(..self.buf.len() - keep);
            return None;
        };
        self.buf.drain(..start);
        let Some(len) = reply_len(&self.buf) else {
            if self.buf.len() > MAX_REPLY_BYTES {
                let n = self.buf.len();
                self.buf.clear();
                return Some(Err(UlmsError::TooLong(n)));
            }
            return None;
        };
        let reply: Vec<u8> = self.buf.drain(..len).collect();
        Some(parse_scan(&reply))
    }
}
