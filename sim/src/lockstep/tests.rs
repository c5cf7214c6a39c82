//! Unit tests of the lockstep runner's use of the robots' own loops: a wall across the route
//! holds the leader through the guard its agent runs, and the line behind it stops untouched.

use convoy_proto::Preset;

use super::*;
use crate::scenario::{straight_route, straight_world};
use crate::world::Segment;

#[test]
fn a_wall_across_the_route_holds_the_leader_and_nothing_touches() {
    let mut world = straight_world(2);
    // Across the lane 4 m ahead of the leader (which starts at the origin, facing +x).
    world.walls.push(Segment::new(4.0, -1.0, 4.0, 1.0));
    let mut cfg = SimConfig::new(straight_route(0.3), 2, Preset::V2.params(), world);
    cfg.max_sim_s = 60.0;
    let out = run(&cfg, |_| {}).unwrap();
    let held_s = out
        .leader_held_s
        .expect("the leader's guard held it before the wall");
    assert!(held_s < 40.0, "held at {held_s} s");
    assert!(out.leader_guard.iter().any(|n| n.began));
    assert!(out.contacts.is_empty(), "{:?}", out.contacts);
    let leader = &out.run.robots[0];
    let last = leader.ground_truth.last().unwrap().pose.position();
    assert!(last.x < 4.0 - 0.05, "stopped at x = {:.3} m", last.x);
}

#[test]
fn without_the_guard_the_leader_drives_into_the_wall() {
    let mut world = straight_world(0);
    world.walls.push(Segment::new(4.0, -1.0, 4.0, 1.0));
    let mut params = Preset::V2.params();
    params.guard = None;
    let mut cfg = SimConfig::new(straight_route(0.3), 0, params, world);
    cfg.max_sim_s = 40.0;
    let out = run(&cfg, |_| {}).unwrap();
    assert!(out.leader_held_s.is_none());
    assert!(!out.contacts.is_empty(), "the check above is not vacuous");
}

#[test]
fn a_drive_without_a_newer_one_is_stopped_by_mrc_after_the_hold() {
    let cfg = SimConfig::new(
        straight_route(0.3),
        1,
        Preset::V2.params(),
        straight_world(1),
    );
    let mut engine = Engine::new(cfg.engine_config());
    engine.drive(1, 0.2, 0.2);
    let hold_ticks = (convoy_proto::smrcl::DEADMAN_HOLD_S / DT_S).round() as u64;
    let mut commanded = Vec::new();
    for _ in 0..hold_ticks + 5 {
        engine.step();
        commanded.push(engine.robots[1].command());
    }
    assert_eq!(commanded[0], (0.2, 0.2));
    assert_eq!(commanded[hold_ticks as usize - 2], (0.2, 0.2));
    assert_eq!(commanded.last(), Some(&(0.0, 0.0)), "{commanded:?}");
    // A newer drive flushes the pending zero; a stop is at once.
    engine.drive(1, 0.1, 0.1);
    engine.step();
    assert_eq!(engine.robots[1].command(), (0.1, 0.1));
    engine.stop(1);
    engine.step();
    assert_eq!(engine.robots[1].command(), (0.0, 0.0));
}
