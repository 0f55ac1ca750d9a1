//! The world process's side of the control channel ([`swarm_ipc::control`]): asking the
//! orchestrator for a fresh agent process, and reading its answers.

use swarm_ipc::control::{line, parse, Control};

/// A respawner asking the orchestrator: requests on stdout, answers from `answers` (the
/// lines the orchestrator writes on the world-server's stdin after the run secret; see
/// `swarm_ipc::process::watch_parent`). A closed channel (the orchestrator is gone)
/// answers "no process".
pub fn spawner(answers: std::sync::mpsc::Receiver<String>) -> crate::host::Spawner {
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
