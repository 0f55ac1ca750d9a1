//! The lockstep driver: SPEC section 3's phases A, B, C as barriers, run against any
//! [`World`] through any [`AgentHost`] (the in-process host here, the process fleet over
//! iceoryx2 later). Everything a step decides is simultaneous; no order depends on memory
//! addresses or hashing.

use crate::config::{Config, StartPlacement};
use crate::radio::{NeighbourGrid, RadioParams};
use crate::world::World;
use rand::seq::SliceRandom;
use rand::Rng;
use rayon::prelude::*;
use swarm_agent::seeding::{rng_for, Stream};
use swarm_agent::{
    Agent, BeaconAction, BeaconMsg, ControllerParams, ForagerAction, ForagerMsg, Foraging, Region,
    State, Trip, Vec2,
};

/// What the world knows of an agent's controller: what the agent last reported.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AgentSnapshot {
    pub state: State,
    pub heading: f64,
    pub w: [f64; 2],
    pub v: [Vec2; 2],
}

impl AgentSnapshot {
    pub fn of(a: &Agent) -> AgentSnapshot {
        AgentSnapshot {
            state: a.state(),
            heading: a.heading(),
            w: a.weights(),
            v: a.guiding(),
        }
    }
    /// The phase-A broadcast of a beacon.
    pub fn broadcast(&self) -> Option<BeaconMsg> {
        self.state.is_beacon().then_some(BeaconMsg {
            w: self.w,
            v: self.v,
        })
    }
}

/// Phase B request to forager `id`: its region flags and what it heard
/// (`heard[a..b]` of the round's beacon buffer).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ForagerReq {
    pub id: u32,
    pub compass: f64,
    pub region: Region,
    pub heard: (u32, u32),
}

/// After phase B's move: compass and region of forager `id`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PostMoveReq {
    pub id: u32,
    pub compass: f64,
    pub region: Region,
}

/// Phase C request to beacon `id`: the forager broadcasts (`foragers[a..b]`) and beacon
/// broadcasts (`beacons[a..b]`) it heard.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BeaconReq {
    pub id: u32,
    pub compass: f64,
    pub foragers: (u32, u32),
    pub beacons: (u32, u32),
}

/// A reply; `None` means the agent did not answer in time (silent and still this step).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reply<T> {
    pub out: Option<T>,
    pub snap: Option<AgentSnapshot>,
}

/// The agents, wherever they run.
pub trait AgentHost {
    /// Phase B: one reply per request, in order.
    fn forager_round(
        &mut self,
        step: u64,
        reqs: &[ForagerReq],
        heard: &[BeaconMsg],
        out: &mut Vec<Reply<ForagerAction>>,
    );
    /// Phase C (and the post-move report of the movers): one reply per request, in order.
    #[allow(clippy::too_many_arguments)]
    fn beacon_round(
        &mut self,
        step: u64,
        post: &[PostMoveReq],
        reqs: &[BeaconReq],
        heard_f: &[ForagerMsg],
        heard_b: &[BeaconMsg],
        post_out: &mut Vec<Reply<Option<Trip>>>,
        out: &mut Vec<Reply<BeaconAction>>,
    );
    /// Failure injection: agent `id` is disabled (`true`) or enabled again.
    fn set_disabled(&mut self, _id: u32, _disabled: bool) {}
    /// A motor tick (worlds with bodies): wheel speeds `[left, right]` per request, in
    /// order. Hosts without a robot side answer standing still.
    fn motor_round(
        &mut self,
        _tick: u64,
        reqs: &[crate::world::MotorReq],
        out: &mut Vec<[f64; 2]>,
    ) {
        out.clear();
        out.resize(reqs.len(), [0.0, 0.0]);
    }
}

/// Start positions and headings (the world places the robots): the first beacon at the nest
/// centre, foragers uniformly in the nest disc, headings uniform.
pub fn initial_poses(cfg: &Config) -> (Vec<Vec2>, Vec<f64>) {
    let geo = cfg.geometry();
    let n = cfg.swarm.agents as usize;
    let mut rng = rng_for(cfg.run.seed, Stream::WorldInit, 0, 0);
    let mut pos = Vec::with_capacity(n);
    let mut head = Vec::with_capacity(n);
    for i in 0..n {
        let p = match (i, cfg.swarm.start) {
            (0, _) => geo.nest.centre,
            (_, StartPlacement::Nest) => geo.sample_disc(&geo.nest, &mut rng),
            (_, StartPlacement::Uniform) => geo.sample_free(&mut rng),
        };
        pos.push(p);
        head.push(rng.random_range(-std::f64::consts::PI..std::f64::consts::PI));
    }
    (pos, head)
}

/// The step at which agent `id` is released.
pub fn release_step(id: usize, per_step: u32) -> u64 {
    if id == 0 {
        0
    } else {
        ((id - 1) / per_step.max(1) as usize) as u64
    }
}

/// A completed trip.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TripRecord {
    pub agent: u32,
    pub time_s: f64,
    pub from: Foraging,
    pub to: Foraging,
}

/// A trace row.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TraceRow {
    pub time_s: f64,
    pub agent: u32,
    pub snap: AgentSnapshot,
    pub pos: Vec2,
}

/// Counters of one run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Counters {
    /// Replies missing at a phase deadline.
    pub missed_deadlines: u64,
    /// Forager messages a beacon's listening buffer dropped.
    pub buffer_dropped: u64,
    /// Moving-beacon steps blocked by walls.
    pub beacon_moves_blocked: u64,
    /// Process fleet: uplinks rejected (NaN, out of range, unknown values).
    pub rejected_messages: u64,
    /// Process fleet: agents found dead (no answer for several deadlines in a row).
    pub dead_agents: u64,
    /// Process fleet: dead agents that came back (a respawned process, memory lost).
    pub respawned_agents: u64,
    /// Realtime fleet: downlink frames an agent's full queue (or a gone agent) did not take.
    #[serde(default)]
    pub downlink_overflow: u64,
}

/// Above this many agents in a phase, the world side of the phase runs on all cores.
const PARALLEL_FROM: usize = 4096;

/// Values paired with their `(start, end)` range in a heard buffer.
type Ranged<R> = Vec<(R, (u32, u32))>;

/// For each id, `f(id, buf)` appends what that agent heard to `buf` and returns a value;
/// the result pairs each value with its `(start, end)` range in the concatenated buffer.
/// Runs in parallel chunks for large phases; the output is the same either way.
fn gather<T, R, F>(ids: &[u32], f: F, vals: &mut Ranged<R>, buf: &mut Vec<T>)
where
    T: Send,
    R: Send,
    F: Fn(u32, &mut Vec<T>) -> R + Sync,
{
    vals.clear();
    buf.clear();
    let run = |chunk: &[u32], vals: &mut Ranged<R>, buf: &mut Vec<T>| {
        for &id in chunk {
            let a = buf.len() as u32;
            let r = f(id, buf);
            vals.push((r, (a, buf.len() as u32)));
        }
    };
    if ids.len() < PARALLEL_FROM {
        run(ids, vals, buf);
        return;
    }
    let parts: Vec<(Ranged<R>, Vec<T>)> = ids
        .par_chunks(PARALLEL_FROM / 4)
        .map(|chunk| {
            let (mut v, mut b) = (Vec::with_capacity(chunk.len()), Vec::new());
            run(chunk, &mut v, &mut b);
            (v, b)
        })
        .collect();
    for (v, b) in parts {
        let off = buf.len() as u32;
        vals.extend(v.into_iter().map(|(r, (a, e))| (r, (a + off, e + off))));
        buf.extend(b);
    }
}

/// The driver state of a lockstep run.
pub struct Lockstep {
    pub seed: u64,
    pub tau: f64,
    pub steps: u64,
    pub params: ControllerParams,
    pub radio: RadioParams,
    release_per_step: u32,
    n_off: u32,
    off_steps: u64,
    pub world: Box<dyn World>,
    pub snaps: Vec<AgentSnapshot>,
    released: Vec<bool>,
    disabled_until: Vec<u64>,
    pub step: u64,
    pub trips: Vec<TripRecord>,
    /// |F(k)|: active foragers at the start of each step.
    pub foragers_per_step: Vec<u32>,
    pub counters: Counters,
    trace_every: u64,
    pub trace: Vec<TraceRow>,
    // scratch buffers
    bgrid: NeighbourGrid,
    fgrid: NeighbourGrid,
    beacon_ids: Vec<u32>,
    beacon_pos: Vec<Vec2>,
    beacon_air: Vec<BeaconMsg>,
    freq: Vec<ForagerReq>,
    heard_b: Vec<BeaconMsg>,
    frep: Vec<Reply<ForagerAction>>,
    moves: Vec<(u32, Vec2)>,
    movers: Vec<u32>,
    forager_air: Vec<ForagerMsg>,
    forager_pos: Vec<Vec2>,
    post: Vec<PostMoveReq>,
    breq: Vec<BeaconReq>,
    heard_f: Vec<ForagerMsg>,
    heard_bb: Vec<BeaconMsg>,
    post_rep: Vec<Reply<Option<Trip>>>,
    brep: Vec<Reply<BeaconAction>>,
    ids: Vec<u32>,
    regions: Vec<(Region, (u32, u32))>,
    dropped: Vec<(u64, (u32, u32))>,
    beacon_ranges: Vec<((), (u32, u32))>,
}

impl Lockstep {
    /// A driver for `cfg` over `world`; `snaps` are the agents' initial snapshots.
    pub fn new(
        cfg: &Config,
        world: Box<dyn World>,
        snaps: Vec<AgentSnapshot>,
        trace_every: u64,
    ) -> Lockstep {
        let n = snaps.len();
        let off_steps = if cfg.failures.n_off > 0 {
            ((cfg.failures.tau_off / cfg.run.tau).round() as u64).max(1)
        } else {
            0
        };
        Lockstep {
            seed: cfg.run.seed,
            tau: cfg.run.tau,
            steps: cfg.steps(),
            params: cfg.controller.clone(),
            radio: RadioParams {
                range: cfg.radio.range,
                n_buf: cfg.radio.n_buf,
                sigma_w: cfg.radio.sigma_w,
                sigma_v: cfg.radio.sigma_v,
            },
            release_per_step: cfg.swarm.release_per_step,
            n_off: cfg.failures.n_off,
            off_steps,
            world,
            snaps,
            released: vec![false; n],
            disabled_until: vec![0; n],
            step: 0,
            trips: Vec::new(),
            foragers_per_step: Vec::new(),
            counters: Counters::default(),
            trace_every,
            trace: Vec::new(),
            bgrid: NeighbourGrid::default(),
            fgrid: NeighbourGrid::default(),
            beacon_ids: Vec::new(),
            beacon_pos: Vec::new(),
            beacon_air: Vec::new(),
            freq: Vec::new(),
            heard_b: Vec::new(),
            frep: Vec::new(),
            moves: Vec::new(),
            movers: Vec::new(),
            forager_air: Vec::new(),
            forager_pos: Vec::new(),
            post: Vec::new(),
            breq: Vec::new(),
            heard_f: Vec::new(),
            heard_bb: Vec::new(),
            post_rep: Vec::new(),
            brep: Vec::new(),
            ids: Vec::new(),
            regions: Vec::new(),
            dropped: Vec::new(),
            beacon_ranges: Vec::new(),
        }
    }

    pub fn time(&self) -> f64 {
        self.step as f64 * self.tau
    }

    #[inline]
    pub fn is_active(&self, i: usize) -> bool {
        self.released[i] && self.disabled_until[i] <= self.step
    }

    pub fn is_released(&self, i: usize) -> bool {
        self.released[i]
    }

    /// Realtime driver: release agent `i` (and make it active in the world).
    pub fn release(&mut self, i: usize) {
        if !self.released[i] {
            self.released[i] = true;
            self.world.set_active(i, true);
        }
    }

    /// Agents released per control step.
    pub fn release_per_step(&self) -> u32 {
        self.release_per_step
    }

    /// Realtime driver: the same pause failures as [`Lockstep::step`] at control step
    /// `self.step`: re-enables agents whose pause ends now and pauses n_off new ones.
    pub fn apply_failures(&mut self, host: &mut dyn AgentHost) {
        let k = self.step;
        if self.off_steps == 0 || k == 0 {
            return;
        }
        for i in 0..self.snaps.len() {
            if self.disabled_until[i] == k {
                host.set_disabled(i as u32, false);
                self.world.set_active(i, true);
            }
        }
        if k.is_multiple_of(self.off_steps) {
            let mut pool: Vec<u32> = (0..self.snaps.len() as u32)
                .filter(|&i| self.released[i as usize] && self.disabled_until[i as usize] <= k)
                .collect();
            let mut rng = rng_for(self.seed, Stream::Failures, k, 0);
            pool.shuffle(&mut rng);
            for &i in pool.iter().take(self.n_off as usize) {
                self.disabled_until[i as usize] = k + self.off_steps;
                host.set_disabled(i, true);
                self.world.set_active(i as usize, false);
            }
        }
    }

    /// Trace every K steps (0 = none).
    pub fn trace_every(&self) -> u64 {
        self.trace_every
    }

    /// Append a trace snapshot of every released agent at `self.time()`.
    pub fn snapshot_trace(&mut self) {
        self.record_trace();
    }

    /// Releases, failures, and the first trace snapshot.
    fn begin_step(&mut self, host: &mut dyn AgentHost) {
        let k = self.step;
        for i in 0..self.snaps.len() {
            if !self.released[i] && release_step(i, self.release_per_step) <= k {
                self.released[i] = true;
                self.world.set_active(i, true);
            }
            if self.disabled_until[i] == k && k > 0 && self.off_steps > 0 {
                host.set_disabled(i as u32, false);
                self.world.set_active(i, true);
            }
        }
        // Temporary failures: every τ_off, n_off released agents chosen at random go off
        // for τ_off (they keep their memory).
        if self.off_steps > 0 && k > 0 && k.is_multiple_of(self.off_steps) {
            let mut pool: Vec<u32> = (0..self.snaps.len() as u32)
                .filter(|&i| self.released[i as usize] && self.disabled_until[i as usize] <= k)
                .collect();
            let mut rng = rng_for(self.seed, Stream::Failures, k, 0);
            pool.shuffle(&mut rng);
            for &i in pool.iter().take(self.n_off as usize) {
                self.disabled_until[i as usize] = k + self.off_steps;
                host.set_disabled(i, true);
                self.world.set_active(i as usize, false);
            }
        }
        if self.trace_every > 0 && k == 0 {
            self.record_trace();
        }
    }

    fn record_trace(&mut self) {
        let t = self.time();
        for i in 0..self.snaps.len() {
            if self.released[i] {
                self.trace.push(TraceRow {
                    time_s: t,
                    agent: i as u32,
                    snap: self.snaps[i],
                    pos: self.world.position(i),
                });
            }
        }
    }

    /// Run one control step.
    pub fn step(&mut self, host: &mut dyn AgentHost) {
        self.begin_step(host);
        let k = self.step;
        let range = self.radio.range;
        let half = self.world.geometry().half;

        // ---- Phase A: beacon broadcasts ----
        self.beacon_ids.clear();
        self.beacon_pos.clear();
        self.beacon_air.clear();
        let mut n_foragers = 0u32;
        for i in 0..self.snaps.len() {
            if !self.is_active(i) {
                continue;
            }
            match self.snaps[i].broadcast() {
                Some(m) => {
                    self.beacon_ids.push(i as u32);
                    self.beacon_pos.push(self.world.position(i));
                    self.beacon_air
                        .push(self.radio.on_air_beacon(self.seed, k, i as u32, m));
                }
                None => n_foragers += 1,
            }
        }
        self.foragers_per_step.push(n_foragers);
        self.bgrid.build(half, range, &self.beacon_pos);

        // ---- Phase B: foragers hear beacons, act, move ----
        self.ids.clear();
        for i in 0..self.snaps.len() {
            if self.is_active(i) && !self.snaps[i].state.is_beacon() {
                self.ids.push(i as u32);
            }
        }
        {
            let (world, grid, air) = (&*self.world, &self.bgrid, &self.beacon_air);
            gather(
                &self.ids,
                |id, out: &mut Vec<BeaconMsg>| {
                    let p = world.position(id as usize);
                    grid.for_each_within(p, range, |s| out.push(air[s as usize]));
                    world.region(id as usize)
                },
                &mut self.regions,
                &mut self.heard_b,
            );
        }
        self.freq.clear();
        let world = &self.world;
        self.freq
            .extend(
                self.ids
                    .iter()
                    .zip(self.regions.iter())
                    .map(|(&id, &(region, heard))| ForagerReq {
                        id,
                        compass: world.compass(id as usize),
                        region,
                        heard,
                    }),
            );
        self.frep.clear();
        host.forager_round(k, &self.freq, &self.heard_b, &mut self.frep);
        self.moves.clear();
        self.forager_air.clear();
        self.forager_pos.clear();
        for (req, rep) in self.freq.iter().zip(self.frep.iter()) {
            let i = req.id as usize;
            if let Some(s) = rep.snap {
                self.snaps[i] = s;
            }
            match rep.out {
                None => self.counters.missed_deadlines += 1,
                Some(ForagerAction::BecameBeacon) => {}
                Some(ForagerAction::Move {
                    broadcast,
                    velocity,
                }) => {
                    self.forager_pos.push(self.world.position(i));
                    self.forager_air
                        .push(self.radio.on_air_forager(self.seed, k, req.id, broadcast));
                    self.moves.push((req.id, velocity));
                }
            }
        }
        {
            let mut motor = |t: u64, r: &[crate::world::MotorReq], o: &mut Vec<[f64; 2]>| {
                host.motor_round(t, r, o)
            };
            self.world.move_foragers(&self.moves, self.tau, &mut motor);
        }

        // ---- Phase C: beacons hear foragers (sent before the move) and beacons ----
        self.post.clear();
        self.movers.clear();
        for &(id, _) in &self.moves {
            let i = id as usize;
            self.post.push(PostMoveReq {
                id,
                compass: self.world.compass(i),
                region: self.world.region(i),
            });
        }
        self.fgrid.build(half, range, &self.forager_pos);
        // slots 0..beacons, indexing beacon_ids / beacon_pos / beacon_air
        self.ids.clear();
        self.ids.extend(0..self.beacon_ids.len() as u32);
        {
            let (grid, air, pos, bids, radio, seed) = (
                &self.fgrid,
                &self.forager_air,
                &self.beacon_pos,
                &self.beacon_ids,
                &self.radio,
                self.seed,
            );
            gather(
                &self.ids,
                |slot, out: &mut Vec<ForagerMsg>| {
                    let start = out.len();
                    grid.for_each_within(pos[slot as usize], range, |s| out.push(air[s as usize]));
                    if radio.n_buf.is_none_or(|c| out.len() - start <= c as usize) {
                        return 0;
                    }
                    let mut heard = out.split_off(start);
                    let dropped = radio.limit_buffer(seed, k, bids[slot as usize], &mut heard);
                    out.extend(heard);
                    dropped as u64
                },
                &mut self.dropped,
                &mut self.heard_f,
            );
        }
        self.counters.buffer_dropped += self.dropped.iter().map(|d| d.0).sum::<u64>();
        self.heard_bb.clear();
        self.beacon_ranges.clear();
        if self.params.moving_beacons {
            let (grid, air, pos) = (&self.bgrid, &self.beacon_air, &self.beacon_pos);
            gather(
                &self.ids,
                |slot, out: &mut Vec<BeaconMsg>| {
                    grid.for_each_within(pos[slot as usize], range, |s| {
                        if s != slot {
                            out.push(air[s as usize])
                        }
                    });
                },
                &mut self.beacon_ranges,
                &mut self.heard_bb,
            );
        }
        self.breq.clear();
        for (slot, &id) in self.beacon_ids.iter().enumerate() {
            self.breq.push(BeaconReq {
                id,
                compass: self.world.compass(id as usize),
                foragers: self.dropped[slot].1,
                beacons: self.beacon_ranges.get(slot).map(|r| r.1).unwrap_or((0, 0)),
            });
        }
        self.post_rep.clear();
        self.brep.clear();
        host.beacon_round(
            k,
            &self.post,
            &self.breq,
            &self.heard_f,
            &self.heard_bb,
            &mut self.post_rep,
            &mut self.brep,
        );
        let t_end = (k + 1) as f64 * self.tau;
        for (req, rep) in self.post.iter().zip(self.post_rep.iter()) {
            if let Some(s) = rep.snap {
                self.snaps[req.id as usize] = s;
            }
            match rep.out {
                None => self.counters.missed_deadlines += 1,
                Some(Some(trip)) => self.trips.push(TripRecord {
                    agent: req.id,
                    time_s: t_end,
                    from: trip.from,
                    to: trip.to,
                }),
                Some(None) => {}
            }
        }
        for (req, rep) in self.breq.iter().zip(self.brep.iter()) {
            let i = req.id as usize;
            if let Some(s) = rep.snap {
                self.snaps[i] = s;
            }
            match rep.out {
                None => self.counters.missed_deadlines += 1,
                Some(act) => {
                    if let Some(v) = act.velocity {
                        if !self.world.move_beacon(i, v, self.tau) {
                            self.counters.beacon_moves_blocked += 1;
                        }
                    }
                }
            }
        }
        self.step += 1;
        if self.trace_every > 0 && self.step.is_multiple_of(self.trace_every) {
            self.record_trace();
        }
    }

    /// Run all configured steps.
    pub fn run(&mut self, host: &mut dyn AgentHost, mut progress: impl FnMut(u64)) {
        while self.step < self.steps {
            self.step(host);
            progress(self.step);
        }
    }

    /// Positions of the active foragers now.
    pub fn forager_positions(&self) -> Vec<[f64; 2]> {
        (0..self.snaps.len())
            .filter(|&i| self.is_active(i) && !self.snaps[i].state.is_beacon())
            .map(|i| {
                let p = self.world.position(i);
                [p.x, p.y]
            })
            .collect()
    }

    /// Number of released beacons now.
    pub fn beacon_count(&self) -> usize {
        (0..self.snaps.len())
            .filter(|&i| self.released[i] && self.snaps[i].state.is_beacon())
            .count()
    }
}
