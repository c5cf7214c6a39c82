//! A follower robot's loop as a pure state machine: one method per event (a scan, an odometry
//! sample, an order, the LiDAR lost, a watchdog tick), each given its time and returning what
//! to do; the agent's runner does the I/O on the robot and the lockstep simulator drives the
//! same machine, so the simulator's figures come from the robot's code.
//!
//! Two clocks come in: the robot's (mrc's odometry clock, which scans are mapped onto) and the
//! host's (a monotonic clock of the machine the loop runs on, on which relayed speeds arrive).
//! The simulator passes its simulated time for both.

use convoy_proto::wire::EventKind;
use convoy_proto::{FollowerParams, FollowerRecord, GuardNote, Pose2, ScanView};

use crate::command::{Relayed, WheelCommand};
use crate::follower::Follower;
use crate::versions::{Offer, VersionGate};

/// The LiDAR is considered lost after this long without a scan (robot clock, s).
pub const LIDAR_TIMEOUT_S: f64 = 0.3;
/// Without the robot's clock moving (its odometry stream gone), the robot is stopped after this
/// long without a scan on the host's clock (s).
pub const HOST_SCAN_TIMEOUT_S: f64 = 1.0;

/// The run a robot is in and the parameter version in force.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunTag {
    pub run: String,
    pub version: u32,
}

/// An order to start (or resume) a run with its parameters.
#[derive(Debug, Clone)]
pub struct Start {
    pub run: String,
    pub version: u32,
    pub params: FollowerParams,
    /// A resume keeps the odometry, and, in the same run, the follower's state.
    pub resume: bool,
}

/// One scan, as the loop is given it.
#[derive(Debug, Clone, Copy)]
pub struct ScanIn<'a> {
    /// When the scan was taken, robot clock.
    pub time_s: f64,
    /// When it arrived, host clock.
    pub received_host_s: f64,
    /// The odometry pose at `time_s`.
    pub pose: Pose2,
    pub scan: ScanView<'a>,
}

/// A control step of a robot in a run: the command to write at once, and what to record.
#[derive(Debug, Clone)]
pub struct Stepped {
    pub command: WheelCommand,
    pub record: FollowerRecord,
    /// The robot ahead's speed as the step was given it (on the robot clock).
    pub relayed: Option<Relayed>,
    /// The follower was started afresh before this step.
    pub fresh: bool,
    /// The parameter version the step ran under (the run is [`RobotLoop::run`]'s; not copied
    /// per scan).
    pub version: u32,
    /// The collision guard began an intervention at this step.
    pub guard_began: Option<GuardNote>,
}

/// Why the robot is to stop now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopCause {
    /// No scans: it cannot see what it follows.
    Blind,
    /// Its run was stopped.
    RunStopped,
    /// An emergency stop.
    Estop,
    /// Its run is held.
    Held,
}

/// What the runner is to do after an event, in order.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Stop the wheels now.
    Stop(StopCause),
    /// Zero the odometry (a fresh run).
    ResetOdometry,
    /// This robot's part in the run is over (say where its records end).
    EndRun(String),
    /// The run records now belong to (None: none).
    CurrentRun(Option<String>),
    /// A run started or resumed.
    Started {
        run: String,
        version: u32,
        resume: bool,
    },
    /// A parameter version applied: acknowledge it.
    Ack { run: String, version: u32 },
    /// A parameter version older than the one in force arrived and was ignored.
    Stale {
        run: String,
        version: u32,
        in_force: u32,
    },
    /// Tell the server the robot stopped for the run's stop.
    Stopped { run: String },
    /// An event to record, in the run it names (or without one).
    Event {
        run: Option<RunTag>,
        kind: EventKind,
        detail: String,
    },
    /// The run's hold was set (true) or released.
    Hold { run: String, on: bool },
}

/// The robot ahead's speed as last relayed, and when it arrived (host clock).
#[derive(Debug, Clone, Copy)]
struct Ahead {
    speed_mps: f64,
    commanded: bool,
    at_host_s: f64,
}

/// One follower robot's decisions between events.
#[derive(Debug, Clone)]
pub struct RobotLoop {
    run: Option<RunTag>,
    params: FollowerParams,
    versions: VersionGate,
    follower: Follower,
    /// Started afresh and not stepped since (the next step's record says so).
    fresh: bool,
    last_scan_robot_s: Option<f64>,
    last_scan_host_s: Option<f64>,
    /// Stopped for want of scans, and no scan since.
    stopped_blind: bool,
    held: bool,
    ahead: Option<Ahead>,
    /// Guard interventions of the followers started before the current one, and the latest.
    guard_before: u64,
    guard_last: Option<GuardNote>,
    lidar_stops: u32,
    lidar_losses: u32,
}

impl RobotLoop {
    /// A robot outside any run, with the parameters it starts with.
    pub fn new(params: FollowerParams) -> Self {
        Self {
            run: None,
            params,
            versions: VersionGate::default(),
            follower: Follower::new(),
            fresh: true,
            last_scan_robot_s: None,
            last_scan_host_s: None,
            stopped_blind: false,
            held: false,
            ahead: None,
            guard_before: 0,
            guard_last: None,
            lidar_stops: 0,
            lidar_losses: 0,
        }
    }

    /// A robot that follows at once (without a server): in run `run` at version 0.
    pub fn following(run: &str, params: FollowerParams) -> Self {
        let mut lp = Self::new(params);
        lp.run = Some(RunTag {
            run: run.to_string(),
            version: 0,
        });
        lp
    }

    fn in_run(&self, run: &str) -> bool {
        self.run.as_ref().is_some_and(|r| r.run == run)
    }

    pub fn run(&self) -> Option<&RunTag> {
        self.run.as_ref()
    }

    pub fn params(&self) -> &FollowerParams {
        &self.params
    }

    pub fn follower(&self) -> &Follower {
        &self.follower
    }

    /// The run is held: the robot stands until released.
    pub fn held(&self) -> bool {
        self.held
    }

    /// Guard interventions since the loop began, and the latest.
    pub fn guard_summary(&self) -> (u64, Option<GuardNote>) {
        (
            self.guard_before + self.follower.guard_interventions(),
            self.guard_last,
        )
    }

    /// Times the robot was stopped for want of scans, and times the LiDAR went away.
    pub fn lidar_counts(&self) -> (u32, u32) {
        (self.lidar_stops, self.lidar_losses)
    }

    /// Stops the robot once for want of scans.
    fn stop_blind(&mut self) -> Option<Action> {
        if self.stopped_blind {
            return None;
        }
        self.lidar_stops += 1;
        self.stopped_blind = true;
        Some(Action::Stop(StopCause::Blind))
    }

    /// A scan: one control step when in a run (None outside one: the robot stays put).
    pub fn on_scan(&mut self, s: ScanIn<'_>) -> Option<Stepped> {
        self.last_scan_robot_s = Some(s.time_s);
        self.last_scan_host_s = Some(s.received_host_s);
        self.stopped_blind = false;
        let version = self.run.as_ref()?.version;
        // On the scan's clock: it arrived this long before the scan did.
        let relayed = self.ahead.map(|a| Relayed {
            speed_mps: a.speed_mps,
            commanded: a.commanded,
            received_s: s.time_s - (s.received_host_s - a.at_host_s).max(0.0),
        });
        let (command, record) =
            self.follower
                .step(s.time_s, &s.scan, s.pose, &self.params, relayed);
        // Held with its run, the robot stands (the follower keeps tracking for the release).
        let command = if self.held {
            WheelCommand::STOP
        } else {
            command
        };
        let guard_began = record.guard.filter(|n| n.began);
        if let Some(note) = record.guard {
            self.guard_last = Some(note);
        }
        Some(Stepped {
            command,
            record,
            relayed,
            fresh: std::mem::take(&mut self.fresh),
            version,
            guard_began,
        })
    }

    /// An odometry sample at `time_s` (robot clock): scans that stopped coming stop the robot.
    pub fn on_odometry(&mut self, time_s: f64) -> Option<Action> {
        let blind = self
            .last_scan_robot_s
            .is_some_and(|t| time_s - t > LIDAR_TIMEOUT_S);
        if blind { self.stop_blind() } else { None }
    }

    /// The watchdog at `host_s`: no scans on the host's clock stops the robot.
    pub fn on_tick(&mut self, host_s: f64) -> Option<Action> {
        let blind = self
            .last_scan_host_s
            .is_some_and(|t| host_s - t > HOST_SCAN_TIMEOUT_S);
        if blind { self.stop_blind() } else { None }
    }

    /// The LiDAR went away: the robot stops (once) until it is back.
    pub fn on_lidar_lost(&mut self) -> Option<Action> {
        self.lidar_losses += 1;
        self.stop_blind()
    }

    /// The robot ahead's speed relayed by the server, arrived at `host_s`.
    pub fn on_ahead_speed(&mut self, speed_mps: f64, commanded: bool, host_s: f64) {
        self.ahead = Some(Ahead {
            speed_mps,
            commanded,
            at_host_s: host_s,
        });
    }

    /// A run starts or resumes.
    pub fn on_start(&mut self, s: Start) -> Vec<Action> {
        let mut out = Vec::new();
        if !s.resume {
            out.push(Action::ResetOdometry);
        }
        let same_run = self.in_run(&s.run);
        if let Some(old) = self.run.as_ref().filter(|_| !same_run) {
            out.push(Action::EndRun(old.run.clone()));
        }
        if !(s.resume && same_run) {
            self.versions.clear();
            self.held = false;
            self.guard_before += self.follower.guard_interventions();
            self.follower = Follower::new();
            self.fresh = true;
            self.ahead = None;
        }
        out.push(Action::Started {
            run: s.run.clone(),
            version: s.version,
            resume: s.resume,
        });
        self.run = Some(RunTag {
            run: s.run.clone(),
            version: s.version,
        });
        out.push(Action::CurrentRun(Some(s.run.clone())));
        self.offer_params(s.run, s.version, s.params, &mut out);
        out
    }

    /// A parameter version pushed for `run` (ignored unless it is the current run).
    pub fn on_params(&mut self, run: String, version: u32, params: FollowerParams) -> Vec<Action> {
        let mut out = Vec::new();
        if self.in_run(&run) {
            self.offer_params(run, version, params, &mut out);
        }
        out
    }

    /// Applied between two control steps (the next scan uses the whole new set) if newer than
    /// the version in force, and acknowledged once.
    fn offer_params(
        &mut self,
        run: String,
        version: u32,
        params: FollowerParams,
        out: &mut Vec<Action>,
    ) {
        match self.versions.offer(version) {
            Offer::Apply => {
                self.params = params;
                if let Some(r) = &mut self.run {
                    r.version = version;
                }
                out.push(Action::Ack { run, version });
            }
            Offer::Repeat => {}
            Offer::Stale { in_force } => out.push(Action::Stale {
                run,
                version,
                in_force,
            }),
        }
    }

    /// The server stops `run` (ignored unless it is the current run).
    pub fn on_stop(&mut self, run: String) -> Vec<Action> {
        if !self.in_run(&run) {
            return Vec::new();
        }
        self.run = None;
        vec![
            Action::Stop(StopCause::RunStopped),
            Action::CurrentRun(None),
            Action::EndRun(run.clone()),
            Action::Stopped { run },
        ]
    }

    /// An emergency stop: the robot stops and its run is over for it.
    pub fn on_estop(&mut self) -> Vec<Action> {
        let run = self.run.take();
        let mut out = vec![
            Action::Stop(StopCause::Estop),
            Action::CurrentRun(None),
            Action::Event {
                run: run.clone(),
                kind: EventKind::Estop,
                detail: "motorcmds 0 0, flushcmds".into(),
            },
        ];
        if let Some(r) = run {
            out.push(Action::EndRun(r.run));
        }
        out
    }

    /// The server holds (`on`) or releases `run`.
    pub fn on_hold(&mut self, run: String, on: bool) -> Vec<Action> {
        if !self.in_run(&run) {
            return Vec::new();
        }
        self.held = on;
        let mut out = Vec::new();
        if on {
            out.push(Action::Stop(StopCause::Held));
        }
        out.push(Action::Hold { run, on });
        out
    }
}

#[cfg(test)]
mod tests;
