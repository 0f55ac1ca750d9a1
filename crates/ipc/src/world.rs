//! The world-server side: creates the run's slot table and talks to all agents.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::admission::RunSecret;
use crate::domain::{CleanupReport, Qos, RunId, TransportOptions};
use crate::doorbell::Doorbell;
use crate::error::{Result, TransportError};
use crate::links::{seq_gap, TransportStats};
use crate::table::{Slot, TableView, STATE_CLOSED, TABLE_FILE};
use crate::wire::{
    kind, BeaconWire, DownlinkHeader, ForagerWire, HeardWire, RejectReason, UplinkFrame,
};

/// What `publish_to` did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PublishOutcome {
    /// The agent's reader had room for the frame (a full ring drops the new frame).
    pub delivered: bool,
    /// Heard messages cut off because of `max_heard` (0 normally).
    pub dropped_heard: u32,
}

/// What `wait_any` saw.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WaitOutcome {
    /// Agents that notified the world (each counted once per wait).
    pub notifications: u64,
    /// The timeout passed and nothing arrived.
    pub timed_out: bool,
    /// Kept for callers that sweep on it; the table has no dead-notifier event (an ended
    /// process is known from the orchestrator's notice, or by its deadlines), so it is
    /// always false.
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
    /// The claim (pid and nonce) of the port its HELLO came on.
    claim: u64,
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

/// What admission makes of one uplink.
enum Admission {
    /// From the slot's admitted process (or a correct, newer HELLO that now owns the slot).
    Pass,
    /// A HELLO with a wrong proof, or a replay of a generation already seen.
    Refused,
    /// Any other frame from a claim that is not the admitted one.
    Foreign,
}

#[derive(Default)]
struct AgentLink {
    admitted: Option<Admitted>,
    /// The port of the slot's process (its latest passed HELLO's): frames are delivered to
    /// its reader, and a full ring of that reader drops the new frame.
    port: Option<usize>,
    next_down_seq: u64,
    expect_up_seq: u64,
}

/// The world-server's end of the transport.
///
/// Dropping it (or [`WorldTransport::shutdown`]) marks the table closed and removes its
/// file and the run's directory, so [`crate::shm_leftovers`] is empty after the end; the
/// agents keep their mappings until they exit.
pub struct WorldTransport {
    table: Option<TableView>,
    run: RunId,
    opts: TransportOptions,
    qos: Qos,
    n_agents: usize,
    stats: TransportStats,
    links: Vec<AgentLink>,
    hints: Vec<usize>,
    pending: Vec<bool>,
    /// Agents whose notification a wait took while nobody waited for them (a late answer,
    /// a second uplink queued): the next gather looks at them first.
    carry: Vec<usize>,
    carried: Vec<bool>,
    secret: Option<RunSecret>,
    stop: Option<&'static AtomicBool>,
    bell: Option<Doorbell>,
}

/// How long one blocking wait may last when a stop flag is registered.
const STOP_POLL: Duration = Duration::from_millis(100);

/// The run's table file.
pub(crate) fn table_path(run: &RunId, opts: &TransportOptions) -> std::path::PathBuf {
    opts.run_root(run).join(TABLE_FILE)
}

/// Creates the run's directory and its table for `n_agents` slots with the fleet's QoS (the
/// world and the cross-host relay's far side, which plays the world there).
pub(crate) fn create_table(
    run: &RunId,
    n_agents: usize,
    opts: &TransportOptions,
    qos: &Qos,
) -> Result<TableView> {
    if n_agents == 0 {
        return Err(TransportError::InvalidOptions(
            "n_agents must be > 0".into(),
        ));
    }
    let lay = qos.layout(n_agents).ok_or_else(|| {
        TransportError::InvalidOptions(format!(
            "a table of {n_agents} slots with {} heard messages each does not fit the address space",
            qos.max_heard
        ))
    })?;
    let root = opts.run_root(run);
    std::fs::create_dir_all(&root).map_err(|source| TransportError::Io {
        path: root.display().to_string(),
        source,
    })?;
    TableView::create(
        &table_path(run, opts),
        lay,
        std::process::id(),
        crate::relay::WIRE_FINGERPRINT,
    )
}

/// Closes a table and removes its file and the run's (then empty) directory. Returns
/// whether nothing of the run is left.
pub(crate) fn close_table(table: TableView, run: &RunId, opts: &TransportOptions) -> bool {
    table.set_state(STATE_CLOSED);
    table.unlink();
    drop(table);
    let _ = std::fs::remove_dir(opts.run_root(run));
    crate::domain::shm_leftovers(run, opts).is_ok_and(|l| l.is_empty())
}

impl WorldTransport {
    /// Creates the run's table (every agent's slot) with fleet-sized QoS. Call before any
    /// agent starts; agents only open it.
    pub fn create(run: &RunId, n_agents: usize, opts: TransportOptions) -> Result<Self> {
        let started = Instant::now();
        let qos = Qos::for_fleet(n_agents, &opts);
        let table = create_table(run, n_agents, &opts, &qos)?;
        tracing::info!(
            run = %run,
            n_agents,
            max_heard = qos.max_heard,
            table_mib = table.layout().total as f64 / (1 << 20) as f64,
            elapsed_ms = started.elapsed().as_millis() as u64,
            "world transport created"
        );
        Ok(WorldTransport {
            table: Some(table),
            run: run.clone(),
            opts,
            qos,
            n_agents,
            stats: TransportStats::default(),
            links: (0..n_agents).map(|_| AgentLink::default()).collect(),
            hints: Vec::new(),
            pending: vec![false; n_agents],
            carry: Vec::new(),
            carried: vec![false; n_agents],
            secret: None,
            stop: None,
            bell: None,
        })
    }

    fn table(&self) -> &TableView {
        // `table` is only `None` once the transport is finished.
        self.table
            .as_ref()
            .unwrap_or_else(|| unreachable!("used after shutdown"))
    }

    fn slot(&self, agent: usize) -> Result<Slot<'_>> {
        self.table().slot(agent).ok_or(TransportError::NoSuchAgent {
            agent,
            n_agents: self.n_agents,
        })
    }

    /// The run id.
    pub fn run(&self) -> &RunId {
        &self.run
    }

    /// Fleet size.
    pub fn n_agents(&self) -> usize {
        self.n_agents
    }

    /// The QoS the table was created with.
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
        let nb = beacons.len().min(cap);
        let nf = foragers.len().min(cap - nb);
        let dropped = beacons.len() + foragers.len() - nb - nf;
        let dropped_heard = u32::try_from(dropped).unwrap_or(u32::MAX);
        let link = self
            .links
            .get_mut(agent)
            .ok_or(TransportError::NoSuchAgent {
                agent,
                n_agents: self.n_agents,
            })?;
        let mut h = *header;
        h.seq = link.next_down_seq;
        h.n_beacons = nb as u32;
        h.n_foragers = nf as u32;
        h.n_dropped = dropped_heard;
        link.next_down_seq += 1;
        let port = link.port;
        let slot =
            self.table
                .as_ref()
                .and_then(|t| t.slot(agent))
                .ok_or(TransportError::NoSuchAgent {
                    agent,
                    n_agents: self.n_agents,
                })?;
        let delivered = slot.publish(
            &h,
            nb + nf,
            |k| {
                if k < nb {
                    HeardWire::beacon(&beacons[k])
                } else {
                    HeardWire::forager(&foragers[k - nb])
                }
            },
            port,
        );
        self.stats.frames_sent += 1;
        if dropped > 0 {
            self.stats.frames_truncated += 1;
            self.stats.heard_dropped += dropped as u64;
            tracing::warn!(agent, dropped, cap, "heard messages cut off (max_heard)");
        }
        if !delivered {
            self.stats.frames_undelivered += 1;
            tracing::debug!(
                agent,
                "downlink frame not delivered (no reader, or its ring is full)"
            );
        }
        Ok(PublishOutcome {
            delivered,
            dropped_heard,
        })
    }

    /// Wakes `agent` (it may also be polling; a wake-up without a frame is harmless).
    pub fn notify_agent(&mut self, agent: usize) -> Result<()> {
        let table = self.table();
        let slot = self.slot(agent)?;
        if slot.notify() {
            table.mark(1, agent);
            table.tap_bell().ring();
        }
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

    /// The oldest unread uplink of `agent`'s ports, its port first: `(port, claim, frame)`.
    fn next_uplink(&self, agent: usize) -> Result<Option<(usize, u64, UplinkFrame)>> {
        let slot = self.slot(agent)?;
        let first = self.links[agent].port.unwrap_or(0);
        let ports = slot.ports();
        for k in 0..ports {
            let p = (first + k) % ports;
            if let Some((claim, frame, _)) = slot.read_uplink(p) {
                return Ok(Some((p, claim, frame)));
            }
        }
        Ok(None)
    }

    /// Takes the oldest queued uplink of `agent`, if any. The agent is identified by the
    /// slot the frame came in. Sequence gaps are counted in `uplinks_lost`. If
    /// `opts.limits` is set the frame is validated: a bad one is consumed, counted and returned
    /// as [`TransportError::Rejected`].
    pub fn try_recv_from(&mut self, agent: usize) -> Result<Option<UplinkFrame>> {
        let limits = self.opts.limits;
        loop {
            let Some((port, origin, frame)) = self.next_uplink(agent)? else {
                return Ok(None);
            };
            let link = &mut self.links[agent];
            if let Some(secret) = &self.secret {
                match admit(secret, &self.run, agent, link, origin, &frame) {
                    Admission::Pass => {
                        if frame.kind == kind::HELLO {
                            link.port = Some(port);
                            if frame.hello.generation > 0 {
                                self.stats.respawns_admitted += 1;
                            }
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
            } else if frame.kind == kind::HELLO {
                link.port = Some(port);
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
        self.links
            .get(agent)
            .and_then(|l| l.admitted)
            .map(|a| a.pid)
    }

    /// The generation of the slot's admitted process (admission on), if any.
    pub fn agent_generation(&self, agent: usize) -> Option<u32> {
        self.links
            .get(agent)
            .and_then(|l| l.admitted)
            .map(|a| a.generation)
    }

    /// Per slot: the admitted process and how many uplinks it sent (admission on).
    pub fn slot_reports(&self) -> Vec<SlotReport> {
        self.links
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
        bell.attach(self.table().world_ringer());
        self.bell = Some(bell);
    }

    /// Whether the stop flag ([`set_stop_flag`](Self::set_stop_flag)) is set.
    pub fn stopped(&self) -> bool {
        self.stop.is_some_and(|s| s.load(Ordering::SeqCst))
    }

    /// Blocks until an agent notifies the world or `timeout` passes. Agent indices that
    /// notified are appended to `hints` (sorted, deduplicated) — a hint where to look, never
    /// an attribution: data is attributed only by the slot it arrives in. A wake-up that
    /// finds no agent marked (its mark was taken by an earlier look) sleeps again. Callers
    /// sweep all pending agents after a timeout ([`WorldTransport::gather`] does): a frame
    /// sent without a notification is still found then.
    pub fn wait_any(&mut self, timeout: Duration, hints: &mut Vec<usize>) -> Result<WaitOutcome> {
        let start_len = hints.len();
        let deadline = Instant::now() + timeout;
        let table = self
            .table
            .as_ref()
            .unwrap_or_else(|| unreachable!("used after shutdown"));
        let bell = self.bell.as_ref();
        let rung = || bell.is_some_and(Doorbell::is_rung);
        let mut notifications = table.take_marked(0, hints) as u64;
        let mut timed_out = false;
        while notifications == 0 && !rung() {
            let now = Instant::now();
            if now >= deadline {
                timed_out = true;
                self.stats.wait_timeouts += 1;
                break;
            }
            let slept = table
                .world_bell()
                .sleep(deadline - now, || table.any_marked(0) || rung());
            notifications = table.take_marked(0, hints) as u64;
            if slept && notifications == 0 && !rung() && Instant::now() < deadline {
                self.stats.empty_wakeups += 1;
            }
        }
        hints[start_len..].sort_unstable();
        hints.dedup();
        let rang = self.bell.as_ref().is_some_and(Doorbell::take);
        Ok(WaitOutcome {
            notifications,
            timed_out: timed_out && !rang,
            notifier_died: false,
            rang,
        })
    }

    /// Collects one uplink (or rejection) from each agent in `waiting` until all answered or
    /// `timeout` passed. Frames beyond the first per agent stay queued. Looks where the
    /// agents' notifications point (and where earlier waits saw notifications of agents not
    /// waited for then); sweeps every still-pending agent only after a timed-out wait and at
    /// the deadline, so a phase costs the world O(answers), not O(fleet) per wake-up.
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

    /// Keeps a notification of an agent nobody waits for now, for the next gather.
    fn carry(&mut self, agent: usize) {
        if let Some(c) = self.carried.get_mut(agent) {
            if !*c {
                *c = true;
                self.carry.push(agent);
            }
        }
    }

    /// Polls the hinted agents that are pending (carrying the others); returns how many
    /// answered.
    fn poll_hinted(
        &mut self,
        hints: &[usize],
        pending: &mut [bool],
        out: &mut Gathered,
    ) -> Result<usize> {
        let mut answered = 0;
        for &a in hints {
            if !pending[a] {
                self.carry(a);
            } else if self.poll_one(a, out)? {
                pending[a] = false;
                answered += 1;
            }
        }
        Ok(answered)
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
        // what earlier waits saw, and what is marked now
        hints.clear();
        for a in std::mem::take(&mut self.carry) {
            self.carried[a] = false;
            hints.push(a);
        }
        self.table().take_marked(0, hints);
        let mut sweep_all = false;
        loop {
            if sweep_all {
                for (a, p) in pending.iter_mut().enumerate() {
                    if *p && self.poll_one(a, out)? {
                        *p = false;
                        remaining -= 1;
                    }
                }
            } else {
                remaining -= self.poll_hinted(hints, pending, out)?;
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
                self.poll_hinted(hints, pending, out)?;
                return Ok(());
            }
            sweep_all = w.timed_out || w.notifier_died;
        }
    }

    /// Polls one agent inside `gather`; true if it answered (frame or rejection). An agent
    /// with more uplinks queued is looked at again by the next gather (its notification was
    /// taken with the first).
    fn poll_one(&mut self, agent: usize, out: &mut Gathered) -> Result<bool> {
        let answered = match self.try_recv_from(agent) {
            Ok(Some(f)) => {
                out.answers.push((agent, Ok(f)));
                true
            }
            Ok(None) => false,
            Err(TransportError::Rejected { reason, .. }) => {
                out.answers.push((agent, Err(reason)));
                true
            }
            Err(e) => return Err(e),
        };
        if answered && self.slot(agent)?.has_uplink() {
            self.carry(agent);
        }
        Ok(answered)
    }

    /// Waits until every agent has said HELLO (sent by `AgentTransport::open` once it holds
    /// its port), so no first frame can be lost. Non-HELLO frames meanwhile are logged and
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

    /// Frees the ports of processes that are gone (e.g. SIGKILLed agents), so that a fresh
    /// process finds a free one (it would also take a dead process's port by itself). One
    /// `kill(pid, 0)` per held port: ~10 ms at 10 000 agents, off the hot path.
    pub fn cleanup_dead_nodes(&mut self) -> Result<CleanupReport> {
        let report = crate::domain::release_dead_claims(self.table(), true);
        if report.dead > 0 {
            tracing::info!(
                dead = report.dead,
                agents = ?report.dead_agents,
                "ports of ended processes freed"
            );
        }
        Ok(report)
    }

    /// Ends the run: marks the table closed (an agent that opens it now is told the run is
    /// over), removes its file and the run's directory. Returns whether nothing of the run is
    /// left ([`crate::shm_leftovers`] empty). The agents keep their mappings until they exit.
    pub fn shutdown(mut self) -> bool {
        self.finish()
    }

    fn finish(&mut self) -> bool {
        match self.table.take() {
            Some(table) => close_table(table, &self.run, &self.opts),
            None => false,
        }
    }
}

/// Admission of one uplink of `agent` written under `origin` (the writer's claim, see
/// [`WorldTransport::require_credentials`]).
fn admit(
    secret: &RunSecret,
    run: &RunId,
    agent: usize,
    link: &mut AgentLink,
    origin: u64,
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
            claim: origin,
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
        Some(a) if a.claim == origin => {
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
