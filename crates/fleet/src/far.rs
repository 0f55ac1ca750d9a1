//! Agent processes on other hosts (`orchestrator run --hosts`), as the orchestrator's
//! [`Fleet`](crate::supervisor::Fleet) holds them: the same kill, pause, resume and respawn
//! as for a local slot, done by the host daemon that runs the slot. The Fleet hands each
//! action to a [`FarAgents`] (the multi-host link implements it) and goes on; what came of
//! it — and every far process's end, reported by its daemon — comes back as [`FarEvent`]s,
//! which the supervisor applies to the Fleet ([`Fleet::apply_far`](crate::supervisor::Fleet::apply_far)):
//! logged in the same process log and told to the world as death notices, exactly like
//! local ones. A far action never blocks the supervisor (a far host may be slow or gone).

use swarm_ipc::control::Sig;

/// What to do to a far slot's process.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FarAct {
    /// Send it a signal (the world's pause failures and scheduled crashes); a death that
    /// follows is reported like any other ([`FarEvent::Exited`]).
    Signal(Sig),
    /// SIGKILL and reap it (`--kill`, the view): [`FarEvent::Killed`].
    Kill,
    /// End the slot's process if it still runs, and spawn generation `generation` there,
    /// handed its credential: [`FarEvent::Spawned`].
    Respawn {
        /// The fresh process's generation (the Fleet allocates them).
        generation: u32,
    },
}

impl FarAct {
    /// Its name, for logs and failures.
    pub fn name(&self) -> &'static str {
        match self {
            FarAct::Signal(Sig::Stop) => "pause",
            FarAct::Signal(Sig::Cont) => "resume",
            FarAct::Signal(Sig::Kill) => "signal kill",
            FarAct::Kill => "kill",
            FarAct::Respawn { .. } => "respawn",
        }
    }
}

/// What happened to far agent processes.
#[derive(Clone, Debug, PartialEq)]
pub enum FarEvent {
    /// The daemon reaped a process that ended (on its own, by a signal, at the run's end).
    Exited {
        /// Its slot.
        slot: usize,
        /// Its generation.
        generation: u32,
        /// Its pid there.
        pid: Option<u32>,
        /// How it ended, e.g. `signal: 9 (SIGKILL)`.
        status: String,
        /// Whether it was told to stop: success (the run's end), or SIGINT/SIGTERM.
        told_to_stop: bool,
    },
    /// A process was killed and reaped on this orchestrator's request.
    Killed {
        /// Its slot.
        slot: usize,
        /// Its generation.
        generation: u32,
        /// Its pid there.
        pid: Option<u32>,
        /// Who asked (as [`crate::supervisor::ProcessEvent::by`]).
        by: &'static str,
        /// How it ended.
        status: Option<String>,
    },
    /// A fresh process was spawned into a slot and handed its credential.
    Spawned {
        /// Its slot.
        slot: usize,
        /// Its generation.
        generation: u32,
        /// Its pid there.
        pid: u32,
        /// Who asked: `respawn` (a respawn of any origin), `rejoin` (its host came back).
        by: &'static str,
    },
    /// An action could not be done (the host is lost, refused, did not answer).
    Failed {
        /// The slot.
        slot: usize,
        /// The action.
        act: FarAct,
        /// Why.
        error: String,
    },
    /// The host that runs `slots` is gone (link cut, daemon dead): their processes count
    /// as ended. The Fleet answers with [`FarAgents::rejoin`].
    Lost {
        /// The host's index among the run's remote hosts.
        host: usize,
        /// Its slots.
        slots: Vec<usize>,
    },
}

/// Where far events arrive (the supervisor's loop waits on it).
pub type FarEvents = tokio::sync::mpsc::UnboundedReceiver<FarEvent>;
/// The sending end of [`FarEvents`] (any thread).
pub type FarEventSender = tokio::sync::mpsc::UnboundedSender<FarEvent>;

/// A fresh channel of far events.
pub fn channel() -> (FarEventSender, FarEvents) {
    tokio::sync::mpsc::unbounded_channel()
}

/// The far hosts' side of the Fleet (implemented by `swarm-multihost`). Neither method
/// blocks: the outcome arrives as a [`FarEvent`]. Actions of one slot are done in the order
/// they are submitted.
pub trait FarAgents: Send + Sync {
    /// Has `act` done to `slot`'s process by the daemon that runs it.
    fn submit(&self, slot: usize, act: FarAct, by: &'static str);
    /// Once the lost host `host` answers again, start its slots afresh: `(slot, generation)`
    /// each ([`FarEvent::Spawned`] with `by` = `rejoin`).
    fn rejoin(&self, host: usize, slots: Vec<(usize, u32)>);
}
