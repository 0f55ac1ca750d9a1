//! # The self-guided swarm controller
//!
//! Pure logic: every function maps inputs (what the robot heard, its compass, its region
//! flags) to outputs (what it broadcasts, the velocity it wants, its state changes). No I/O,
//! no clock, no global state; each agent owns its seeded random generator. Hosts wrap it:
//! the in-process engine (`swarm-engine`), the robot process and the hardware gateway
//! (`swarm-fleet`, `swarm-hardware`).
//!
//! Equation numbers refer to the thesis (S. Adams, TU Delft, 2021); rulings "R…" to
//! the project's specification, `docs/spec.md`.
//!
//! * [`equations`] — the update rules (3.6)–(3.18), each implemented once.
//! * [`controller`] — the agent state machine (beacon, F1, F2) and the phases of one step.
//! * [`messages`] — the two broadcasts (≤ 6 scalars each with two regions; one weight and
//!   velocity per leg on a tour) and the region flags.
//! * [`params`] — the controller parameters (Table 5.1) and their validation.
//! * [`seeding`] — deterministic derivation of independent random streams.
//! * [`reflex`] — the Elisa-3 motor loop: turn, drive, Algorithm 6 collision avoidance.
//! * [`step`] — one agent step (either clock): input, decisions, snapshot.
//! * [`setup`] — what an agent process needs from the run's validated configuration.
//!
//! ```
//! // Table 5.1's parameters, and the rule a bad value breaks
//! let mut p = swarm_controller::ControllerParams::default();
//! assert!(p.validate().is_empty());
//! p.epsilon = 2.0;
//! assert_eq!(p.validate()[0].key, "epsilon");
//! ```

#![forbid(unsafe_code)]

mod controller;
pub mod equations;
mod messages;
mod params;
pub mod reflex;
pub mod seeding;
pub mod setup;
pub mod step;

pub use controller::{initial_state, wrap_angle, Agent, BeaconAction, ForagerAction, Trip};
pub use messages::{weight_sum, Beacon, BeaconMsg, ForagerMsg, Foraging, Region, State, MAX_LEGS};
pub use params::{
    ControllerParams, DoubleUpdate, Evaporation, ParamError, RandomTurn, Reversal, VelocitySource,
};

/// Planar vector type used throughout (metres, metres per second).
pub type Vec2 = nalgebra::Vector2<f64>;
