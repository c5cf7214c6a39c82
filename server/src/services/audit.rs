//! The audit trail: every action a person takes, under their token's name and role, in the
//! events (the run's events.jsonl, or the hall's) and in the server log (target
//! `convoy::audit`).

use convoy_proto::wire::EventKind;

use crate::rules::tokens::Principal;
use crate::store::EventRow;
use crate::store::Store;

/// Records `action` by `who` (on `run`, or the hall). The log line is written even when the
/// store cannot take the event (disk full), so nothing done goes unrecorded.
pub async fn record(
    store: &Store,
    who: &Principal,
    run: Option<&str>,
    action: &str,
    detail: String,
) {
    tracing::info!(target: "convoy::audit", by = %who.name, role = %who.role, action, run = run.unwrap_or("-"), detail = %detail, "audit");
    let text = if detail.is_empty() {
        action.to_string()
    } else {
        format!("{action}: {detail}")
    };
    let event = EventRow::new(run.map(String::from), EventKind::Audit, text).by(who.name.clone());
    if let Err(e) = store.add_event(event).await {
        tracing::error!(target: "convoy::audit", by = %who.name, action, error = %e, "audit event not stored");
    }
}
