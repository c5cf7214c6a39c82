//! The whole convoy over the virtual devices (one real agent per robot on a PTY and TCP)
//! follows as the lockstep simulation does. A test binary of its own, so that no other test's
//! robots share the machine with it. It runs at real time, the robots' own pace: at twice
//! real time, on a machine whose two cores were pinned by busy loops, a starved agent lost
//! its robot ahead and collided about one run in ten (scripts/stress-test.sh).

use crate::common;

use common::f;

#[test]
fn convoy_over_devices_matches_lockstep() {
    let followers = common::assert_devices_follow_as_lockstep(
        &["--time-scale", "1"],
        &[
            "--route",
            "thesis",
            "--followers",
            "3",
            "--preset",
            "thesis",
            "--seed",
            "3",
            "--json",
        ],
    );
    assert_eq!(followers.len(), 3);
    for a in &followers {
        assert!(f(a, &["latency_ms", "p99"]) >= 0.0);
        assert!(a["dropped_frames"].as_u64().is_some(), "{a}");
    }
}
