//! The world-server's control channel to the orchestrator: line-delimited JSON on the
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
    Respawn { respawn: u32 },
    Spawned { spawned: u32, pid: Option<u32> },
}

/// One line of the channel.
pub fn line(m: &Control) -> String {
    serde_json::to_string(m).unwrap_or_default() + "\n"
}

/// Parse one line; `None` for anything else.
pub fn parse(line: &str) -> Option<Control> {
    serde_json::from_str(line.trim()).ok()
}

/// A respawner asking the orchestrator over stdin/stdout.
#[cfg(feature = "fleet")]
pub fn stdio_spawner() -> crate::fleet::Spawner {
    use std::io::{BufRead, Write};
    Box::new(|id| {
        let mut out = std::io::stdout().lock();
        out.write_all(line(&Control::Respawn { respawn: id }).as_bytes())
            .ok()?;
        out.flush().ok()?;
        let stdin = std::io::stdin();
        let mut buf = String::new();
        loop {
            buf.clear();
            if stdin.lock().read_line(&mut buf).ok()? == 0 {
                return None;
            }
            if let Some(Control::Spawned { spawned, pid }) = parse(&buf) {
                if spawned == id {
                    return pid;
                }
            }
        }
    })
}
