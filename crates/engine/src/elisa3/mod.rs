//! # The Elisa-3 world model (docs/spec.md §6, thesis 5.1.3)
//!
//! Disc robots (radius 0.027 m, mass 0.039 kg) with differential drive in a rapier2d
//! rigid-body world, colliding with the arena walls, the obstacles and each other through
//! rapier's contacts; eight IR proximity rays per robot read through the specification's table with
//! seeded noise. The motor loop that turns readings into wheel speeds lives on the robot side
//! ([`swarm_controller::reflex`]).
//!
//! * [`Elisa3Params`] — the physical parameters and their validation.
//! * [`Elisa3World`] — the physics: build, command wheels, step, read poses and sensors.
//!
//! Conventions: headings counter-clockwise from +x (rad); IR sensors numbered clockwise,
//! ps_k looking along heading − k·45° (ps0 forward, ps2 right, ps4 back, ps6 left); wheel
//! speeds `[left, right]` in m/s.

mod ir_grid;
mod model;
mod params;
mod triangulate;
mod world;

pub use model::{reflex_params, Elisa3Model};
pub use params::{Elisa3Params, IrPoint, IR_MAX, SPEC_IR_TABLE};
pub use world::{check_layout, Elisa3World};

/// Why an Elisa-3 world cannot be built (or a robot placed).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum Elisa3Error {
    /// A parameter breaks a rule.
    #[error("Elisa-3 parameter `{key}`: {rule}")]
    InvalidParam {
        /// The parameter's name.
        key: &'static str,
        /// The rule it breaks.
        rule: String,
    },
    /// The start formation is larger than the arena.
    #[error(
        "{n} robots do not fit in the {width} × {height} m arena: a {cols} × {rows} formation \
         with spacing {spacing} m is larger than the arena"
    )]
    TooManyRobots {
        /// The number of robots.
        n: usize,
        /// Columns of the formation.
        cols: usize,
        /// Rows of the formation.
        rows: usize,
        /// Spacing between formation slots (m).
        spacing: f64,
        /// Arena width (m).
        width: f64,
        /// Arena height (m).
        height: f64,
    },
    /// A formation slot at the nest is outside the free space.
    #[error(
        "the start formation does not fit at the nest: slot {slot} at ({x}, {y}) is outside \
         the free space or overlaps a wall or an obstacle"
    )]
    FormationDoesNotFit {
        /// The slot's index in the formation.
        slot: usize,
        /// The slot's x coordinate (m).
        x: f64,
        /// The slot's y coordinate (m).
        y: f64,
    },
    /// An obstacle cannot be cut into convex colliders.
    #[error("obstacle {index} cannot be cut into convex pieces (not a simple polygon)")]
    BadObstacle {
        /// The obstacle's index among the geometry's obstacles.
        index: usize,
    },
    /// A robot placed at (x, y) would overlap a wall or an obstacle.
    #[error("({x}, {y}) is not free: a robot there would overlap a wall or an obstacle")]
    NotFree {
        /// x coordinate (m).
        x: f64,
        /// y coordinate (m).
        y: f64,
    },
}
