//! The e-stop's way to the agents: one press shared by every agent it went to, queued ahead
//! of everything else, and its fan-out timed.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use tokio::sync::mpsc;
use tokio::sync::mpsc::error::TrySendError;

/// One press's e-stop on its way to the agents' writers, shared by every agent it went to.
/// When the last writer has put it on its socket (or is gone), the log says how long the
/// whole fan-out took: the figure that matters in a hall of a thousand robots.
#[derive(Debug)]
pub struct FanOut {
    pressed: Instant,
    agents: AtomicUsize,
}

impl FanOut {
    pub(super) fn new() -> Arc<Self> {
        Arc::new(Self {
            pressed: Instant::now(),
            agents: AtomicUsize::new(0),
        })
    }
}

impl Drop for FanOut {
    fn drop(&mut self) {
        let agents = *self.agents.get_mut();
        if agents > 0 {
            let ms = self.pressed.elapsed().as_secs_f64() * 1000.0;
            tracing::info!(
                agents,
                ms = format!("{ms:.1}"),
                "e-stop on the sockets of every agent it was sent to"
            );
        }
    }
}

/// An e-stop queued for one agent's writer, dropped once written to the agent's socket: it
/// is only held, never read (its drop is what counts).
#[derive(Debug)]
pub struct Stop {
    _fanout: Arc<FanOut>,
}

#[cfg(test)]
impl Stop {
    /// Agents this press was queued for (so far), and how many stops of it are still unwritten.
    pub(super) fn fanout(&self) -> (usize, usize) {
        (
            self._fanout.agents.load(Ordering::Relaxed),
            Arc::strong_count(&self._fanout),
        )
    }
}

/// Queues the e-stop for an agent's writer, ahead of anything else; whether it is connected
/// (a full queue has an e-stop in it already).
pub(super) fn stop(priority: &mpsc::Sender<Stop>, fanout: &Arc<FanOut>) -> bool {
    match priority.try_send(Stop {
        _fanout: fanout.clone(),
    }) {
        Ok(()) => {
            fanout.agents.fetch_add(1, Ordering::Relaxed);
            true
        }
        Err(TrySendError::Full(_)) => true,
        Err(TrySendError::Closed(_)) => false,
    }
}
