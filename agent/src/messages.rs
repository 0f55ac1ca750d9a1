//! What agents say and sense. Both broadcasts carry at most six scalars (SPEC section 1).

use crate::Vec2;
use serde::{Deserialize, Serialize};

/// A foraging state: F1 looks for the food T, F2 looks for the nest S.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Foraging {
    F1,
    F2,
}

impl Foraging {
    /// The inverse state s̄ (F̄1 = F2, F̄2 = F1).
    #[inline]
    pub fn inverse(self) -> Foraging {
        match self {
            Foraging::F1 => Foraging::F2,
            Foraging::F2 => Foraging::F1,
        }
    }
    /// Index into the per-state arrays `[F1, F2]`.
    #[inline]
    pub fn idx(self) -> usize {
        match self {
            Foraging::F1 => 0,
            Foraging::F2 => 1,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Foraging::F1 => "F1",
            Foraging::F2 => "F2",
        }
    }
}

/// An agent's role.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum State {
    Beacon,
    Forager(Foraging),
}

impl State {
    pub fn name(self) -> &'static str {
        match self {
            State::Beacon => "B",
            State::Forager(f) => f.name(),
        }
    }
    pub fn is_beacon(self) -> bool {
        matches!(self, State::Beacon)
    }
}

/// The region flags a robot senses: inside the nest S, inside the food T.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Region {
    pub in_nest: bool,
    pub in_food: bool,
}

impl Region {
    /// Inside S or T: the flag foragers broadcast.
    #[inline]
    pub fn any(self) -> bool {
        self.in_nest || self.in_food
    }
}

/// A beacon broadcast (phase A): ω^{F1}, ω^{F2}, v^{F1}, v^{F2} — six scalars.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BeaconMsg {
    pub w: [f64; 2],
    pub v: [Vec2; 2],
}

impl BeaconMsg {
    /// ω^{F1} + ω^{F2}.
    #[inline]
    pub fn weight_sum(&self) -> f64 {
        self.w[0] + self.w[1]
    }
}

/// A forager broadcast (phase B): state, Δ (for its own state; for both states with double
/// updating), the velocity it arrived with, and whether it is inside S or T — at most six
/// scalars.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ForagerMsg {
    pub state: Foraging,
    /// Δ^{F1}, Δ^{F2}. Without double updating only the entry of `state` is meaningful
    /// (the other is zero).
    pub delta: [f64; 2],
    pub v: Vec2,
    pub in_region: bool,
}
