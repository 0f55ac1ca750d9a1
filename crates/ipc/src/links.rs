//! Port type aliases and counters shared by both sides.

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use std::time::Duration;

use crate::wire::{BeaconWire, DownlinkHeader, ForagerWire, HeardWire, RejectReason, UplinkFrame};

pub(crate) type DownPub = Publisher<ipc::Service, [HeardWire], DownlinkHeader>;
pub(crate) type DownSub = Subscriber<ipc::Service, [HeardWire], DownlinkHeader>;
pub(crate) type DownService = PubSubFactory<ipc::Service, [HeardWire], DownlinkHeader>;
pub(crate) type UpPub = Publisher<ipc::Service, UplinkFrame, ()>;
pub(crate) type UpSub = Subscriber<ipc::Service, UplinkFrame, ()>;
pub(crate) type UpService = PubSubFactory<ipc::Service, UplinkFrame, ()>;
pub(crate) type Wake = EventFactory<ipc::Service>;
pub(crate) type WakeNotifier = Notifier<ipc::Service>;
pub(crate) type WakeListener = Listener<ipc::Service>;

/// Counters kept by either side (fields that do not apply to a side stay 0).
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct TransportStats {
    /// World (admission on): HELLOs refused — a wrong proof, or a generation the slot has
    /// already seen (a second HELLO for a live slot).
    pub impostors_refused: u64,
    /// World (admission on): frames dropped because they came from a port that does not own
    /// the slot (an impostor's, or a replaced process's).
    pub foreign_uplinks: u64,
    /// World (admission on): HELLOs of a newer generation that took a slot over (respawns).
    pub respawns_admitted: u64,
    /// World: downlink frames published.
    pub frames_sent: u64,
    /// World: downlink frames that reached no subscriber (agent gone, or its buffer full:
    /// with safe overflow off and `DiscardData` the new frame is dropped, never an old one).
    pub frames_undelivered: u64,
    /// World: frames that had more heard messages than `max_heard`.
    pub frames_truncated: u64,
    /// World: heard messages cut off because of `max_heard` (also in each frame's
    /// `n_dropped`).
    pub heard_dropped: u64,
    /// Agent: downlink frames received.
    pub frames_received: u64,
    /// Agent: downlink frames missing according to the sequence numbers.
    pub frames_lost: u64,
    /// Agent: heard records with an unknown tag (skipped).
    pub heard_malformed: u64,
    /// Agent: uplinks published.
    pub uplinks_sent: u64,
    /// Agent: uplinks that reached no subscriber (world gone or its buffer full).
    pub uplinks_undelivered: u64,
    /// World: uplinks received (valid or not).
    pub uplinks_received: u64,
    /// World: uplinks missing according to the sequence numbers.
    pub uplinks_lost: u64,
    /// World: uplinks that failed validation.
    pub uplinks_rejected: u64,
    /// World: rejections per [`RejectReason`] (indexed by [`RejectReason::index`]).
    pub rejected_by_reason: [u64; RejectReason::ALL.len()],
    /// Both: waits that ended with a timeout.
    pub wait_timeouts: u64,
    /// Both: wake-ups that carried no event (stale socket datagrams; harmless).
    pub empty_wakeups: u64,
    /// Both: events found by the extra `try_wait` after a timed-out wait (the NOTES'
    /// WaitSet/listener wake workaround paying off).
    pub late_events: u64,
}

/// An owned copy of a downlink frame (reuse one with `AgentTransport::wait_frame_into` to avoid
/// allocations).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DownlinkFrame {
    /// The header (with the transport's `seq`, counts and `n_dropped`).
    pub header: DownlinkHeader,
    /// Heard beacon broadcasts, in the order the world sent them.
    pub beacons: Vec<BeaconWire>,
    /// Heard forager broadcasts, in the order the world sent them.
    pub foragers: Vec<ForagerWire>,
}

/// Blocks until `listener`'s socket has a wake-up queued or `timeout` passes, with one
/// `ppoll(2)` on its descriptor; true if it is readable (or in error). A signal ends the wait
/// early (false).
///
/// Callers take the wake-ups with the non-blocking `Listener::try_wait` before (see below) and
/// after it, so the socket stays non-blocking for good: `Listener::timed_wait` switches it to
/// blocking and sets its receive timeout before every wait and back after (two `fcntl` pairs
/// and a `setsockopt` on top of the receives), which at ~1.6 wake-ups per agent and step was
/// most of a lockstep fleet's system calls (7 per agent wake-up; now 4: two receives before
/// the sleep, the poll, one receive).
///
/// The `try_wait` before the sleep is not optional. iceoryx2's listener state is "notified"
/// from a notifier's datagram until the next drain; a notifier that finds it notified sends
/// no datagram. A drain that takes the datagram of a notifier which marks the state notified
/// only after the drain began leaves it "notified" with an empty socket, and a `ppoll` then
/// would sleep through every later notification until its timeout. `timed_wait` checks the
/// state on entry; `try_wait` does the same and resets it. A drain that takes such a datagram
/// also takes that notifier's event (set before the datagram is sent) and so returns a
/// notification, and callers sleep only after a `try_wait` that returned none; what is left
/// (a notifier preempted between its event and its datagram across two drains) costs at most
/// one timeout, never a frame, as the NOTES' wake workaround allows.
///
/// `bell`: a second descriptor that also ends the wait when readable (the world's
/// [`crate::Doorbell`]).
pub(crate) fn wait_readable(
    listener: &WakeListener,
    timeout: Duration,
    bell: Option<std::os::fd::RawFd>,
) -> bool {
    // SAFETY: the descriptor is the listener's, open for the listener's lifetime (borrowed
    // here); ppoll only reads it.
    let fd = unsafe { listener.file_descriptor().native_handle() };
    let poll = |fd| libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    let mut p = [poll(fd), poll(bell.unwrap_or(-1))];
    let secs = timeout.as_secs().min(i64::MAX as u64 / 2);
    let ts = libc::timespec {
        tv_sec: secs as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: `n` valid pollfds, a valid timespec, no signal mask change.
    let n = if bell.is_some() { 2 } else { 1 };
    let r = unsafe { libc::ppoll(p.as_mut_ptr(), n, &ts, std::ptr::null()) };
    // an error or hang-up also ends the wait: the caller's `try_wait` reports it
    r > 0 && p[0].revents != 0
}

/// Sequence check shared by both directions: returns how many frames were skipped.
pub(crate) fn seq_gap(expected: &mut u64, got: u64) -> u64 {
    let gap = got.saturating_sub(*expected);
    if got < *expected {
        tracing::info!(
            expected = *expected,
            got,
            "sequence restarted (peer re-opened)"
        );
    }
    *expected = got + 1;
    gap
}
