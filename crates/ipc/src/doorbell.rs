//! A doorbell: wakes the world's blocking waits from another thread of the world process
//! (the thread that reads the orchestrator's control channel rings it when an agent's
//! process has ended, so a phase stops waiting for it at once instead of at its deadline).
//! It rings the same futex word the agents' notifications do (the table's world bell).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use crate::table::WorldRinger;

#[derive(Default)]
struct Inner {
    rung: AtomicBool,
    ringer: Mutex<Option<WorldRinger>>,
}

/// A cloneable, thread-safe doorbell (all clones ring the same bell).
#[derive(Clone)]
pub struct Doorbell {
    inner: Arc<Inner>,
}

impl std::fmt::Debug for Doorbell {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Doorbell")
            .field("rung", &self.is_rung())
            .finish()
    }
}

impl Doorbell {
    /// A fresh, silent doorbell (it wakes a world once
    /// [`WorldTransport::set_doorbell`](crate::WorldTransport::set_doorbell) took it).
    pub fn new() -> std::io::Result<Doorbell> {
        Ok(Doorbell {
            inner: Arc::new(Inner::default()),
        })
    }

    /// Rings it: the next (or current) wait of its owner returns.
    pub fn ring(&self) {
        self.inner.rung.store(true, Ordering::SeqCst);
        let ringer = self
            .inner
            .ringer
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone();
        if let Some(r) = ringer {
            r.ring();
        }
    }

    /// Whether it rang since the last call (and silences it).
    pub fn take(&self) -> bool {
        self.inner.rung.swap(false, Ordering::SeqCst)
    }

    /// Whether it rang (without silencing it).
    pub(crate) fn is_rung(&self) -> bool {
        self.inner.rung.load(Ordering::SeqCst)
    }

    /// From now on a ring also wakes the world's waits on its table.
    pub(crate) fn attach(&self, ringer: WorldRinger) {
        *self.inner.ringer.lock().unwrap_or_else(|e| e.into_inner()) = Some(ringer);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rung_doorbell_is_taken_once() {
        let d = Doorbell::new().unwrap();
        assert!(!d.take());
        d.clone().ring();
        d.ring();
        assert!(d.take());
        assert!(!d.take());
    }
}
