//! The world-server's end of the live view (`orchestrator run --view`): frames go to the
//! orchestrator over a Unix socket in the run's private directory (`--view-socket`).
//!
//! The orchestrator writes [`WANT`] whenever a page wants a frame, and (`--clock realtime`)
//! [`SPEED`] followed by an `f64` (little endian) to change the world's pace. After each
//! step (lockstep) or world tick (realtime) the world-server encodes a frame only if a
//! [`WANT`] came since the last one, and hands it to a writer thread through a one-slot
//! queue (dropped when the slot is full), so the run never waits for the view and pays
//! nothing while no page is open.

use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, SyncSender};
use std::sync::Arc;
use std::time::Instant;
use swarm_engine::Counters;
use swarm_engine::Lockstep;

use swarm_ipc::view_link::{SPEED, WANT};

/// A connection to the orchestrator's view.
pub struct ViewLink {
    wanted: Arc<AtomicBool>,
    /// Bits of the requested speed (0: none pending).
    speed: Arc<AtomicU64>,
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
        let speed = Arc::new(AtomicU64::new(0));
        let (w, sp) = (wanted.clone(), speed.clone());
        std::thread::Builder::new()
            .name("view-want".into())
            .spawn(move || {
                let mut tag = [0u8; 1];
                while rd.read_exact(&mut tag).is_ok() {
                    match tag[0] {
                        WANT => w.store(true, Ordering::Release),
                        SPEED => {
                            let mut v = [0u8; 8];
                            if rd.read_exact(&mut v).is_err() {
                                break;
                            }
                            let v = f64::from_le_bytes(v);
                            if v.is_finite() && v > 0.0 {
                                sp.store(v.to_bits(), Ordering::Release);
                            } else {
                                tracing::warn!(speed = v, "view: speed refused");
                            }
                        }
                        t => {
                            tracing::warn!(tag = t, "view: unknown request; link closed");
                            break;
                        }
                    }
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
            speed,
            tx,
            t0: Instant::now(),
        })
    }

    /// After a step: send a frame if the view asked for one.
    pub fn after_step(&mut self, ls: &Lockstep, extra: &Counters) {
        self.after_tick(ls, extra, 0.0);
    }

    /// After a step or world tick: send a frame (carrying the world's current `speed`, 0
    /// when not paced on the wall clock) if the view asked for one.
    pub fn after_tick(&mut self, ls: &Lockstep, extra: &Counters, speed: f64) {
        if !self.wanted.swap(false, Ordering::AcqRel) {
            return;
        }
        let mut buf = Vec::new();
        swarm_engine::view_frame::encode_lockstep(
            ls,
            extra,
            self.t0.elapsed().as_secs_f64(),
            &mut buf,
        );
        let o = swarm_engine::view_frame::SPEED_OFFSET;
        buf[o..o + 8].copy_from_slice(&speed.to_le_bytes());
        let _ = self.tx.try_send(buf);
    }

    /// A speed the view asked for since the last call.
    pub fn take_speed(&self) -> Option<f64> {
        match self.speed.swap(0, Ordering::AcqRel) {
            0 => None,
            b => Some(f64::from_bits(b)),
        }
    }
}
