//! The laser server of DTU's robots (`ulmsserver`, TCP 24919), both directions, in the layout
//! Mobotware's ulmsserver writes (docs/protocols.md, "ulmsserver"): the client's requests, and
//! each scan as XML with the robot's pose, the sensor's mount and a HEX or BIN `<bin>`.
//!
//! One scan, as the server writes it (`\n` the only whitespace, the hex right after the tag):
//! ```text
//! <scanget serial="1234" interval="0.36" count="512" tod="1765900000.123456" unit="mm" min="-90.00" max="93.96" codec="HEX" maxValidRange="4">
//! <pose name="robot" x="0.000" y="0.000" h="0.000"/>
//! <pos3d name="device" x="0.255" y="0" z="0"/>
//! <rot3d name="device" Omega="0" Phi="0" Kappa="0"/>
//! <bin size="2048" codec="HEX">8a028802...</bin>
//! </scanget>
//! ```
//! The reader also takes the whitespace an older server put around the hex, and a reply
//! without the attributes it can do without (the thesis's layout: 512 beams from -90 deg,
//! 0.36 deg apart, beam i at -90 + 0.36 i deg, counter-clockwise).

mod read;
mod request;
mod write;

#[cfg(test)]
mod tests;

pub use read::{UlmsDecoder, UlmsError, UlmsScan, parse_scan};
pub use request::{Request, ScanRequest, parse_request};
pub use write::{Mount, ScanOut, c_g, write_scan};

use crate::scan::ERROR_CODE_LIMIT_MM;

/// ulmsserver's TCP port.
pub const DEFAULT_PORT: u16 = 24919;
/// The thesis's layout: 512 beams, 0.36 deg apart, from -90 deg.
pub const BEAMS: usize = 512;
pub const FIRST_DEG: f64 = -90.0;
pub const STEP_DEG: f64 = 0.36;
/// A reply longer than this without its end is garbage: it is dropped (bytes).
pub const MAX_REPLY_BYTES: usize = 64 * 1024;
/// What ulmsserver adds to a beam's 16-bit value when it holds the beam invalid (0x80 on the
/// high byte); the range in the other 15 bits is then meaningless.
pub const INVALID_FLAG: u16 = 0x8000;

/// How the `<bin>` carries the beams: four lowercase hex digits each, or two raw bytes each;
/// low byte first in both.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Codec {
    #[default]
    Hex,
    Bin,
}

impl Codec {
    /// The name in `codec="..."`.
    pub fn name(self) -> &'static str {
        match self {
            Codec::Hex => "HEX",
            Codec::Bin => "BIN",
        }
    }

    /// `HEX` or `BIN`, in any case.
    pub fn parse(name: &str) -> Option<Self> {
        if name.eq_ignore_ascii_case("HEX") {
            Some(Codec::Hex)
        } else if name.eq_ignore_ascii_case("BIN") {
            Some(Codec::Bin)
        } else {
            None
        }
    }

    /// Characters (HEX) or bytes (BIN) one beam takes in the `<bin>`.
    pub fn width(self) -> usize {
        match self {
            Codec::Hex => 4,
            Codec::Bin => 2,
        }
    }
}

/// The 16-bit value ulmsserver writes for a reading: a URG error code (below 20 mm, no
/// return) is flagged invalid; a range past 15 bits is written as the largest that fits.
pub fn beam_value(range_mm: u32) -> u16 {
    if range_mm < ERROR_CODE_LIMIT_MM {
        range_mm as u16 | INVALID_FLAG
    } else {
        range_mm.min(u32::from(!INVALID_FLAG)) as u16
    }
}

/// The reading a 16-bit `<bin>` value stands for: a flagged beam is no return, kept as the
/// URG error code it carries (below 20), or as 0 when it carries none.
pub fn beam_range_mm(value: u16) -> u32 {
    if value & INVALID_FLAG == 0 {
        return u32::from(value);
    }
    let masked = u32::from(value & !INVALID_FLAG);
    if masked < ERROR_CODE_LIMIT_MM {
        masked
    } else {
        0
    }
}
