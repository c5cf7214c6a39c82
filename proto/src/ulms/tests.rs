use proptest::prelude::*;

use super::read::{attribute, decode_hex};
use super::*;
use crate::geom::Pose2;
use crate::scan::ScanGeometry;

/// Four beams: 392 mm, 650 mm, URG error code 6 (no return), 4000 mm.
const RANGES: [u32; 4] = [392, 650, 6, 4000];

fn out(pose: bool) -> ScanOut<'static> {
    ScanOut {
        serial: 1234,
        tod_s: 1_765_900_000.123_456,
        geometry: ScanGeometry::thesis_512(),
        ranges_mm: &RANGES,
        max_valid_m: 4.0,
        pose: pose.then_some((
            Pose2::new(1.25, -0.5, 0.75),
            Mount {
                x_m: 0.255,
                ..Mount::default()
            },
        )),
    }
}

fn written(pose: bool, codec: Codec) -> Vec<u8> {
    let mut v = Vec::new();
    write_scan(&mut v, &out(pose), codec);
    v
}

// The golden replies are written from docs/protocols.md ("ulmsserver"), not from the encoder.
const GOLDEN_HEAD: &str = "<scanget serial=\"1234\" interval=\"0.36\" count=\"4\" tod=\"1765900000.123456\" unit=\"mm\" min=\"-90.00\" max=\"-88.92\" codec=\"HEX\" maxValidRange=\"4\">\n";
const GOLDEN_POSE: &str = "<pose name=\"robot\" x=\"1.250\" y=\"-0.500\" h=\"0.750\"/>\n\
<pos3d name=\"device\" x=\"0.255\" y=\"0\" z=\"0\"/>\n\
<rot3d name=\"device\" Omega=\"0\" Phi=\"0\" Kappa=\"0\"/>\n";
const GOLDEN_HEX_BIN: &str = "<bin size=\"16\" codec=\"HEX\">88018a020680a00f</bin>\n</scanget>\n";

#[test]
fn a_hex_reply_is_ulmsservers_byte_for_byte() {
    let golden = format!("{GOLDEN_HEAD}{GOLDEN_POSE}{GOLDEN_HEX_BIN}");
    assert_eq!(String::from_utf8_lossy(&written(true, Codec::Hex)), golden);
    // Without `pose` asked for: no pose, no mount.
    assert_eq!(
        String::from_utf8_lossy(&written(false, Codec::Hex)),
        format!("{GOLDEN_HEAD}{GOLDEN_HEX_BIN}")
    );
}

#[test]
fn a_bin_reply_is_ulmsservers_byte_for_byte() {
    let mut golden = GOLDEN_HEAD
        .replace("codec=\"HEX\"", "codec=\"BIN\"")
        .into_bytes();
    golden.extend_from_slice(GOLDEN_POSE.as_bytes());
    golden.extend_from_slice(b"<bin size=\"8\" codec=\"BIN\">");
    golden.extend_from_slice(&[0x88, 0x01, 0x8a, 0x02, 0x06, 0x80, 0xa0, 0x0f]);
    golden.extend_from_slice(b"</bin>\n</scanget>\n");
    assert_eq!(written(true, Codec::Bin), golden);
}

#[test]
fn both_codecs_read_back_the_same_scan_with_the_flagged_beam_as_no_return() {
    for codec in [Codec::Hex, Codec::Bin] {
        let scan = parse_scan(&written(true, codec)).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(scan.ranges_mm, RANGES, "{codec:?}");
        assert_eq!(scan.codec, codec);
        assert_eq!(scan.serial, Some(1234));
        assert_eq!(scan.pose, Some(Pose2::new(1.25, -0.5, 0.75)));
        assert!((scan.tod_s.unwrap_or_default() - 1_765_900_000.123_456).abs() < 1e-6);
        assert!((scan.geometry.angle_min_rad.to_degrees() + 90.0).abs() < 1e-9);
        assert!((scan.geometry.angle_increment_rad.to_degrees() - 0.36).abs() < 1e-9);
    }
}

#[test]
fn a_flagged_beam_is_no_return_whatever_range_it_carries() {
    assert_eq!(beam_range_mm(0x8006), 6);
    // 0x80 on the high byte of a 32.8 m-looking value: no return, not 32.8 m.
    assert_eq!(beam_range_mm(0x8fa0), 0);
    assert_eq!(beam_range_mm(0x0fa0), 4000);
    assert_eq!(beam_value(6), 0x8006);
    assert_eq!(beam_value(40_000), 0x7fff);
}

#[test]
fn c_g_writes_as_printf_does() {
    for (x, s) in [
        (0.36, "0.36"),
        (4.0, "4"),
        (0.255, "0.255"),
        (0.0, "0"),
        (-0.0001, "-0.0001"),
        (0.000_123_456_78, "0.000123457"),
        (1e-5, "1e-05"),
        (100_000.0, "100000"),
        (1_234_567.0, "1.23457e+06"),
        (0.351_562_5, "0.351562"),
    ] {
        assert_eq!(c_g(x), s, "{x}");
    }
}

#[test]
fn requests_are_read_as_ulmsserver_reads_them() {
    let hex_pose = ScanRequest {
        codec: Codec::Hex,
        pose: true,
    };
    assert_eq!(
        parse_request("scanget"),
        Request::Get(ScanRequest::default())
    );
    assert_eq!(
        parse_request("scanget pose codec=HEX"),
        Request::Get(hex_pose)
    );
    assert_eq!(
        parse_request("scanpush cmd='scanget pose codec=\"BIN\"'"),
        Request::Push(ScanRequest {
            codec: Codec::Bin,
            pose: true
        })
    );
    assert_eq!(
        parse_request("scanpush cmd=\"scanget\""),
        Request::Push(ScanRequest::default())
    );
    assert_eq!(parse_request("scanpush flush"), Request::Flush);
    assert!(
        matches!(parse_request("scanget codec=TAG"), Request::Unsupported(w) if w.contains("TAG"))
    );
    assert!(matches!(
        parse_request("scanpush cmd='var'"),
        Request::Unsupported(_)
    ));
    assert_eq!(parse_request("laser help"), Request::Other);
    assert_eq!(parse_request(""), Request::Other);
    // What this module asks is what it reads.
    assert_eq!(
        parse_request(&hex_pose.push_line()),
        Request::Push(hex_pose)
    );
    assert_eq!(parse_request(&hex_pose.scanget()), Request::Get(hex_pose));
}

#[test]
fn a_beam_is_low_byte_then_high_byte() {
    // 0x0188 = 392 mm, written 88 01.
    assert_eq!(decode_hex(b"8801"), Ok(vec![392]));
    assert_eq!(decode_hex(b"ffff"), Ok(vec![65535]));
    assert!(decode_hex(b"880").is_err());
    assert!(decode_hex(b"88G1").is_err());
}

#[test]
fn attributes_are_matched_whole_and_in_either_quote() {
    let tag = "<scanget xcount=\"9\" count='4' min=\"-90\"";
    assert_eq!(attribute(tag, "count"), Some("4"));
    assert_eq!(attribute(tag, "min"), Some("-90"));
    assert_eq!(attribute(tag, "max"), None);
}

/// A scan in the layout this project's server wrote before it wrote ulmsserver's: newlines
/// around uppercase hex, `size` in bytes, an unnamed pose, error codes unflagged.
fn older_layout(ranges: &[u32], pose: Pose2) -> String {
    let mut s = format!(
        "<scanget interval=\"0.3600\" count=\"{}\" tod=\"1.000000\" unit=\"mm\" min=\"-90.0000\" max=\"93.9600\" codec=\"HEX\">\n<pose x=\"{:.6}\" y=\"{:.6}\" h=\"{:.6}\"/>\n<bin size=\"{}\" codec=\"HEX\">\n",
        ranges.len(),
        pose.x,
        pose.y,
        pose.heading_rad,
        ranges.len() * 2
    );
    for r in ranges {
        s.push_str(&format!("{:02X}{:02X}", r & 0xff, r >> 8));
    }
    s.push_str("\n</bin>\n</scanget>\n");
    s
}

#[test]
fn an_older_servers_whitespace_and_unnamed_pose_still_read() {
    let pose = Pose2::new(0.5, 0.25, -1.0);
    let scan = parse_scan(older_layout(&RANGES, pose).as_bytes()).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(scan.ranges_mm, RANGES);
    assert_eq!(scan.pose, Some(pose));
    assert_eq!(scan.serial, None);
}

#[test]
fn a_bin_reply_whose_bytes_spell_the_end_tag_is_read_whole() {
    // Beams whose bytes are "</scanget>" and "</bin>": the BIN reader goes by `size`.
    let ranges = [
        0x2f3c, 0x6373, 0x6e61, 0x6567, 0x3e74, 0x2f3c, 0x6962, 0x3e6e,
    ];
    let mut bytes = Vec::new();
    let scan = ScanOut {
        ranges_mm: &ranges,
        ..out(false)
    };
    write_scan(&mut bytes, &scan, Codec::Bin);
    let mut d = UlmsDecoder::default();
    d.push(&bytes);
    d.push(&bytes);
    for _ in 0..2 {
        let got = d.next_scan().map(|r| r.map(|s| s.ranges_mm));
        assert_eq!(got, Some(Ok(ranges.to_vec())));
    }
    assert_eq!(d.next_scan(), None);
}

#[test]
fn the_decoder_splits_a_stream_and_drops_bad_replies() {
    let one = written(false, Codec::Hex);
    let mut d = UlmsDecoder::default();
    d.push(b"junk\n");
    d.push(&one);
    d.push(b"<scanget count=\"3\"><bin>88018801</bin></scanget>\n<scanget warning=\"no such codec\"/>\n");
    d.push(&one[..20]);
    assert_eq!(
        d.next_scan().map(|r| r.map(|s| s.ranges_mm)),
        Some(Ok(RANGES.to_vec()))
    );
    assert_eq!(
        d.next_scan(),
        Some(Err(UlmsError::Count { count: 3, got: 2 }))
    );
    assert!(matches!(d.next_scan(), Some(Err(UlmsError::NoScan(_)))));
    assert_eq!(d.next_scan(), None);
    d.push(&one[20..]);
    assert!(matches!(d.next_scan(), Some(Ok(_))));
    // A reply that never ends is dropped once it is too long.
    d.push(b"<scanget>");
    d.push(&vec![b'0'; MAX_REPLY_BYTES]);
    assert!(matches!(d.next_scan(), Some(Err(UlmsError::TooLong(_)))));
    assert_eq!(d.next_scan(), None);
    // A BIN <bin> shorter than its size is dropped, not read past.
    let mut short = written(false, Codec::Bin);
    let at = short.len() - b"</bin>\n</scanget>\n".len();
    short.remove(at - 1);
    assert!(matches!(
        parse_scan(&short),
        Err(UlmsError::Size { size: 8, got: 7 })
    ));
}

fn layout() -> impl Strategy<Value = u8> {
    0u8..3
}

proptest! {
    /// Any scan, in HEX or BIN or the older layout, with or without a pose, cut into any
    /// pieces with junk between replies, reads back as written.
    #[test]
    fn generated_replies_read_back(
        ranges in prop::collection::vec(prop_oneof![0u32..20, 20u32..6000, 6000u32..40_000], 1..600),
        pose in prop::option::of((-50.0f64..50.0, -50.0f64..50.0, -3.2f64..3.2)),
        kind in layout(),
        cuts in prop::collection::vec(1usize..400, 1..40),
    ) {
        let p = pose.map(|(x, y, h)| Pose2::new(x, y, h));
        let bytes: Vec<u8> = match kind {
            2 => older_layout(&ranges.iter().map(|&r| r.min(0x7fff)).collect::<Vec<_>>(), p.unwrap_or_default()).into_bytes(),
            k => {
                let mut v = Vec::new();
                let s = ScanOut { ranges_mm: &ranges, pose: p.map(|p| (p, Mount::default())), ..out(false) };
                write_scan(&mut v, &s, if k == 0 { Codec::Hex } else { Codec::Bin });
                v
            }
        };
        let mut stream = b"x\n".to_vec();
        stream.extend_from_slice(&bytes);
        stream.extend_from_slice(b"\n");
        stream.extend_from_slice(&bytes);
        let mut d = UlmsDecoder::default();
        let mut got = Vec::new();
        let mut at = 0;
        for c in cuts.iter().cycle() {
            if at >= stream.len() { break; }
            let to = (at + c).min(stream.len());
            d.push(&stream[at..to]);
            at = to;
            while let Some(s) = d.next_scan() { got.push(s); }
        }
        prop_assert_eq!(got.len(), 2);
        let want: Vec<u32> = ranges
            .iter()
            .map(|&r| r.min(0x7fff))
            .collect();
        for s in got {
            let s = s.map_err(|e| TestCaseError::fail(e.to_string()))?;
            prop_assert_eq!(&s.ranges_mm, &want);
            match (p, s.pose) {
                (Some(a), Some(b)) => prop_assert!((a.x - b.x).abs() <= 5e-4 && (a.y - b.y).abs() <= 5e-4 && (a.heading_rad - b.heading_rad).abs() <= 5e-4),
                (None, None) => {}
                (None, Some(_)) if kind == 2 => {}
                (a, b) => prop_assert!(false, "pose {:?} read as {:?}", a, b),
            }
        }
    }
}
