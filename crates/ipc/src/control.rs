//! The world process's control channel to the orchestrator: line-delimited JSON on the
//! world-server's stdin/stdout. The world asks for what only the orchestrator can do (start a
//! process) and reads the answer:
//!
//! * world → orchestrator: `{"respawn":ID}` — start a fresh agent process for slot ID;
//! * orchestrator → world: `{"spawned":ID,"pid":PID}` (or `{"spawned":ID,"pid":null}` when
//!   it could not). EOF on stdin means the orchestrator is gone;
//! * orchestrator → world: `{"died":ID,"generation":G}` — the process of generation G of
//!   slot ID has ended (the orchestrator reaped it, or the host daemon that ran it did): the
//!   world stops waiting for it at once. A notice for an older generation than the slot's
//!   admitted process is stale and ignored;
//! * world → orchestrator: `{"signal":ID,"sig":"stop"|"cont"|"kill"}` — a process action
//!   the world cannot do itself (a pause failure's SIGSTOP / SIGCONT, a scheduled crash's
//!   SIGKILL) because slot ID's process is not on this machine (`--hosts`): the
//!   orchestrator has it done by the host daemon that runs the slot. No answer: a death
//!   that follows comes as a `died` notice like any other.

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
    /// World → orchestrator: signal a slot's process the world cannot reach.
    Signal {
        /// The agent slot (id) whose process to signal.
        signal: u32,
        /// Which signal.
        sig: Sig,
    },
    /// Orchestrator → world: an agent process has ended.
    Died {
        /// The agent slot (id) whose process ended.
        died: u32,
        /// The generation of the process that ended (0: the slot's first).
        generation: u32,
    },
}

/// The process actions of [`Control::Signal`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Sig {
    /// SIGSTOP: paused, memory kept (a pause failure).
    Stop,
    /// SIGCONT: resumed (a pause failure's end).
    Cont,
    /// SIGKILL: ended, memory lost (a scheduled crash).
    Kill,
}

impl Sig {
    /// The signal number.
    pub fn number(self) -> libc::c_int {
        match self {
            Sig::Stop => libc::SIGSTOP,
            Sig::Cont => libc::SIGCONT,
            Sig::Kill => libc::SIGKILL,
        }
    }

    /// The action of signal number `sig`, if it is one of the three.
    pub fn of(sig: libc::c_int) -> Option<Sig> {
        match sig {
            libc::SIGSTOP => Some(Sig::Stop),
            libc::SIGCONT => Some(Sig::Cont),
            libc::SIGKILL => Some(Sig::Kill),
            _ => None,
        }
    }
}

/// One line of the channel.
pub fn line(m: &Control) -> String {
    serde_json::to_string(m).unwrap_or_default() + "\n"
}

/// Parse one line; `None` for anything else.
pub fn parse(line: &str) -> Option<Control> {
    serde_json::from_str(line.trim()).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_message_survives_its_line() {
        for m in [
            Control::Respawn { respawn: 3 },
            Control::Spawned {
                spawned: 3,
                pid: Some(42),
            },
            Control::Spawned {
                spawned: 3,
                pid: None,
            },
            Control::Died {
                died: 7,
                generation: 2,
            },
            Control::Signal {
                signal: 4,
                sig: Sig::Stop,
            },
            Control::Signal {
                signal: 4,
                sig: Sig::Cont,
            },
            Control::Signal {
                signal: 4,
                sig: Sig::Kill,
            },
        ] {
            assert_eq!(parse(&line(&m)), Some(m));
        }
        assert_eq!(
            parse("{\"died\":1}"),
            None,
            "a death notice names its generation"
        );
        assert_eq!(
            line(&Control::Signal {
                signal: 3,
                sig: Sig::Stop
            }),
            "{\"signal\":3,\"sig\":\"stop\"}\n"
        );
        assert_eq!(
            parse("{\"signal\":3,\"sig\":\"hup\"}"),
            None,
            "only stop, cont and kill"
        );
        for s in [Sig::Stop, Sig::Cont, Sig::Kill] {
            assert_eq!(Sig::of(s.number()), Some(s));
        }
    }
}
