//! The world process's side of the control channel ([`swarm_ipc::control`]): asking the
//! orchestrator for a fresh agent process (and for the signals the world cannot send
//! itself: a far host's agents), and reading its answers.

use swarm_ipc::control::{line, parse, Control};

/// A respawner asking the orchestrator: requests on stdout, answers from `answers` (the
/// lines the orchestrator writes on the world-server's stdin after the run secret; see
/// `swarm_ipc::process::watch_parent`). A closed channel (the orchestrator is gone)
/// answers "no process".
pub fn spawner(answers: std::sync::mpsc::Receiver<String>) -> crate::host::Spawner {
    Box::new(move |id| {
        if !ask(&Control::Respawn { respawn: id }) {
            return None;
        }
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

/// Sends one request to the orchestrator (a line on stdout); false if it cannot be written
/// (the orchestrator is gone).
pub fn ask(m: &Control) -> bool {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    out.write_all(line(m).as_bytes()).is_ok() && out.flush().is_ok()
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

/// Split the control channel's lines: death notices (`{"died":ID,"generation":G}`) go to
/// the second receiver, each ringing `bell`, and a copy to `copy` (while it is received);
/// everything else (the answers to respawn requests) to the first.
pub fn route(
    lines: std::sync::mpsc::Receiver<String>,
    bell: swarm_ipc::Doorbell,
    copy: std::sync::mpsc::Sender<(u32, u32)>,
) -> (std::sync::mpsc::Receiver<String>, crate::host::DeathNotices) {
    let (answers_tx, answers) = std::sync::mpsc::channel();
    let (deaths_tx, deaths) = std::sync::mpsc::channel();
    std::thread::Builder::new()
        .name("control-route".into())
        .spawn(move || {
            for l in lines {
                match parse(&l) {
                    Some(Control::Died { died, generation }) => {
                        let _ = copy.send((died, generation));
                        if deaths_tx.send((died, generation)).is_err() {
                            break;
                        }
                        bell.ring();
                    }
                    _ => {
                        if answers_tx.send(l).is_err() {
                            break;
                        }
                    }
                }
            }
        })
        .ok();
    (answers, deaths)
}
