//! # swarm-experiments: the thesis's studies as a library
//!
//! A study file (`experiments/*.toml`, [`study`]) names a base configuration, the grid of
//! parameters to vary and the seeds; [`sweep`] runs every job of it on the in-process engine
//! into a resumable `runs.csv`; [`report`] draws its figures and tables ([`plot`], with the
//! statistics of [`stats`]) and writes `report.md`; [`render`] draws one run's trace as a PNG
//! or GIF; [`cover`] measures the exploring walk's cover time against the thesis's Theorem 1.
//! The `orchestrator` binary's `sweep`, `report`, `render` and `cover` commands are thin
//! wrappers around these modules.
//!
//! ```
//! use swarm_experiments::stats::box_stats;
//! // a run without trips has an infinite delay: it counts, and can make the median infinite
//! let b = box_stats(&[10.0, 12.0, 14.0, f64::INFINITY]).unwrap();
//! assert_eq!((b.n, b.infinite, b.median), (4, 1, 13.0));
//! ```

pub mod cover;
pub mod plot;
pub mod render;
pub mod report;
pub mod stats;
pub mod study;
pub mod sweep;
