//! Finishes runs by themselves: once the leader reported its route done and every robot of the
//! run is still, the run is finished and every robot disarmed. Driven by events (a route done,
//! telemetry while a done route waits), not by polling.

use std::sync::Arc;

use convoy_proto::wire::ServerMsg;
use tokio::sync::Notify;

use crate::Shared;
use crate::api::{find_run, set_state};
use crate::model::RunState;

/// A robot slower than this counts as still.
const STILL_MPS: f64 = 0.01;

/// Wakes the supervisor; cheap to call often.
#[derive(Debug, Default)]
pub struct Wake(Notify);

impl Wake {
    pub fn poke(&self) {
        self.0.notify_one();
    }
}

/// Runs until the server stops.
pub async fn run(s: Shared, wake: Arc<Wake>) {
    loop {
        wake.0.notified().await;
        let waiting: Vec<String> = s
            .route_done
            .lock()
            .map(|d| d.iter().cloned().collect())
            .unwrap_or_default();
        for id in waiting {
            if let Err(e) = finish_if_still(&s, &id).await {
                tracing::error!(run = %id, error = %e, "cannot finish run");
            }
        }
    }
}

async fn finish_if_still(s: &Shared, id: &str) -> Result<(), crate::error::ApiError> {
    let run = find_run(s, id).await?;
    if run.state != RunState::Running {
        forget(s, id);
        return Ok(());
    }
    let all_still = run.order.iter().all(|r| {
        s.hub
            .state(r)
            .and_then(|(_, t)| t)
            .is_none_or(|t| t.speed_mps.abs() < STILL_MPS)
    });
    if !all_still {
        return Ok(());
    }
    // Disarm everyone: no more records belong to this run.
    for robot in &run.order {
        s.hub.send(
            robot,
            ServerMsg::StopRun {
                run: run.id.clone(),
            },
        );
    }
    set_state(s, &run, RunState::Finished).await?;
    forget(s, id);
    Ok(())
}

fn forget(s: &Shared, id: &str) {
    if let Ok(mut d) = s.route_done.lock() {
        d.remove(id);
    }
}
