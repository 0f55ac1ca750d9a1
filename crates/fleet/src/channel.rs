//! The orchestrator's end of the world-server's control channel (see
//! `swarm_ipc::control`): the world-server, started with `--control`, writes requests on its
//! stdout (`{"respawn":ID}` when a scheduled crash failure's respawn is due) and reads the
//! answers on its stdin after the run secret (`{"spawned":ID,"pid":PID}`). Closing its stdin (the orchestrator
//! is gone) is EOF there.

use anyhow::{Context, Result};
use std::io::{BufRead, BufReader, Write};
use swarm_ipc::control::{line, parse, Control};
use tokio::process::ChildStdout;
use tokio::sync::mpsc;

/// The channel: requests arrive on `requests`, answers go to the world's stdin.
pub struct Channel {
    /// The world-server's requests, as they arrive.
    pub requests: mpsc::UnboundedReceiver<Control>,
    to_world: std::fs::File,
    /// The world-server no longer reads (it ended: a run's end reaps its agents after it).
    closed: bool,
}

impl Channel {
    /// Read requests from the world-server's piped stdout (a reader thread forwards them);
    /// answers go to `to_world`, the pipe that is its stdin.
    pub fn new(world_stdout: ChildStdout, to_world: std::fs::File) -> Result<Channel> {
        let out = std::fs::File::from(world_stdout.into_owned_fd().context("world stdout")?);
        let (tx, requests) = mpsc::unbounded_channel();
        std::thread::spawn(move || {
            for l in BufReader::new(out).lines() {
                let Ok(l) = l else { break };
                match parse(&l) {
                    Some(m) => {
                        if tx.send(m).is_err() {
                            break;
                        }
                    }
                    None => tracing::warn!(line = l, "unknown control message from the world"),
                }
            }
        });
        Ok(Channel {
            requests,
            to_world,
            closed: false,
        })
    }

    /// Writes one message; once the world-server has closed its end (it ended), the rest are
    /// dropped with one note instead of a warning each (its agents, reaped after it, would
    /// give one per agent).
    fn send(&mut self, m: &Control, what: &str) {
        if self.closed {
            return;
        }
        if let Err(e) = self.to_world.write_all(line(m).as_bytes()) {
            if e.kind() == std::io::ErrorKind::BrokenPipe {
                self.closed = true;
                tracing::debug!("the world-server has ended: no more messages to it");
            } else {
                tracing::warn!(error = %e, "{what} failed");
            }
        }
    }

    /// Tell the world that the process of generation `generation` of slot `id` ended.
    pub fn died(&mut self, id: u32, generation: u32) {
        let m = Control::Died {
            died: id,
            generation,
        };
        self.send(&m, "telling the world-server of a death");
    }

    /// Answer a respawn request: the new process's pid, or none.
    pub fn spawned(&mut self, id: u32, pid: Option<u32>) {
        let m = Control::Spawned { spawned: id, pid };
        self.send(&m, "answering the world-server");
    }
}
