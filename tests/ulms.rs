//! The lab's laser server as the LiDAR source: the virtual ulmsserver answers a plain TCP
//! client as protocols.md describes it (pose and hex `<bin>`, ten times a second, or once), and
//! a whole convoy reading it through `--lidar ulms:HOST:PORT` follows as the lockstep run does.

mod common;

use std::time::{Duration, Instant};

use convoy_proto::ulms::{PUSH_REQUEST, UlmsDecoder, UlmsScan};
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
    sock.write_all(format!("{PUSH_REQUEST}\n").as_bytes())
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
    once.write_all(b"scanget\n")
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(read_scans(&mut once, 1).await.len(), 1);
    let mut buf = [0u8; 64];
    let more = tokio::time::timeout(Duration::from_millis(400), once.read(&mut buf)).await;
    assert!(more.is_err(), "a second scan came after a single scanget");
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
    let cfg = convoy_wiring::virtual_convoy::agent_config(
        &world.endpoints()[1],
        false,
        convoy_proto::Preset::Thesis.params(),
    );
    assert!(matches!(
        cfg.lidar,
        Some(convoy_agent::lidar::LidarSource::Ulms(_))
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
