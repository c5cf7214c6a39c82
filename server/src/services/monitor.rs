//! Watches the hall every [`EVERY`]: the alarm conditions of each robot and of the hall go
//! through [`crate::rules::alarms`]; a raised, cleared or acknowledged alarm is an event (the run's
//! events.jsonl, or the hall's), a log line and a live message.

use std::collections::{HashMap, HashSet, VecDeque};
use std::time::Duration;

use convoy_proto::FollowerState;
use convoy_proto::clock::unix_now_s;
use convoy_proto::wire::{EventKind, Role};

use crate::model::LiveMsg;
use crate::rules::alarms::{
    Alarm, AlarmKind, Change, Condition, LIDAR_LOST_S, LINK_SILENT_S, SPOOL_GROWING_RECORDS,
};
use crate::state::Shared;
use crate::store::EventRow;

/// How often the conditions are looked at.
pub const EVERY: Duration = Duration::from_millis(250);
/// A spool is compared with itself this long ago.
const SPOOL_WINDOW_S: f64 = 5.0;

/// The alarm conditions now. `spools` keeps each robot's recent spool depths.
fn conditions(
    s: &Shared,
    spools: &mut HashMap<String, VecDeque<(f64, u64)>>,
    now_s: f64,
) -> Vec<Condition> {
    let running: HashMap<String, Vec<String>> =
        s.running.lock().map(|r| r.clone()).unwrap_or_default();
    // Sets, not scans: a hall of a thousand robots in runs made these a million comparisons.
    let in_runs: HashSet<&str> = running.values().flatten().map(String::as_str).collect();
    let mut out = Vec::new();
    let mut seen = HashSet::new();
    let on = |kind, robot: &str, detail: String| Condition {
        kind,
        robot: Some(robot.to_string()),
        detail,
    };
    for r in s.hub.snapshot() {
        seen.insert(r.id.clone());
        if r.link_age_s > LINK_SILENT_S {
            out.push(on(
                AlarmKind::LinkSilent,
                &r.id,
                format!("nothing from its agent for {:.1} s", r.link_age_s),
            ));
        } else if r.role == Role::Follower && r.telemetry_age_s > LIDAR_LOST_S {
            out.push(on(
                AlarmKind::LidarLost,
                &r.id,
                "link alive, but no scan for over 1 s".into(),
            ));
        }
        if let Some(t) = r.telemetry {
            if in_runs.contains(r.id.as_str()) {
                match t.state {
                    FollowerState::Fallback => out.push(on(
                        AlarmKind::Fallback,
                        &r.id,
                        "robot ahead unseen: extrapolating".into(),
                    )),
                    FollowerState::Lost => out.push(on(
                        AlarmKind::LostTrack,
                        &r.id,
                        "robot ahead lost: stopped".into(),
                    )),
                    _ => {}
                }
            }
            if t.guard_holding {
                let what = t.guard_last.map_or_else(
                    || "its collision guard holds it back".to_string(),
                    |n| n.describe(),
                );
                out.push(on(AlarmKind::Guard, &r.id, what));
            }
            let history = spools.entry(r.id.clone()).or_default();
            history.push_back((now_s, t.spool_records));
            while history
                .front()
                .is_some_and(|(at, _)| now_s - at > SPOOL_WINDOW_S)
            {
                history.pop_front();
            }
            let before = history.front().map_or(0, |(_, n)| *n);
            // A robot whose clock runs k times the wall's writes k times the records: its
            // in-flight spool is k times as large before anything is wrong.
            let limit =
                SPOOL_GROWING_RECORDS as f64 * crate::rules::intake::held_clock_rate(t.clock_rate);
            if t.spool_records as f64 > limit && t.spool_records > before {
                out.push(on(
                    AlarmKind::SpoolGrowing,
                    &r.id,
                    format!(
                        "{} records unacknowledged, {before} 5 s ago",
                        t.spool_records
                    ),
                ));
            }
        }
    }
    for (run, order) in &running {
        for robot in order.iter().filter(|r| !seen.contains(r.as_str())) {
            out.push(on(
                AlarmKind::LinkSilent,
                robot,
                format!("offline during run {run}"),
            ));
        }
    }
    for run in running.keys() {
        if let Some(h) = s.holds.get(run) {
            out.push(on(
                AlarmKind::Held,
                &h.robot,
                format!("run {run} held: {} stopped ({})", h.robot, h.cause),
            ));
        }
    }
    if let Some(latch) = s.estop.get() {
        out.push(Condition {
            kind: AlarmKind::Estop,
            robot: None,
            detail: latch.describe(),
        });
    }
    out
}

/// The running run `robot` is in, for the alarm's event.
fn run_of(s: &Shared, robot: Option<&str>) -> Option<String> {
    let robot = robot?;
    let running = s.running.lock().ok()?;
    running
        .iter()
        .find(|(_, order)| order.iter().any(|r| r == robot))
        .map(|(id, _)| id.clone())
}

/// An alarm's change, recorded: an event of its run (or the hall's), a log line, a live message.
pub async fn record(s: &Shared, what: &str, a: &Alarm) {
    let robot = a.robot.as_deref().unwrap_or("hall");
    match what {
        "raised" => {
            tracing::warn!(alarm = a.kind.as_str(), id = a.id, robot, detail = %a.detail, "alarm raised")
        }
        _ => tracing::info!(
            alarm = a.kind.as_str(),
            id = a.id,
            robot,
            by = a.acked_by.as_deref().unwrap_or(""),
            "alarm {what}"
        ),
    }
    let mut event = EventRow::new(
        run_of(s, a.robot.as_deref()),
        EventKind::Alarm,
        format!("{what} {} #{}: {}", a.kind.as_str(), a.id, a.detail),
    );
    if let Some(r) = &a.robot {
        event = event.robot(r.clone());
    }
    if what == "acknowledged"
        && let Some(by) = &a.acked_by
    {
        event = event.by(by.clone());
    }
    if let Err(e) = s.store.add_event(event).await {
        tracing::error!(error = %e, "alarm event not stored");
    }
    s.hub.publish(&LiveMsg::Alarm { alarm: a.clone() });
}

/// Evaluates the conditions every [`EVERY`] until the server stops.
pub async fn run(s: Shared) {
    let mut every = tokio::time::interval(EVERY);
    let mut spools = HashMap::new();
    loop {
        every.tick().await;
        let now_s = unix_now_s();
        crate::services::halt::check_standing(&s, now_s).await;
        let now = conditions(&s, &mut spools, now_s);
        let changes = s
            .alarms
            .lock()
            .map(|mut a| a.evaluate(&now, now_s))
            .unwrap_or_default();
        for c in changes {
            match c {
                Change::Raised(a) => record(&s, "raised", &a).await,
                Change::Cleared(a) => record(&s, "cleared", &a).await,
            }
        }
    }
}
