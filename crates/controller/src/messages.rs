//! What agents say and sense. With the thesis's two regions both broadcasts carry at most six
//! scalars (docs/spec.md §1); a tour of K regions (thesis 6.2) has a beacon carry one
//! weight and one guiding velocity per leg.

use crate::Vec2;
use serde::{Deserialize, Serialize};

/// The most legs (regions) of a tour: the nest and up to three further regions. The
/// per-leg memories are fixed-size arrays of this length (no allocation per step); legs
/// beyond a run's K stay zero.
pub const MAX_LEGS: usize = 4;

/// A foraging state F_j, j = 1..K: "on leg j, heading for region R_{j mod K}" (R_0 is the
/// nest S, R_1 the food T, R_2.. the further waypoints of a tour). With the thesis's two
/// regions F1 looks for the food T and F2 for the nest S.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Foraging(u8);

impl Foraging {
    /// Leg 1: from the nest to the food.
    pub const F1: Foraging = Foraging(0);
    /// Leg 2: from the food to the nest (K = 2) or to the next waypoint.
    pub const F2: Foraging = Foraging(1);

    /// The state of leg `idx + 1` (`None` beyond [`MAX_LEGS`]).
    #[inline]
    pub fn leg(idx: usize) -> Option<Foraging> {
        (idx < MAX_LEGS).then_some(Foraging(idx as u8))
    }
    /// The next leg's state F_{(j mod K)+1} in a tour of `legs` legs; with two legs the
    /// inverse state s̄ (F̄1 = F2, F̄2 = F1).
    #[inline]
    pub fn next(self, legs: usize) -> Foraging {
        let n = self.0 as usize + 1;
        Foraging(if n >= legs { 0 } else { n as u8 })
    }
    /// The previous leg's state (the inverse of [`Foraging::next`]).
    #[inline]
    pub fn prev(self, legs: usize) -> Foraging {
        Foraging(if self.0 == 0 {
            legs.saturating_sub(1) as u8
        } else {
            self.0 - 1
        })
    }
    /// Index into the per-leg arrays (F1 → 0, F2 → 1, …). It is also the index of the
    /// region this leg starts from; the next leg's index is the region it heads for.
    #[inline]
    pub fn idx(self) -> usize {
        self.0 as usize
    }
    /// Its name: `"F1"`, `"F2"`, ….
    pub fn name(self) -> &'static str {
        ["F1", "F2", "F3", "F4"][self.idx()]
    }
}

impl From<Foraging> for String {
    fn from(f: Foraging) -> String {
        f.name().to_string()
    }
}

impl TryFrom<String> for Foraging {
    type Error = String;
    fn try_from(s: String) -> Result<Foraging, String> {
        s.strip_prefix('F')
            .and_then(|n| n.parse::<usize>().ok())
            .and_then(|n| n.checked_sub(1))
            .and_then(Foraging::leg)
            .ok_or_else(|| format!("unknown foraging state `{s}`"))
    }
}

/// An agent's role.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum State {
    /// A beacon: broadcasts its per-leg memory and updates it from what foragers say.
    Beacon,
    /// A forager in foraging state F_j.
    Forager(Foraging),
}

impl State {
    /// Its short name: `"B"` for a beacon, else the foraging state's (`"F1"`, …).
    pub fn name(self) -> &'static str {
        match self {
            State::Beacon => "B",
            State::Forager(f) => f.name(),
        }
    }
    /// Whether it is a beacon.
    pub fn is_beacon(self) -> bool {
        matches!(self, State::Beacon)
    }
}

/// The region flags a robot senses: inside the nest S (R_0), inside the food T (R_1), and,
/// on a tour, inside its further waypoints R_2.. (`waypoints` bit i: inside R_{i+2}).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Region {
    /// Inside the nest S (R_0).
    pub in_nest: bool,
    /// Inside the food T (R_1).
    pub in_food: bool,
    /// Bit i: inside waypoint R_{i+2} (tours only).
    #[serde(default)]
    pub waypoints: u8,
}

impl Region {
    /// Inside any region (S, T or a waypoint): the flag foragers broadcast.
    #[inline]
    pub fn any(self) -> bool {
        self.in_nest || self.in_food || self.waypoints != 0
    }
    /// Inside region R_`r` (R_0 = S, R_1 = T, R_2.. the waypoints).
    #[inline]
    pub fn inside(self, r: usize) -> bool {
        match r {
            0 => self.in_nest,
            1 => self.in_food,
            _ => r < 2 + 8 && self.waypoints & (1 << (r - 2)) != 0,
        }
    }
}

/// A beacon broadcast (phase A): one weight ω^{F_j} and one guiding velocity v^{F_j} per
/// leg; with two regions ω^{F1}, ω^{F2}, v^{F1}, v^{F2} — six scalars.
///
/// `L` is how many legs the record holds: [`MAX_LEGS`] on the wire and in the agent
/// processes ([`BeaconMsg`]); the in-process engine stores exactly 2 legs when a run has no
/// tour (its hot records are then half the size). Legs beyond the run's K are zero, so a
/// run computes the same numbers whatever `L` holds it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Beacon<const L: usize> {
    /// The weights ω^{F_j}, one per leg.
    pub w: [f64; L],
    /// The guiding velocities v^{F_j} (m/s), one per leg.
    pub v: [Vec2; L],
}

/// A beacon broadcast with room for every leg of a tour (the wire's and the agents' record).
pub type BeaconMsg = Beacon<MAX_LEGS>;

impl<const L: usize> Default for Beacon<L> {
    fn default() -> Self {
        Beacon {
            w: [0.0; L],
            v: [Vec2::zeros(); L],
        }
    }
}

impl<const L: usize> Beacon<L> {
    /// A broadcast of a two-region run: ω^{F1}, ω^{F2}, v^{F1}, v^{F2}.
    pub fn two(w: [f64; 2], v: [Vec2; 2]) -> Self {
        let mut m = Self::default();
        m.w[..2].copy_from_slice(&w);
        m.v[..2].copy_from_slice(&v);
        m
    }
    /// Σ_j ω^{F_j} (ω^{F1} + ω^{F2} with two regions; the unused legs add zero).
    #[inline]
    pub fn weight_sum(&self) -> f64 {
        weight_sum(&self.w)
    }
    /// The same broadcast in a record of `M` legs: legs beyond `L` are zero, legs beyond
    /// `M` are dropped (they are zero in any run whose K fits `M`).
    #[inline]
    pub fn resize<const M: usize>(&self) -> Beacon<M> {
        let mut out = Beacon::<M>::default();
        let n = L.min(M);
        out.w[..n].copy_from_slice(&self.w[..n]);
        out.v[..n].copy_from_slice(&self.v[..n]);
        out
    }
}

/// The serde form of a [`BeaconMsg`]: `{ w, v }`.
#[derive(Serialize, Deserialize)]
#[serde(rename = "BeaconMsg")]
struct BeaconSerde {
    w: [f64; MAX_LEGS],
    v: [Vec2; MAX_LEGS],
}

impl Serialize for Beacon<MAX_LEGS> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        BeaconSerde {
            w: self.w,
            v: self.v,
        }
        .serialize(s)
    }
}

impl<'de> Deserialize<'de> for Beacon<MAX_LEGS> {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let BeaconSerde { w, v } = BeaconSerde::deserialize(d)?;
        Ok(Beacon { w, v })
    }
}

/// Σ_j ω_j, in leg order (the unused legs are zero and leave the sum's bits unchanged).
#[inline]
pub fn weight_sum<const L: usize>(w: &[f64; L]) -> f64 {
    w.iter().skip(1).fold(w[0], |s, &x| s + x)
}

/// A forager broadcast (phase B): state, Δ (for its own leg; with double updating also for
/// the leg whose field it follows), the velocity it arrived with, and whether it is inside a
/// region — at most six scalars.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ForagerMsg {
    /// The sender's foraging state s.
    pub state: Foraging,
    /// `[Δ^{s}, Δ^{next(s)}]`: its own leg's Δ and, with double updating, that of the leg
    /// it follows (the next leg; with two regions the other state). Without double updating
    /// the second entry is zero.
    pub delta: [f64; 2],
    /// The velocity it arrived with (m/s), per `velocity_source`.
    pub v: Vec2,
    /// Whether it is inside any region (S, T or a waypoint).
    pub in_region: bool,
}
