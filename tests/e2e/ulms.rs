//! The lab's laser server as the LiDAR source: the virtual ulmsserver answers a plain TCP
//! client byte for byte as Mobotware's ulmsserver does (docs/protocols.md: pose and mount when
//! asked, HEX or BIN `<bin>` right after its tag, ten times a second, or once), a strict
//! reader taking `size` characters after the tag gets every beam, and a whole convoy reading
//! it through `--lidar ulms:HOST:PORT` follows as the lockstep run does.

use crate::common;

use std::time::{Duration, Instant};

use convoy_proto::ulms::{Codec, ScanRequest, UlmsDecoder, UlmsScan};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

async fn read_scans(sock: &mut tokio::net::TcpStream, n: usize) -> Vec<UlmsScan> {
    let mut d = UlmsDecoder::default();
    let mut out = Vec::new();
    let mut buf = vec![0u8; 8192];
    let until = Instant::now() + Duration::from_secs(20);
    while out.len() < n {
        while let Some(s) = d.next_scan() {
            out.push(s.unwrap_or_else(|e| panic!("{e}")));
        }
        if out.len() >= n {
            break;
        }
        let left = until.saturating_duration_since(Instant::now());
        let read = tokio::time::timeout(left, sock.read(&mut buf)).await;
        match read {
            Ok(Ok(k)) if k > 0 => d.push(&buf[..k]),
            other => panic!("after {} scans: {other:?}", out.len()),
        }
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_virtual_ulmsserver_pushes_pose_and_512_beams_ten_times_a_second() {
    let world =
        common::two_robots_via(1.0, "ulms-world", convoy_sim::devices::LidarVia::Ulms).await;
    let ep = world.endpoints()[1].clone();
    assert!(
        !ep.lidar.exists(),
        "no pseudo-terminal when ulmsserver owns the sensor"
    );
    let addr = ep.ulms.unwrap_or_else(|| panic!("no ulmsserver endpoint"));
    let mut sock = tokio::net::TcpStream::connect(addr)
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let request = ScanRequest {
        codec: Codec::Hex,
        pose: true,
    };
    sock.write_all(format!("{}\n", request.push_line()).as_bytes())
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let scans = read_scans(&mut sock, 11).await;
    for s in &scans {
        assert_eq!(s.ranges_mm.len(), 512);
        assert!((s.geometry.angle_min_rad.to_degrees() + 90.0).abs() < 1e-6);
        assert!((s.geometry.angle_increment_rad.to_degrees() - 0.36).abs() < 1e-6);
        // The follower stands on the start line with its odometry at zero.
        let pose = s.pose.unwrap_or_else(|| panic!("no pose"));
        assert!(pose.x.abs() < 1e-3 && pose.y.abs() < 1e-3, "{pose:?}");
    }
    // The leader stands 0.8 m or so ahead: straight ahead (beam 250, 0 deg) reads it.
    let ahead = scans[0].ranges_mm[250];
    assert!(
        (300..2000).contains(&ahead),
        "straight ahead reads {ahead} mm"
    );
    let tods: Vec<f64> = scans.iter().filter_map(|s| s.tod_s).collect();
    let hz = (tods.len() - 1) as f64 / (tods[tods.len() - 1] - tods[0]);
    assert!((hz - 10.0).abs() < 0.01, "{hz} Hz on the scans' own clock");

    // `scanget` alone: one scan, then nothing more.
    let mut once = tokio::net::TcpStream::connect(addr)
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    once.write_all(b"scanget pose\n")
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(read_scans(&mut once, 1).await.len(), 1);
    let mut buf = [0u8; 64];
    let more = tokio::time::timeout(Duration::from_millis(400), once.read(&mut buf)).await;
    assert!(more.is_err(), "a second scan came after a single scanget");
}

/// Bytes from `sock` until `n` whole replies (each to `</scanget>\n`, BIN by its size) are in.
async fn read_replies(sock: &mut tokio::net::TcpStream, n: usize) -> Vec<Vec<u8>> {
    let mut buf = Vec::new();
    let mut chunk = vec![0u8; 8192];
    let until = Instant::now() + Duration::from_secs(20);
    loop {
        let replies = split_replies(&buf);
        if replies.len() >= n {
            return replies;
        }
        let left = until.saturating_duration_since(Instant::now());
        match tokio::time::timeout(left, sock.read(&mut chunk)).await {
            Ok(Ok(k)) if k > 0 => buf.extend_from_slice(&chunk[..k]),
            other => panic!("after {} bytes: {other:?}", buf.len()),
        }
    }
}

/// Whole replies as a strict client cuts them: `size` bytes after the `<bin ...>` tag's `>`,
/// then `</bin>\n</scanget>\n`.
fn split_replies(mut buf: &[u8]) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    while let Some(bin) = find(buf, b"<bin size=\"") {
        let Some(gt) = find(&buf[bin..], b">").map(|g| bin + g) else {
            break;
        };
        let tag = String::from_utf8_lossy(&buf[bin..gt]).to_string();
        let size: usize = tag["<bin size=\"".len()..]
            .split('"')
            .next()
            .and_then(|s| s.parse().ok())
            .unwrap_or_else(|| panic!("{tag}"));
        let end = gt + 1 + size + "</bin>\n</scanget>\n".len();
        if buf.len() < end {
            break;
        }
        out.push(buf[..end].to_vec());
        buf = &buf[end..];
    }
    out
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

/// The attribute `name="..."` of the first tag `tag` in `text`.
fn attr<'a>(text: &'a str, tag: &str, name: &str) -> &'a str {
    let at = text
        .find(tag)
        .unwrap_or_else(|| panic!("no {tag} in {text}"));
    let key = format!(" {name}=\"");
    let from = at
        + text[at..]
            .find(&key)
            .unwrap_or_else(|| panic!("no {name} in {text}"))
        + key.len();
    &text[from..from + text[from..].find('"').unwrap_or(0)]
}

/// One reply as docs/protocols.md gives ulmsserver's layout, from the numbers in `reply`: the
/// header, pose and mount, then the `<bin>` with `beams` (written by this test, not the
/// project's encoder).
fn golden(reply: &str, codec: &str, beams: &[u8]) -> Vec<u8> {
    // The numbers taken from the reply are in the layout's formats: tod seconds.microseconds,
    // the pose with %.3f.
    let decimals = |v: &str| v.split_once('.').map_or(0, |(_, f)| f.len());
    let tod = attr(reply, "<scanget", "tod");
    assert!(
        decimals(tod) == 6 && tod.parse::<f64>().is_ok(),
        "tod {tod}"
    );
    for k in ["x", "y", "h"] {
        let v = attr(reply, "<pose", k);
        assert!(decimals(v) == 3 && v.parse::<f64>().is_ok(), "pose {k}={v}");
    }
    let mut g = format!(
        "<scanget serial=\"{}\" interval=\"0.36\" count=\"512\" tod=\"{}\" unit=\"mm\" min=\"-90.00\" max=\"93.96\" codec=\"{codec}\" maxValidRange=\"4\">\n\
         <pose name=\"robot\" x=\"{}\" y=\"{}\" h=\"{}\"/>\n\
         <pos3d name=\"device\" x=\"0.255\" y=\"0\" z=\"0\"/>\n\
         <rot3d name=\"device\" Omega=\"0\" Phi=\"0\" Kappa=\"0\"/>\n\
         <bin size=\"{}\" codec=\"{codec}\">",
        attr(reply, "<scanget", "serial"),
        attr(reply, "<scanget", "tod"),
        attr(reply, "<pose", "x"),
        attr(reply, "<pose", "y"),
        attr(reply, "<pose", "h"),
        beams.len(),
    )
    .into_bytes();
    g.extend_from_slice(beams);
    g.extend_from_slice(b"</bin>\n</scanget>\n");
    g
}

/// The beams of `reply` as `size` characters right after the `<bin>` tag's `>`.
fn bin_data(reply: &[u8]) -> &[u8] {
    let bin = find(reply, b"<bin size=\"").unwrap_or_else(|| panic!("no <bin"));
    let gt = bin + find(&reply[bin..], b">").unwrap_or(0);
    let size: usize = String::from_utf8_lossy(&reply[bin + 11..gt])
        .split('"')
        .next()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    &reply[gt + 1..gt + 1 + size]
}

/// The virtual ulmsserver's replies are ulmsserver's, byte for byte, in HEX and BIN; a strict
/// reader takes `size` characters after the tag and gets all 512 beams, beam i at 4i..4i+3.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_virtual_ulmsserver_writes_ulmsservers_layout_byte_for_byte() {
    let world =
        common::two_robots_via(1.0, "ulms-golden", convoy_sim::devices::LidarVia::Ulms).await;
    let addr = world.endpoints()[1]
        .ulms
        .unwrap_or_else(|| panic!("no ulmsserver endpoint"));
    let mut hex = tokio::net::TcpStream::connect(addr)
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    hex.write_all(b"scanpush cmd='scanget pose codec=HEX'\n")
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let replies = read_replies(&mut hex, 3).await;
    let mut serials = Vec::new();
    for reply in &replies {
        let text = String::from_utf8_lossy(reply).to_string();
        let data = bin_data(reply);
        assert_eq!(
            data.len(),
            4 * 512,
            "size counts the characters that follow"
        );
        assert!(
            data.iter()
                .all(|c| c.is_ascii_digit() || (b'a'..=b'f').contains(c)),
            "lowercase hex, nothing else: {text}"
        );
        assert_eq!(reply, &golden(&text, "HEX", data), "{text}");
        serials.push(
            attr(&text, "<scanget", "serial")
                .parse::<u64>()
                .unwrap_or(0),
        );
        // Beam i at characters 4i..4i+3: straight ahead (beam 250) reads the leader.
        let beam = |i: usize| {
            let q = std::str::from_utf8(&data[4 * i..4 * i + 4]).unwrap_or("0000");
            u16::from_str_radix(&q[..2], 16).unwrap_or(0)
                | u16::from_str_radix(&q[2..], 16).unwrap_or(0) << 8
        };
        assert!(
            (300..2000).contains(&beam(250)),
            "beam 250 reads {}",
            beam(250)
        );
        // Every beam is a range or a flagged (invalid) one: nothing reads past the URG's 5.6 m
        // unless flagged.
        assert!((0..512).all(|i| beam(i) & 0x8000 != 0 || beam(i) <= 5600));
    }
    assert!(serials.windows(2).all(|w| w[1] == w[0] + 1), "{serials:?}");

    let mut bin = tokio::net::TcpStream::connect(addr)
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    bin.write_all(b"scanget pose codec=BIN\n")
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let reply = read_replies(&mut bin, 1).await.remove(0);
    let head_end = find(&reply, b"<bin").unwrap_or(0);
    let text = String::from_utf8_lossy(&reply[..head_end]).to_string();
    let data = bin_data(&reply);
    assert_eq!(data.len(), 2 * 512);
    assert_eq!(reply, golden(&text, "BIN", data), "{text}");
    // Without `pose`: no pose and no mount.
    let mut plain = tokio::net::TcpStream::connect(addr)
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    plain
        .write_all(b"scanget\n")
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let reply = read_replies(&mut plain, 1).await.remove(0);
    let text = String::from_utf8_lossy(&reply).to_string();
    assert!(
        !text.contains("<pose") && !text.contains("<pos3d"),
        "{text}"
    );
    // The header's line, then the <bin> at once.
    let after_header = text.split_once('\n').map_or("", |(_, rest)| rest);
    assert!(
        after_header.starts_with("<bin size=\"2048\" codec=\"HEX\">"),
        "{text}"
    );
}

#[test]
fn a_convoy_reading_ulmsserver_follows_as_the_lockstep_run_does() {
    let followers = common::assert_devices_follow_as_lockstep(
        &["--lidar-via", "ulms"],
        &[
            "--followers",
            "3",
            "--preset",
            "thesis",
            "--seed",
            "1",
            "--json",
        ],
    );
    assert_eq!(followers.len(), 3);
}

/// An agent reading ulmsserver stops its robot when the server goes silent, and follows again
/// when it speaks; a dropped connection is made again. The serial URG's watchdog and reconnect.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_silent_or_dropped_ulmsserver_stops_the_robot_and_the_agent_comes_back() {
    use convoy_agent::runtime;
    use convoy_sim::devices::LidarVia;
    let world = common::two_robots_via(1.0, "ulms-silent", LidarVia::Ulms).await;
    let cfg = convoy_lab::virtual_convoy::agent_config(
        &world.endpoints()[1],
        false,
        convoy_proto::Preset::Thesis.params(),
    );
    assert!(matches!(
        cfg.lidar,
        Some(convoy_agent::lidar::LidarSource::Ulms(..))
    ));
    let (stop_tx, mut stop_rx) = tokio::sync::watch::channel(false);
    let agent = tokio::spawn(runtime::run(cfg, async move {
        let _ = stop_rx.changed().await;
    }));
    let command = || world.with_engine(|e| e.robots[1].command());
    let driving = || command().0 > 0.05;
    assert!(
        common::wait_for(Duration::from_secs(30), driving).await,
        "never drove"
    );
    world.mute_ulms(1, true);
    assert!(
        common::wait_for(Duration::from_secs(5), || command() == (0.0, 0.0)).await,
        "still driving with a silent ulmsserver"
    );
    // Stays stopped while blind, through 1.5 s of simulated time (past the watchdog).
    let blind_from = world.time_s();
    let mut moved = false;
    let passed = common::wait_for(Duration::from_secs(30), || {
        moved |= command() != (0.0, 0.0);
        world.time_s() - blind_from >= 1.5
    })
    .await;
    assert!(passed && !moved, "drove while ulmsserver was silent");
    world.mute_ulms(1, false);
    assert!(
        common::wait_for(Duration::from_secs(30), driving).await,
        "did not follow again after ulmsserver spoke"
    );
    world.drop_ulms_connections(1);
    assert!(
        common::wait_for(Duration::from_secs(5), || command() == (0.0, 0.0)).await,
        "still driving after the connection dropped"
    );
    assert!(
        common::wait_for(Duration::from_secs(30), driving).await,
        "did not reconnect"
    );
    let _ = stop_tx.send(true);
    let report = agent
        .await
        .unwrap_or_else(|e| panic!("{e}"))
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(report.lidar_losses >= 2, "{report:?}");
}
