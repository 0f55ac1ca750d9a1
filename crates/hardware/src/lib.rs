//! # Real Elisa-3 robots
//!
//! The hardware path of the swarm: the GCtronic base-station protocol ([`packet`]), the links
//! that carry it ([`transport`]: USB or the emulator's socket), the tracker's pose stream
//! ([`pose`]), the `[lab]` configuration ([`lab`]) and the gateway world ([`gateway`]): a
//! [`swarm_engine::world::World`] whose bodies are real (or emulated) robots, driven by the
//! fleet's own driver. Binaries: `gateway` (in the world-server's place) and
//! `elisa3-emulator` (base station + robots + tracker for tests and labs without robots).
//!
//! ```
//! use swarm_hardware::packet::{speed_byte, speed_from_byte};
//! // the base station's sign-magnitude wheel speeds: bit 7 set = forward
//! assert_eq!(speed_byte(20), 0x80 | 20);
//! assert_eq!(speed_from_byte(speed_byte(-20)), -20);
//! assert_eq!(speed_from_byte(speed_byte(500)), 127); // clamped
//! ```

pub mod emulator;
pub mod gateway;
pub mod lab;
pub mod packet;
pub mod pose;
pub mod transport;
