//! A run as the server keeps it: its state and life, its row, its hold.

use convoy_proto::Preset;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// Where a run is in its life: created, then running, then finished (route done and everyone
/// still) or aborted (stopped, e-stopped).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum RunState {
    Created,
    Running,
    Finished,
    Aborted,
}

impl RunState {
    pub const ALL: [RunState; 4] = [
        RunState::Created,
        RunState::Running,
        RunState::Finished,
        RunState::Aborted,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            RunState::Created => "created",
            RunState::Running => "running",
            RunState::Finished => "finished",
            RunState::Aborted => "aborted",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.as_str() == name)
    }

    /// Finished or aborted: nothing more happens to it.
    pub fn is_over(self) -> bool {
        matches!(self, RunState::Finished | RunState::Aborted)
    }

    /// The event a transition into this state is logged as.
    pub fn event(self) -> convoy_proto::wire::EventKind {
        use convoy_proto::wire::EventKind;
        match self {
            RunState::Created => EventKind::Created,
            RunState::Running => EventKind::Running,
            RunState::Finished => EventKind::Finished,
            RunState::Aborted => EventKind::Aborted,
        }
    }
}

/// A run as stored and as the API shows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RunRow {
    pub id: String,
    pub state: RunState,
    pub order: Vec<String>,
    /// `thesis`, or SMR-CL text.
    pub route: String,
    pub preset: Preset,
    pub created_at: f64,
    pub started_at: Option<f64>,
    pub finished_at: Option<f64>,
}

/// A run's hold: when one of its robots stopped, the convoy stopped together (the cause, the
/// robot, since when); none while it drives.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct RunHoldView {
    pub run: String,
    pub held: Option<Hold>,
}

/// Why and since when a run is held (the convoy stopped together with one of its robots).
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct Hold {
    /// The robot that stopped.
    pub robot: String,
    pub cause: String,
    /// Server time (Unix seconds).
    pub since_s: f64,
}
