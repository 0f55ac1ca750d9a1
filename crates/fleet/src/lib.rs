//! # swarm-fleet: every robot its own process
//!
//! The process stack around the engine. A world process ([`serve`]) owns the physics, the
//! clock and radio delivery and drives the robot processes through the engine's one driver:
//! [`host::FleetHost`] is the agent host that speaks the IPC contract (`swarm-ipc`) to them,
//! in lockstep or on the wall clock ([`realtime`]). [`robot`] is the robot process's loop:
//! the pure controller behind the shared-memory transport. [`supervisor`] spawns and watches the
//! fleet (and, through [`far`], the agents other hosts run; [`programs`] says which program
//! each slot runs: the `swarm-agent` or a Python robot), [`run_dir`] owns a run's
//! private folder, [`channel`] and [`control`] are the two ends of the control channel
//! between the orchestrator and the world process, and [`view_link`] is the world's end of
//! the live view.
//!
//! ```
//! use clap::ValueEnum;
//! use swarm_fleet::serve::Clock;
//! // the world process's `--clock`: lockstep barriers or the wall clock
//! assert_eq!(Clock::from_str("realtime", true), Ok(Clock::Realtime));
//! assert!(Clock::from_str("sundial", true).is_err());
//! ```

// an IPC/process crate: raw file descriptors, signals, shared-memory records
#![allow(unsafe_code)]

pub mod budget;
pub mod channel;
pub mod control;
pub mod far;
pub mod host;
pub mod programs;
pub mod realtime;
pub mod robot;
pub mod run_dir;
pub mod serve;
pub mod supervisor;
pub mod view_link;
