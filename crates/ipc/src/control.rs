//! The world process's control channel to the orchestrator: line-delimited JSON on the
//! world-server's stdin/stdout. The world asks for what only the orchestrator can do (start a
//! process) and reads the answer:
//!
//! * world → orchestrator: `{"respawn":ID}` — start a fresh agent process for slot ID;
//! * orchestrator → world: `{"spawned":ID,"pid":PID}` (or `{"spawned":ID,"pid":null}` when
//!   it could not). EOF on stdin means the orchestrator is gone.

use serde::{Deserialize, Serialize};

/// A message of the control channel.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Control {
    /// World → orchestrator: start a fresh agent process for a slot.
    Respawn {
        /// The agent slot (id) to respawn.
        respawn: u32,
    },
    /// Orchestrator → world: the answer to a [`Control::Respawn`].
    Spawned {
        /// The agent slot (id) respawned.
        spawned: u32,
        /// The new process's id (`None`: it could not be started).
        pid: Option<u32>,
    },
}

/// One line of the channel.
pub fn line(m: &Control) -> String {
    serde_json::to_string(m).unwrap_or_default() + "\n"
}

/// Parse one line; `None` for anything else.
pub fn parse(line: &str) -> Option<Control> {
    serde_json::from_str(line.trim()).ok()
}
