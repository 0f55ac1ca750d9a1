//! What the benchmarks share: the Elisa-3 random walk that `elisa3-bench` and the `engine`
//! harness both time.

pub mod elisa3_walk;
