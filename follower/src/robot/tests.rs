//! Unit tests of the follower robot's loop: orders, parameter versions, the two blind stops,
//! the hold and the relayed speed's age, each event with its time passed in.

use convoy_proto::{FollowerParams, Pose2, ScanGeometry, ScanView};

use super::*;

/// A robot ahead: beams within 8 degrees of straight ahead at 0.5 m, nothing elsewhere.
fn ahead_ranges(g: &ScanGeometry) -> Vec<u32> {
    (0..g.count)
        .map(|i| {
            if g.angle_rad(i).abs() < 8f64.to_radians() {
                500
            } else {
                0
            }
        })
        .collect()
}

fn scan_at<'a>(g: &'a ScanGeometry, ranges: &'a [u32], t_s: f64, host_s: f64) -> ScanIn<'a> {
    ScanIn {
        time_s: t_s,
        received_host_s: host_s,
        pose: Pose2::default(),
        scan: ScanView {
            geometry: g,
            ranges_mm: ranges,
        },
    }
}

fn start(run: &str, version: u32, resume: bool) -> Start {
    Start {
        run: run.into(),
        version,
        params: FollowerParams::thesis(),
        resume,
    }
}

#[test]
fn outside_a_run_a_scan_drives_nothing() {
    let g = ScanGeometry::urg04lx();
    let r = ahead_ranges(&g);
    let mut lp = RobotLoop::new(FollowerParams::thesis());
    assert!(lp.on_scan(scan_at(&g, &r, 1.0, 1.0)).is_none());
    let acts = lp.on_start(start("r1", 1, false));
    assert_eq!(
        acts,
        vec![
            Action::ResetOdometry,
            Action::Started {
                run: "r1".into(),
                version: 1,
                resume: false
            },
            Action::CurrentRun(Some("r1".into())),
            Action::Ack {
                run: "r1".into(),
                version: 1
            },
        ]
    );
    let s = lp
        .on_scan(scan_at(&g, &r, 1.1, 1.1))
        .expect("in a run, a step");
    assert!(s.fresh);
    assert_eq!(s.version, 1);
    assert!(!lp.on_scan(scan_at(&g, &r, 1.2, 1.2)).unwrap().fresh);
}

#[test]
fn only_newer_parameter_versions_apply_and_other_runs_are_ignored() {
    let mut lp = RobotLoop::new(FollowerParams::thesis());
    lp.on_start(start("r1", 1, false));
    let mut p = FollowerParams::thesis();
    p.range_max_m = 0.8;
    assert_eq!(
        lp.on_params("r1".into(), 3, p.clone()),
        vec![Action::Ack {
            run: "r1".into(),
            version: 3
        }]
    );
    assert!((lp.params().range_max_m - 0.8).abs() < 1e-12);
    // Version 2 overtaken on the way by 3: ignored, said so.
    assert_eq!(
        lp.on_params("r1".into(), 2, FollowerParams::thesis()),
        vec![Action::Stale {
            run: "r1".into(),
            version: 2,
            in_force: 3
        }]
    );
    assert!(lp.on_params("r1".into(), 3, p).is_empty());
    assert!(
        lp.on_params("other".into(), 9, FollowerParams::thesis())
            .is_empty()
    );
    assert_eq!(lp.run().unwrap().version, 3);
    // A resume of the same run keeps the version in force; a new run counts afresh.
    assert!(
        !lp.on_start(start("r1", 3, true))
            .iter()
            .any(|a| matches!(a, Action::Ack { .. } | Action::ResetOdometry))
    );
    let acts = lp.on_start(start("r2", 1, false));
    assert!(acts.contains(&Action::EndRun("r1".into())));
    assert!(acts.contains(&Action::Ack {
        run: "r2".into(),
        version: 1
    }));
}

#[test]
fn scans_that_stop_coming_stop_the_robot_once_on_either_clock() {
    let g = ScanGeometry::urg04lx();
    let r = ahead_ranges(&g);
    let mut lp = RobotLoop::following("local", FollowerParams::thesis());
    // Nothing seen yet: nothing to time out.
    assert_eq!(lp.on_odometry(5.0), None);
    assert_eq!(lp.on_tick(5.0), None);
    lp.on_scan(scan_at(&g, &r, 10.0, 100.0));
    assert_eq!(lp.on_odometry(10.0 + LIDAR_TIMEOUT_S - 0.01), None);
    assert_eq!(
        lp.on_odometry(10.0 + LIDAR_TIMEOUT_S + 0.01),
        Some(Action::Stop(StopCause::Blind))
    );
    // Once: the stop is not repeated until a scan comes back.
    assert_eq!(lp.on_odometry(11.0), None);
    assert_eq!(lp.on_tick(100.0 + HOST_SCAN_TIMEOUT_S + 0.1), None);
    lp.on_scan(scan_at(&g, &r, 11.0, 101.0));
    // The robot's clock stalled (mrc gone): the host's clock stops it.
    assert_eq!(lp.on_tick(101.0 + HOST_SCAN_TIMEOUT_S - 0.01), None);
    assert_eq!(
        lp.on_tick(101.0 + HOST_SCAN_TIMEOUT_S + 0.01),
        Some(Action::Stop(StopCause::Blind))
    );
    lp.on_scan(scan_at(&g, &r, 12.0, 102.0));
    assert_eq!(lp.on_lidar_lost(), Some(Action::Stop(StopCause::Blind)));
    assert_eq!(lp.on_lidar_lost(), None);
    assert_eq!(lp.lidar_counts(), (3, 2));
}

#[test]
fn a_held_run_stands_and_a_release_drives_again() {
    let g = ScanGeometry::urg04lx();
    let r = ahead_ranges(&g);
    let mut lp = RobotLoop::new(FollowerParams::thesis());
    lp.on_start(start("r1", 1, false));
    assert!(lp.on_hold("other".into(), true).is_empty());
    assert_eq!(
        lp.on_hold("r1".into(), true),
        vec![
            Action::Stop(StopCause::Held),
            Action::Hold {
                run: "r1".into(),
                on: true
            }
        ]
    );
    let mut t = 1.0;
    for _ in 0..20 {
        let s = lp.on_scan(scan_at(&g, &r, t, t)).unwrap();
        assert_eq!(s.command, WheelCommand::STOP);
        t += 0.1;
    }
    lp.on_hold("r1".into(), false);
    let s = lp.on_scan(scan_at(&g, &r, t, t)).unwrap();
    assert!(s.command.left_mps > 0.0, "released: {:?}", s.command);
}

#[test]
fn a_relayed_speed_is_dated_on_the_scans_clock_by_its_age_on_the_hosts() {
    let g = ScanGeometry::urg04lx();
    let r = ahead_ranges(&g);
    let mut lp = RobotLoop::following("local", FollowerParams::thesis());
    assert!(
        lp.on_scan(scan_at(&g, &r, 50.0, 1000.0))
            .unwrap()
            .relayed
            .is_none()
    );
    lp.on_ahead_speed(0.2, true, 1000.03);
    // The scan arrived 0.07 s after the speed: the speed is 0.07 s older than the scan.
    let s = lp.on_scan(scan_at(&g, &r, 50.1, 1000.1)).unwrap();
    let rel = s.relayed.unwrap();
    assert!((rel.received_s - (50.1 - 0.07)).abs() < 1e-9, "{rel:?}");
    assert!(rel.commanded);
    // A speed that arrived after the scan was received is not dated after the scan.
    lp.on_ahead_speed(0.3, false, 1000.25);
    let s = lp.on_scan(scan_at(&g, &r, 50.2, 1000.2)).unwrap();
    assert!((s.relayed.unwrap().received_s - 50.2).abs() < 1e-12);
    // A new run forgets the old run's relay.
    lp.on_start(start("r2", 1, false));
    assert!(
        lp.on_scan(scan_at(&g, &r, 50.3, 1000.3))
            .unwrap()
            .relayed
            .is_none()
    );
}

#[test]
fn an_estop_and_a_stop_end_the_run_for_the_robot() {
    let mut lp = RobotLoop::new(FollowerParams::thesis());
    assert!(lp.on_stop("r1".into()).is_empty());
    lp.on_start(start("r1", 1, false));
    assert!(lp.on_stop("other".into()).is_empty());
    assert_eq!(
        lp.on_stop("r1".into()),
        vec![
            Action::Stop(StopCause::RunStopped),
            Action::CurrentRun(None),
            Action::EndRun("r1".into()),
            Action::Stopped { run: "r1".into() },
        ]
    );
    assert!(lp.run().is_none());
    lp.on_start(start("r2", 1, false));
    let acts = lp.on_estop();
    assert_eq!(acts[0], Action::Stop(StopCause::Estop));
    assert!(matches!(
        &acts[2],
        Action::Event { run: Some(r), kind: EventKind::Estop, .. } if r.run == "r2"
    ));
    assert_eq!(acts.last(), Some(&Action::EndRun("r2".into())));
    // Outside a run an e-stop still stops the robot, and ends nothing.
    let acts = lp.on_estop();
    assert_eq!(acts[0], Action::Stop(StopCause::Estop));
    assert!(!acts.iter().any(|a| matches!(a, Action::EndRun(_))));
}
