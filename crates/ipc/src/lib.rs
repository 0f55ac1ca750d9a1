//! # swarm-ipc: the contract between the world process and the robot processes
//!
//! Every robot is its own OS process running a pure controller; one world-server process owns
//! physics, the clock and radio delivery. They talk through one shared-memory **slot table**
//! per run, with futex wake-ups. This crate hides it behind two types: [`WorldTransport`] (one
//! per run, in the world-server) and [`AgentTransport`] (one per agent process).
//!
//! ## Wire types ([`wire`])
//! `#[repr(C)]`, `Copy` records with explicit padding fields (and `ZeroCopySend` with
//! explicit `type_name`s, for tools that carry them over [iceoryx2]): [`BeaconWire`],
//! [`ForagerWire`], the tagged compact [`HeardWire`] record (104 B), [`DownlinkHeader`] and
//! [`UplinkFrame`]. Uplink types have `validate(&Limits) -> Result<(), RejectReason>`.
//!
//! ## The slot table
//! One file, `<root_base>/<run>/fleet.table` (`root_base` defaults to
//! `/dev/shm/swarm-iox2`, a tmpfs), created by the world before any agent starts, mapped
//! whole by the world and, by each agent, only its header and the agent's own slot. Every
//! descriptor is closed once mapped: **no process holds a descriptor per agent** (per-agent
//! iceoryx2 services cost the world ~15 each, which capped a 2-core machine with 20 000 open
//! files at ~1 300 agents and lost a 1 500-agent run's results at its end). The layout:
//!
//! | part | what | writer → reader |
//! |---|---|---|
//! | header | magic, version, sizes, the world's pid and state, the world's bell, the relay tap's bell | world |
//! | `answered` bitmap | one bit per agent: "look at my slot" | agents → world |
//! | `relayed` bitmap | one bit per relayed agent: "a frame for the tap" | world → relay tap |
//! | slot *i*: control | downlink head, the slot's futex word and sleepers | world → agent *i* |
//! | slot *i*: 2 ports | claim (pid and nonce), downlink tail, uplink head and tail | claimant |
//! | slot *i*: uplink rings | per port 4 entries: stamp, writer's claim, [`UplinkFrame`] | agent *i* → world |
//! | slot *i*: downlink ring | 2 entries: stamp, [`DownlinkHeader`], up to `max_heard` [`HeardWire`] | world → agent *i* |
//!
//! A **port** is what a publisher/subscriber pair was: a process claims one (compare-and-swap
//! of its pid and a random nonce into a free port, or a port whose process is gone), reads the
//! slot's downlinks with its own tail and writes uplinks tagged with its claim. The world
//! attributes an uplink to the slot it is in — nothing in the payload is trusted for that.
//! A downlink frame is the header followed by the heard beacon broadcasts, then the heard
//! forager broadcasts. Its capacity ([`Qos::max_heard`]) defaults to the fleet size, so
//! nothing is ever cut off (the file is sparse: only written pages cost memory, about three
//! per slot in a typical run); with a smaller cap extra messages are dropped *visibly*
//! (`n_dropped` in the header, `heard_dropped` in [`TransportStats`],
//! [`PublishOutcome::dropped_heard`]).
//!
//! Rings have one writer each. A full ring drops the *new* frame and its sender sees it at
//! once (`frames_undelivered` / `uplinks_undelivered`); nobody ever blocks on a dead peer.
//! The world never overwrites a downlink the slot's delivery port (the port of its latest
//! admitted HELLO) has not read; entries carry a stamp (`2k + 1` while entry k is written,
//! `2k + 2` once written), so any other reader that lost the race to an overwrite skips the
//! entry instead of reading a torn frame. Both directions carry a per-agent sequence number
//! set by the transport; gaps are counted (`frames_lost`, `uplinks_lost`).
//!
//! Start-up hand-shake: `AgentTransport::open` sends a `kind::HELLO` uplink once it holds its
//! port; [`WorldTransport::wait_ready`] waits for all of them, so the first real frame cannot
//! be lost.
//!
//! ## Waking
//! Every sleeper sleeps in `FUTEX_WAIT` on a word of the mapping: an agent on its slot's word,
//! the world on its bell. A sleeper first announces itself (a sleepers count or flag,
//! sequentially consistent), then looks once more; a waker first changes what the sleeper
//! looks at, then bumps the word and calls `FUTEX_WAKE` only if someone announced sleep.
//! Either the sleeper sees the change or the waker sees the sleeper: no wake-up is lost, and a
//! busy peer costs no system call. An agent's `notify_world` sets its bit in the `answered`
//! bitmap before it rings, so the world looks at exactly the agents that answered
//! ([`WorldTransport::gather`]: O(answers) per wake-up, not O(fleet)); marks taken while
//! nobody waited for that agent are kept for the next gather, and a timed-out wait sweeps
//! every pending agent. A signal (SIGSTOP/SIGCONT of a paused robot) ends a sleep early; the
//! sleeper looks again.
//!
//! ## Files and cleanup
//! Every file of a run is below `<root_base>/<run>/` (the table), and tools that use raw
//! iceoryx2 ports inside a run's domain ([`iceoryx_config`]) add `/dev/shm/iox2_<run>_*` and
//! iceoryx2's folders there; [`shm_leftovers`] lists exactly those paths. The world's end
//! (drop or [`WorldTransport::shutdown`]) marks the table closed and removes its file and
//! the run's folder at once — also when the orchestrator is gone
//! ([`process::orchestrator_gone`]); agents keep their mappings until they exit. A crashed
//! world leaves the file: [`purge_run`] removes every file of a run once no process it names
//! (its world, the holders of its ports, raw iceoryx2 nodes) is alive.
//! [`WorldTransport::cleanup_dead_nodes`] frees the ports of processes that are gone (a fresh
//! process would take such a port by itself; the sweep reports who died).
//!
//! ## QoS ([`Qos::for_fleet`])
//! The world creates the table (the creator fixes the sizes; openers read them from the
//! header and check the layout, the wire types' fingerprint and the version): 2 ports per
//! slot (one spare: a respawned agent takes it while its killed predecessor's claim is still
//! there, and a process that cannot prove it is the slot's agent cannot lock the real one
//! out), downlink ring 2, uplink ring 4, `max_heard` = the fleet size.
//!
//! ## Admission ([`admission`])
//! With [`WorldTransport::require_credentials`] (the world-server always sets it) a slot
//! belongs to the process that proved it was spawned for it: its HELLO carries a
//! [`admission::Credential`] (pid, generation, HMAC proof under the run secret only the
//! orchestrator and the world know). The world binds the slot to that HELLO's claim and pid;
//! a HELLO with a wrong proof or a generation not newer than the slot's is refused
//! (`impostors_refused`), frames written under any other claim are dropped
//! (`foreign_uplinks`), and a respawn (the next generation) takes the slot over.
//!
//! ## API notes
//! [`WorldTransport::try_recv_from`] returns `Result<Option<UplinkFrame>>` rather than a bare
//! `Option`: an out-of-range index and a validation rejection ([`TransportError::Rejected`],
//! the frame is consumed and counted) must not look like "no frame yet".
//! [`WorldTransport::gather`] collects one answer per agent for a step and
//! [`WorldTransport::wait_ready`] does the start-up hand-shake on top of it.
//!
//! ## Measured (2-core VM, release build; other engineers' builds were running, so ranges)
//! * lockstep fleet, `configs/symmetric.toml`, N = 1000, 300 s: 36–81× real time, start-up
//!   0.75–2.3 s; the world holds 23 descriptors (17 of them the reserve for its results), the
//!   orchestrator 18, an agent 5; an agent process's PSS is 0.55 MiB.
//! * N = 10 000 (`configs/large-100k.toml`, 60 s): 1.4–3.6× real time, start-up 17–28 s.
//!   See docs/benchmarks.md and `cargo bench -p swarm-bench --bench fleet`.
//!
//! ## Threads
//! The transports are plain shared memory: keep each on one thread (their counters are not
//! shared), but nothing ties them to the thread that created them.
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
