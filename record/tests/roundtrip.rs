//! A recording written as MCAP reads back to the same raw inputs, records, odometry and
//! operator commands.

use convoy_proto::wire::{EventKind, OdometryRecord, Role, TeleopRecord};
use convoy_proto::{FollowerParams, FollowerRecord, Pose2, RangesMm, ScanGeometry, ScanRecord};
use convoy_record::{ParamVersion, RecordedEvent, Recording, RobotRecording, TruePose, Versioned};

fn robot(id: &str, k: u64) -> RobotRecording {
    let time = |i: u64| 1_797_000_000.0 + i as f64 * 0.1 + k as f64 * 1e-4;
    RobotRecording {
        id: id.into(),
        role: Some(if k == 0 { Role::Leader } else { Role::Follower }),
        to_log_clock_s: -0.25,
        world_from_odom: Pose2::new(-0.6 * k as f64, 0.0, 0.0),
        scans: (0..30)
            .map(|i| Versioned {
                seq: i,
                param_version: 1 + u32::from(i > 20),
                value: ScanRecord {
                    time_s: time(i),
                    sensor_ms: 1000 + i as u32 * 100,
                    host_time_s: time(i) + 0.003,
                    geometry: ScanGeometry::urg04lx(),
                    ranges_mm: RangesMm((0..682).map(|b| (b * 7 + i as u32) % 5600).collect()),
                    pose: Pose2::new(0.01 * i as f64, 0.0, 0.001),
                    relayed: None,
                    fresh: i == 0,
                },
            })
            .collect(),
        steps: (0..30)
            .map(|i| Versioned {
                seq: i,
                param_version: 1,
                value: FollowerRecord {
                    time_s: time(i),
                    distance_m: 0.5,
                    velocity_cmd_mps: 0.1 + 1e-9 * i as f64,
                    ..FollowerRecord::default()
                },
            })
            .collect(),
        // Not a whole number of ten-sample messages: the last one holds the rest.
        odometry: (0..303)
            .map(|i| OdometryRecord {
                time_s: 1_797_000_000.0 + i as f64 * 0.01,
                pose: Pose2::new(0.001 * i as f64, 0.0, 0.0),
                velocity_mps: 0.1,
            })
            .collect(),
        ground_truth: (0..27)
            .map(|i| TruePose {
                time_s: 1_797_000_000.0 + i as f64 * 0.01,
                pose: Pose2::new(0.001 * i as f64, 0.5, 0.1),
            })
            .collect(),
        // The leader driven by hand: the operator's commands, the first before any odometry.
        teleop: if k == 0 {
            (0..40)
                .map(|i| Versioned {
                    seq: i,
                    param_version: 1,
                    value: TeleopRecord {
                        time_s: 1_797_000_000.0 + i as f64 / 15.0 + 0.0123,
                        robot_time_s: (i > 0).then(|| 1_797_000_000.0 + i as f64 / 15.0),
                        v_mps: if i % 10 == 9 { 0.0 } else { 0.3 },
                        omega_rad_s: -1.0 + i as f64 * 0.05,
                        by: "bob".into(),
                    },
                })
                .collect()
        } else {
            Vec::new()
        },
    }
}

#[test]
fn what_is_written_reads_back_exactly() {
    let mut rec = Recording::new("run-1".into(), "fwd 1".into());
    rec.robots = vec![robot("smr11", 0), robot("smr8", 1)];
    rec.params = vec![ParamVersion {
        version: 1,
        robot: None,
        time_s: 1_797_000_000.0,
        params: FollowerParams::thesis(),
    }];
    rec.events = vec![RecordedEvent {
        time_s: 1_797_000_001.0,
        robot: Some("smr8".into()),
        kind: EventKind::Estop,
        detail: "test".into(),
    }];
    let bytes = convoy_record::mcap_out::write(&rec, std::io::Cursor::new(Vec::new()))
        .map(std::io::Cursor::into_inner)
        .unwrap_or_else(|e| panic!("{e}"));
    let back = convoy_record::mcap_in::read(&bytes).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(back, rec);
}

#[test]
fn garbage_is_refused_with_a_reason() {
    for bytes in [&b""[..], b"not an mcap at all", b"\x89MCAP0\r\n"] {
        let e = convoy_record::mcap_in::read(bytes).map(|_| ());
        assert!(e.is_err(), "{bytes:?}");
    }
}

/// An MCAP of a one-leader run with `messages` (JSON, one a 10 ms) on `topic`, written by
/// hand as files from before were.
fn leader_file(topic: &str, messages: &[Vec<u8>]) -> Vec<u8> {
    let mut rec = Recording::new("run-old".into(), "fwd 1".into());
    rec.robots = vec![RobotRecording {
        id: "smr11".into(),
        role: Some(Role::Leader),
        ..RobotRecording::default()
    }];
    let info = serde_json::to_string(&rec.info()).unwrap_or_else(|e| panic!("{e}"));
    let mut w =
        mcap::Writer::new(std::io::Cursor::new(Vec::new())).unwrap_or_else(|e| panic!("{e}"));
    w.write_metadata(&mcap::records::Metadata {
        name: "convoy".into(),
        metadata: std::collections::BTreeMap::from([("run".to_string(), info)]),
    })
    .unwrap_or_else(|e| panic!("{e}"));
    let schema = w
        .add_schema("Old", "jsonschema", b"{}")
        .unwrap_or_else(|e| panic!("{e}"));
    let channel = w
        .add_channel(schema, topic, "json", &Default::default())
        .unwrap_or_else(|e| panic!("{e}"));
    for (i, data) in messages.iter().enumerate() {
        let t = 10_000_000_000 + i as u64 * 10_000_000;
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: i as u32,
            log_time: t,
            publish_time: t,
        };
        w.write_to_known_channel(&header, data)
            .unwrap_or_else(|e| panic!("{e}"));
    }
    w.finish().unwrap_or_else(|e| panic!("{e}"));
    w.into_inner().into_inner()
}

fn old_odometry() -> Vec<OdometryRecord> {
    (0..20)
        .map(|i| OdometryRecord {
            time_s: 10.0 + f64::from(i) * 0.01,
            pose: Pose2::new(0.001 * f64::from(i), 0.0, 0.0),
            velocity_mps: 0.1,
        })
        .collect()
}

fn json(value: &impl serde::Serialize) -> Vec<u8> {
    serde_json::to_vec(value).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn odometry_written_one_sample_a_message_as_before_reads_back() {
    let odometry = old_odometry();
    let messages: Vec<Vec<u8>> = odometry.iter().map(json).collect();
    let bytes = leader_file("/smr11/odometry", &messages);
    let back = convoy_record::mcap_in::read(&bytes).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(back.robots[0].odometry, odometry);
}

#[test]
fn odometry_and_truth_written_ten_samples_a_list_as_before_read_back() {
    let odometry = old_odometry();
    let messages: Vec<Vec<u8>> = odometry
        .chunks(10)
        .map(|c| json(&serde_json::json!({ "samples": c })))
        .collect();
    let bytes = leader_file("/smr11/odometry", &messages);
    let back = convoy_record::mcap_in::read(&bytes).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(back.robots[0].odometry, odometry);
    let counts = convoy_record::mcap_in::sample_counts(&bytes).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(counts.get("/smr11/odometry"), Some(&20));

    let truth: Vec<TruePose> = odometry
        .iter()
        .map(|o| TruePose {
            time_s: o.time_s,
            pose: o.pose,
        })
        .collect();
    let messages: Vec<Vec<u8>> = truth
        .chunks(10)
        .map(|c| json(&serde_json::json!({ "samples": c })))
        .collect();
    let bytes = leader_file("/smr11/ground_truth", &messages);
    let back = convoy_record::mcap_in::read(&bytes).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(back.robots[0].ground_truth, truth);
}

#[test]
fn columns_of_different_lengths_are_refused_with_the_topic() {
    let mut columns = convoy_record::OdometryColumns::from_samples(&old_odometry());
    columns.velocity_mps.pop();
    let bytes = leader_file("/smr11/odometry", &[json(&columns)]);
    let e = convoy_record::mcap_in::read(&bytes).map(|_| ());
    let Err(e) = e else {
        panic!("columns of 20 and 19 samples read back")
    };
    assert!(e.to_string().contains("/smr11/odometry"), "{e}");
}
