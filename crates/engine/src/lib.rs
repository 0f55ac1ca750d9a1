//! # swarm-engine: the worlds, the radio and the one driver of the swarm
//!
//! Everything a run needs except processes: the geometry and physics of a world model
//! (point particles, or Elisa-3 bodies in rapier2d with IR sensing), the radio (who hears
//! whom within δ, listening buffers, communication noise), dynamic worlds (`[[events]]`),
//! the configuration, the one run state, and the lockstep driver of docs/spec.md §3 that runs
//! the controller against a world through any agent host: the in-process host here, the
//! process fleet in `swarm-fleet`, a conformance mock in the tests. [`sim`] is the fast
//! in-process engine; [`output`] and [`trace`] write and read a run's files; [`view_frame`]
//! encodes live-view frames. Nothing here starts a process, opens shared memory or a socket.

pub mod agent_host;
pub mod config;
pub mod elisa3;
pub mod events;
pub mod geometry;
pub mod host;
pub mod lockstep;
pub mod output;
pub mod par;
pub mod radio;
pub mod run_state;
pub mod sim;
pub mod trace;
pub mod view_frame; // live view (orchestrator --view)
pub mod world;
