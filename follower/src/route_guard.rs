//! The collision guard beneath the leader's route, pure: the route's wheel commands (from its
//! SMR-CL interpreter, every mrc sample) go through the limit the latest scan set, and each scan
//! checks the route's latest command. The leader's agent runs it on its LiDAR and mrc links;
//! the lockstep simulator runs the same code on its leader.

use convoy_proto::{FollowerParams, GuardNote, GuardParams, ScanView};

use crate::command::WheelCommand;
use crate::follower::body_of;
use crate::guard::{Body, Guard, capped};

/// The leader's guard between its route and its wheels.
#[derive(Debug, Clone)]
pub struct RouteGuard {
    guard: Guard,
    body: Body,
    /// None: the run's parameters turn the guard off.
    params: Option<GuardParams>,
    /// The route's latest wheel command, before the guard.
    wanted: WheelCommand,
    /// The LiDAR is away: the route is held at zero until it is back.
    blind: bool,
    /// Interventions of the guards of routes before the current one, and the latest.
    interventions_before: u64,
    last: Option<GuardNote>,
}

/// What a scan made of the route: the command to write at once while the guard holds the
/// route back (None: nothing to change), and the intervention it noted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Checked {
    pub command: Option<WheelCommand>,
    pub note: Option<GuardNote>,
}

impl RouteGuard {
    /// The guard the parameters describe.
    pub fn new(p: &FollowerParams) -> Self {
        let mut g = Self {
            guard: Guard::new(),
            body: Body::smr(),
            params: None,
            wanted: WheelCommand::STOP,
            blind: false,
            interventions_before: 0,
            last: None,
        };
        g.set_params(p);
        g
    }

    /// A run's parameters: its guard (none when they turn it off) and the robot's body.
    pub fn set_params(&mut self, p: &FollowerParams) {
        self.params = p.guard;
        self.body = body_of(p);
    }

    /// A new route: the guard starts afresh.
    pub fn restart(&mut self) {
        self.interventions_before += self.guard.interventions();
        self.guard = Guard::new();
        self.wanted = WheelCommand::STOP;
    }

    /// Interventions since the guard was made, and the latest.
    pub fn interventions(&self) -> (u64, Option<GuardNote>) {
        (
            self.interventions_before + self.guard.interventions(),
            self.last,
        )
    }

    /// The forward speed the route is held to until the next scan (None: not held).
    pub fn limit_mps(&self) -> Option<f64> {
        self.guard.limit_mps()
    }

    /// Whether the guard holds the route back now.
    pub fn holding(&self) -> bool {
        self.guard.limit_mps().is_some()
    }

    /// The route's command at robot time `t_s`, through the guard's limit: what to write.
    pub fn drive(&mut self, t_s: f64, wanted: WheelCommand) -> WheelCommand {
        self.wanted = wanted;
        let out = if self.blind {
            WheelCommand::STOP
        } else {
            capped(wanted, self.guard.limit_mps())
        };
        if self.params.is_some() {
            self.guard.commanded(t_s, out, &self.body);
        }
        out
    }

    /// A scan at robot time `t_s`, checked against the route's latest command.
    pub fn on_scan(&mut self, t_s: f64, scan: &ScanView<'_>) -> Checked {
        let Some(p) = self.params else {
            return Checked {
                command: None,
                note: None,
            };
        };
        let out = self.guard.check(t_s, scan, self.wanted, &p, &self.body);
        if let Some(n) = out.note {
            self.last = Some(n);
        }
        let act = out.note.is_some() || self.guard.limit_mps().is_some();
        Checked {
            command: act.then_some(out.command),
            note: out.note,
        }
    }

    /// The LiDAR went away (true) or is back: blind, the route is held at zero.
    pub fn set_blind(&mut self, blind: bool) {
        self.blind = blind;
    }
}

#[cfg(test)]
mod tests {
    use convoy_proto::{Preset, ScanGeometry};

    use super::*;

    /// A wall across the lane `x_m` ahead of the LiDAR, every beam within 60 degrees of ahead.
    fn wall_ranges(g: &ScanGeometry, x_m: f64) -> Vec<u32> {
        (0..g.count)
            .map(|i| {
                let a = g.angle_rad(i);
                if a.abs() < 60f64.to_radians() {
                    (x_m / a.cos() * 1000.0) as u32
                } else {
                    0
                }
            })
            .collect()
    }

    #[test]
    fn a_wall_ahead_holds_the_route_back_and_blind_holds_it_at_zero() {
        let g = ScanGeometry::urg04lx();
        let near = wall_ranges(&g, 0.08);
        let clear = vec![0; g.count];
        let mut rg = RouteGuard::new(&Preset::V2.params());
        let go = WheelCommand {
            left_mps: 0.3,
            right_mps: 0.3,
        };
        let empty = ScanView {
            geometry: &g,
            ranges_mm: &clear,
        };
        assert_eq!(rg.on_scan(0.0, &empty).command, None);
        let mut t = 0.0;
        for _ in 0..200 {
            assert_eq!(rg.drive(t, go), go, "nothing seen yet: the route drives");
            t += 0.01;
        }
        let view = ScanView {
            geometry: &g,
            ranges_mm: &near,
        };
        let checked = rg.on_scan(t, &view);
        let cmd = checked
            .command
            .expect("a wall 0.08 m ahead of the LiDAR at 0.3 m/s is held back");
        assert!(cmd.left_mps < 0.3, "{cmd:?}");
        assert!(checked.note.is_some_and(|n| n.began));
        assert!(rg.holding());
        let limited = rg.drive(t + 0.01, go);
        assert!(
            limited.left_mps < 0.3 && limited.left_mps >= 0.0,
            "{limited:?}"
        );
        assert_eq!(rg.interventions().0, 1);
        rg.set_blind(true);
        assert_eq!(rg.drive(t + 0.02, go), WheelCommand::STOP);
        rg.restart();
        assert_eq!(rg.interventions().0, 1, "a new route keeps the count");
    }

    #[test]
    fn without_a_guard_section_the_route_is_not_guarded() {
        let g = ScanGeometry::urg04lx();
        let near = wall_ranges(&g, 0.08);
        let mut p = Preset::V2.params();
        p.guard = None;
        let mut rg = RouteGuard::new(&p);
        let go = WheelCommand {
            left_mps: 0.3,
            right_mps: 0.3,
        };
        rg.drive(0.0, go);
        let view = ScanView {
            geometry: &g,
            ranges_mm: &near,
        };
        assert_eq!(rg.on_scan(0.1, &view).command, None);
        assert_eq!(rg.drive(0.11, go), go);
    }
}
