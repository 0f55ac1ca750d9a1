//! # swarm-engine: the worlds, the radio and the one driver of the swarm
//!
//! Everything a run needs except processes: the geometry and physics of a world model
//! (point particles, or Elisa-3 bodies in rapier2d with IR sensing), the radio (who hears
//! whom within δ, listening buffers, communication noise), dynamic worlds (`[[events]]`,
//! [`dynamics`]), the configuration, the one run state ([`RunState`]), and the lockstep
//! driver of docs/spec.md §3 ([`Lockstep`]) that runs the controller against a world through
//! any agent host ([`AgentHost`]): the in-process host here ([`InProcessHost`]), the process
//! fleet in `swarm-fleet`, a conformance mock in the tests. [`sim`] is the fast in-process
//! engine; [`output`] and [`trace`] write and read a run's files; [`view_frame`] encodes
//! live-view frames. Nothing here starts a process, opens shared memory or a socket.
//!
//! The driver, its run state and the host contract are at the crate root; every other item
//! has one path, in the module that names what it is.
//!
//! ```
//! use swarm_engine::config::Config;
//! // a small open world: 10 agents for 60 s; every other key takes Table 5.1's default
//! let toml = r#"
//! [world]
//! size = [2.0, 1.5]
//! nest = [-0.6, 0.0]
//! food = [0.6, 0.0]
//! [swarm]
//! agents = 10
//! [run]
//! duration = 60.0
//! "#;
//! let cfg = Config::from_toml_str(toml, "example.toml", &[])?;
//! let out = swarm_engine::sim::try_run(&cfg, 0, |_step| {})?;
//! assert_eq!(out.summary.agents, 10);
//! assert_eq!(out.summary.trips as usize, out.trips.len());
//! // an unknown key is refused, naming file and key
//! let e = Config::from_toml_str("[run]\ntau_s = 1.0\n", "bad.toml", &[]).unwrap_err();
//! assert!(e.to_string().starts_with("bad.toml: `run") && e.rule.contains("tau_s"), "{e}");
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod agent_host;
pub mod config;
pub mod dynamics;
pub mod elisa3;
pub mod geometry;
mod host;
mod lockstep;
pub mod output;
mod par;
pub mod radio;
mod run_state;
pub mod sim;
pub mod trace;
pub mod view_frame;
pub mod world;

// The driver, the run state and the host contract: one path each, at the crate root.
pub use agent_host::{
    AgentHost, BeaconReq, BeaconRound, ForagerReq, Heard, HostEvent, PostMoveReq, Reply,
};
pub use host::{InProcessHost, LocalAgents};
pub use lockstep::{initial_poses, HeardLast, Lockstep};
pub use run_state::{
    release_step, Counters, Liveness, MessageCounts, Roles, RunState, TraceRow, TraceSink,
    TripRecord,
};
