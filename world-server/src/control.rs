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

/// A respawner asking the orchestrator: requests on stdout, answers from `answers` (the
/// lines the orchestrator writes on the world-server's stdin after the run secret; see
/// `swarm_protocol::process::watch_parent`). A closed channel (the orchestrator is gone)
/// answers "no process".
#[cfg(feature = "fleet")]
pub fn spawner(answers: std::sync::mpsc::Receiver<String>) -> crate::fleet::Spawner {
    use std::io::Write;
    Box::new(move |id| {
        let mut out = std::io::stdout().lock();
        out.write_all(line(&Control::Respawn { respawn: id }).as_bytes())
            .ok()?;
        out.flush().ok()?;
        loop {
            let l = answers.recv().ok()?;
            if let Some(Control::Spawned { spawned, pid }) = parse(&l) {
                if spawned == id {
                    return pid;
                }
            }
        }
    })
}

/// Forward the lines of this process's stdin to a channel (when no secret pipe watch does).
#[cfg(feature = "fleet")]
pub fn stdin_lines() -> std::sync::mpsc::Receiver<String> {
    use std::io::BufRead;
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for l in std::io::stdin().lock().lines() {
            let Ok(l) = l else { break };
            if tx.send(l).is_err() {
                break;
            }
        }
    });
    rx
}
