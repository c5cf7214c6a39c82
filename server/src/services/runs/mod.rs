//! Runs as the server keeps them: looking one up, the parameters a robot of it runs with, and
//! every change of its state (stored, logged, told to the live feed, and kept in
//! [`crate::state::AppState::running`] while it runs), with the errors they end in. The API,
//! the Foxglove feed, the sessions and the supervisor all go through here: `life` creates,
//! starts, stops and resumes runs, `params` pushes their parameters.

pub mod life;
pub mod params;

use crate::store::Store;
use convoy_proto::clock::unix_now_s;
use convoy_proto::params::FollowerParams;
use convoy_proto::wire::Role;

use crate::error::ApiError;
use crate::model::{LiveMsg, RunRow, RunState};
use crate::state::Shared;
use crate::store::EventRow;
use crate::store::StoreError;

/// Why a change to a run (or a look at one) did not happen.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("no run {0}")]
    NotFound(String),
    /// The request cannot be (the field it concerns).
    #[error("{message}")]
    Invalid { message: String, field: String },
    /// The run (or the hall) is in a state that does not allow it.
    #[error("{0}")]
    Conflict(String),
    /// A robot of the order is unknown or offline: the state of the hall.
    #[error("{0}")]
    RobotUnavailable(String),
    /// A robot the run needs is in another run, which is named.
    #[error("{message}")]
    Held { message: String, run: String },
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("{0}")]
    Internal(String),
}

impl RunError {
    pub(crate) fn invalid(message: impl Into<String>, field: &str) -> Self {
        Self::Invalid {
            message: message.into(),
            field: field.to_string(),
        }
    }
}

impl From<RunError> for ApiError {
    fn from(e: RunError) -> Self {
        match e {
            RunError::NotFound(_) => ApiError::NotFound(e.to_string()),
            RunError::Invalid { message, field } => ApiError::invalid(message, Some(&field)),
            RunError::Conflict(m) => ApiError::Conflict(m),
            RunError::RobotUnavailable(message) => ApiError::ConflictField {
                message,
                field: "order".into(),
            },
            RunError::Held { message, run } => ApiError::Held { message, run },
            RunError::Store(e) => ApiError::from(e),
            RunError::Internal(m) => ApiError::Internal(m),
        }
    }
}

/// The run `id`, or [`RunError::NotFound`].
pub async fn find_run(store: &Store, id: &str) -> Result<RunRow, RunError> {
    store
        .run(id.to_string())
        .await?
        .ok_or_else(|| RunError::NotFound(id.to_string()))
}

/// Every run in `running`.
pub async fn running_runs(store: &Store) -> Result<Vec<RunRow>, RunError> {
    let mut runs = store.runs().await?;
    runs.retain(|r| r.state == RunState::Running);
    Ok(runs)
}

/// The SMR-CL of a route name or text.
pub fn route_text(route: &str) -> &str {
    if route == "thesis" {
        convoy_proto::smrcl::THESIS_ROUTE
    } else {
        route
    }
}

/// The parameter set a robot of a run runs with now: the newest version for it or for all.
pub async fn current_params(
    store: &Store,
    run: &str,
    robot: Option<&str>,
) -> Result<(u32, FollowerParams), RunError> {
    let history = store.params_history(run.to_string()).await?;
    history
        .into_iter()
        .rev()
        .find(|v| v.robot.is_none() || v.robot.as_deref() == robot)
        .map(|v| (v.version, v.params))
        .ok_or_else(|| RunError::Internal(format!("run {run} has no parameters")))
}

/// Moves a run to `state`: stored, logged, told to the live feed.
pub async fn set_state(s: &Shared, run: &RunRow, state: RunState) -> Result<(), RunError> {
    set_state_because(s, run, state, "").await
}

/// [`set_state`] with the reason, kept in the run's event.
pub async fn set_state_because(
    s: &Shared,
    run: &RunRow,
    state: RunState,
    reason: &str,
) -> Result<(), RunError> {
    let now = unix_now_s();
    s.store.set_run_state(run.id.clone(), state, now).await?;
    announce(s, run, state, reason, now).await
}

/// Starts a run: its robots taken for it in the store, or refused with the run that holds
/// one (whichever replica started that); then logged and told as `running`.
pub async fn start(s: &Shared, run: &RunRow) -> Result<(), RunError> {
    let now = unix_now_s();
    let held = s
        .store
        .start_run(run.id.clone(), run.order.clone(), now)
        .await?;
    if let Some(h) = held {
        return Err(RunError::Held {
            message: format!("robot {} is in run {}, which is running", h.robot, h.run),
            run: h.run,
        });
    }
    announce(s, run, RunState::Running, "", now).await
}

/// A change of state already stored: kept in [`crate::state::AppState::running`], its event, the
/// log and the live feed.
async fn announce(
    s: &Shared,
    run: &RunRow,
    state: RunState,
    reason: &str,
    now: f64,
) -> Result<(), RunError> {
    note_state(s, run, state);
    s.store
        .add_event(EventRow::new(Some(run.id.clone()), state.event(), reason).at(now))
        .await?;
    tracing::info!(run = %run.id, state = state.as_str(), reason, "run state");
    crate::services::peers::share(
        s,
        &LiveMsg::RunState {
            run: run.id.clone(),
            state,
        },
    );
    Ok(())
}

/// The role of `robot` in a run's order: the first is the leader.
pub fn role_in(run: &RunRow, robot: &str) -> Role {
    if run.order.first().is_some_and(|r| r == robot) {
        Role::Leader
    } else {
        Role::Follower
    }
}

/// Fills [`crate::state::AppState::running`] from the store (at start).
pub async fn load_running(s: &Shared) {
    match s.store.runs().await {
        Ok(runs) => {
            let mut running = s.running.lock().unwrap_or_else(|e| e.into_inner());
            for r in runs.into_iter().filter(|r| r.state == RunState::Running) {
                tracing::info!(run = %r.id, robots = ?r.order, "run was running; waiting for its robots");
                running.insert(r.id, r.order);
            }
        }
        Err(e) => tracing::error!(error = %e, "cannot read the runs"),
    }
}

/// Keeps [`crate::state::AppState::running`] in step with a change of state.
pub fn note_state(s: &Shared, run: &RunRow, state: RunState) {
    if state != RunState::Running {
        crate::services::halt::forget(s, &run.id);
        crate::services::hand::run_over(s, &run.id);
    }
    let mut running = s.running.lock().unwrap_or_else(|e| e.into_inner());
    if state == RunState::Running {
        running.insert(run.id.clone(), run.order.clone());
    } else {
        running.remove(&run.id);
    }
}
