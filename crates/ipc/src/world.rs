//! The world-server side: creates every service of the run and talks to all agents.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::config::Config;
use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::port::listener::ListenerWaitError;
use iceoryx2::port::EventActivation;
use iceoryx2::prelude::*;

use crate::admission::RunSecret;
use crate::domain::{
    cleanup_dead_nodes_with, create_node, finalize_if_idle, iceoryx_config, iox_service_name,
    CleanupReport, Qos, Role, RunId, ServiceKind, TransportOptions, WORLD_NODE_NAME,
};
use crate::doorbell::Doorbell;
use crate::error::{iox_err, Result, TransportError};
use crate::links::{
    seq_gap, wait_readable, DownPub, DownService, TransportStats, UpService, UpSub, Wake,
    WakeListener, WakeNotifier,
};
use crate::wire::{
    kind, BeaconWire, DownlinkHeader, ForagerWire, HeardWire, RejectReason, UplinkFrame,
};

/// What `publish_to` did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PublishOutcome {
    /// The agent's subscriber got the frame.
    pub delivered: bool,
    /// Heard messages cut off because of `max_heard` (0 normally).
    pub dropped_heard: u32,
}

/// What `wait_any` saw.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WaitOutcome {
    /// Notifications collected (blocking wait plus the extra `try_wait`).
    pub notifications: u64,
    /// The timeout passed and nothing arrived.
    pub timed_out: bool,
    /// A notifier (agent) was found dead and cleaned up: sweep everything.
    pub notifier_died: bool,
    /// The world's [`Doorbell`] rang (see [`WorldTransport::set_doorbell`]).
    pub rang: bool,
}

/// What `gather` collected: one entry per agent that answered, in arrival order.
#[derive(Debug, Clone, Default)]
pub struct Gathered {
    /// `(agent, frame or rejection)`; at most one per waited-for agent.
    pub answers: Vec<(usize, std::result::Result<UplinkFrame, RejectReason>)>,
    /// Agents that did not answer in time (sorted).
    pub missing: Vec<usize>,
    /// The gather ended early because the world's [`Doorbell`] rang: the caller looks at
    /// what rang it (an agent's process ended) and gathers the rest again.
    pub rang: bool,
}

/// The process a slot belongs to (admission on).
#[derive(Debug, Clone, Copy)]
struct Admitted {
    publisher: UniquePublisherId,
    generation: u32,
    pid: u32,
    /// Uplinks received from this process (the HELLO included).
    uplinks: u64,
}

/// Who holds a slot at the end of a run (admission on), for `fleet.json`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct SlotReport {
    /// Generation of the admitted process (0 = first, +1 per respawn); `None`: none admitted.
    pub generation: Option<u32>,
    /// Its pid.
    pub pid: Option<u32>,
    /// Uplinks received from it.
    pub uplinks: u64,
}

/// What admission makes of one uplink sample.
enum Admission {
    /// From the slot's admitted process (or a correct, newer HELLO that now owns the slot).
    Pass,
    /// A HELLO with a wrong proof, or a replay of a generation already seen.
    Refused,
    /// Any other frame from a port that is not the admitted one.
    Foreign,
}

struct AgentLink {
    admitted: Option<Admitted>,
    ports: WorldPorts,
    next_down_seq: u64,
    expect_up_seq: u64,
}

struct WorldInner {
    links: Vec<AgentLink>,
    listener: WakeListener,
    _world_wake: Wake,
    // dropped last among the iceoryx2 objects
    _node: Node<ipc::Service>,
}

/// The world-server's end of the transport. Not `Send` (iceoryx2 `ipc::Service` ports are
/// not): keep it on the thread that created it.
///
/// Dropping it releases every port and service; if no node of the run is left afterwards it
/// also removes the run's persistent node-counter segment and empty directories, so
/// [`crate::shm_leftovers`] is empty after a clean end.
pub struct WorldTransport {
    inner: Option<WorldInner>,
    run: RunId,
    opts: TransportOptions,
    config: Config,
    qos: Qos,
    n_agents: usize,
    stats: TransportStats,
    hints: Vec<usize>,
    pending: Vec<bool>,
    secret: Option<RunSecret>,
    stop: Option<&'static AtomicBool>,
    bell: Option<Doorbell>,
}

/// How long one blocking wait may last when a stop flag is registered.
const STOP_POLL: Duration = Duration::from_millis(100);

impl WorldTransport {
    /// Creates the run's node and every service (per agent: downlink, uplink, wake; plus the
    /// world wake) with fleet-sized QoS, and the world's ports on them. Call before any agent
    /// starts; agents only open.
    pub fn create(run: &RunId, n_agents: usize, opts: TransportOptions) -> Result<Self> {
        if n_agents == 0 {
            return Err(TransportError::InvalidOptions(
                "n_agents must be > 0".into(),
            ));
        }
        let started = Instant::now();
        let config = iceoryx_config(run, &opts, Role::World)?;
        let qos = Qos::for_fleet(n_agents, &opts);
        let node = create_node(
            &config,
            WORLD_NODE_NAME,
            &format!("the world node of run {run}"),
        )?;

        let world_wake = create_world_wake(&node, run, &qos)?;
        let listener = world_wake
            .listener_builder()
            .create()
            .map_err(|e| iox_err("creating the world wake listener", e))?;

        let mut links = Vec::with_capacity(n_agents);
        for agent in 0..n_agents {
            links.push(Self::create_link(&node, run, agent, &qos)?);
        }
        tracing::info!(
            run = %run,
            n_agents,
            max_heard = qos.max_heard,
            elapsed_ms = started.elapsed().as_millis() as u64,
            "world transport created"
        );
        Ok(WorldTransport {
            inner: Some(WorldInner {
                links,
                listener,
                _world_wake: world_wake,
                _node: node,
            }),
            run: run.clone(),
            opts,
            config,
            qos,
            n_agents,
            stats: TransportStats::default(),
            hints: Vec::new(),
            pending: vec![false; n_agents],
            secret: None,
            stop: None,
            bell: None,
        })
    }

    fn create_link(
        node: &Node<ipc::Service>,
        run: &RunId,
        agent: usize,
        qos: &Qos,
    ) -> Result<AgentLink> {
        Ok(AgentLink {
            admitted: None,
            ports: create_world_ports(node, run, agent, qos, "")?,
            next_down_seq: 0,
            expect_up_seq: 0,
        })
    }

    fn inner(&self) -> &WorldInner {
        // `inner` is only `None` inside `drop`.
        self.inner
            .as_ref()
            .unwrap_or_else(|| unreachable!("used after drop"))
    }

    fn link_mut(&mut self, agent: usize) -> Result<&mut AgentLink> {
        let n_agents = self.n_agents;
        self.inner
            .as_mut()
            .and_then(|i| i.links.get_mut(agent))
            .ok_or(TransportError::NoSuchAgent { agent, n_agents })
    }

    /// The run id.
    pub fn run(&self) -> &RunId {
        &self.run
    }

    /// Fleet size.
    pub fn n_agents(&self) -> usize {
        self.n_agents
    }

    /// The QoS every service was created with.
    pub fn qos(&self) -> &Qos {
        &self.qos
    }

    /// The options in use.
    pub fn options(&self) -> &TransportOptions {
        &self.opts
    }

    /// Counters so far.
    pub fn stats(&self) -> &TransportStats {
        &self.stats
    }

    /// Publishes one downlink frame to `agent`: `header` (its `seq`, `n_beacons`,
    /// `n_foragers`, `n_dropped` are overwritten) followed by the heard beacon and forager
    /// broadcasts. More than `max_heard` heard messages are cut off (beacons kept first), counted
    /// and reported in the frame's `n_dropped` and in the outcome. Does not wake the agent: call
    /// [`WorldTransport::notify_agent`] (or use [`WorldTransport::send_frame`]).
    pub fn publish_to(
        &mut self,
        agent: usize,
        header: &DownlinkHeader,
        beacons: &[BeaconWire],
        foragers: &[ForagerWire],
    ) -> Result<PublishOutcome> {
        let cap = self.qos.max_heard;
        let link = self.link_mut(agent)?;
        let nb = beacons.len().min(cap);
        let nf = foragers.len().min(cap - nb);
        let dropped = beacons.len() + foragers.len() - nb - nf;
        let sample = link
            .ports
            .down
            .loan_slice_uninit(nb + nf)
            .map_err(|e| iox_err(format!("loaning a downlink sample for agent {agent}"), e))?;
        let mut sample = sample.write_from_fn(|k| {
            if k < nb {
                HeardWire::beacon(&beacons[k])
            } else {
                HeardWire::forager(&foragers[k - nb])
            }
        });
        let dropped_heard = u32::try_from(dropped).unwrap_or(u32::MAX);
        {
            let h = sample.user_header_mut();
            *h = *header;
            h.seq = link.next_down_seq;
            h.n_beacons = nb as u32;
            h.n_foragers = nf as u32;
            h.n_dropped = dropped_heard;
        }
        link.next_down_seq += 1;
        let receivers = sample
            .send()
            .map_err(|e| iox_err(format!("sending a downlink frame to agent {agent}"), e))?;
        self.stats.frames_sent += 1;
        if dropped > 0 {
            self.stats.frames_truncated += 1;
            self.stats.heard_dropped += dropped as u64;
            tracing::warn!(agent, dropped, cap, "heard messages cut off (max_heard)");
        }
        let delivered = receivers > 0;
        if !delivered {
            self.stats.frames_undelivered += 1;
            tracing::debug!(agent, "downlink frame reached no subscriber");
        }
        Ok(PublishOutcome {
            delivered,
            dropped_heard,
        })
    }

    /// Wakes `agent` (it may also be polling; a wake-up without a frame is harmless).
    pub fn notify_agent(&mut self, agent: usize) -> Result<()> {
        let link = self.link_mut(agent)?;
        link.ports
            .wake
            .notify()
            .map_err(|e| iox_err(format!("notifying agent {agent}"), e))?;
        Ok(())
    }

    /// [`publish_to`](Self::publish_to) then [`notify_agent`](Self::notify_agent).
    pub fn send_frame(
        &mut self,
        agent: usize,
        header: &DownlinkHeader,
        beacons: &[BeaconWire],
        foragers: &[ForagerWire],
    ) -> Result<PublishOutcome> {
        let out = self.publish_to(agent, header, beacons, foragers)?;
        self.notify_agent(agent)?;
        Ok(out)
    }

    /// Takes the oldest queued uplink of `agent`, if any. The agent is identified by the
    /// service the frame came on. Sequence gaps are counted in `uplinks_lost`. If
    /// `opts.limits` is set the frame is validated: a bad one is consumed, counted and returned
    /// as [`TransportError::Rejected`].
    pub fn try_recv_from(&mut self, agent: usize) -> Result<Option<UplinkFrame>> {
        let limits = self.opts.limits;
        let n_agents = self.n_agents;
        loop {
            let link = self
                .inner
                .as_mut()
                .and_then(|i| i.links.get_mut(agent))
                .ok_or(TransportError::NoSuchAgent { agent, n_agents })?;
            let sample = link
                .ports
                .up
                .receive()
                .map_err(|e| iox_err(format!("receiving from agent {agent}"), e))?;
            let Some(sample) = sample else {
                return Ok(None);
            };
            let origin = sample.origin();
            let frame = *sample.payload();
            drop(sample);
            if let Some(secret) = &self.secret {
                match admit(secret, &self.run, agent, link, origin, &frame) {
                    Admission::Pass => {
                        if frame.kind == kind::HELLO && frame.hello.generation > 0 {
                            self.stats.respawns_admitted += 1;
                        }
                    }
                    Admission::Refused => {
                        self.stats.impostors_refused += 1;
                        tracing::warn!(
                            agent,
                            pid = frame.hello.pid,
                            generation = frame.hello.generation,
                            "HELLO refused: not the process spawned for this slot"
                        );
                        continue;
                    }
                    Admission::Foreign => {
                        self.stats.foreign_uplinks += 1;
                        tracing::debug!(agent, "uplink from a port that does not own the slot");
                        continue;
                    }
                }
            }
            let lost = seq_gap(&mut link.expect_up_seq, frame.seq);
            self.stats.uplinks_received += 1;
            if lost > 0 {
                self.stats.uplinks_lost += lost;
                tracing::warn!(agent, lost, "uplink frames lost");
            }
            if let Some(limits) = limits {
                if let Err(reason) = frame.validate(&limits) {
                    self.stats.uplinks_rejected += 1;
                    self.stats.rejected_by_reason[reason.index()] += 1;
                    tracing::warn!(agent, reason = reason.name(), "uplink rejected");
                    return Err(TransportError::Rejected { agent, reason });
                }
            }
            return Ok(Some(frame));
        }
    }

    /// From now on a slot belongs only to the process that proves, in its HELLO, that the
    /// orchestrator spawned it for that slot (see [`crate::admission`]): a HELLO with a wrong
    /// proof or an old generation is refused and counted (`impostors_refused`), frames from
    /// other ports are dropped (`foreign_uplinks`), a HELLO of a newer generation (a respawn)
    /// takes the slot over. Call before any agent starts.
    pub fn require_credentials(&mut self, secret: RunSecret) {
        self.secret = Some(secret);
    }

    /// The process id proven by the slot's admitted HELLO (admission on), if any.
    pub fn agent_pid(&self, agent: usize) -> Option<u32> {
        self.inner()
            .links
            .get(agent)
            .and_then(|l| l.admitted)
            .map(|a| a.pid)
    }

    /// The generation of the slot's admitted process (admission on), if any.
    pub fn agent_generation(&self, agent: usize) -> Option<u32> {
        self.inner()
            .links
            .get(agent)
            .and_then(|l| l.admitted)
            .map(|a| a.generation)
    }

    /// Per slot: the admitted process and how many uplinks it sent (admission on).
    pub fn slot_reports(&self) -> Vec<SlotReport> {
        self.inner()
            .links
            .iter()
            .map(|l| SlotReport {
                generation: l.admitted.map(|a| a.generation),
                pid: l.admitted.map(|a| a.pid),
                uplinks: l.admitted.map_or(0, |a| a.uplinks),
            })
            .collect()
    }

    /// Sends `signal` to the slot's admitted process, if it is still that slot's agent
    /// ([`crate::process::signal_agent_process`] guards against a reused pid). Returns
    /// whether a signal was sent.
    pub fn signal_agent(&self, agent: usize, signal: libc::c_int) -> bool {
        match self.agent_pid(agent) {
            Some(pid) => {
                crate::process::signal_agent_process(pid, self.run.as_str(), agent, signal)
            }
            None => false,
        }
    }

    /// Makes every blocking wait ([`gather`](Self::gather), [`wait_ready`](Self::wait_ready))
    /// return early once `stop` is set (it then waits at most ~0.1 s at a time).
    pub fn set_stop_flag(&mut self, stop: &'static AtomicBool) {
        self.stop = Some(stop);
    }

    /// Makes every blocking wait ([`gather`](Self::gather), [`wait_any`](Self::wait_any))
    /// return as soon as `bell` rings ([`Gathered::rang`], [`WaitOutcome::rang`]).
    pub fn set_doorbell(&mut self, bell: Doorbell) {
        self.bell = Some(bell);
    }

    /// Whether the stop flag ([`set_stop_flag`](Self::set_stop_flag)) is set.
    pub fn stopped(&self) -> bool {
        self.stop.is_some_and(|s| s.load(Ordering::SeqCst))
    }

    /// Blocks until an agent notifies the world or `timeout` passes. Agent indices that
    /// notified are appended to `hints` (sorted, deduplicated) — a hint where to look, never
    /// an attribution: data is attributed only by the uplink service it arrives on. Per the
    /// NOTES' wake workaround a timed-out wait is followed by a non-blocking `try_wait`, and
    /// callers must sweep all pending agents after a timeout ([`WorldTransport::gather`] does).
    pub fn wait_any(&mut self, timeout: Duration, hints: &mut Vec<usize>) -> Result<WaitOutcome> {
        let n_agents = self.n_agents;
        let dead_event = self.qos.dead_notifier_event();
        let mut notifier_died = false;
        let start_len = hints.len();
        let mut on_event = |a: EventActivation| {
            let id = a.id.as_value();
            if id < n_agents {
                hints.push(id);
            } else if id == dead_event {
                notifier_died = true;
            }
        };
        let bell = self.bell.as_ref().map(Doorbell::raw_fd);
        let listener = &self.inner().listener;
        let started = Instant::now();
        // Take what is already pending first: iceoryx2 leaves the listener "notified" with an
        // empty socket when a notifier's datagram is drained together with an earlier one,
        // and then sends no datagram for the next notifications; `try_wait` clears that state
        // (as `timed_wait` does on entry). Only then sleep on the socket and take the wake-ups
        // without blocking (see `wait_readable`); taking them after a timed-out sleep too is
        // the NOTES' wake workaround.
        let mut notifications = match listener.try_wait(&mut on_event) {
            Ok(n) => n,
            Err(ListenerWaitError::InterruptSignal) => 0,
            Err(e) => return Err(iox_err("taking the world's pending wake-ups", e)),
        };
        let mut timed_out = false;
        if notifications == 0 {
            let woke = wait_readable(listener, timeout, bell);
            notifications = match listener.try_wait(&mut on_event) {
                Ok(n) => n,
                // interrupted by a signal: not an error, the caller polls again
                Err(ListenerWaitError::InterruptSignal) => 0,
                Err(e) => return Err(iox_err("taking the world's wake-ups", e)),
            };
            if notifications > 0 && !woke {
                self.stats.late_events += 1;
            }
            if started.elapsed() >= timeout {
                timed_out = notifications == 0;
                self.stats.wait_timeouts += 1;
            } else if notifications == 0 {
                self.stats.empty_wakeups += 1;
            }
        }
        hints[start_len..].sort_unstable();
        hints.dedup();
        let rang = self.bell.as_ref().is_some_and(Doorbell::take);
        Ok(WaitOutcome {
            notifications,
            timed_out: timed_out && !rang,
            notifier_died,
            rang,
        })
    }

    /// Collects one uplink (or rejection) from each agent in `waiting` until all answered or
    /// `timeout` passed. Frames beyond the first per agent stay queued. Uses the wake hints
    /// and sweeps every still-pending agent at the start, after a timed-out wait, after a
    /// dead-notifier event and at the deadline.
    pub fn gather(&mut self, waiting: &[usize], timeout: Duration) -> Result<Gathered> {
        let deadline = Instant::now() + timeout;
        let mut pending = std::mem::take(&mut self.pending);
        let mut hints = std::mem::take(&mut self.hints);
        let mut out = Gathered::default();
        let result = self.gather_into(waiting, deadline, &mut pending, &mut hints, &mut out);
        if result.is_ok() {
            out.missing = (0..self.n_agents).filter(|&a| pending[a]).collect();
        }
        self.pending = pending;
        self.hints = hints;
        result.map(|()| out)
    }

    fn gather_into(
        &mut self,
        waiting: &[usize],
        deadline: Instant,
        pending: &mut [bool],
        hints: &mut Vec<usize>,
        out: &mut Gathered,
    ) -> Result<()> {
        pending.iter_mut().for_each(|p| *p = false);
        let mut remaining = 0usize;
        for &a in waiting {
            let slot = pending.get_mut(a).ok_or(TransportError::NoSuchAgent {
                agent: a,
                n_agents: self.n_agents,
            })?;
            if !*slot {
                *slot = true;
                remaining += 1;
            }
        }
        let mut sweep_all = true;
        loop {
            if sweep_all {
                for (a, p) in pending.iter_mut().enumerate() {
                    if *p && self.poll_one(a, out)? {
                        *p = false;
                        remaining -= 1;
                    }
                }
            } else {
                for &a in hints.iter() {
                    if pending[a] && self.poll_one(a, out)? {
                        pending[a] = false;
                        remaining -= 1;
                    }
                }
            }
            if remaining == 0 || self.stopped() {
                return Ok(());
            }
            let now = Instant::now();
            if now >= deadline {
                if sweep_all {
                    return Ok(());
                }
                // one last full sweep before giving up
                sweep_all = true;
                continue;
            }
            hints.clear();
            let mut wait = deadline - now;
            if self.stop.is_some() {
                wait = wait.min(STOP_POLL);
            }
            let w = self.wait_any(wait, hints)?;
            if w.rang {
                out.rang = true;
                for &a in hints.iter() {
                    if pending[a] && self.poll_one(a, out)? {
                        pending[a] = false;
                    }
                }
                return Ok(());
            }
            sweep_all = w.timed_out || w.notifier_died || hints.is_empty();
        }
    }

    /// Polls one agent inside `gather`; true if it answered (frame or rejection).
    fn poll_one(&mut self, agent: usize, out: &mut Gathered) -> Result<bool> {
        match self.try_recv_from(agent) {
            Ok(Some(f)) => {
                out.answers.push((agent, Ok(f)));
                Ok(true)
            }
            Ok(None) => Ok(false),
            Err(TransportError::Rejected { reason, .. }) => {
                out.answers.push((agent, Err(reason)));
                Ok(true)
            }
            Err(e) => Err(e),
        }
    }

    /// Waits until every agent has said HELLO (sent by `AgentTransport::open` once its ports
    /// exist), so no first frame can be lost. Non-HELLO frames meanwhile are logged and
    /// dropped.
    pub fn wait_ready(&mut self, timeout: Duration) -> Result<()> {
        let all: Vec<usize> = (0..self.n_agents).collect();
        let g = self.gather(&all, timeout)?;
        for (agent, answer) in &g.answers {
            match answer {
                Ok(f) if f.kind == kind::HELLO => {}
                other => tracing::warn!(agent, ?other, "expected HELLO"),
            }
        }
        if g.missing.is_empty() {
            Ok(())
        } else {
            Err(TransportError::AgentsNotReady { missing: g.missing })
        }
    }

    /// Removes the stale resources of dead nodes of this run (e.g. SIGKILLed agents):
    /// `Node::list` + `try_remove_stale_resources` on every `NodeState::Dead`. Costs
    /// ~0.1–0.2 ms per node in the run: call it off the hot path (e.g. after a timeout).
    pub fn cleanup_dead_nodes(&mut self) -> Result<CleanupReport> {
        let report = cleanup_dead_nodes_with(&self.config)?;
        if report.dead > 0 {
            tracing::info!(
                dead = report.dead,
                cleaned = report.cleaned,
                failed = report.failed,
                agents = ?report.dead_agents,
                "dead nodes cleaned up"
            );
        }
        Ok(report)
    }

    /// Ends the run: drops every port and service, then (if no other node of the run is left)
    /// removes the run's persistent counter segment and empty directories. Returns whether
    /// the run's domain was idle, i.e. whether its files could be finalized. Once the
    /// orchestrator is gone ([`crate::process::orchestrator_gone`]) it removes every file of
    /// the run instead, at once (see `abandon`).
    pub fn shutdown(mut self) -> bool {
        self.finish()
    }

    fn finish(&mut self) -> bool {
        match self.inner.take() {
            Some(inner) if crate::process::orchestrator_gone() => self.abandon(inner),
            Some(inner) => {
                // Sweep dead agents first, with the blocking variant: the node's own sweep on
                // destruction is a `try_…` that gives up if another sweep runs in this process.
                if let Err(e) = cleanup_dead_nodes_with(&self.config) {
                    tracing::warn!(run = %self.run, error = %e, "final dead-node sweep failed");
                }
                drop(inner);
                finalize_if_idle(&self.run, &self.opts, &self.config)
            }
            None => false,
        }
    }

    /// The end of a run whose orchestrator is gone ([`crate::process::orchestrator_gone`]):
    /// every agent is being ended with it (killed by `PR_SET_PDEATHSIG`, or exited at once by
    /// its own pipe watch), so no process will use the run's files again. iceoryx2's own
    /// clean-up of the agents' dead nodes walks every service once per dead node — minutes
    /// for a thousand agents, against the 2 s in which every child must be gone — so the
    /// ports are left to the kernel (the process ends right after) and every file of the
    /// run goes in one pass instead. Returns whether none is left.
    fn abandon(&mut self, inner: WorldInner) -> bool {
        std::mem::forget(inner);
        crate::domain::remove_run_files_now(&self.run, &self.opts)
    }
}

/// Creates agent `agent`'s three services (downlink, uplink, wake) with the fleet's QoS: the
/// world's side of the contract, shared with the cross-host relay ([`crate::relay`]) that plays
/// the world for the agents of a remote host.
pub(crate) fn create_agent_services(
    node: &Node<ipc::Service>,
    run: &RunId,
    agent: usize,
    qos: &Qos,
) -> Result<(DownService, UpService, Wake)> {
    let ctx = |what: &str| format!("creating the {what} of agent {agent}");
    let down_service = node
        .service_builder(&iox_service_name(run, ServiceKind::Downlink(agent))?)
        .publish_subscribe::<[HeardWire]>()
        .user_header::<DownlinkHeader>()
        .max_publishers(qos.max_publishers)
        .max_subscribers(qos.max_subscribers)
        .max_nodes(qos.max_nodes_per_agent_service)
        .subscriber_max_buffer_size(qos.downlink_buffer)
        .subscriber_max_borrowed_samples(qos.max_borrowed)
        .history_size(qos.history)
        .enable_safe_overflow(false)
        .create()
        .map_err(|e| iox_err(ctx("downlink service"), e))?;
    let up_service = node
        .service_builder(&iox_service_name(run, ServiceKind::Uplink(agent))?)
        .publish_subscribe::<UplinkFrame>()
        .max_publishers(qos.max_publishers)
        .max_subscribers(qos.max_subscribers)
        .max_nodes(qos.max_nodes_per_agent_service)
        .subscriber_max_buffer_size(qos.uplink_buffer)
        .subscriber_max_borrowed_samples(qos.max_borrowed)
        .history_size(qos.history)
        .enable_safe_overflow(false)
        .create()
        .map_err(|e| iox_err(ctx("uplink service"), e))?;
    let wake_service = node
        .service_builder(&iox_service_name(run, ServiceKind::AgentWake(agent))?)
        .event()
        .max_notifiers(qos.agent_wake_ports)
        .max_listeners(qos.agent_wake_ports)
        .max_nodes(qos.max_nodes_per_agent_service)
        .event_id_max_value(1)
        .create()
        .map_err(|e| iox_err(ctx("wake service"), e))?;
    Ok((down_service, up_service, wake_service))
}

/// The world's ends of agent `agent`'s services: downlink publisher, uplink subscriber, wake
/// notifier, and the services they keep alive.
pub(crate) struct WorldPorts {
    pub down: DownPub,
    pub up: UpSub,
    pub wake: WakeNotifier,
    // the services outlive the ports on them (fields drop in order)
    _down_service: DownService,
    _up_service: UpService,
    _wake_service: Wake,
}

/// Creates agent `agent`'s services ([`create_agent_services`]) and the world's ports on them,
/// for the world-server and for the relay that plays the world on a remote host (`who` names
/// the latter in errors, e.g. "relay's ").
pub(crate) fn create_world_ports(
    node: &Node<ipc::Service>,
    run: &RunId,
    agent: usize,
    qos: &Qos,
    who: &str,
) -> Result<WorldPorts> {
    let ctx = |what: &str| format!("creating the {who}{what} of agent {agent}");
    let (down_service, up_service, wake_service) = create_agent_services(node, run, agent, qos)?;
    let down = down_service
        .publisher_builder()
        .initial_max_slice_len(qos.max_heard)
        .max_loaned_samples(qos.max_loaned)
        .backpressure_strategy(BackpressureStrategy::DiscardData)
        .create()
        .map_err(|e| iox_err(ctx("downlink publisher"), e))?;
    let up = up_service
        .subscriber_builder()
        .buffer_size(qos.uplink_buffer)
        .create()
        .map_err(|e| iox_err(ctx("uplink subscriber"), e))?;
    let wake = wake_service
        .notifier_builder()
        .create()
        .map_err(|e| iox_err(ctx("wake notifier"), e))?;
    Ok(WorldPorts {
        down,
        up,
        wake,
        _down_service: down_service,
        _up_service: up_service,
        _wake_service: wake_service,
    })
}

/// Creates the world wake service with the fleet's QoS (see [`create_agent_services`]).
pub(crate) fn create_world_wake(node: &Node<ipc::Service>, run: &RunId, qos: &Qos) -> Result<Wake> {
    node.service_builder(&iox_service_name(run, ServiceKind::WorldWake)?)
        .event()
        .max_notifiers(qos.world_wake_notifiers)
        .max_listeners(qos.world_wake_listeners)
        .max_nodes(qos.world_wake_nodes)
        .event_id_max_value(qos.world_event_id_max)
        .notifier_dead_event(EventId::new(qos.dead_notifier_event()))
        .create()
        .map_err(|e| iox_err("creating the world wake service", e))
}

/// Admission of one uplink sample of `agent` from port `origin` (see
/// [`WorldTransport::require_credentials`]).
fn admit(
    secret: &RunSecret,
    run: &RunId,
    agent: usize,
    link: &mut AgentLink,
    origin: UniquePublisherId,
    frame: &UplinkFrame,
) -> Admission {
    if frame.kind == kind::HELLO {
        let newer = link
            .admitted
            .is_none_or(|a| frame.hello.generation > a.generation);
        if !(newer && secret.verify(run, agent, &frame.hello)) {
            return Admission::Refused;
        }
        let respawn = link.admitted.is_some();
        if let Some(old) = link.admitted {
            tracing::info!(
                agent,
                old_pid = old.pid,
                pid = frame.hello.pid,
                generation = frame.hello.generation,
                "a respawned process takes the slot over"
            );
        }
        link.admitted = Some(Admitted {
            publisher: origin,
            generation: frame.hello.generation,
            pid: frame.hello.pid,
            uplinks: 1,
        });
        // a new process numbers its uplinks from 0 again, and expects its downlinks so
        link.expect_up_seq = frame.seq;
        if respawn {
            link.next_down_seq = 0;
        }
        return Admission::Pass;
    }
    match link.admitted.as_mut() {
        Some(a) if a.publisher == origin => {
            a.uplinks += 1;
            Admission::Pass
        }
        _ => Admission::Foreign,
    }
}

impl Drop for WorldTransport {
    fn drop(&mut self) {
        self.finish();
    }
}
