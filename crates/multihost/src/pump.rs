//! The relay loops: one thread per host and side moves frames between the local
//! shared-memory stand-in ([`RelayTap`] or [`RelayHost`]) and zenoh.
//!
//! zenoh delivers incoming samples on its own threads. A subscriber callback only queues the
//! bytes and bumps an eventfd, and the loop's thread sleeps in one `ppoll` on that eventfd and
//! the stand-in's descriptor (an eventfd its bell thread makes readable when the table's bell
//! rings), so either side's arrival wakes it at once.

use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::Arc;
use std::time::Duration;

use swarm_ipc::relay::{RelayHost, RelayTap};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

use crate::{zerr, BridgeError, Link, Result};

/// Counters of one relay loop (shared with whoever watches it).
#[derive(Debug, Default)]
pub struct PumpStats {
    /// Frames sent out over the link.
    pub sent: AtomicU64,
    /// Frames received from the link and injected locally.
    pub received: AtomicU64,
    /// Frames that did not decode or could not be injected.
    pub errors: AtomicU64,
    /// The other side said its part of the run ended normally ([`swarm_ipc::relay::BYE`]).
    pub bye: AtomicBool,
}

/// What a remote host's loop does next ([`pump_host`]'s `keep_going`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Next {
    /// Go on relaying.
    Go,
    /// Stop (the world's side is gone, or the daemon stops).
    Stop,
    /// The run ended normally here (every agent ended): say so, then stop.
    Done,
}

/// Frames of one loop iteration travel as one zenoh message: each as its length (u32,
/// little-endian) and its bytes. (The bye is a bare 4-byte message, never a batch: a length
/// of `u32::MAX` cannot occur.)
fn push_frame(batch: &mut Vec<u8>, frame: &[u8]) {
    batch.extend_from_slice(&(frame.len() as u32).to_le_bytes());
    batch.extend_from_slice(frame);
}

/// The frames of a batch ([`push_frame`]); `None` for a malformed one.
fn frames_of(batch: &[u8]) -> Option<Vec<&[u8]>> {
    let mut out = Vec::new();
    let mut rest = batch;
    while !rest.is_empty() {
        let len = u32::from_le_bytes(rest.get(..4)?.try_into().ok()?) as usize;
        let frame = rest.get(4..4 + len)?;
        out.push(frame);
        rest = &rest[4 + len..];
    }
    Some(out)
}

fn send_batch(
    publ: &zenoh::pubsub::Publisher<'_>,
    batch: &mut Vec<u8>,
    key: &str,
    err: &mut Option<BridgeError>,
) {
    if batch.is_empty() {
        return;
    }
    if let Err(e) = publ.put(std::mem::take(batch)).wait() {
        err.get_or_insert(zerr(format!("sending on {key}"), e));
    }
}

/// How long one sleep lasts at most (the stop flag and `keep_going` are looked at between).
const TICK: Duration = Duration::from_millis(50);

struct Inbox {
    rx: Receiver<Vec<u8>>,
    efd: Arc<OwnedFd>,
    _sub: zenoh::pubsub::Subscriber<()>,
}

fn eventfd() -> Result<OwnedFd> {
    // SAFETY: eventfd returns a fresh descriptor or -1.
    let fd = unsafe { libc::eventfd(0, libc::EFD_NONBLOCK | libc::EFD_CLOEXEC) };
    if fd < 0 {
        return Err(BridgeError::Io {
            what: "creating an eventfd".into(),
            source: std::io::Error::last_os_error(),
        });
    }
    // SAFETY: the descriptor is fresh and owned by nobody else.
    Ok(unsafe { OwnedFd::from_raw_fd(fd) })
}

fn bump(fd: RawFd) {
    let one: u64 = 1;
    // SAFETY: writing 8 bytes from a valid u64 to an eventfd.
    unsafe {
        libc::write(fd, (&one as *const u64).cast(), 8);
    }
}

fn reset(fd: RawFd) {
    let mut v: u64 = 0;
    // SAFETY: reading 8 bytes into a valid u64 from a non-blocking eventfd.
    unsafe {
        libc::read(fd, (&mut v as *mut u64).cast(), 8);
    }
}

impl Inbox {
    fn new(link: &Link, key: &str) -> Result<Inbox> {
        let efd = Arc::new(eventfd()?);
        let (tx, rx): (Sender<Vec<u8>>, Receiver<Vec<u8>>) = channel();
        let wake = efd.clone();
        let sub = link
            .session
            .declare_subscriber(key)
            .callback(move |sample| {
                let _ = tx.send(sample.payload().to_bytes().into_owned());
                bump(wake.as_raw_fd());
            })
            .wait()
            .map_err(|e| zerr(format!("subscribing to {key}"), e))?;
        Ok(Inbox { rx, efd, _sub: sub })
    }
}

/// Sleeps until one of `fds` is readable or `TICK` passes; `ready[k]` tells which.
fn wait(fds: &[RawFd], ready: &mut Vec<bool>) -> bool {
    let mut p: Vec<libc::pollfd> = fds
        .iter()
        .map(|&fd| libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        })
        .collect();
    let ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: TICK.as_nanos() as libc::c_long,
    };
    // SAFETY: valid pollfds and timespec, no signal mask change.
    let r = unsafe {
        libc::ppoll(
            p.as_mut_ptr(),
            p.len() as libc::nfds_t,
            &ts,
            std::ptr::null(),
        )
    };
    ready.clear();
    ready.extend(p.iter().map(|x| x.revents != 0));
    r > 0
}

pub(crate) fn publisher<'a>(link: &'a Link, key: &str) -> Result<zenoh::pubsub::Publisher<'a>> {
    link.session
        .declare_publisher(key.to_owned())
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(|e| zerr(format!("declaring the publisher {key}"), e))
}

/// Injects every frame of one batch that came over the link, counting each one received
/// or refused (a malformed batch counts as one error). `what` names a frame in the logs.
fn inject_batch<T, E: std::fmt::Display>(
    bytes: &[u8],
    what: &str,
    stats: &PumpStats,
    mut inject: impl FnMut(&[u8]) -> std::result::Result<T, E>,
) {
    let Some(frames) = frames_of(bytes) else {
        tracing::warn!(bytes = bytes.len(), "a malformed batch of {what}s");
        stats.errors.fetch_add(1, Ordering::Relaxed);
        return;
    };
    for f in frames {
        match inject(f) {
            Ok(_) => stats.received.fetch_add(1, Ordering::Relaxed),
            Err(e) => {
                tracing::warn!(error = %e, "a relayed {what} was not injected");
                stats.errors.fetch_add(1, Ordering::Relaxed)
            }
        };
    }
}

/// The world host's loop for one remote host: the tap's downlink frames go out on `out_key`,
/// uplinks arriving on `in_key` are injected. Runs until `stop` is set.
pub fn pump_tap(
    link: &Link,
    tap: RelayTap,
    out_key: &str,
    in_key: &str,
    stop: &AtomicBool,
    stats: &PumpStats,
) -> Result<()> {
    let inbox = Inbox::new(link, in_key)?;
    let publ = publisher(link, out_key)?;
    let mut fds = vec![inbox.efd.as_raw_fd()];
    fds.extend(tap.fds());
    let mut tap = Some(tap);
    let mut ready = Vec::new();
    let mut buf = Vec::new();
    let mut batch = Vec::new();
    let mut put_err: Option<BridgeError> = None;
    // sleep only after an iteration that found nothing (and swept everything)
    let mut busy = true;
    while !stop.load(Ordering::SeqCst) {
        let woke = if busy { false } else { wait(&fds, &mut ready) };
        reset(inbox.efd.as_raw_fd());
        let mut work = 0u64;
        while let Ok(bytes) = inbox.rx.try_recv() {
            work += 1;
            if bytes[..] == swarm_ipc::relay::BYE {
                stats.bye.store(true, Ordering::SeqCst);
                continue;
            }
            let Some(tap) = tap.as_mut() else { continue };
            inject_batch(&bytes, "uplink", stats, |f| tap.inject_uplink(f));
        }
        let Some(t) = tap.as_mut() else {
            if stats.bye.load(Ordering::SeqCst) {
                break;
            }
            busy = false;
            continue;
        };
        // woken: the slots the world rang the tap's bell for; else (busy, or a timed-out
        // wait) every relayed slot
        let sent = t
            .poll_frames(!woke, &mut buf, |bytes| push_frame(&mut batch, bytes))
            .map_err(|source| BridgeError::Relay {
                what: "taking downlink frames".into(),
                source,
            })?;
        send_batch(&publ, &mut batch, out_key, &mut put_err);
        stats.sent.fetch_add(sent as u64, Ordering::Relaxed);
        busy = work + sent as u64 > 0;
        if let Some(e) = put_err.take() {
            tracing::warn!(error = %e, "a frame could not be sent over the link");
            stats.errors.fetch_add(1, Ordering::Relaxed);
        }
        if t.all_shut() {
            // every relayed agent got its shutdown frame: release the world's services now,
            // so that the world-server finds its run's domain idle when it ends; then wait
            // for the host's bye (or the stop)
            tracing::debug!("every relayed agent was shut down: the tap closes");
            tap = None;
            fds.truncate(1);
        }
    }
    Ok(())
}

/// A remote host's loop: uplinks of the relay host's agents go out on `out_key`, downlink
/// frames arriving on `in_key` are injected. Runs until `stop` is set or `keep_going`
/// (called every iteration, at least every 50 ms, and at once when `wake` is readable: an
/// eventfd that `keep_going` resets) says otherwise.
#[allow(clippy::too_many_arguments)]
pub fn pump_host(
    link: &Link,
    mut relay: RelayHost,
    out_key: &str,
    in_key: &str,
    stop: &AtomicBool,
    stats: &PumpStats,
    wake: Option<RawFd>,
    mut keep_going: impl FnMut(&RelayHost) -> Next,
) -> Result<()> {
    let inbox = Inbox::new(link, in_key)?;
    let publ = publisher(link, out_key)?;
    let mut fds = vec![inbox.efd.as_raw_fd(), relay.fd()];
    fds.extend(wake);
    let mut ready = Vec::new();
    let mut buf = Vec::new();
    let mut batch = Vec::new();
    let mut put_err: Option<BridgeError> = None;
    let mut busy = true;
    while !stop.load(Ordering::SeqCst) {
        match keep_going(&relay) {
            Next::Go => {}
            Next::Stop => break,
            Next::Done => {
                if let Err(e) = publ.put(swarm_ipc::relay::BYE.to_vec()).wait() {
                    tracing::debug!(error = %e, "the bye did not go out");
                }
                break;
            }
        }
        // as in `pump_tap`: sleep only after an iteration that found nothing
        let woke = if busy { false } else { wait(&fds, &mut ready) };
        reset(inbox.efd.as_raw_fd());
        let mut work = 0u64;
        while let Ok(bytes) = inbox.rx.try_recv() {
            work += 1;
            inject_batch(&bytes, "frame", stats, |f| relay.inject_frame(f));
        }
        let sent = relay
            .poll_uplinks(busy || !woke, &mut buf, |bytes| {
                push_frame(&mut batch, bytes)
            })
            .map_err(|source| BridgeError::Relay {
                what: "taking uplinks".into(),
                source,
            })?;
        send_batch(&publ, &mut batch, out_key, &mut put_err);
        stats.sent.fetch_add(sent as u64, Ordering::Relaxed);
        busy = work + sent as u64 > 0;
        if let Some(e) = put_err.take() {
            tracing::warn!(error = %e, "an uplink could not be sent over the link");
            stats.errors.fetch_add(1, Ordering::Relaxed);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batches_hold_their_frames_and_bad_ones_are_refused() {
        let mut b = Vec::new();
        push_frame(&mut b, &[1, 2, 3]);
        push_frame(&mut b, &[]);
        push_frame(&mut b, &[9; 300]);
        let f = frames_of(&b).unwrap();
        assert_eq!(f.len(), 3);
        assert_eq!(f[0], &[1, 2, 3]);
        assert!(f[1].is_empty());
        assert_eq!(f[2].len(), 300);
        assert!(frames_of(&b[..b.len() - 1]).is_none(), "cut");
        assert!(
            frames_of(&swarm_ipc::relay::BYE).is_none(),
            "the bye is no batch"
        );
        assert_eq!(frames_of(&[]).map(|f| f.len()), Some(0));
    }
}
