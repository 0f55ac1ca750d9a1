//! # Real Elisa-3 robots
//!
//! The hardware path of the swarm: the GCtronic base-station protocol ([`packet`]), the links
//! that carry it ([`transport`]: USB or the emulator's socket), the tracker's pose stream
//! ([`pose`]), the `[lab]` configuration ([`lab`]) and the gateway world ([`gateway`]): a
//! [`swarm_engine::world::World`] whose bodies are real (or emulated) robots, driven by the
//! fleet's own driver. Binaries: `gateway` (in the world-server's place) and
//! `elisa3-emulator` (base station + robots + tracker for tests and labs without robots).

pub mod emulator;
pub mod gateway;
pub mod lab;
pub mod packet;
pub mod pose;
pub mod transport;
