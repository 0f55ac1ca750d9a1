//! # swarm-ipc: the contract between the world process and the robot processes
//!
//! Every robot is its own OS process running a pure controller; one world-server process owns
//! physics, the clock and radio delivery. They talk through [iceoryx2] 0.10 shared-memory
//! publish/subscribe plus event services (for wake-ups). This crate hides iceoryx2 behind two
//! types: [`WorldTransport`] (one per run, in the world-server) and [`AgentTransport`] (one per
//! agent process).
//!
//! ## Wire types ([`wire`])
//! `#[repr(C)]`, `Copy`, `ZeroCopySend` with explicit `type_name`s: [`BeaconWire`],
//! [`ForagerWire`], the tagged compact [`HeardWire`] record (56 B), [`DownlinkHeader`] and
//! [`UplinkFrame`]. Uplink types have `validate(&Limits) -> Result<(), RejectReason>`.
//!
//! ## Services
//! Per agent i (created by the world, opened by the agent):
//!
//! | service | pattern | payload | writer → reader |
//! |---|---|---|---|
//! | `swarm/<run>/agent/<i>/down` | pub/sub | `[HeardWire]` slice + `DownlinkHeader` user header | world → agent i |
//! | `swarm/<run>/agent/<i>/up`   | pub/sub | `UplinkFrame` | agent i → world |
//! | `swarm/<run>/agent/<i>/wake` | event | — | world → agent i |
//! | `swarm/<run>/world/wake`     | event (id = agent index) | — | all agents → world |
//!
//! The world attributes an uplink to the agent whose uplink *service* it came from; nothing in
//! the payload (nor the wake event id, which is only a hint where to look) is trusted for that.
//! A downlink frame is one sample: the header as iceoryx2 user header, then the heard beacon
//! broadcasts followed by the heard forager broadcasts as a slice. Its capacity
//! ([`Qos::max_heard`]) defaults to the fleet size, so nothing is ever cut off; with a smaller
//! cap extra messages are dropped *visibly* (`n_dropped` in the header, `heard_dropped` in
//! [`TransportStats`], [`PublishOutcome::dropped_heard`]).
//!
//! Both directions carry a per-agent sequence number set by the transport; gaps are counted
//! (`frames_lost`, `uplinks_lost`). Services have safe overflow off and the publishers use
//! `BackpressureStrategy::DiscardData`, so a full queue drops the *new* sample, the sender
//! sees it at once (`send` reached 0 subscribers → `frames_undelivered` /
//! `uplinks_undelivered`) and never blocks on a dead peer.
//!
//! Start-up hand-shake: `AgentTransport::open` sends a `kind::HELLO` uplink once its ports
//! exist; [`WorldTransport::wait_ready`] waits for all of them, so the first real frame cannot
//! be lost (no history needed).
//!
//! ## Per-run iceoryx2 domain, files and cleanup
//! The iceoryx2 [`Config`](iceoryx2::config::Config) is built in code (no config file is
//! read; iceoryx2's log level defaults to `Error`) with
//! `global.prefix = "iox2_<run>_"` and `global.root_path = "<root_base>/<run>/"`
//! (`root_base` defaults to `/dev/shm/swarm-iox2`, a tmpfs: iceoryx2 fsyncs its static files,
//! which made creating a 1 000-agent run take 12 s on the ext4 `/tmp` and 1.5 s on tmpfs).
//! So every shared-memory object of a run is
//! `/dev/shm/iox2_<run>_*` and every other file (static service configs, node records,
//! event sockets) is below `<root_base>/<run>/`; service names carry the run id as well. Two
//! runs are two separate iceoryx2 domains: they cannot see each other's services or nodes, and
//! a dead-node sweep of one run never touches (or pays for) the other's nodes.
//! [`shm_leftovers`] lists exactly those paths. What iceoryx2 0.10 creates (names after the
//! prefix are hashes and 128-bit ids, so only the prefix and root make them attributable):
//!
//! | file | what |
//! |---|---|
//! | `/dev/shm/iox2_<run>_<hash>_<port id>.data` | a publisher's sample pool |
//! | `/dev/shm/iox2_<run>_<hash>_<service id>.dynamic` | a service's dynamic config (ports, nodes) |
//! | `/dev/shm/iox2_<run>_<hash>_<sender>_<receiver>.connection` | a publisher→subscriber queue |
//! | `/dev/shm/iox2_<run>_<hash>_<listener id>.event_mgmt` | a listener's event bitset |
//! | `/dev/shm/iox2_<run>_<hash>_node.0_10_0.global_mgmt` | node-id counter, kept on purpose |
//! | `<root>/<run>/services/iox2_<run>_<service hash>.service` | static service config |
//! | `<root>/<run>/nodes/iox2_<run>_<node id>.node_monitor{,_context,_owner_lock}` | liveness lock |
//! | `<root>/<run>/nodes/<node id>/iox2_<run>_*.{details,service_tag,port_tag}` | a node's records |
//! | `<root>/<run>/iox2_<run>_<listener id>.event` | a listener's unix datagram socket |
//!
//! On a clean end every node removes its own files and the last user of a service removes the
//! service. What iceoryx2 keeps on purpose — the persistent node-counter segment
//! `/dev/shm/iox2_<run>_…node.0_10_0.global_mgmt` and the empty `services/`, `nodes/` and run
//! directories — is removed by whichever transport is dropped last (it checks that
//! `<root>/<run>/nodes/` is empty, then that `Node::list` finds nothing). After a SIGKILL,
//! [`WorldTransport::cleanup_dead_nodes`] (`Node::list` + `try_remove_stale_resources` on
//! every dead node) removes the dead agents' resources; the world node also sweeps on
//! creation and on destruction. [`purge_run`] is the crash-recovery hammer for a run whose
//! processes are all gone. Once the orchestrator is gone ([`process::orchestrator_gone`])
//! the agents are being killed with it, so the world skips all of that: it leaves its ports
//! to the kernel and deletes every file of the run in one pass (`WorldTransport::shutdown`;
//! iceoryx2's per-dead-node clean-up of a thousand SIGKILLed agents took minutes).
//!
//! Agents create their node with `node.cleanup_dead_nodes_on_creation = false`,
//! `node.cleanup_dead_nodes_on_destruction = false` and
//! `service.cleanup_dead_nodes_on_open = false` (NOTES: otherwise node creation scans every
//! node, 123 ms with 300 alive). All nodes use `SignalHandlingMode::Disabled`: the transport
//! never installs signal handlers.
//!
//! ## QoS ([`Qos::for_fleet`])
//! The world creates every service before agents start (the creator fixes the QoS; openers
//! only check minimums). Downlink/uplink: 2 publishers, 2 subscribers (one spare each: a
//! respawned agent connects before its dead predecessor is cleaned up, and a process that
//! cannot prove it is the slot's agent cannot lock the real one out), 4 nodes (world, agent, 2
//! spare for a dead-but-not-yet-cleaned or restarted agent), subscriber buffer 2 (downlink) /
//! 4 (uplink), 1 borrowed, 1 loaned, history 0, safe overflow off. Agent wake: 2 notifiers,
//! 2 listeners, 4 nodes. World wake: N+2 notifiers, 2 listeners, N+4 nodes, event ids 0..=N
//! (N = dead-notifier event). Preallocated per downlink publisher:
//! `2 × (2 + 1) + 0 + 1 = 7` samples of `40 + 56 × max_heard` bytes plus headers.
//!
//! ## Admission ([`admission`])
//! With [`WorldTransport::require_credentials`] (the world-server always sets it) a slot
//! belongs to the process that proved it was spawned for it: its HELLO carries a
//! [`admission::Credential`] (pid, generation, HMAC proof under the run secret only the
//! orchestrator and the world know). The world binds the slot to that HELLO's uplink
//! publisher and pid; a HELLO with a wrong proof or a generation not newer than the slot's
//! is refused (`impostors_refused`), frames from any other publisher are dropped
//! (`foreign_uplinks`), and a respawn (the next generation) takes the slot over.
//!
//! ## Waiting
//! No WaitSet is used: each side sleeps on one iceoryx2 `Listener`'s socket (`ppoll` on its
//! descriptor) and takes the wake-ups with the non-blocking `try_wait`, once before the sleep
//! (what is pending; it also clears the "notified, socket empty" state a drain can leave, see
//! `links::wait_readable`) and once after; it sleeps only after a `try_wait` that found
//! nothing. The socket is thus never switched between
//! blocking and non-blocking: `Listener::timed_wait` does that around every wait (7 system
//! calls per wake-up of an agent, now 4). Following the
//! NOTES' wake-bug workaround, a timed-out wait is followed by `try_wait`, and the queues are
//! polled before every sleep and after every wake-up or timeout, so a lost wake-up costs at
//! most one timeout, never a frame. [`WorldTransport::gather`] sweeps all pending agents after
//! a timeout.
//!
//! ## API notes
//! [`WorldTransport::try_recv_from`] returns `Result<Option<UplinkFrame>>` rather than a bare
//! `Option`: an out-of-range index, an iceoryx2 failure and a validation rejection
//! ([`TransportError::Rejected`], the frame is consumed and counted) must not look like "no
//! frame yet". [`WorldTransport::gather`] collects one answer per agent for a step and
//! [`WorldTransport::wait_ready`] does the start-up hand-shake on top of it.
//!
//! ## Measured (2-core VM, release build, `ipc-pingpong`; other builds were running, so ranges)
//! * bare iceoryx2 one-way latency, busy-wait: median 0.45–1.1 µs, p99 0.6–1.5 µs;
//!   event-wait: median 7.3–25 µs, p99 11–45 µs.
//! * through this transport, 1 agent (8 heard): round trip median 3.2 µs busy-wait,
//!   14–16 µs event-wait (45k–68k round trips/s).
//! * fan-out, event-wait, 8 heard: 101 agents 380–960 rounds/s (38k–97k agent round trips/s);
//!   1000 agents 24–29 rounds/s (24k–29k agent round trips/s), world create 1.4–2 s,
//!   spawn + HELLO of 1000 processes 7–15 s, ~12 000 fds in the world; with 999 heard per
//!   frame 20 rounds/s and 218 MiB of run shm.
//!
//! ## Threads
//! Ports of `ipc::Service` are not `Send`: keep each transport on the thread that created it.
//!
//! [iceoryx2]: https://docs.rs/iceoryx2/0.10.0
//!
//! ## Example: an uplink that breaks the limits is refused, not trusted
//! ```
//! use swarm_ipc::{state, ForagerWire, Limits, RejectReason};
//! let limits = Limits { max_speed: 0.25, max_weight: 1e6 };
//! let ok = ForagerWire::new(state::F1, false, [0.5, 0.0], [0.2, 0.1]);
//! assert!(ok.validate(&limits).is_ok());
//! let nan = ForagerWire::new(state::F1, false, [f64::NAN, 0.0], [0.2, 0.1]);
//! assert!(nan.validate(&limits).is_err());
//! let fast = ForagerWire::new(state::F1, false, [0.5, 0.0], [3.0, 0.0]);
//! assert_eq!(fast.validate(&limits), Err(RejectReason::SpeedTooHigh));
//! ```

// an IPC/process crate: raw file descriptors, signals, shared-memory records
#![allow(unsafe_code)]

pub mod admission;
pub mod agent;
pub mod codec;
pub mod control;
pub mod domain;
pub mod doorbell;
pub mod error;
pub mod links;
pub mod process;
pub mod relay;
mod table;
pub mod view_link;
pub mod wire;
pub mod world;

pub use admission::{Credential, RunSecret};
pub use agent::AgentTransport;
pub use domain::{
    finalize_run, iceoryx_config, purge_run, shm_leftovers, CleanupReport, PurgeReport, Qos, Role,
    RunId, TransportOptions, DEFAULT_ROOT_BASE, SHM_DIR,
};
pub use doorbell::Doorbell;
pub use error::{Result, TransportError};
pub use iceoryx2::prelude::LogLevel;
pub use links::{DownlinkFrame, TransportStats};
pub use wire::{
    downlink_flags, flags, kind, phase, region, state, BeaconWire, DownlinkHeader, ForagerWire,
    HeardWire, HelloWire, Limits, RejectReason, UplinkFrame, MAX_LEGS,
};
pub use world::{Gathered, PublishOutcome, SlotReport, WaitOutcome, WorldTransport};
