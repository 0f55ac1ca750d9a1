//! The state of one run, whatever the clock (lockstep or real time) and whatever the host
//! (in-process, the process fleet, a hardware gateway): releases, the failure schedule
//! (temporary pauses of 5.5 and crashes with optional respawn), every agent's
//! [`Liveness`], the agents' last snapshots, trips, |F(k)| per step, the trace and the
//! counters. The drivers ([`crate::lockstep::Lockstep`], [`crate::realtime`]) only decide
//! *when* things happen; what they mean is decided here, once.

use crate::agent_host::{AgentHost, HostEvent};
use crate::config::{Config, CrashRole};
use crate::par::{for_each_by_id, split_at_cuts, Parts, Visit};
use crate::world::World;
use rand::seq::SliceRandom;
use std::sync::atomic::{AtomicU64, Ordering};
use swarm_controller::seeding::{rng_for, Stream};
use swarm_controller::step::Snapshot;
use swarm_controller::{
    initial_state, Agent, ControllerParams, Foraging, State, Trip, Vec2, MAX_LEGS,
};

/// Where an agent is in its life. Only [`Liveness::Alive`] agents take part in a step:
/// they broadcast, hear, act, count in |F(k)| and are waited for. Every other agent is
/// silent and still; its body stays where it stopped (the world keeps it as an inactive
/// robot: an obstacle in the Elisa-3 world, nothing in the particle world).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Liveness {
    /// Not yet released from the nest (docs/spec.md §3.1.3).
    Unreleased,
    /// Taking part.
    Alive,
    /// A temporary failure (5.5): off until step `until`, memory kept.
    Paused {
        /// The step it comes back at.
        until: u64,
    },
    /// Stopped answering (missed several deadlines in a row, or no uplink for a while): not
    /// waited for any more, but taken back ("revived", memory kept) when it answers again.
    Stalled,
    /// Crashed (a scheduled crash failure): memory lost; respawned as a fresh agent at step
    /// `respawn_at` if one is scheduled.
    Dead {
        /// The step of its scheduled respawn (`None`: permanent).
        respawn_at: Option<u64>,
    },
}

/// The `until` of an agent paused from outside the run ([`HostEvent::Held`]): no step
/// ends it, only [`HostEvent::Resumed`].
pub const HELD: u64 = u64::MAX;

/// A completed trip.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TripRecord {
    /// The agent that made the trip.
    pub agent: u32,
    /// Simulated time of its arrival (s).
    pub time_s: f64,
    /// The foraging state it left.
    pub from: Foraging,
    /// The foraging state it switched to.
    pub to: Foraging,
}

/// A trace row.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TraceRow {
    /// Simulated time of the snapshot (s).
    pub time_s: f64,
    /// The agent.
    pub agent: u32,
    /// Its last reported snapshot.
    pub snap: Snapshot,
    /// Its position (m).
    pub pos: Vec2,
    /// It has left the run (crashed, or counted dead when it stopped answering): `snap`
    /// is its last known snapshot.
    pub dead: bool,
}

/// Where trace rows go: kept in memory, or streamed (see [`crate::output::TraceWriter`]).
pub trait TraceSink: Send {
    /// Take a batch of trace rows.
    fn rows(&mut self, rows: &[TraceRow]);
    /// The end of the run: write out what is buffered; the first error of the run, if any.
    fn finish(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// Counters of one run; each means one thing.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Counters {
    /// Replies missing at a phase deadline from agents that were alive (waited for).
    pub missed_deadlines: u64,
    /// Forager messages a beacon's listening buffer dropped.
    pub buffer_dropped: u64,
    /// Moving-beacon steps blocked by walls.
    pub beacon_moves_blocked: u64,
    /// Uplinks rejected (NaN, out of range, unknown values, a trip claimed by a beacon).
    pub rejected_messages: u64,
    /// Agents that left the run: crashed (scheduled) or stopped answering (stalled).
    pub dead_agents: u64,
    /// Agents that left the run and came back as a fresh agent (memory lost).
    pub respawned_agents: u64,
    /// Stalled agents that answered again (late, not dead; memory kept).
    #[serde(default)]
    pub revived_agents: u64,
    /// Realtime fleet: downlink frames an agent's full queue (or a gone agent) did not take.
    #[serde(default)]
    pub downlink_overflow: u64,
}

/// Radio messages of one run (event-triggered updates): broadcasts sent, and
/// deliveries (one per sender–receiver pair within δ, counted before a listening buffer
/// drops any). Beacons send in phase A (heard by foragers, and by beacons with moving
/// beacons), foragers in phase B (heard by beacons).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct MessageCounts {
    /// Beacon broadcasts sent (phase A).
    pub beacon_sent: u64,
    /// Beacon broadcasts delivered.
    pub beacon_delivered: u64,
    /// Forager broadcasts sent (phase B).
    pub forager_sent: u64,
    /// Forager broadcasts delivered.
    pub forager_delivered: u64,
}

impl MessageCounts {
    /// All broadcasts sent.
    pub fn sent(&self) -> u64 {
        self.beacon_sent + self.forager_sent
    }
    /// All deliveries.
    pub fn delivered(&self) -> u64 {
        self.beacon_delivered + self.forager_delivered
    }
}

/// The step at which agent `id` is released.
pub fn release_step(id: usize, per_step: u32) -> u64 {
    if id == 0 {
        0
    } else {
        ((id - 1) / per_step.max(1) as usize) as u64
    }
}

/// The agent a (re)started robot runs: its initial state and generator, heading = compass.
/// The agent process builds the same on its first frame, so a respawn is the same in
/// every host.
pub fn fresh_agent<const L: usize>(
    seed: u64,
    id: u32,
    params: &ControllerParams,
    compass: f64,
) -> Agent<L> {
    Agent::with_legs(seed, id as u64, initial_state(id as u64, params), compass)
}

/// What [`RunState::take_replies_into`] does with a round: `id(j)` the agent of reply `j`
/// (strictly increasing in `j`), `reply(r)` whether it was answered and the snapshot it
/// carried, `reset(part)` clears a chunk's part, `also(j, r, snapshot before, part)` the
/// phase's own use of reply `j`.
pub struct TakeInto<'a, R, P, const L: usize> {
    /// The agent of reply `j`.
    pub id: &'a (dyn Fn(usize) -> u32 + Sync),
    /// Whether a reply was answered, and the snapshot it carried.
    pub reply: &'a (dyn Fn(&R) -> (bool, Option<Snapshot<L>>) + Sync),
    /// Clears a chunk's part before the chunk is scanned.
    pub reset: &'a (dyn Fn(&mut P) + Sync),
    /// The phase's use of reply `j`, seeing the snapshot before it is taken.
    pub also: &'a (dyn Fn(usize, &R, &Snapshot<L>, &mut P) + Sync),
}

/// One answer taken, the rule of every round ([`RunState::take_replies`]): the snapshot it
/// carried (if any) replaces the agent's (`slot`), and an alive agent that did not answer
/// misses a deadline (1 is returned, else 0).
#[inline]
pub(crate) fn take_one<const L: usize>(
    live: Liveness,
    answered: bool,
    snap: Option<Snapshot<L>>,
    slot: &mut Snapshot<L>,
) -> u64 {
    if let Some(s) = snap {
        *slot = s;
    }
    u64::from(!answered && live == Liveness::Alive)
}

/// One scheduled crash (from `[[failures.crash]]`), in steps.
#[derive(Clone, Debug, PartialEq)]
struct CrashPlan {
    step: u64,
    /// Explicit agents, or `count` chosen at random among the alive ones of `role`.
    agents: Vec<u32>,
    count: u32,
    role: CrashRole,
    respawn_after: Option<u64>,
}

/// What every agent is this step (see [`RunState::roles`]).
#[derive(Clone, Copy)]
pub struct Roles<'a, const L: usize> {
    live: &'a [Liveness],
    snaps: &'a [Snapshot<L>],
}

impl<const L: usize> Roles<'_, L> {
    /// `None` when agent `i` is not alive, else whether it is a beacon (an alive
    /// non-beacon is a forager of |F(k)|).
    #[inline]
    pub fn alive_role(&self, i: usize) -> Option<bool> {
        (self.live[i] == Liveness::Alive).then(|| self.snaps[i].state.is_beacon())
    }
    /// Agent `i`'s last reported snapshot.
    #[inline]
    pub fn snapshot(&self, i: usize) -> &Snapshot<L> {
        &self.snaps[i]
    }
    /// Agent `i`'s liveness.
    #[inline]
    pub fn liveness(&self, i: usize) -> Liveness {
        self.live[i]
    }
}

/// The state of one run. `L`: the legs of the agents' snapshots (see
/// [`swarm_controller::Agent`]).
pub struct RunState<const L: usize = MAX_LEGS> {
    /// The run seed.
    pub seed: u64,
    /// τ, the control period (s).
    pub tau: f64,
    /// Control steps in the run (duration / τ).
    pub steps: u64,
    /// The controller parameters.
    pub params: ControllerParams,
    release_per_step: u32,
    /// Every agent below this index has been released (release steps grow with the id).
    released_below: usize,
    /// Agents dead with a respawn scheduled (an upper bound: the respawn scan recounts).
    respawns_pending: usize,
    n_off: u32,
    off_steps: u64,
    crashes: Vec<CrashPlan>,
    /// The agents' last reported snapshots.
    pub snaps: Vec<Snapshot<L>>,
    live: Vec<Liveness>,
    /// The control step about to run (or running).
    pub step: u64,
    /// Every trip so far, in order.
    pub trips: Vec<TripRecord>,
    /// |F(k)|: alive foragers at the start of each step.
    pub foragers_per_step: Vec<u32>,
    /// The run's counters.
    pub counters: Counters,
    /// Radio messages sent and delivered.
    pub messages: MessageCounts,
    trace_every: u64,
    /// Trace rows kept in memory (when no [`TraceSink`] streams them).
    pub trace: Vec<TraceRow>,
    sink: Option<Box<dyn TraceSink>>,
    scratch: Vec<TraceRow>,
    /// Dynamic worlds: the `[[events]]` schedule and what it applied (`None` without).
    pub dynamics: Option<crate::dynamics::Dynamics>,
    /// Beacons an obstacle pushed aside at the start of this step that are to switch to
    /// foraging in phase C (ascending ids).
    pub pushed: Vec<u32>,
    /// Route occupancy (`metrics.routes`): the rectangles, the metric window in steps
    /// (ends of steps k0..=t_end), and the forager-steps counted inside each.
    routes: Vec<[f64; 4]>,
    route_window: [u64; 2],
    /// Forager-steps counted inside each route rectangle.
    pub route_counts: Vec<u64>,
}

impl<const L: usize> RunState<L> {
    /// The run state of `cfg` with `snaps` the agents' initial snapshots.
    pub fn new(cfg: &Config, snaps: Vec<Snapshot<L>>, trace_every: u64) -> RunState<L> {
        let n = snaps.len();
        let tau = cfg.run.tau;
        let to_steps = |t: f64| (t / tau).round() as u64;
        let off_steps = if cfg.failures.n_off > 0 {
            to_steps(cfg.failures.tau_off).max(1)
        } else {
            0
        };
        let crashes = cfg
            .failures
            .crash
            .iter()
            .map(|c| CrashPlan {
                step: to_steps(c.at),
                agents: c.agents.clone(),
                count: c.count.unwrap_or(0),
                role: c.role,
                respawn_after: c.respawn_after.map(|r| to_steps(r).max(1)),
            })
            .collect();
        RunState {
            seed: cfg.run.seed,
            tau,
            steps: cfg.steps(),
            params: cfg.controller.clone(),
            release_per_step: cfg.swarm.release_per_step,
            released_below: 0,
            respawns_pending: 0,
            n_off: cfg.failures.n_off,
            off_steps,
            crashes,
            snaps,
            live: vec![Liveness::Unreleased; n],
            step: 0,
            trips: Vec::new(),
            foragers_per_step: Vec::new(),
            counters: Counters::default(),
            messages: MessageCounts::default(),
            trace_every,
            trace: Vec::new(),
            sink: None,
            scratch: Vec::new(),
            dynamics: crate::dynamics::Dynamics::new(cfg),
            pushed: Vec::new(),
            routes: cfg.metrics.routes.clone(),
            route_window: cfg.window().map(to_steps),
            route_counts: vec![0; cfg.metrics.routes.len()],
        }
    }

    /// Stream trace rows into `sink` instead of keeping them in memory.
    pub fn stream_trace(&mut self, sink: Box<dyn TraceSink>) {
        self.sink = Some(sink);
    }

    /// Finish the streamed trace (if any): flush it and report the first write error.
    pub fn finish_trace(&mut self) -> std::io::Result<()> {
        match self.sink.take() {
            Some(mut sink) => sink.finish(),
            None => Ok(()),
        }
    }

    /// The number of agents.
    pub fn len(&self) -> usize {
        self.snaps.len()
    }
    /// Whether the run has no agents.
    pub fn is_empty(&self) -> bool {
        self.snaps.is_empty()
    }
    /// Simulated time at the start of the current step (s).
    pub fn time(&self) -> f64 {
        self.step as f64 * self.tau
    }
    /// Agent `i`'s last reported snapshot (role, heading, every leg's ω and v).
    pub fn snapshot(&self, i: usize) -> &Snapshot<L> {
        &self.snaps[i]
    }
    /// Where agent `i` is in its life.
    pub fn liveness(&self, i: usize) -> Liveness {
        self.live[i]
    }
    /// Alive: taking part in this step.
    #[inline]
    pub fn is_active(&self, i: usize) -> bool {
        self.live[i] == Liveness::Alive
    }
    /// Whether agent `i` has been released from the nest.
    pub fn is_released(&self, i: usize) -> bool {
        self.live[i] != Liveness::Unreleased
    }
    /// Trace every K steps (0 = none).
    pub fn trace_every(&self) -> u64 {
        self.trace_every
    }

    /// The start of control step `self.step`: releases, the end and start of pauses,
    /// crashes and respawns (each told to the world and the host), the first trace
    /// snapshot, and |F(k)|.
    pub fn begin_step(&mut self, world: &mut dyn World, host: &mut dyn AgentHost<L>) {
        self.release_due(world);
        self.pauses(world, host);
        self.crashes_due(world, host);
        self.respawns_due(world, host);
        self.events_due(world);
        if self.trace_every > 0 && self.step == 0 {
            self.record_trace(world);
        }
    }

    /// Dynamic worlds: the events and motions due at this step change the world; the alive
    /// beacons an obstacle pushed aside are noted in `self.pushed`.
    fn events_due(&mut self, world: &mut dyn World) {
        let t = self.time();
        let Some(d) = self.dynamics.as_mut() else {
            return;
        };
        let (live, snaps) = (&self.live, &self.snaps);
        let is_beacon = |i: usize| live[i] == Liveness::Alive && snaps[i].state.is_beacon();
        d.apply(self.step, t, world, is_beacon, &mut self.pushed);
    }

    /// Agents whose release step has come are released.
    pub fn release_due(&mut self, world: &mut dyn World) {
        let k = self.step;
        // release steps grow with the id: only the agents from `released_below` on can be due
        while self.released_below < self.live.len()
            && release_step(self.released_below, self.release_per_step) <= k
        {
            let i = self.released_below;
            if self.live[i] == Liveness::Unreleased {
                self.live[i] = Liveness::Alive;
                world.set_active(i, true);
            }
            self.released_below += 1;
        }
    }

    fn set_live(&mut self, i: usize, l: Liveness, world: &mut dyn World) {
        self.live[i] = l;
        world.set_active(i, l == Liveness::Alive);
    }

    /// Temporary failures (5.5): pauses ending now end; every τ_off, n_off alive agents
    /// chosen at random go off for τ_off (they keep their memory).
    fn pauses(&mut self, world: &mut dyn World, host: &mut dyn AgentHost<L>) {
        let k = self.step;
        if self.off_steps == 0 || k == 0 {
            return;
        }
        for i in 0..self.live.len() {
            if self.live[i] == (Liveness::Paused { until: k }) {
                host.set_disabled(i as u32, false);
                self.set_live(i, Liveness::Alive, world);
            }
        }
        if !k.is_multiple_of(self.off_steps) {
            return;
        }
        let mut pool: Vec<u32> = (0..self.live.len() as u32)
            .filter(|&i| self.is_active(i as usize))
            .collect();
        let mut rng = rng_for(self.seed, Stream::Failures, k, 0);
        pool.shuffle(&mut rng);
        for &i in pool.iter().take(self.n_off as usize) {
            let until = k + self.off_steps;
            self.set_live(i as usize, Liveness::Paused { until }, world);
            host.set_disabled(i, true);
        }
    }

    /// The agents crash plan `c` (entry `idx`) takes at this step.
    fn crash_targets(&self, idx: usize) -> Vec<u32> {
        let c = &self.crashes[idx];
        if !c.agents.is_empty() {
            return c.agents.clone();
        }
        let role_fits = |i: usize| match c.role {
            CrashRole::Any => true,
            CrashRole::Beacon => self.snaps[i].state.is_beacon(),
            CrashRole::Forager => !self.snaps[i].state.is_beacon(),
        };
        let mut pool: Vec<u32> = (0..self.live.len())
            .filter(|&i| self.is_active(i) && role_fits(i))
            .map(|i| i as u32)
            .collect();
        let mut rng = rng_for(self.seed, Stream::Failures, self.step, 1 + idx as u64);
        pool.shuffle(&mut rng);
        pool.truncate(c.count as usize);
        pool.sort_unstable();
        pool
    }

    /// Crash failures scheduled for this step: the agent leaves the run (memory lost), the
    /// host ends it (a fleet host kills the process).
    fn crashes_due(&mut self, world: &mut dyn World, host: &mut dyn AgentHost<L>) {
        let k = self.step;
        for idx in 0..self.crashes.len() {
            if self.crashes[idx].step != k {
                continue;
            }
            let respawn_at = self.crashes[idx].respawn_after.map(|d| k + d);
            for i in self.crash_targets(idx) {
                let i = i as usize;
                match self.live[i] {
                    Liveness::Dead { .. } => continue,
                    // counted dead already when it stopped answering
                    Liveness::Stalled => {}
                    _ => self.counters.dead_agents += 1,
                }
                self.set_live(i, Liveness::Dead { respawn_at }, world);
                self.respawns_pending += usize::from(respawn_at.is_some());
                host.crash(i as u32);
            }
        }
    }

    /// Respawns scheduled for this step: a fresh agent where the body stopped.
    fn respawns_due(&mut self, world: &mut dyn World, host: &mut dyn AgentHost<L>) {
        let k = self.step;
        if self.respawns_pending == 0 {
            return;
        }
        self.respawns_pending = 0;
        for i in 0..self.live.len() {
            match self.live[i] {
                Liveness::Dead {
                    respawn_at: Some(at),
                } if at == k => {}
                Liveness::Dead {
                    respawn_at: Some(at),
                } if at > k => {
                    self.respawns_pending += 1;
                    continue;
                }
                _ => continue,
            }
            let compass = world.compass(i);
            if host.respawn(i as u32, compass) {
                self.respawned(i, compass, world);
            } else {
                tracing::warn!(agent = i, "the respawn failed: the agent stays dead");
                self.live[i] = Liveness::Dead { respawn_at: None };
            }
        }
    }

    fn respawned(&mut self, i: usize, compass: f64, world: &mut dyn World) {
        let a = fresh_agent::<L>(self.seed, i as u32, &self.params, compass);
        self.snaps[i] = Snapshot::of(&a);
        self.counters.respawned_agents += 1;
        self.set_live(i, Liveness::Alive, world);
    }

    /// Apply what a host observed about agent `i`.
    pub fn apply(&mut self, i: usize, ev: HostEvent, world: &mut dyn World) {
        match (ev, self.live[i]) {
            (HostEvent::Stalled, Liveness::Alive) => {
                tracing::warn!(agent = i, "agent stopped answering: counted dead");
                self.counters.dead_agents += 1;
                self.set_live(i, Liveness::Stalled, world);
            }
            (HostEvent::Held, Liveness::Alive) => {
                tracing::info!(agent = i, "agent paused from outside the run");
                self.set_live(i, Liveness::Paused { until: HELD }, world);
            }
            (HostEvent::Resumed, Liveness::Paused { until: HELD }) => {
                self.set_live(i, Liveness::Alive, world);
            }
            (HostEvent::Returned, Liveness::Stalled) => {
                tracing::info!(agent = i, "an agent counted dead answered again");
                self.counters.revived_agents += 1;
                self.set_live(i, Liveness::Alive, world);
            }
            (HostEvent::Died, Liveness::Stalled) => {
                // counted dead when it stopped answering; now it cannot return
                tracing::info!(agent = i, "a stalled agent's process ended");
                self.set_live(i, Liveness::Dead { respawn_at: None }, world);
            }
            (HostEvent::Died, Liveness::Unreleased | Liveness::Alive | Liveness::Paused { .. }) => {
                tracing::info!(agent = i, "the agent's process ended: counted dead");
                self.counters.dead_agents += 1;
                self.set_live(i, Liveness::Dead { respawn_at: None }, world);
            }
            (HostEvent::Respawned, Liveness::Stalled | Liveness::Dead { .. }) => {
                let compass = world.compass(i);
                self.respawned(i, compass, world);
            }
            // a fresh process took over a slot whose process was still thought alive: the one
            // before it ended (a newer generation is only spawned into a dead slot), so the
            // slot died and was respawned
            (
                HostEvent::Respawned,
                Liveness::Unreleased | Liveness::Alive | Liveness::Paused { .. },
            ) => {
                self.counters.dead_agents += 1;
                let compass = world.compass(i);
                self.respawned(i, compass, world);
            }
            _ => {}
        }
    }

    /// Take what a host observed since the last step.
    pub fn poll_host(&mut self, world: &mut dyn World, host: &mut dyn AgentHost<L>) {
        let mut evs = Vec::new();
        host.events(&mut evs);
        for (i, ev) in evs {
            self.apply(i as usize, ev, world);
        }
    }

    /// The agents' roles this step, as a view that phases can share across cores.
    pub fn roles(&self) -> Roles<'_, L> {
        Roles {
            live: &self.live,
            snaps: &self.snaps,
        }
    }

    /// Record |F(k)|, the step's alive foragers (counted by a phase's scan of
    /// [`Roles::alive_role`]).
    pub fn record_foragers(&mut self, n: u32) {
        self.foragers_per_step.push(n);
    }

    /// |F(k)| counted on one core and recorded for the step (the real-time driver's).
    pub fn count_foragers(&mut self) {
        let roles = self.roles();
        let n = (0..self.snaps.len())
            .filter(|&i| roles.alive_role(i) == Some(false))
            .count() as u32;
        self.record_foragers(n);
    }

    /// What a phase that takes answers itself needs (see [`take_one`]): every agent's
    /// liveness and snapshot, and the beacons an obstacle pushed aside this step.
    pub(crate) fn take_view(&mut self) -> (&[Liveness], &mut [Snapshot<L>], &[u32]) {
        (&self.live, &mut self.snaps, &self.pushed)
    }

    /// The replies of a round: `reply(r)` gives whether request `r` was answered and the
    /// snapshot it carried. Every snapshot is taken, and each alive agent that did not
    /// answer counts one missed deadline. Large rounds (`parallel_from` and more) are taken
    /// on all cores. `id(j)` is the agent of request `j`, strictly increasing in `j` (every
    /// driver phase builds its rounds in id order; otherwise the round is taken on one core).
    pub fn take_replies<R: Sync>(
        &mut self,
        id: impl Fn(usize) -> u32 + Sync,
        replies: &[R],
        parallel_from: usize,
        reply: impl Fn(&R) -> (bool, Option<Snapshot<L>>) + Sync,
    ) {
        let n = replies.len();
        let parallel = n >= parallel_from && (1..n).all(|j| id(j - 1) < id(j));
        // one batch (a plain loop, any id order) unless the round is taken in parallel
        let grain = if parallel {
            (parallel_from / 4).max(1)
        } else {
            usize::MAX
        };
        let (live, missed) = (&self.live, AtomicU64::new(0));
        let take = |_: &mut (), id: u32, slot: &mut Snapshot<L>, r: &R, _: &mut ()| {
            let (answered, snap) = reply(r);
            if take_one(live[id as usize], answered, snap, slot) > 0 {
                missed.fetch_add(1, Ordering::Relaxed);
            }
        };
        let mut none = vec![(); n];
        let snaps = &mut self.snaps;
        let visit = Visit {
            id: &id,
            grain,
            init: &|| (),
            f: &take,
            ahead: &|_: &R| (),
        };
        for_each_by_id(snaps, replies, &mut none, &visit);
        self.counters.missed_deadlines += missed.into_inner();
    }

    /// [`RunState::take_replies`] (the replies of a round in request order, ids strictly
    /// increasing) in one pass with the phase's own scan of them: for every reply `j`,
    /// before its snapshot is taken, `(take.also)(j, reply, snapshot before, part)` adds
    /// what the phase collects to the part of `parts` of `j`'s chunk (cleared first by
    /// `take.reset`). The parts are in request order; the result does not depend on how the
    /// round is cut into chunks.
    pub fn take_replies_into<R: Sync, P: Default + Send>(
        &mut self,
        replies: &[R],
        parallel_from: usize,
        parts: &mut Parts<P>,
        take: &TakeInto<'_, R, P, L>,
    ) {
        let n = replies.len();
        let id = take.id;
        let ordered = (1..n).all(|j| id(j - 1) < id(j));
        let parallel = n >= parallel_from && ordered;
        let grain = (parallel_from / 4).max(1);
        let (live, missed) = (&self.live, AtomicU64::new(0));
        let snaps = &mut self.snaps;
        let ranges = parts.plan(n, grain, parallel);
        let mut cuts: Vec<usize> = ranges
            .iter()
            .map(|r| {
                if ordered && r.start < n {
                    id(r.start) as usize
                } else {
                    0
                }
            })
            .collect();
        if !ordered {
            cuts.truncate(1);
        }
        let dsts: Vec<_> = split_at_cuts(snaps, &cuts).into_iter().zip(cuts).collect();
        parts.run_planned(
            parallel,
            dsts,
            |range, part, (dst, base): (&mut [Snapshot<L>], usize)| {
                (take.reset)(part);
                let mut m = 0;
                for j in range {
                    let i = id(j) as usize;
                    let r = &replies[j];
                    let (answered, snap) = (take.reply)(r);
                    let slot = &mut dst[i - base];
                    (take.also)(j, r, slot, part);
                    m += take_one(live[i], answered, snap, slot);
                }
                missed.fetch_add(m, Ordering::Relaxed);
            },
        );
        self.counters.missed_deadlines += missed.into_inner();
    }

    /// Record a trip claimed by agent `i` at `time_s`, checked against the state it was
    /// in before (`before`): only a forager in `trip.from` makes that trip; anything else is
    /// rejected and counted.
    pub fn claim_trip(&mut self, i: usize, time_s: f64, before: State, trip: Trip) {
        if before != State::Forager(trip.from) || trip.to != trip.from.next(self.params.legs) {
            tracing::warn!(agent = i, "a trip claimed by a non-forager: rejected");
            self.counters.rejected_messages += 1;
            return;
        }
        self.trips.push(TripRecord {
            agent: i as u32,
            time_s,
            from: trip.from,
            to: trip.to,
        });
    }

    /// The end of a step: advance the step counter, trace when due.
    pub fn end_step(&mut self, world: &dyn World) {
        self.step += 1;
        if !self.routes.is_empty()
            && self.step > self.route_window[0]
            && self.step <= self.route_window[1]
        {
            self.count_routes(world);
        }
        if self.trace_every > 0 && self.step.is_multiple_of(self.trace_every) {
            self.record_trace(world);
        }
    }

    /// Route occupancy: every alive forager inside a `metrics.routes` rectangle now.
    fn count_routes(&mut self, world: &dyn World) {
        for i in 0..self.snaps.len() {
            if !self.is_active(i) || self.snaps[i].state.is_beacon() {
                continue;
            }
            let p = world.position(i);
            for (r, c) in self.routes.iter().zip(self.route_counts.iter_mut()) {
                if p.x >= r[0] && p.x <= r[2] && p.y >= r[1] && p.y <= r[3] {
                    *c += 1;
                }
            }
        }
    }

    /// Trace a snapshot of every released agent at `self.time()`.
    pub fn record_trace(&mut self, world: &dyn World) {
        let t = self.time();
        let rows = if self.sink.is_some() {
            self.scratch.clear();
            &mut self.scratch
        } else {
            &mut self.trace
        };
        for i in 0..self.snaps.len() {
            if self.live[i] != Liveness::Unreleased {
                rows.push(TraceRow {
                    time_s: t,
                    agent: i as u32,
                    snap: self.snaps[i].resize::<MAX_LEGS>(),
                    pos: world.position(i),
                    dead: matches!(self.live[i], Liveness::Dead { .. } | Liveness::Stalled),
                });
            }
        }
        if let Some(sink) = self.sink.as_mut() {
            sink.rows(&self.scratch);
        }
    }

    /// Positions of the alive foragers now.
    pub fn forager_positions(&self, world: &dyn World) -> Vec<[f64; 2]> {
        (0..self.snaps.len())
            .filter(|&i| self.is_active(i) && !self.snaps[i].state.is_beacon())
            .map(|i| {
                let p = world.position(i);
                [p.x, p.y]
            })
            .collect()
    }

    /// Number of beacons in the run now (alive or paused; not stalled or dead ones).
    pub fn beacon_count(&self) -> usize {
        (0..self.snaps.len())
            .filter(|&i| {
                matches!(self.live[i], Liveness::Alive | Liveness::Paused { .. })
                    && self.snaps[i].state.is_beacon()
            })
            .count()
    }
}
