//! A scan record packed for the spool, the wire and the store: its fields in a fixed binary
//! layout, the ranges as zigzag varint differences from the beam before, all of it zstd
//! compressed and written as base64. It reads back exactly (every f64 bit for bit, every
//! range and error code); a sim thesis scan takes about 640 characters instead of 2.4 kB.

use base64::Engine as _;
use base64::engine::general_purpose::STANDARD;

use crate::ScanGeometry;
use crate::rawscan::{RangesMm, Relayed, ScanRecord};

/// The layout's first byte.
const VERSION: u8 = 1;
/// zstd's level: the default; higher levels gave a few bytes at many times the CPU.
const LEVEL: i32 = 3;
/// The most a packed scan may unpack to: a bad or hostile one cannot make the reader allocate
/// more (a 1081-beam scan is under 4 kB).
pub const MAX_UNPACKED_BYTES: usize = 1 << 20;
/// The most beams a scan may have.
const MAX_BEAMS: usize = 1 << 16;

const FLAG_RELAYED: u8 = 1;
const FLAG_COMMANDED: u8 = 2;
const FLAG_FRESH: u8 = 4;

/// Why a packed scan could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum UnpackError {
    #[error("packed scan: not base64")]
    Base64,
    #[error("packed scan: not zstd, or over {MAX_UNPACKED_BYTES} bytes unpacked")]
    Zstd,
    #[error("packed scan: layout version {0}, this convoy reads 1")]
    Version(u8),
    #[error("packed scan: cut short")]
    Short,
    #[error("packed scan: a range out of bounds")]
    Range,
    #[error("packed scan: {0} bytes after the last range")]
    Trailing(usize),
}

/// The scan packed (base64 of zstd of the binary layout).
pub fn pack(scan: &ScanRecord) -> String {
    let mut b = Vec::with_capacity(96 + scan.ranges_mm.0.len() * 2);
    b.push(VERSION);
    b.extend_from_slice(&scan.time_s.to_le_bytes());
    b.extend_from_slice(&scan.sensor_ms.to_le_bytes());
    b.extend_from_slice(&scan.host_time_s.to_le_bytes());
    b.extend_from_slice(&scan.geometry.angle_min_rad.to_le_bytes());
    b.extend_from_slice(&scan.geometry.angle_increment_rad.to_le_bytes());
    varint(&mut b, scan.geometry.count as u64);
    for v in [scan.pose.x, scan.pose.y, scan.pose.heading_rad] {
        b.extend_from_slice(&v.to_le_bytes());
    }
    let mut flags = 0;
    if let Some(r) = &scan.relayed {
        flags |= FLAG_RELAYED;
        if r.commanded {
            flags |= FLAG_COMMANDED;
        }
    }
    if scan.fresh {
        flags |= FLAG_FRESH;
    }
    b.push(flags);
    if let Some(r) = &scan.relayed {
        b.extend_from_slice(&r.speed_mps.to_le_bytes());
        b.extend_from_slice(&r.received_s.to_le_bytes());
    }
    varint(&mut b, scan.ranges_mm.0.len() as u64);
    let mut before = 0i64;
    for &mm in &scan.ranges_mm.0 {
        let d = i64::from(mm) - before;
        varint(&mut b, ((d << 1) ^ (d >> 63)) as u64);
        before = i64::from(mm);
    }
    // Compressing a buffer in memory does not fail; an empty string would read back as an
    // error, never as a wrong scan.
    let z = zstd::bulk::compress(&b, LEVEL).unwrap_or_default();
    STANDARD.encode(z)
}

/// Reads a packed scan back.
pub fn unpack(text: &str) -> Result<ScanRecord, UnpackError> {
    let z = STANDARD.decode(text).map_err(|_| UnpackError::Base64)?;
    let b = zstd::bulk::decompress(&z, MAX_UNPACKED_BYTES).map_err(|_| UnpackError::Zstd)?;
    let mut r = Reader { b: &b, at: 0 };
    let version = r.byte()?;
    if version != VERSION {
        return Err(UnpackError::Version(version));
    }
    let time_s = r.f64()?;
    let sensor_ms = u32::from_le_bytes(r.take::<4>()?);
    let host_time_s = r.f64()?;
    let angle_min_rad = r.f64()?;
    let angle_increment_rad = r.f64()?;
    let count = usize::try_from(r.varint()?).map_err(|_| UnpackError::Range)?;
    let pose = crate::Pose2::new(r.f64()?, r.f64()?, r.f64()?);
    let flags = r.byte()?;
    let relayed = if flags & FLAG_RELAYED != 0 {
        Some(Relayed {
            speed_mps: r.f64()?,
            commanded: flags & FLAG_COMMANDED != 0,
            received_s: r.f64()?,
        })
    } else {
        None
    };
    let n = usize::try_from(r.varint()?).map_err(|_| UnpackError::Range)?;
    if n > MAX_BEAMS {
        return Err(UnpackError::Range);
    }
    let mut ranges = Vec::with_capacity(n);
    let mut before = 0i64;
    for _ in 0..n {
        let z = r.varint()?;
        let d = (z >> 1) as i64 ^ -((z & 1) as i64);
        before = before.checked_add(d).ok_or(UnpackError::Range)?;
        ranges.push(u32::try_from(before).map_err(|_| UnpackError::Range)?);
    }
    if r.at != b.len() {
        return Err(UnpackError::Trailing(b.len() - r.at));
    }
    Ok(ScanRecord {
        time_s,
        sensor_ms,
        host_time_s,
        geometry: ScanGeometry {
            angle_min_rad,
            angle_increment_rad,
            count,
        },
        ranges_mm: RangesMm(ranges),
        pose,
        relayed,
        fresh: flags & FLAG_FRESH != 0,
    })
}

fn varint(b: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        b.push((v as u8) | 0x80);
        v >>= 7;
    }
    b.push(v as u8);
}

/// The binary layout, read front to back.
struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> Result<[u8; N], UnpackError> {
        let s = self.b.get(self.at..self.at + N).ok_or(UnpackError::Short)?;
        self.at += N;
        s.try_into().map_err(|_| UnpackError::Short)
    }

    fn byte(&mut self) -> Result<u8, UnpackError> {
        Ok(self.take::<1>()?[0])
    }

    fn f64(&mut self) -> Result<f64, UnpackError> {
        Ok(f64::from_le_bytes(self.take::<8>()?))
    }

    fn varint(&mut self) -> Result<u64, UnpackError> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let byte = self.byte()?;
            v |= u64::from(byte & 0x7f) << shift;
            if byte & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err(UnpackError::Range)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn scan(ranges: Vec<u32>, relayed: Option<Relayed>, fresh: bool) -> ScanRecord {
        ScanRecord {
            time_s: 1_234.567_890_123,
            sensor_ms: 0x00ff_ffff,
            host_time_s: 1_798_120_000.123_456_7,
            geometry: ScanGeometry {
                angle_min_rad: -2.086_213_871_524_472,
                angle_increment_rad: 0.006_135_923_151_542_565,
                count: ranges.len(),
            },
            ranges_mm: RangesMm(ranges),
            pose: crate::Pose2::new(1.0 / 3.0, -2.5e-9, std::f64::consts::PI),
            relayed,
            fresh,
        }
    }

    proptest! {
        #[test]
        fn every_scan_reads_back_exactly(
            ranges in proptest::collection::vec(prop_oneof![0u32..20, 20u32..5600, any::<u32>()], 0..1100),
            speed in -1.0..1.0f64,
            relayed in any::<bool>(),
            commanded in any::<bool>(),
            fresh in any::<bool>(),
        ) {
            let r = relayed.then_some(Relayed { speed_mps: speed, commanded, received_s: 99.25 });
            let s = scan(ranges, r, fresh);
            prop_assert_eq!(unpack(&pack(&s)), Ok(s));
        }
    }

    #[test]
    fn a_lab_scan_packs_to_under_a_third_of_its_scip_text() {
        // A wall at 1-3 m with a robot in front and no-return beams, 682 beams.
        let ranges: Vec<u32> = (0..682u32)
            .map(|i| match i {
                0..=40 => 0,
                300..=340 => 450 + (i % 7),
                _ => 1000 + (i * 13) % 2000,
            })
            .collect();
        let s = scan(ranges, None, false);
        let scip = RangesMm::encode_compact(&s.ranges_mm.0).unwrap_or_default();
        let packed = pack(&s);
        assert!(
            packed.len() * 3 < scip.len(),
            "{} against {}",
            packed.len(),
            scip.len()
        );
    }

    #[test]
    fn bad_input_is_an_error_not_a_scan() {
        assert_eq!(unpack("not base64!"), Err(UnpackError::Base64));
        assert_eq!(
            unpack(&STANDARD.encode(b"not zstd")),
            Err(UnpackError::Zstd)
        );
        let z = |b: &[u8]| STANDARD.encode(zstd::bulk::compress(b, 3).unwrap_or_default());
        assert_eq!(unpack(&z(&[2])), Err(UnpackError::Version(2)));
        assert_eq!(unpack(&z(&[1, 0, 0])), Err(UnpackError::Short));
        let mut whole = STANDARD
            .decode(pack(&scan(vec![5, 6], None, false)))
            .unwrap_or_default();
        whole = zstd::bulk::decompress(&whole, MAX_UNPACKED_BYTES).unwrap_or_default();
        whole.push(0);
        assert_eq!(unpack(&z(&whole)), Err(UnpackError::Trailing(1)));
        // A bomb: a megabyte and more of zeros unpacks to nothing.
        assert_eq!(
            unpack(&z(&vec![0u8; MAX_UNPACKED_BYTES + 1])),
            Err(UnpackError::Zstd)
        );
    }
}
