//! Wire types: the plain `#[repr(C)]` records that travel through shared memory.
//!
//! Every type here is `Copy`, holds only `f64`/`u64`/`u32`/`u8` fields (and fixed arrays of
//! them) and carries an explicit `#[type_name("swarm/…/vN")]` so that every binary of the
//! workspace agrees on the type regardless of the Rust module path. Padding is spelled out as
//! `_pad` fields so the layout is fully defined and a zeroed value is a valid value.
//!
//! Uplink types (what an agent sends) have a `validate()` that never panics and returns a
//! [`RejectReason`] for NaN/inf values, excessive speeds, negative or huge weights and unknown
//! enum values.

use iceoryx2::prelude::ZeroCopySend;

/// Agent/forager state as carried on the wire.
pub mod state {
    /// No state (e.g. in the zeroed forager part of a beacon's uplink).
    pub const NONE: u8 = 0;
    /// Forager looking for the food region T.
    pub const F1: u8 = 1;
    /// Forager looking for the nest region S.
    pub const F2: u8 = 2;
    /// Beacon (standing still or, with moving beacons, drifting).
    pub const BEACON: u8 = 3;
    /// Not released from the nest yet, or disabled: takes no part.
    pub const INACTIVE: u8 = 4;
    /// Forager on leg 3 of a tour (tours between waypoints).
    pub const F3: u8 = 5;
    /// Forager on leg 4 of a tour.
    pub const F4: u8 = 6;
    /// Highest known value.
    pub const MAX: u8 = F4;
    /// The forager state of each leg, in leg order (`FORAGER[0]` = F1).
    pub const FORAGER: [u8; super::MAX_LEGS] = [F1, F2, F3, F4];
    /// The leg index (0 = F1) of forager state `s`; `None` for any other value.
    pub fn leg(s: u8) -> Option<usize> {
        FORAGER.iter().position(|&f| f == s)
    }
}

/// The most legs of a tour: every per-leg array on the wire has this length;
/// legs beyond a run's K are zero.
pub const MAX_LEGS: usize = 4;

/// Protocol phases of one lock-step control step (docs/spec.md §3).
pub mod phase {
    /// Not a step phase: hand-shake or control frames.
    pub const CONTROL: u8 = 0;
    /// A. Beacon broadcast.
    pub const BEACON_BROADCAST: u8 = 1;
    /// B. Forager act.
    pub const FORAGER_ACT: u8 = 2;
    /// C. Beacon update.
    pub const BEACON_UPDATE: u8 = 3;
    /// Real-time (asynchronous) mode: no phases.
    pub const ASYNC: u8 = 4;
    /// After phase B's move: a forager's compass and region flags (it may switch state).
    pub const POST_MOVE: u8 = 5;
    /// A motor tick of a world with bodies: compass and IR readings in, wheel speeds out.
    pub const MOTOR: u8 = 6;
    /// Highest known value.
    pub const MAX: u8 = MOTOR;
}

/// `UplinkFrame::kind`: what the agent did in this step/phase. Extensible: add constants at
/// the end and extend [`kind::is_known`].
pub mod kind {
    /// Nothing to report / silent (e.g. not released yet, or a beacon in phase A that only
    /// broadcasts).
    pub const NONE: u8 = 0;
    /// A forager moved with `velocity`.
    pub const FORAGER_MOVED: u8 = 1;
    /// A forager became a beacon (zeroed memory, does not move).
    pub const BECAME_BEACON: u8 = 2;
    /// A beacon stays where it is.
    pub const BEACON_STAYS: u8 = 3;
    /// A (moving) beacon moves with `velocity`.
    pub const BEACON_MOVES: u8 = 4;
    /// A beacon returned to its last foraging state.
    pub const BEACON_BECAME_FORAGER: u8 = 5;
    /// A trip event on its own (F1→F2 in T or F2→F1 in S). A forager that moves and
    /// completes a trip in the same phase sends `FORAGER_MOVED` with [`super::flags::TRIP`] instead.
    pub const TRIP: u8 = 6;
    /// Transport hand-shake: the agent's ports exist (sent by `AgentTransport::open`).
    pub const HELLO: u8 = 100;
    /// The agent leaves cleanly (sent by `AgentTransport::say_goodbye`).
    pub const BYE: u8 = 101;

    /// Whether `k` is a known kind.
    pub const fn is_known(k: u8) -> bool {
        matches!(k, 0..=6 | HELLO | BYE)
    }
}

/// `UplinkFrame::flags` bits.
pub mod flags {
    /// `forager` holds a forager broadcast (state, Δ, v, in-region) to deliver.
    pub const FORAGER_BROADCAST: u32 = 1 << 0;
    /// `beacon` holds a beacon broadcast (ω, v) to deliver.
    pub const BEACON_BROADCAST: u32 = 1 << 1;
    /// A trip was completed in this phase.
    pub const TRIP: u32 = 1 << 2;
    /// The forager switched F1↔F2 in this phase.
    pub const STATE_SWITCHED: u32 = 1 << 3;
    /// `velocity` holds a beacon's move (moving beacons), also when the beacon became a
    /// forager in the same update (`kind::BEACON_BECAME_FORAGER`: it moves, then forages).
    pub const BEACON_MOVED: u32 = 1 << 4;
    /// All known bits.
    pub const KNOWN: u32 =
        FORAGER_BROADCAST | BEACON_BROADCAST | TRIP | STATE_SWITCHED | BEACON_MOVED;
}

/// `DownlinkHeader::region` bits.
pub mod region {
    /// The agent is inside the nest S.
    pub const IN_NEST: u8 = 1 << 0;
    /// The agent is inside the food region T.
    pub const IN_FOOD: u8 = 1 << 1;
    /// The agent is inside waypoint region R_{i+2} of a tour: bit `IN_WAYPOINT << i`.
    pub const IN_WAYPOINT: u8 = 1 << 2;
}

/// `DownlinkHeader::flags` bits.
pub mod downlink_flags {
    /// The agent has been released from the nest.
    pub const RELEASED: u8 = 1 << 0;
    /// The agent is enabled (not temporarily failed).
    pub const ENABLED: u8 = 1 << 1;
    /// The run is over: the agent should exit cleanly (no reply expected).
    pub const SHUTDOWN: u8 = 1 << 2;
    /// Phase C in a dynamic world: an obstacle pushed this beacon aside (it switches to
    /// foraging instead of updating).
    pub const PUSHED: u8 = 1 << 3;
    /// Before this frame's phase, the agent takes the post-move report of its last move
    /// (`moved_compass`, `moved_region`, as a [`POST_MOVE`](crate::wire::phase::POST_MOVE) frame would have carried
    /// them). The world skips that frame, and answers the report itself, only where the
    /// report cannot switch the agent's state (outside its goal region, where it only takes
    /// the compass as its heading: `swarm_controller::step::Snapshot::after_quiet_move`); it
    /// hands the report over with the agent's next frame, whatever its phase.
    pub const QUIET_MOVE: u8 = 1 << 4;
}

/// Why an uplink was rejected. Small and `Copy`; [`RejectReason::name`] gives a stable
/// snake-case name for logs and counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RejectReason {
    /// A NaN or infinite value somewhere in the frame.
    NonFinite,
    /// `|velocity|` (or a broadcast velocity) above the allowed maximum speed.
    SpeedTooHigh,
    /// A negative weight ω or reward Δ.
    NegativeWeight,
    /// A weight ω or reward Δ above the allowed maximum.
    WeightTooLarge,
    /// Unknown `kind`.
    UnknownKind,
    /// Unknown agent `state` or forager state.
    UnknownState,
    /// Unknown `phase`.
    UnknownPhase,
    /// Unknown `flags` bit, or `in_region` not 0/1.
    BadFlags,
}

impl RejectReason {
    /// All reasons, e.g. to index counters.
    pub const ALL: [RejectReason; 8] = [
        RejectReason::NonFinite,
        RejectReason::SpeedTooHigh,
        RejectReason::NegativeWeight,
        RejectReason::WeightTooLarge,
        RejectReason::UnknownKind,
        RejectReason::UnknownState,
        RejectReason::UnknownPhase,
        RejectReason::BadFlags,
    ];

    /// Stable snake-case name.
    pub const fn name(self) -> &'static str {
        match self {
            RejectReason::NonFinite => "non_finite",
            RejectReason::SpeedTooHigh => "speed_too_high",
            RejectReason::NegativeWeight => "negative_weight",
            RejectReason::WeightTooLarge => "weight_too_large",
            RejectReason::UnknownKind => "unknown_kind",
            RejectReason::UnknownState => "unknown_state",
            RejectReason::UnknownPhase => "unknown_phase",
            RejectReason::BadFlags => "bad_flags",
        }
    }

    /// Position in [`RejectReason::ALL`].
    pub const fn index(self) -> usize {
        self as usize
    }
}

impl std::fmt::Display for RejectReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Bounds used by `validate()`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Largest allowed speed |v| of `velocity` and of every broadcast velocity (m/s).
    /// A relative slack of 1e-9 absorbs rounding of normalised vectors.
    pub max_speed: f64,
    /// Largest allowed weight ω and reward Δ.
    pub max_weight: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_speed: 1.0,
            max_weight: 1e6,
        }
    }
}

impl Limits {
    fn check_speed(&self, v: [f64; 2]) -> Result<(), RejectReason> {
        check_finite(&v)?;
        let speed = v[0].hypot(v[1]);
        if speed > self.max_speed * (1.0 + 1e-9) {
            return Err(RejectReason::SpeedTooHigh);
        }
        Ok(())
    }

    fn check_weight(&self, w: f64) -> Result<(), RejectReason> {
        if !w.is_finite() {
            return Err(RejectReason::NonFinite);
        }
        if w < 0.0 {
            return Err(RejectReason::NegativeWeight);
        }
        if w > self.max_weight {
            return Err(RejectReason::WeightTooLarge);
        }
        Ok(())
    }
}

fn check_finite(values: &[f64]) -> Result<(), RejectReason> {
    if values.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(RejectReason::NonFinite)
    }
}

/// A beacon broadcast: weights ω^{F1}, ω^{F2} and guiding velocities v^{F1}, v^{F2}; on a
/// tour one weight and one guiding velocity per leg (legs beyond K are zero).
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("swarm/BeaconWire/v2")]
pub struct BeaconWire {
    /// `[ω^{F1}, ω^{F2}, …]`.
    pub w: [f64; MAX_LEGS],
    /// `[v^{F1}, v^{F2}, …]`.
    pub v: [[f64; 2]; MAX_LEGS],
}

impl BeaconWire {
    /// Checks finiteness first (a NaN anywhere is `NonFinite`), then weights, then speeds.
    pub fn validate(&self, limits: &Limits) -> Result<(), RejectReason> {
        check_finite(&self.w)?;
        for v in &self.v {
            check_finite(v)?;
        }
        for w in self.w {
            limits.check_weight(w)?;
        }
        for v in self.v {
            limits.check_speed(v)?;
        }
        Ok(())
    }
}

/// A forager broadcast: state, Δ for F1 and F2, the velocity it arrived with, in-region flag.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("swarm/ForagerWire/v1")]
pub struct ForagerWire {
    /// [`state::F1`] or [`state::F2`] ([`state::NONE`] only in an uplink that carries no
    /// forager broadcast).
    pub state: u8,
    /// 1 if inside S or T, else 0.
    pub in_region: u8,
    /// Explicit padding (zero).
    pub _pad: [u8; 6],
    /// `[Δ^{F1}, Δ^{F2}]`.
    pub delta: [f64; 2],
    /// `v_f(k)`.
    pub v: [f64; 2],
}

impl ForagerWire {
    /// A forager broadcast.
    pub fn new(state: u8, in_region: bool, delta: [f64; 2], v: [f64; 2]) -> Self {
        ForagerWire {
            state,
            in_region: u8::from(in_region),
            _pad: [0; 6],
            delta,
            v,
        }
    }

    /// Checks a forager broadcast: state must be a forager state (F1, F2, or a tour's F3, F4).
    pub fn validate(&self, limits: &Limits) -> Result<(), RejectReason> {
        self.validate_values(limits)?;
        if state::leg(self.state).is_none() {
            return Err(RejectReason::UnknownState);
        }
        Ok(())
    }

    /// Everything but the state (finiteness, Δ range, speed, in-region flag).
    fn validate_values(&self, limits: &Limits) -> Result<(), RejectReason> {
        check_finite(&self.delta)?;
        check_finite(&self.v)?;
        for d in self.delta {
            limits.check_weight(d)?;
        }
        limits.check_speed(self.v)?;
        if self.in_region > 1 {
            return Err(RejectReason::BadFlags);
        }
        Ok(())
    }
}

/// One heard message inside a downlink frame: a tagged, compact union of [`BeaconWire`] and
/// [`ForagerWire`] (104 bytes instead of 136 for a struct holding both). Use
/// [`HeardWire::beacon`]/[`HeardWire::forager`] to build and
/// [`HeardWire::as_beacon`]/[`HeardWire::as_forager`] to read.
///
/// Layout: beacon: `a = w`, `b = v`; forager: `a = delta`, `b[0] = v`, `b[1] = 0`,
/// `state`/`in_region` used.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("swarm/HeardWire/v2")]
pub struct HeardWire {
    /// [`HeardWire::TAG_BEACON`] or [`HeardWire::TAG_FORAGER`].
    pub tag: u8,
    /// Forager state (forager only).
    pub state: u8,
    /// Forager in-region flag (forager only).
    pub in_region: u8,
    /// Explicit padding (zero).
    pub _pad: [u8; 5],
    /// Beacon ω, or forager Δ in the first two entries.
    pub a: [f64; MAX_LEGS],
    /// Beacon guiding velocities, or `[v_f, 0, …]` for a forager.
    pub b: [[f64; 2]; MAX_LEGS],
}

impl HeardWire {
    /// Tag of a beacon broadcast.
    pub const TAG_BEACON: u8 = 1;
    /// Tag of a forager broadcast.
    pub const TAG_FORAGER: u8 = 2;

    /// Wraps a beacon broadcast.
    pub fn beacon(b: &BeaconWire) -> Self {
        HeardWire {
            tag: Self::TAG_BEACON,
            state: 0,
            in_region: 0,
            _pad: [0; 5],
            a: b.w,
            b: b.v,
        }
    }

    /// Wraps a forager broadcast.
    pub fn forager(f: &ForagerWire) -> Self {
        HeardWire {
            tag: Self::TAG_FORAGER,
            state: f.state,
            in_region: f.in_region,
            _pad: [0; 5],
            a: [f.delta[0], f.delta[1], 0.0, 0.0],
            b: [f.v, [0.0; 2], [0.0; 2], [0.0; 2]],
        }
    }

    /// The beacon broadcast, if this is one.
    pub fn as_beacon(&self) -> Option<BeaconWire> {
        (self.tag == Self::TAG_BEACON).then_some(BeaconWire {
            w: self.a,
            v: self.b,
        })
    }

    /// The forager broadcast, if this is one.
    pub fn as_forager(&self) -> Option<ForagerWire> {
        (self.tag == Self::TAG_FORAGER).then_some(ForagerWire::new(
            self.state,
            self.in_region != 0,
            [self.a[0], self.a[1]],
            self.b[0],
        ))
    }
}

/// Header of a downlink frame world→agent i for one step/phase; written in the slot's ring
/// entry before the frame's `[HeardWire]` records.
///
/// `seq`, `n_beacons`, `n_foragers` and `n_dropped` are filled in by
/// `WorldTransport::publish_to`; whatever the caller puts there is overwritten.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("swarm/DownlinkHeader/v4")]
pub struct DownlinkHeader {
    /// Control step counter k.
    pub run_step: u64,
    /// Per-agent downlink sequence number, starting at 0 (set by the transport).
    pub seq: u64,
    /// IR proximity readings ps0…ps7 (motor ticks of the Elisa-3 world; else zero).
    pub ir: [f64; 8],
    /// Compass: the agent's heading α (rad).
    pub compass: f64,
    /// [`phase::BEACON_UPDATE`] only: the summed weights of the beacon's own phase-A
    /// broadcast as the others heard it (with the 5.9 noise), for the outranking rule 3.16
    /// (zero in every other frame).
    pub own_on_air: f64,
    /// Heard beacon broadcasts in the payload (they come first).
    pub n_beacons: u32,
    /// Heard forager broadcasts in the payload (after the beacons).
    pub n_foragers: u32,
    /// Heard messages that did not fit into `max_heard` and were dropped (never silently:
    /// also counted in the world's `TransportStats::heard_dropped`).
    pub n_dropped: u32,
    /// One of [`phase`].
    pub phase: u8,
    /// [`region`] bits.
    pub region: u8,
    /// [`downlink_flags`] bits.
    pub flags: u8,
    /// With [`downlink_flags::QUIET_MOVE`]: the [`region`] bits of the skipped post-move
    /// report (else zero).
    pub moved_region: u8,
    /// With [`downlink_flags::QUIET_MOVE`]: the compass of the skipped post-move report
    /// (else zero).
    pub moved_compass: f64,
}

impl DownlinkHeader {
    /// A header for `run_step`/`phase` with everything else zero.
    pub fn new(run_step: u64, phase: u8) -> Self {
        DownlinkHeader {
            run_step,
            phase,
            ..Default::default()
        }
    }

    /// Inside the nest S.
    pub fn in_nest(&self) -> bool {
        self.region & region::IN_NEST != 0
    }

    /// Inside the food region T.
    pub fn in_food(&self) -> bool {
        self.region & region::IN_FOOD != 0
    }

    /// Released from the nest.
    pub fn released(&self) -> bool {
        self.flags & downlink_flags::RELEASED != 0
    }

    /// Enabled (not temporarily failed).
    pub fn enabled(&self) -> bool {
        self.flags & downlink_flags::ENABLED != 0
    }

    /// The run is over.
    pub fn shutdown(&self) -> bool {
        self.flags & downlink_flags::SHUTDOWN != 0
    }

    /// The skipped post-move report this frame hands over (compass, [`region`] bits), if any
    /// (see [`downlink_flags::QUIET_MOVE`]).
    pub fn quiet_move(&self) -> Option<(f64, u8)> {
        (self.flags & downlink_flags::QUIET_MOVE != 0)
            .then_some((self.moved_compass, self.moved_region))
    }
}

/// An uplink frame agent i→world for one step/phase. The world attributes it to the agent by
/// the service it arrived on, never by anything in here.
///
/// `seq` is filled in by `AgentTransport::send`. The world logs `state`, `heading`,
/// `beacon.w` and `beacon.v` for the trace.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("swarm/UplinkFrame/v3")]
pub struct UplinkFrame {
    /// The step this answers (echo of `DownlinkHeader::run_step`).
    pub run_step: u64,
    /// Per-agent uplink sequence number, starting at 0 with the HELLO (set by the transport).
    pub seq: u64,
    /// The velocity the agent wants to move with for τ (zero if it stands still).
    pub velocity: [f64; 2],
    /// The agent's heading α after this step (rad).
    pub heading: f64,
    /// The forager broadcast (valid if [`flags::FORAGER_BROADCAST`]).
    pub forager: ForagerWire,
    /// The beacon broadcast / memory (valid if [`flags::BEACON_BROADCAST`]; logged for the
    /// trace whenever `state` is [`state::BEACON`]).
    pub beacon: BeaconWire,
    /// [`flags`] bits.
    pub flags: u32,
    /// One of [`phase`] (echo).
    pub phase: u8,
    /// One of [`kind`].
    pub kind: u8,
    /// One of [`state`]: the agent's state after this step.
    pub state: u8,
    /// Explicit padding (zero).
    pub _pad: u8,
    /// [`kind::HELLO`] only: who claims the slot (zero in every other frame).
    pub hello: HelloWire,
}

/// The claim a HELLO carries: the sender's process id, the slot's generation (0 for the first
/// process of a slot, +1 per respawn) and a proof that the orchestrator issued this triple
/// (`crate::admission`). The world admits a HELLO only with a correct proof and a generation
/// newer than the slot's current one.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("swarm/HelloWire/v1")]
pub struct HelloWire {
    /// The sender's process id.
    pub pid: u32,
    /// The slot's generation.
    pub generation: u32,
    /// HMAC-SHA1 proof.
    pub proof: [u8; 20],
    /// Explicit padding (zero).
    pub _pad: [u8; 4],
}

impl UplinkFrame {
    /// A frame answering `run_step`/`phase` with everything else zero.
    pub fn new(run_step: u64, phase: u8, kind: u8) -> Self {
        UplinkFrame {
            run_step,
            phase,
            kind,
            ..Default::default()
        }
    }

    /// Validates every field; never panics. Order of checks: finiteness of every float, then
    /// enums/flags, then speeds and weights.
    pub fn validate(&self, limits: &Limits) -> Result<(), RejectReason> {
        check_finite(&self.velocity)?;
        check_finite(&[self.heading])?;
        check_finite(&self.forager.delta)?;
        check_finite(&self.forager.v)?;
        check_finite(&self.beacon.w)?;
        for v in &self.beacon.v {
            check_finite(v)?;
        }
        if !kind::is_known(self.kind) {
            return Err(RejectReason::UnknownKind);
        }
        if self.phase > phase::MAX {
            return Err(RejectReason::UnknownPhase);
        }
        if self.state > state::MAX {
            return Err(RejectReason::UnknownState);
        }
        if self.flags & !flags::KNOWN != 0 {
            return Err(RejectReason::BadFlags);
        }
        limits.check_speed(self.velocity)?;
        if self.flags & flags::FORAGER_BROADCAST != 0 {
            self.forager.validate(limits)?;
        } else {
            self.forager.validate_values(limits)?;
            if self.forager.state != state::NONE && state::leg(self.forager.state).is_none() {
                return Err(RejectReason::UnknownState);
            }
        }
        self.beacon.validate(limits)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn good() -> UplinkFrame {
        let mut f = UplinkFrame::new(7, phase::FORAGER_ACT, kind::FORAGER_MOVED);
        f.velocity = [0.6, 0.8];
        f.heading = 0.9;
        f.state = state::F1;
        f.flags = flags::FORAGER_BROADCAST;
        f.forager = ForagerWire::new(state::F1, true, [1.0, 0.5], [0.0, -1.0]);
        f.beacon = BeaconWire {
            w: [0.0, 3.0, 0.0, 0.0],
            v: [[0.1, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]],
        };
        f
    }

    fn reason(f: &UplinkFrame) -> Option<RejectReason> {
        f.validate(&Limits::default()).err()
    }

    #[test]
    fn good_frame_passes() {
        assert_eq!(reason(&good()), None);
        assert_eq!(reason(&UplinkFrame::default()), None);
    }

    #[test]
    fn non_finite_anywhere() {
        let cases: [fn(&mut UplinkFrame); 7] = [
            |f| f.velocity[0] = f64::NAN,
            |f| f.velocity[1] = f64::INFINITY,
            |f| f.heading = f64::NEG_INFINITY,
            |f| f.forager.delta[1] = f64::NAN,
            |f| f.forager.v[0] = f64::NAN,
            |f| f.beacon.w[0] = f64::INFINITY,
            |f| f.beacon.v[1][1] = f64::NAN,
        ];
        for mutate in cases {
            let mut f = good();
            mutate(&mut f);
            assert_eq!(reason(&f), Some(RejectReason::NonFinite), "{f:?}");
        }
    }

    #[test]
    fn speed_too_high() {
        let mut f = good();
        f.velocity = [0.8, 0.61];
        assert_eq!(reason(&f), Some(RejectReason::SpeedTooHigh));
        let mut f = good();
        f.forager.v = [-2.0, 0.0];
        assert_eq!(reason(&f), Some(RejectReason::SpeedTooHigh));
        let mut f = good();
        f.beacon.v[1] = [0.0, 1.5];
        assert_eq!(reason(&f), Some(RejectReason::SpeedTooHigh));
        // exactly at the limit, with rounding noise, passes
        let mut f = good();
        let a = 0.3f64;
        f.velocity = [a.cos(), a.sin()];
        assert_eq!(reason(&f), None);
    }

    #[test]
    fn negative_weight() {
        let mut f = good();
        f.beacon.w[1] = -0.1;
        assert_eq!(reason(&f), Some(RejectReason::NegativeWeight));
        let mut f = good();
        f.forager.delta[0] = -1e-12;
        assert_eq!(reason(&f), Some(RejectReason::NegativeWeight));
    }

    #[test]
    fn weight_too_large() {
        let mut f = good();
        f.beacon.w[0] = 2e6;
        assert_eq!(reason(&f), Some(RejectReason::WeightTooLarge));
        let mut f = good();
        f.forager.delta[1] = 1e7;
        assert_eq!(reason(&f), Some(RejectReason::WeightTooLarge));
        let limits = Limits {
            max_speed: 1.0,
            max_weight: 10.0,
        };
        let mut f = good();
        f.beacon.w[0] = 11.0;
        assert_eq!(f.validate(&limits), Err(RejectReason::WeightTooLarge));
    }

    #[test]
    fn unknown_enums_and_flags() {
        let mut f = good();
        f.kind = 42;
        assert_eq!(reason(&f), Some(RejectReason::UnknownKind));
        let mut f = good();
        f.phase = 9;
        assert_eq!(reason(&f), Some(RejectReason::UnknownPhase));
        let mut f = good();
        f.state = 77;
        assert_eq!(reason(&f), Some(RejectReason::UnknownState));
        let mut f = good();
        f.forager.state = 0; // a forager broadcast without a forager state
        assert_eq!(reason(&f), Some(RejectReason::UnknownState));
        let mut f = good();
        f.flags = 1 << 20;
        assert_eq!(reason(&f), Some(RejectReason::BadFlags));
        let mut f = good();
        f.forager.in_region = 2;
        assert_eq!(reason(&f), Some(RejectReason::BadFlags));
    }

    #[test]
    fn parts_validate_on_their_own() {
        let l = Limits::default();
        assert_eq!(
            BeaconWire {
                w: [-1.0, 0.0, 0.0, 0.0],
                v: [[0.0; 2]; MAX_LEGS]
            }
            .validate(&l),
            Err(RejectReason::NegativeWeight)
        );
        assert_eq!(
            ForagerWire::new(3, false, [0.0; 2], [0.0; 2]).validate(&l),
            Err(RejectReason::UnknownState)
        );
        assert_eq!(
            ForagerWire::new(state::F2, false, [0.0; 2], [f64::NAN, 0.0]).validate(&l),
            Err(RejectReason::NonFinite)
        );
    }

    #[test]
    fn reason_names_are_unique() {
        let mut names: Vec<_> = RejectReason::ALL.iter().map(|r| r.name()).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), RejectReason::ALL.len());
        for (i, r) in RejectReason::ALL.iter().enumerate() {
            assert_eq!(r.index(), i);
        }
    }

    #[test]
    fn heard_round_trip_and_sizes() {
        let b = BeaconWire {
            w: [1.0, 2.0, 3.0, 0.0],
            v: [[0.1, 0.2], [0.3, 0.4], [0.5, 0.6], [0.0; 2]],
        };
        let f = ForagerWire::new(state::F2, true, [0.5, 0.25], [0.7, -0.7]);
        assert_eq!(HeardWire::beacon(&b).as_beacon(), Some(b));
        assert_eq!(HeardWire::beacon(&b).as_forager(), None);
        assert_eq!(HeardWire::forager(&f).as_forager(), Some(f));
        assert_eq!(HeardWire::forager(&f).as_beacon(), None);
        assert_eq!(std::mem::size_of::<HeardWire>(), 104);
        assert_eq!(std::mem::size_of::<BeaconWire>(), 96);
        assert_eq!(std::mem::size_of::<ForagerWire>(), 40);
        assert_eq!(std::mem::size_of::<DownlinkHeader>(), 120);
        assert_eq!(std::mem::size_of::<HelloWire>(), 32);
        assert_eq!(std::mem::size_of::<UplinkFrame>(), 216);
    }
}
