//! The runs held now (the convoy stops together, `halt`), and since when each robot has been
//! standing for its own reasons.

use std::collections::HashMap;
use std::sync::Mutex;

use crate::model::Hold;

/// The runs held now, and since when each robot has been standing for its own reasons.
#[derive(Debug, Default)]
pub struct Holds {
    pub(crate) held: Mutex<HashMap<String, Hold>>,
    pub(crate) standing_since: Mutex<HashMap<String, f64>>,
}

impl Holds {
    /// The hold on run `id`, if any.
    pub fn get(&self, id: &str) -> Option<Hold> {
        self.held.lock().ok()?.get(id).cloned()
    }

    pub(crate) fn insert(&self, id: &str, hold: Hold) -> bool {
        let mut held = self.held.lock().unwrap_or_else(|e| e.into_inner());
        if held.contains_key(id) {
            return false;
        }
        held.insert(id.to_string(), hold);
        true
    }

    pub(crate) fn remove(&self, id: &str) -> Option<Hold> {
        self.held.lock().ok()?.remove(id)
    }
}
