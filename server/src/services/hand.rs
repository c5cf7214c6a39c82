//! Driving a hand-driven run's leader from a dashboard page: the controls taken and released
//! (audited, told to every viewer), the operator's commands passed to the leader's agent,
//! and a stop sent the moment the page's connection or session is gone. The agent's own
//! dead-man ([`convoy_proto::wire::HAND_DEADMAN_S`]) stops the leader whatever happens here.

use convoy_proto::clock::unix_now_s;
use convoy_proto::wire::{HAND_ROUTE, ServerMsg};

use crate::model::{LiveMsg, RunState};
use crate::rules::controls::{ConnId, Holder};
use crate::rules::tokens::{Principal, Role};
use crate::services::{audit, peers};
use crate::state::Shared;

/// Why a page's request about the controls was refused, in words for the page.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HandError {
    #[error("{0}")]
    Refused(String),
}

fn refused(m: impl Into<String>) -> HandError {
    HandError::Refused(m.into())
}

/// Tells every viewer who drives `run` now (None: nobody).
fn announce(s: &Shared, run: &str, holder: Option<&Holder>) {
    peers::share(
        s,
        &LiveMsg::Controls {
            run: run.to_string(),
            holder: holder.cloned(),
        },
    );
}

/// The leader of `run` if it is a running hand-driven run.
async fn hand_leader(s: &Shared, run: &str) -> Result<String, HandError> {
    let row = s
        .store()
        .run(run.to_string())
        .await
        .map_err(|e| refused(format!("cannot look up run {run}: {e}")))?
        .ok_or_else(|| refused(format!("no run {run}")))?;
    if row.route != HAND_ROUTE {
        return Err(refused(format!("run {run} is not driven by hand")));
    }
    if row.state != RunState::Running {
        return Err(refused(format!(
            "run {run} is {}, not running",
            row.state.as_str()
        )));
    }
    row.order
        .first()
        .cloned()
        .ok_or_else(|| refused(format!("run {run} has no leader")))
}

/// `who` on connection `conn` takes the controls of `run`: an operator's, one at a time.
pub async fn take(s: &Shared, who: &Principal, conn: ConnId, run: &str) -> Result<(), HandError> {
    if who.role < Role::Operator {
        return Err(refused(format!(
            "{} is a viewer: driving takes an operator",
            who.name
        )));
    }
    let leader = hand_leader(s, run).await?;
    let holder = s
        .controls
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .take(run, &leader, &who.name, conn, unix_now_s())
        .map_err(|e| refused(e.to_string()))?;
    audit::record(
        s.store(),
        who,
        Some(run),
        "take the controls",
        String::new(),
    )
    .await;
    announce(s, run, Some(&holder));
    Ok(())
}

/// Stops the leader `h` drove at once (an explicit stop, not waiting for the dead-man).
fn stop_leader(s: &Shared, h: &Holder) {
    s.hub.send(
        &h.leader,
        ServerMsg::Teleop {
            run: h.run.clone(),
            v_mps: 0.0,
            omega_rad_s: 0.0,
            by: h.operator.clone(),
        },
    );
}

/// Connection `conn` lets go of `run`'s controls (the leader stopped first); `why` is kept in
/// the audit trail.
pub async fn release(s: &Shared, who: &Principal, conn: ConnId, run: &str, why: &str) {
    let gone = s
        .controls
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .release(run, conn);
    if let Some(h) = gone {
        stop_leader(s, &h);
        audit::record(
            s.store(),
            who,
            Some(run),
            "release the controls",
            why.into(),
        )
        .await;
        announce(s, run, None);
    }
}

/// Connection `conn` is gone (its page closed, its session ended): what it drove stops.
pub async fn conn_gone(s: &Shared, who: &Principal, conn: ConnId, why: &str) {
    let gone = s
        .controls
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .drop_conn(conn);
    for h in gone {
        stop_leader(s, &h);
        audit::record(
            s.store(),
            who,
            Some(&h.run),
            "release the controls",
            why.into(),
        )
        .await;
        announce(s, &h.run, None);
    }
}

/// The run is over: nobody drives it.
pub fn run_over(s: &Shared, run: &str) {
    let gone = s
        .controls
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .end_run(run);
    if gone.is_some() {
        announce(s, run, None);
    }
}

/// The operator's command from connection `conn`, passed to the leader; refused unless that
/// connection holds the controls.
pub fn command(
    s: &Shared,
    who: &Principal,
    conn: ConnId,
    run: &str,
    v_mps: f64,
    omega_rad_s: f64,
) -> Result<(), HandError> {
    let leader = s
        .controls
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .may_drive(run, conn)
        .map(String::from)
        .ok_or_else(|| refused(format!("take the controls of run {run} before driving")))?;
    if !v_mps.is_finite() || !omega_rad_s.is_finite() {
        return Err(refused("a command's speeds must be numbers"));
    }
    s.hub.send(
        &leader,
        ServerMsg::Teleop {
            run: run.to_string(),
            v_mps,
            omega_rad_s,
            by: who.name.clone(),
        },
    );
    Ok(())
}

/// Every holder now, oldest first.
pub fn holders(s: &Shared) -> Vec<Holder> {
    s.controls
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .holders()
}
