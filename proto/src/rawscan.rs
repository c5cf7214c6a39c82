//! What a follower step consumed, recorded whole so a replay can feed the core the same inputs:
//! the scan as received (raw ranges, sensor and host times), the pose and the relayed speed.

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::{Pose2, ScanGeometry};

/// Bits per range in the compact form: SCIP's three-character encoding (6 bits a character).
const RANGE_BITS: u32 = 18;
const CHARS_PER_RANGE: usize = 3;

/// The robot ahead's own speed as the server relayed it: its commanded forward speed (a
/// follower) or its measured one (the leader, whose mrc does not report what it commands), and
/// when it arrived (the follower's clock).
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Relayed {
    pub speed_mps: f64,
    pub commanded: bool,
    pub received_s: f64,
}

/// What a robot's speed passed on to the robot behind it is: its commanded forward speed if it
/// has one (a follower), else its measured speed (the leader); and whether it is a command.
/// The server's hub and the lockstep simulator both relay through this.
pub fn passed_on(measured_mps: f64, commanded_mps: Option<f64>) -> (f64, bool) {
    (
        commanded_mps.unwrap_or(measured_mps),
        commanded_mps.is_some(),
    )
}

/// A scan's raw readings in millimetres, error codes included. On the wire and in the spool
/// they are one string in SCIP's three-character encoding (3 bytes a beam, the sensor's own
/// 18-bit form), or a plain array if a reading does not fit 18 bits; both read back exactly.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct RangesMm(pub Vec<u32>);

impl RangesMm {
    /// The compact form, or `None` if a reading needs more than 18 bits.
    pub fn encode_compact(values: &[u32]) -> Option<String> {
        let mut out = String::with_capacity(values.len() * CHARS_PER_RANGE);
        for &v in values {
            if v >= 1 << RANGE_BITS {
                return None;
            }
            for k in (0..CHARS_PER_RANGE).rev() {
                out.push(char::from(((v >> (6 * k)) & 0x3F) as u8 + 0x30));
            }
        }
        Some(out)
    }

    /// Reads the compact form back; `None` if it is not one.
    pub fn decode_compact(text: &str) -> Option<Vec<u32>> {
        let bytes = text.as_bytes();
        if !bytes.len().is_multiple_of(CHARS_PER_RANGE) {
            return None;
        }
        bytes
            .chunks_exact(CHARS_PER_RANGE)
            .map(crate::scip::decode_value)
            .collect()
    }
}

impl Serialize for RangesMm {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match Self::encode_compact(&self.0) {
            Some(text) => s.serialize_str(&text),
            None => self.0.serialize(s),
        }
    }
}

impl<'de> Deserialize<'de> for RangesMm {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Either {
            Compact(String),
            Plain(Vec<u32>),
        }
        match Either::deserialize(d)? {
            Either::Compact(text) => Self::decode_compact(&text).map(Self).ok_or_else(|| {
                serde::de::Error::custom("ranges: not SCIP three-character encoded")
            }),
            Either::Plain(v) => Ok(Self(v)),
        }
    }
}

/// One follower step's inputs: everything `Follower::step` was given.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScanRecord {
    /// The scan's time on the robot's (mrc's) clock: the time the step was computed for.
    pub time_s: f64,
    /// The sensor's own 24-bit millisecond clock.
    pub sensor_ms: u32,
    /// When the host received the scan (the agent's clock, Unix seconds; simulated time in a
    /// lockstep run).
    pub host_time_s: f64,
    pub geometry: ScanGeometry,
    /// SCIP's three-character encoding of the readings (3 bytes a beam), or an array of them.
    #[cfg_attr(feature = "openapi", schema(value_type = String))]
    pub ranges_mm: RangesMm,
    /// The odometry pose at `time_s` the step used.
    pub pose: Pose2,
    /// The robot ahead's relayed speed as the step saw it.
    #[serde(default)]
    pub relayed: Option<Relayed>,
    /// The follower was started afresh just before this step (a new run, an agent restart):
    /// a replay starts its own follower afresh here too.
    #[serde(default)]
    pub fresh: bool,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_round_trip_in_either_form() {
        for values in [
            vec![],
            vec![0, 1, 19, 20, 4095, 5600, 262_143],
            vec![262_144, 7],
        ] {
            let json = serde_json::to_string(&RangesMm(values.clone())).unwrap_or_default();
            let back: RangesMm = serde_json::from_str(&json).unwrap_or_default();
            assert_eq!(back.0, values, "{json}");
        }
        let compact = serde_json::to_string(&RangesMm(vec![5600; 682])).unwrap_or_default();
        assert!(compact.starts_with('"'), "compact when it fits");
        assert!(
            compact.len() <= 682 * 3 + 2 + 682,
            "{} bytes",
            compact.len()
        );
    }

    #[test]
    fn garbage_ranges_are_refused_with_a_reason() {
        for bad in ["\"ab\"", "\"\u{7f}00\"", "{}", "[-1]"] {
            let r: Result<RangesMm, _> = serde_json::from_str(bad);
            assert!(r.is_err(), "{bad}");
        }
    }
}
