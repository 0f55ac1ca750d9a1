//! Transport errors.

use crate::wire::RejectReason;

/// Everything that can go wrong in the transport. iceoryx2 errors (tools with raw iceoryx2
/// ports, the dead-node sweeps of their nodes) are kept as their `Debug`
/// text (they are plain enums) together with what we were doing.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// A run id that is empty, too long or not alphanumeric.
    #[error("invalid run id {0:?}: 1..=16 ASCII letters or digits expected")]
    InvalidRunId(String),
    /// Agent index outside `0..n_agents`.
    #[error("agent index {agent} out of range (fleet of {n_agents})")]
    NoSuchAgent {
        /// The index asked for.
        agent: usize,
        /// The fleet size.
        n_agents: usize,
    },
    /// Options that cannot work (zero agents, a path too long for a unix socket, …).
    #[error("invalid transport options: {0}")]
    InvalidOptions(String),
    /// An iceoryx2 call failed.
    #[error("iceoryx2 failed while {context}: {detail}")]
    Iceoryx {
        /// What we were doing.
        context: String,
        /// The iceoryx2 error (`Debug` text).
        detail: String,
    },
    /// The world's table did not appear within the open timeout (or the run is over).
    #[error("the table of run {run} was not there within {waited_ms} ms: {detail}")]
    WorldNotFound {
        /// The run id.
        run: String,
        /// How long we waited.
        waited_ms: u64,
        /// What was missing.
        detail: String,
    },
    /// Every port of the slot is held by a live process (two impostors, or the slot's agent
    /// and one more).
    #[error("every port of agent {agent}'s slot is held by a live process")]
    SlotTaken {
        /// The slot.
        agent: usize,
    },
    /// Some agents did not say hello in time.
    #[error("{} agent(s) not ready in time, first: {:?}", missing.len(), missing.first())]
    AgentsNotReady {
        /// The agents that did not say hello.
        missing: Vec<usize>,
    },
    /// An uplink failed validation (it was consumed and counted).
    #[error("uplink from agent {agent} rejected: {reason}")]
    Rejected {
        /// The agent (by service, not by payload).
        agent: usize,
        /// Why.
        reason: RejectReason,
    },
    /// The run's table is not one this build can use (another layout or wire version).
    #[error("the fleet table {path} cannot be used: {detail}")]
    TableMismatch {
        /// The table file.
        path: String,
        /// What differs.
        detail: String,
    },
    /// Listing or removing files of the run failed.
    #[error("I/O on {path}: {source}")]
    Io {
        /// The path involved.
        path: String,
        /// The error.
        #[source]
        source: std::io::Error,
    },
}

/// Shorthand for `Result<T, TransportError>`.
pub type Result<T, E = TransportError> = std::result::Result<T, E>;

/// Maps an iceoryx2 error to [`TransportError::Iceoryx`] with a context. Call it inside
/// `map_err(|e| …)` so the context is only built on failure.
pub(crate) fn iox_err<E: std::fmt::Debug>(context: impl Into<String>, e: E) -> TransportError {
    TransportError::Iceoryx {
        context: context.into(),
        detail: format!("{e:?}"),
    }
}
