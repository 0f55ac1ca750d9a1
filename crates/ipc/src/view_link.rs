//! The bytes of the live-view link: what the orchestrator writes to the world process's view
//! socket (`view.sock` in the run folder). Frames flow back as `swarm_engine::view_frame`
//! records.

/// Orchestrator → world-server: send a frame.
pub const WANT: u8 = 1;
/// Orchestrator → world-server: a new realtime speed follows (`f64`, little endian).
pub const SPEED: u8 = 2;
/// Orchestrator → world-server: what the page shows follows (a
/// `swarm_engine::view_frame::ViewRequest`, `REQUEST_BYTES` bytes).
pub const REQUEST: u8 = 3;
/// Orchestrator → world-server: hold the run between steps (lockstep) or world ticks
/// (realtime: the world's clock stops with it).
pub const PAUSE: u8 = 4;
/// Orchestrator → world-server: go on after [`PAUSE`] (realtime: from now, no catching up).
pub const RESUME: u8 = 5;
/// Orchestrator → world-server: a paused lockstep run makes one step.
pub const STEP: u8 = 6;
/// Orchestrator → world-server: robot `id` (`u32` follows) is paused from the view: not
/// waited for, not counted dead.
pub const FREEZE: u8 = 7;
/// Orchestrator → world-server: robot `id` (`u32` follows) goes on after [`FREEZE`].
pub const THAW: u8 = 8;
