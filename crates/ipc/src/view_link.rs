//! The bytes of the live-view link: what the orchestrator writes to the world process's view
//! socket (`view.sock` in the run folder). Frames flow back as `swarm_engine::view_frame`
//! records.

/// Orchestrator → world-server: send a frame.
pub const WANT: u8 = 1;
/// Orchestrator → world-server: a new realtime speed follows (`f64`, little endian).
pub const SPEED: u8 = 2;
