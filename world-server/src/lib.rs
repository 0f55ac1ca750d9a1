//! # The world side of the swarm
//!
//! Everything a world-server owns: the geometry and physics of a world model, the radio
//! (who hears whom within δ, listening buffers, communication noise), the lockstep driver
//! of SPEC section 3 that runs the controller against a world through any [`host::AgentHost`]
//! (in-process or over IPC), the configuration, and the outputs.

pub mod config;
pub mod control;
pub mod elisa3;
pub mod events;
#[cfg(feature = "fleet")]
pub mod fleet;
pub mod geometry;
pub mod host;
pub mod lockstep;
pub mod output;
pub mod par;
pub mod radio;
#[cfg(feature = "fleet")]
pub mod realtime;
pub mod run_state;
#[cfg(feature = "fleet")]
pub mod serve; // the fleet-world host loop (world-server, gateway)
pub mod sim;
pub mod view_frame; // live view (orchestrator --view)
pub mod view_link; // live view: the fleet side
pub mod world;
