//! Counters and the owned frame shared by both sides.

use crate::wire::{BeaconWire, DownlinkHeader, ForagerWire, RejectReason};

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
    /// World: downlink frames not delivered (no process holds the slot, or its reader has
    /// a full ring: the new frame is dropped, never an old one).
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
    /// Agent: uplinks not taken (the world ended the run, or its ring for the port is full).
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
    /// Both: wake-ups that found nothing to do (a signal, or a notification for an earlier
    /// frame; harmless).
    pub empty_wakeups: u64,
    /// Kept for readers of `fleet.json`: notifications found only after a timed-out wait
    /// (the iceoryx2 listener's lost wake-ups; futex wake-ups are not lost, so 0).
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
