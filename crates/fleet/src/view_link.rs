//! The world-server's end of the live view (`orchestrator run --view`): frames go to the
//! orchestrator over a Unix socket in the run's private directory (`--view-socket`).
//!
//! The orchestrator writes [`WANT`] whenever a page wants a frame, [`REQUEST`] and a
//! [`ViewRequest`] when the page shows something else, [`PAUSE`] / [`RESUME`] / [`STEP`]
//! for the page's pause, resume and single step, [`FREEZE`] / [`THAW`] and a robot id when
//! the page pauses one robot, and (`--clock realtime`) [`SPEED`] followed by an `f64`
//! (little endian) to change the world's pace. After each step (lockstep) or world tick
//! (realtime) the world-server encodes a frame only if a [`WANT`] came since the last one,
//! and hands it to a writer thread through a one-slot queue (dropped when the slot is full),
//! so the run never waits for the view and pays nothing while no page is open. Frames carry
//! the times of the trips made since the last frame that went out (the page's trips plot).
//! The run's last frame ([`ViewLink::finish`]) always goes out.

use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, Sender, SyncSender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use swarm_engine::view_frame::{
    encode_lockstep, head_of, FrameEncoder, ViewRequest, FLAG_FINISHED, FLAG_PACE_MAX, FLAG_PAUSED,
    FLAG_STEPPABLE, REQUEST_BYTES,
};
use swarm_engine::{Counters, HostEvent, Lockstep};

use swarm_ipc::view_link::{FREEZE, PAUSE, REQUEST, RESUME, SPEED, STEP, THAW, WANT};

/// What the orchestrator asked, shared by the reader thread and the run.
#[derive(Default)]
struct Asked {
    wanted: AtomicBool,
    /// A page asked for a frame at least once.
    started: AtomicBool,
    /// Bits of the requested speed (0: none pending).
    speed: AtomicU64,
    paused: AtomicBool,
    /// Single steps asked for and not made yet.
    steps: AtomicU64,
    request: Mutex<ViewRequest>,
}

/// A connection to the orchestrator's view.
pub struct ViewLink {
    asked: Arc<Asked>,
    tx: Option<SyncSender<Vec<u8>>>,
    writer: Option<JoinHandle<()>>,
    events: Option<Receiver<(u32, HostEvent)>>,
    t0: Instant,
    enc: FrameEncoder,
    /// Trips of the run state whose times went out with a frame.
    trips_sent: usize,
    times: Vec<f32>,
    /// The lockstep clock (single steps, no wall-clock pace).
    lockstep: bool,
    /// No frame before this while the run goes: a frame that took `d` to build is followed
    /// by the next no sooner than `d / VIEW_BUDGET` later.
    next_frame: Option<Instant>,
}

/// The most of the run's wall time its frames may take to build (as `swarm_view`'s).
pub const VIEW_BUDGET: f64 = 0.04;

/// The reader thread: the orchestrator's requests into `asked`; robots paused from the view
/// into `events` (the world's run state takes them as [`HostEvent::Held`]).
fn read_requests(mut rd: UnixStream, a: Arc<Asked>, events: Sender<(u32, HostEvent)>) {
    let mut tag = [0u8; 1];
    while rd.read_exact(&mut tag).is_ok() {
        match tag[0] {
            WANT => {
                a.started.store(true, Ordering::Release);
                a.wanted.store(true, Ordering::Release);
            }
            SPEED => {
                let mut v = [0u8; 8];
                if rd.read_exact(&mut v).is_err() {
                    break;
                }
                let v = f64::from_le_bytes(v);
                if v.is_finite() && v > 0.0 {
                    a.speed.store(v.to_bits(), Ordering::Release);
                } else {
                    tracing::warn!(speed = v, "view: speed refused");
                }
            }
            REQUEST => {
                let mut b = [0u8; REQUEST_BYTES];
                if rd.read_exact(&mut b).is_err() {
                    break;
                }
                match ViewRequest::from_bytes(&b) {
                    Ok(r) => *a.request.lock().unwrap_or_else(|e| e.into_inner()) = r,
                    Err(e) => tracing::warn!(error = e, "view: request refused"),
                }
            }
            PAUSE => a.paused.store(true, Ordering::Release),
            RESUME => a.paused.store(false, Ordering::Release),
            STEP => {
                a.steps.fetch_add(1, Ordering::AcqRel);
            }
            FREEZE | THAW => {
                let mut id = [0u8; 4];
                if rd.read_exact(&mut id).is_err() {
                    break;
                }
                let ev = if tag[0] == FREEZE {
                    HostEvent::Held
                } else {
                    HostEvent::Resumed
                };
                let _ = events.send((u32::from_le_bytes(id), ev));
            }
            t => {
                tracing::warn!(tag = t, "view: unknown request; link closed");
                break;
            }
        }
    }
}

impl ViewLink {
    /// Connect to the orchestrator's socket at `path`; `lockstep`: the run's clock.
    pub fn connect(path: &Path, lockstep: bool) -> std::io::Result<ViewLink> {
        let stream = UnixStream::connect(path)?;
        let rd = stream.try_clone()?;
        let mut wr = stream;
        let asked = Arc::new(Asked::default());
        let (etx, erx) = std::sync::mpsc::channel();
        let a = asked.clone();
        std::thread::Builder::new()
            .name("view-want".into())
            .spawn(move || read_requests(rd, a, etx))?;
        let (tx, rx) = sync_channel::<Vec<u8>>(1);
        let writer = std::thread::Builder::new()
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
            asked,
            tx: Some(tx),
            writer: Some(writer),
            events: Some(erx),
            t0: Instant::now(),
            enc: FrameEncoder::default(),
            trips_sent: 0,
            times: Vec::new(),
            lockstep,
            next_frame: None,
        })
    }

    /// The robots the page paused and resumed, as host events (the fleet host hands them
    /// to the run state with its own).
    pub fn take_events(&mut self) -> Option<Receiver<(u32, HostEvent)>> {
        self.events.take()
    }

    /// `--view-wait page`: block until a page asks for its first frame, or `stop`.
    pub fn wait_for_page(&mut self, stop: &AtomicBool) {
        while !self.asked.started.load(Ordering::Acquire) && !stop.load(Ordering::SeqCst) {
            std::thread::sleep(Duration::from_millis(10));
        }
        self.t0 = Instant::now();
    }

    fn frame(&mut self, ls: &Lockstep, extra: &Counters, speed: f64, flags: u32) -> Vec<u8> {
        let mut head = head_of(ls, extra, self.t0.elapsed().as_secs_f64());
        head.flags = flags;
        if self.lockstep {
            head.flags |= FLAG_PACE_MAX | FLAG_STEPPABLE;
        }
        if self.asked.paused.load(Ordering::Acquire) {
            head.flags |= FLAG_PAUSED;
        }
        head.speed = speed;
        let all = &ls.rs.trips;
        self.times.clear();
        self.times.extend(
            all[self.trips_sent.min(all.len())..]
                .iter()
                .map(|t| t.time_s as f32),
        );
        let req = *self.asked.request.lock().unwrap_or_else(|e| e.into_inner());
        let mut buf = Vec::new();
        encode_lockstep(ls, &mut self.enc, head, &req, &self.times, &mut buf);
        buf
    }

    /// After a step: send a frame if the view asked for one.
    pub fn after_step(&mut self, ls: &Lockstep, extra: &Counters) {
        self.after_tick(ls, extra, 0.0);
    }

    /// After a step or world tick: send a frame (carrying the world's current `speed`, 0
    /// when not paced on the wall clock) if the view asked for one.
    pub fn after_tick(&mut self, ls: &Lockstep, extra: &Counters, speed: f64) {
        let paused = self.asked.paused.load(Ordering::Acquire);
        if !paused && self.next_frame.is_some_and(|t| Instant::now() < t) {
            return; // the request waits for the budget
        }
        if !self.asked.wanted.swap(false, Ordering::AcqRel) {
            return;
        }
        let t = Instant::now();
        let f = self.frame(ls, extra, speed, 0);
        self.next_frame = Some(t + t.elapsed().div_f64(VIEW_BUDGET));
        let Some(tx) = &self.tx else { return };
        if tx.try_send(f).is_ok() {
            self.trips_sent = ls.rs.trips.len();
        }
    }

    /// While the page keeps the run paused: frames for it until it resumes, asks for one
    /// step (lockstep; `true`: make it and come back), or `stop` is set. Returns at once when
    /// the run is not paused.
    pub fn hold(&mut self, ls: &Lockstep, extra: &Counters, speed: f64, stop: &AtomicBool) -> bool {
        while self.asked.paused.load(Ordering::Acquire) && !stop.load(Ordering::SeqCst) {
            if self.lockstep
                && self
                    .asked
                    .steps
                    .fetch_update(Ordering::AcqRel, Ordering::Acquire, |s| s.checked_sub(1))
                    .is_ok()
            {
                return true;
            }
            self.after_tick(ls, extra, speed);
            std::thread::sleep(Duration::from_millis(5));
        }
        false
    }

    /// Whether the page holds the run paused.
    pub fn paused(&self) -> bool {
        self.asked.paused.load(Ordering::Acquire)
    }

    /// A speed the view asked for since the last call.
    pub fn take_speed(&self) -> Option<f64> {
        match self.asked.speed.swap(0, Ordering::AcqRel) {
            0 => None,
            b => Some(f64::from_bits(b)),
        }
    }

    /// The run's end: its last frame goes out (waiting for the writer), then the link
    /// closes.
    pub fn finish(&mut self, ls: &Lockstep, extra: &Counters, speed: f64) {
        let f = self.frame(ls, extra, speed, FLAG_FINISHED);
        if let Some(tx) = self.tx.take() {
            let _ = tx.send(f);
        }
        if let Some(w) = self.writer.take() {
            let _ = w.join();
        }
    }
}
