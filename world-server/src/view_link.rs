//! The world-server's end of the live view (`orchestrator run --view`): frames go to the
//! orchestrator over a Unix socket in the run's private directory (`--view-socket`).
//!
//! The orchestrator writes one byte whenever a page wants a frame; after each step the
//! world-server encodes a frame only if a byte came since the last one, and hands it to a
//! writer thread through a one-slot queue (dropped when the slot is full), so the run never
//! waits for the view and pays nothing while no page is open.

use crate::lockstep::{Counters, Lockstep};
use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{sync_channel, SyncSender};
use std::sync::Arc;
use std::time::Instant;

/// A connection to the orchestrator's view.
pub struct ViewLink {
    wanted: Arc<AtomicBool>,
    tx: SyncSender<Vec<u8>>,
    t0: Instant,
}

impl ViewLink {
    /// Connect to the orchestrator's socket at `path`.
    pub fn connect(path: &Path) -> std::io::Result<ViewLink> {
        let stream = UnixStream::connect(path)?;
        let mut rd = stream.try_clone()?;
        let mut wr = stream;
        let wanted = Arc::new(AtomicBool::new(false));
        let w = wanted.clone();
        std::thread::Builder::new()
            .name("view-want".into())
            .spawn(move || {
                let mut b = [0u8; 64];
                while let Ok(k) = rd.read(&mut b) {
                    if k == 0 {
                        break;
                    }
                    w.store(true, Ordering::Release);
                }
            })?;
        let (tx, rx) = sync_channel::<Vec<u8>>(1);
        std::thread::Builder::new()
            .name("view-send".into())
            .spawn(move || {
                for f in rx {
                    let len = (f.len() as u32).to_le_bytes();
                    if wr.write_all(&len).and_then(|_| wr.write_all(&f)).is_err() {
                        break;
                    }
                }
            })?;
        Ok(ViewLink {
            wanted,
            tx,
            t0: Instant::now(),
        })
    }

    /// After a step: send a frame if the view asked for one.
    pub fn after_step(&mut self, ls: &Lockstep, extra: &Counters) {
        if !self.wanted.swap(false, Ordering::AcqRel) {
            return;
        }
        let mut buf = Vec::new();
        crate::view_frame::encode_lockstep(ls, extra, self.t0.elapsed().as_secs_f64(), &mut buf);
        let _ = self.tx.try_send(buf);
    }
}
