//! The hall's e-stop as this server holds it: the latch, a flag the telemetry path tests
//! without a lock, and what the other replicas have been told of it.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::rules::latch::{Confirmation, Latch};

/// The latch as the server holds it: a flag for the telemetry path to test without a lock.
#[derive(Debug, Default)]
pub struct EstopState {
    pub(crate) latched: AtomicBool,
    /// A robot's own stop is being latched: further reports wait for it.
    pub(crate) robot_pending: AtomicBool,
    /// A change (a confirmation, a robot connecting) waits to be shown and stored.
    pub(crate) change_pending: AtomicBool,
    /// Stores of the latch take turns, so the last stored is the newest.
    pub(crate) saving: tokio::sync::Mutex<()>,
    pub(crate) latch: std::sync::Mutex<Option<Latch>>,
    /// Each robot's entry as last told to the other replicas or heard from them: what
    /// differs from it is news for them.
    pub(crate) told: std::sync::Mutex<BTreeMap<String, Confirmation>>,
}

impl EstopState {
    pub fn get(&self) -> Option<Latch> {
        self.latch.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    pub fn is_latched(&self) -> bool {
        self.latched.load(Ordering::Acquire)
    }

    pub(crate) fn set(&self, latch: Option<Latch>) {
        let mut held = self.latch.lock().unwrap_or_else(|e| e.into_inner());
        self.latched.store(latch.is_some(), Ordering::Release);
        if latch.is_none() {
            self.told.lock().unwrap_or_else(|e| e.into_inner()).clear();
        }
        *held = latch;
    }

    /// The latch's entries not yet told to the other replicas (noted as told now), and its
    /// first press's time.
    pub(crate) fn untold(&self) -> Option<(f64, BTreeMap<String, Confirmation>)> {
        let latch = self.get()?;
        let mut told = self.told.lock().unwrap_or_else(|e| e.into_inner());
        let news = latch.changed_since(&told);
        told.extend(news.iter().map(|(r, c)| (r.clone(), *c)));
        Some((latch.since_s, news))
    }

    /// Changes the latch (if any) under the lock; whether `f` changed it.
    pub(crate) fn update(&self, f: impl FnOnce(&mut Latch) -> bool) -> bool {
        let mut held = self.latch.lock().unwrap_or_else(|e| e.into_inner());
        held.as_mut().is_some_and(f)
    }
}
