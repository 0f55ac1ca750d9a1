//! Foraging-swarm metrics (docs/spec.md §7, thesis section 5.2).
//!
//! Pure computation only: no I/O, no clock, no global state, no hidden random source.
//! Every function is deterministic in its inputs (and, for [`max_random_entropy`], in
//! the caller-supplied RNG).
//!
//! * Average navigation delay, eq. (5.1)-(5.3): [`nav_delay_all`], [`nav_delay_foragers`].
//! * Minimum navigation delay, eq. (5.4): [`d_min`].
//! * Hierarchic social entropy, eq. (5.5)-(5.8): [`entropy_at`] (H(h), brute force),
//!   [`social_entropy`] (S, exact via the minimum spanning tree), [`mst_edge_lengths`],
//!   [`max_random_entropy`] (S_max) and [`normalised_entropy`] (S / S_max).
//!
//! * Tours between waypoints (thesis 6.2): [`count_tours`].
//!
//! * Cover time of a random walk on a grid polygon against Theorem 1 (thesis chapter 4):
//!   [`cover`].
//!
//! Points are `[f64; 2]` positions in metres. Non-finite input never panics; see each
//! function for what it returns.
//!
//! ```
//! // d(k0, T) = |A|·(T − k0)·τ / trips (5.3): 101 agents, a 150 s window, 50 trips
//! assert_eq!(swarm_metrics::nav_delay_all(101, 150.0, 50), Some(303.0));
//! assert_eq!(swarm_metrics::nav_delay_all(101, 150.0, 0), None);
//! ```

#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod cover;
mod delay;
mod entropy;
mod tours;

pub use delay::{d_min, nav_delay_all, nav_delay_foragers};
pub use entropy::{
    entropy_at, max_random_entropy, mst_edge_lengths, normalised_entropy, social_entropy,
};
pub use tours::count_tours;
