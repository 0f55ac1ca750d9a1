//! What the benchmarks share: the Elisa-3 random walk that `elisa3-bench` and the `engine`
//! harness both time, and the plain control step that the `engine-floor` bench times
//! against the driver.

pub mod elisa3_walk;
pub mod plain_step;
