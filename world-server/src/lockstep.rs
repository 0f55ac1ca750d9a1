//! The lockstep driver: SPEC section 3's phases A, B, C as barriers, run against any
//! [`World`] through any [`AgentHost`] (the in-process host here, the process fleet over
//! iceoryx2 later). Everything a step decides is simultaneous; no order depends on memory
//! addresses or hashing.

use crate::config::{Config, StartPlacement};
use crate::radio::{NeighbourGrid, RadioParams};
use crate::world::World;
use rand::Rng;
use rayon::prelude::*;
use swarm_agent::seeding::{rng_for, Stream};
use swarm_agent::{Beacon, BeaconAction, ForagerAction, ForagerMsg, Region, Trip, Vec2, MAX_LEGS};

pub use crate::run_state::{
    release_step, Counters, HostEvent, Liveness, MessageCounts, RunState, TraceRow, TripRecord,
};
/// What the world knows of an agent's controller: what the agent last reported.
pub use swarm_agent::step::Snapshot as AgentSnapshot;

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
/// broadcasts (`beacons[a..b]`) it heard, and the summed weights of its own phase-A
/// broadcast as it went on air (`own_on_air`, with the 5.9 noise: what the others compare
/// their sums with, so that 3.16 compares like with like).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BeaconReq {
    pub id: u32,
    pub compass: f64,
    pub foragers: (u32, u32),
    pub beacons: (u32, u32),
    pub own_on_air: f64,
    /// Dynamic worlds: an obstacle pushed this beacon aside at the start of the step (with
    /// `world.pushed_beacon = "forager"`): it switches to foraging instead of updating.
    pub pushed: bool,
}

/// What the receivers of a phase heard: for each receiver a range of `slots`, each slot
/// indexing the phase's messages on air (`air`). The driver hands the hosts slots rather
/// than copies, so a phase moves 4 bytes per delivery whatever a message's size (a beacon
/// broadcast carries every leg of a tour).
#[derive(Clone, Copy, Debug)]
pub struct Heard<'a, T> {
    pub air: &'a [T],
    pub slots: &'a [u32],
}

impl<'a, T: Copy> Heard<'a, T> {
    /// The messages of `range` (a request's `(start, end)`), in the order they were heard.
    #[inline]
    pub fn get(&self, range: (u32, u32)) -> impl ExactSizeIterator<Item = T> + 'a {
        let air = self.air;
        self.slots[range.0 as usize..range.1 as usize]
            .iter()
            .map(move |&s| air[s as usize])
    }
    /// The messages of `range` copied into `out` (cleared first).
    #[inline]
    pub fn fill(&self, range: (u32, u32), out: &mut Vec<T>) {
        out.clear();
        out.extend(self.get(range));
    }
}

/// A reply; `None` means the agent did not answer in time (silent and still this step).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reply<T, const L: usize = MAX_LEGS> {
    pub out: Option<T>,
    pub snap: Option<AgentSnapshot<L>>,
}

/// The agents, wherever they run. `L`: the legs of the beacon records the host is handed
/// and answers with ([`MAX_LEGS`] for the process fleet and the gateway; the in-process
/// engine picks 2 for runs without a tour).
pub trait AgentHost<const L: usize = MAX_LEGS> {
    /// Phase B: one reply per request, in order.
    fn forager_round(
        &mut self,
        step: u64,
        reqs: &[ForagerReq],
        heard: Heard<'_, Beacon<L>>,
        out: &mut Vec<Reply<ForagerAction, L>>,
    );
    /// Phase C (and the post-move report of the movers): one reply per request, in order.
    #[allow(clippy::too_many_arguments)]
    fn beacon_round(
        &mut self,
        step: u64,
        post: &[PostMoveReq],
        reqs: &[BeaconReq],
        heard_f: Heard<'_, ForagerMsg>,
        heard_b: Heard<'_, Beacon<L>>,
        post_out: &mut Vec<Reply<Option<Trip>, L>>,
        out: &mut Vec<Reply<BeaconAction, L>>,
    );
    /// Failure injection: agent `id` is disabled (`true`) or enabled again.
    fn set_disabled(&mut self, _id: u32, _disabled: bool) {}
    /// A scheduled crash: agent `id` ends now (a process host kills the process).
    fn crash(&mut self, _id: u32) {}
    /// A scheduled respawn: agent `id` starts again as a fresh agent whose first compass
    /// reading is `compass` (see [`crate::run_state::fresh_agent`]). False if it could not.
    fn respawn(&mut self, _id: u32, _compass: f64) -> bool {
        false
    }
    /// What the host observed about agents outside the phases since the last call (stalled
    /// agents, returned ones, fresh processes).
    fn events(&mut self, _out: &mut Vec<(u32, HostEvent)>) {}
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

/// Above this many agents in a phase, the world side of the phase runs on all cores.
pub const PARALLEL_FROM: usize = 4096;

/// Values paired with their `(start, end)` range in a heard buffer.
type Ranged<R> = Vec<(R, (u32, u32))>;

/// For each id, `f(id, buf)` appends what that agent heard to `buf` and returns a value;
/// the result pairs each value with its `(start, end)` range in the concatenated buffer.
/// Runs in parallel chunks for large phases; the output is the same either way.
fn gather<T, R, F>(ids: &[u32], parallel_from: usize, f: F, vals: &mut Ranged<R>, buf: &mut Vec<T>)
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
    if ids.len() < parallel_from {
        run(ids, vals, buf);
        return;
    }
    let parts: Vec<(Ranged<R>, Vec<T>)> = ids
        .par_chunks((PARALLEL_FROM / 4).min(parallel_from).max(1))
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

/// `out` set to the values `f(i)` that are `Some`, for `i` in `0..n` in order; worked out on
/// all cores when `parallel` (the result is the same).
fn collect_some<T, F>(out: &mut Vec<T>, n: usize, parallel: bool, f: F)
where
    T: Send,
    F: Fn(usize) -> Option<T> + Sync + Send,
{
    out.clear();
    if parallel {
        out.par_extend((0..n).into_par_iter().filter_map(f));
    } else {
        out.extend((0..n).filter_map(f));
    }
}

/// [`collect_some`] into two vectors at once: `f(i)` gives a pair.
fn collect_some_pairs<A, B, F>(a: &mut Vec<A>, b: &mut Vec<B>, n: usize, parallel: bool, f: F)
where
    A: Send,
    B: Send,
    F: Fn(usize) -> Option<(A, B)> + Sync + Send,
{
    let mut both = (std::mem::take(a), std::mem::take(b));
    both.0.clear();
    both.1.clear();
    if parallel {
        both.par_extend((0..n).into_par_iter().filter_map(f));
    } else {
        both.extend((0..n).filter_map(f));
    }
    (*a, *b) = both;
}

/// The lockstep driver: the run state, the world, the radio and the phases' scratch buffers.
/// `L`: the legs of its beacon records (see [`AgentHost`]).
pub struct Lockstep<const L: usize = MAX_LEGS> {
    /// Releases, failures, liveness, snapshots, trips, |F(k)|, trace, counters.
    pub rs: RunState<L>,
    pub radio: RadioParams,
    pub world: Box<dyn World>,
    /// Phases with at least this many agents run their world side on all cores (tests
    /// lower it to check that the result does not depend on it).
    pub parallel_from: usize,
    bgrid: NeighbourGrid,
    fgrid: NeighbourGrid,
    beacon_ids: Vec<u32>,
    beacon_pos: Vec<Vec2>,
    beacon_air: Vec<Beacon<L>>,
    freq: Vec<ForagerReq>,
    /// Slots into `beacon_air` (phase B) ...
    heard_b: Vec<u32>,
    frep: Vec<Reply<ForagerAction, L>>,
    moves: Vec<(u32, Vec2)>,
    forager_air: Vec<ForagerMsg>,
    forager_pos: Vec<Vec2>,
    post: Vec<PostMoveReq>,
    breq: Vec<BeaconReq>,
    /// ... into `forager_air` (phase C) and into `beacon_air` (phase C, moving beacons).
    heard_f: Vec<u32>,
    heard_bb: Vec<u32>,
    post_rep: Vec<Reply<Option<Trip>, L>>,
    brep: Vec<Reply<BeaconAction, L>>,
    ids: Vec<u32>,
    /// The agents of a round's replies, in request order.
    round_ids: Vec<u32>,
    /// Phase C: the movers' trip claims with the state each moved in.
    claims: Vec<(usize, swarm_agent::State, Trip)>,
    regions: Vec<(Region, (u32, u32))>,
    dropped: Vec<(u64, (u32, u32))>,
    beacon_ranges: Vec<((), (u32, u32))>,
}

impl<const L: usize> Lockstep<L> {
    /// A driver for `cfg` over `world`; `snaps` are the agents' initial snapshots.
    pub fn new(
        cfg: &Config,
        world: Box<dyn World>,
        snaps: Vec<AgentSnapshot<L>>,
        trace_every: u64,
    ) -> Lockstep<L> {
        Lockstep {
            rs: RunState::new(cfg, snaps, trace_every),
            radio: RadioParams {
                range: cfg.radio.range,
                n_buf: cfg.radio.n_buf,
                sigma_w: cfg.radio.sigma_w,
                sigma_v: cfg.radio.sigma_v,
                legs: cfg.controller.legs,
            },
            world,
            parallel_from: PARALLEL_FROM,
            bgrid: NeighbourGrid::default(),
            fgrid: NeighbourGrid::default(),
            beacon_ids: Vec::new(),
            beacon_pos: Vec::new(),
            beacon_air: Vec::new(),
            freq: Vec::new(),
            heard_b: Vec::new(),
            frep: Vec::new(),
            moves: Vec::new(),
            forager_air: Vec::new(),
            forager_pos: Vec::new(),
            post: Vec::new(),
            breq: Vec::new(),
            heard_f: Vec::new(),
            heard_bb: Vec::new(),
            post_rep: Vec::new(),
            brep: Vec::new(),
            ids: Vec::new(),
            round_ids: Vec::new(),
            claims: Vec::new(),
            regions: Vec::new(),
            dropped: Vec::new(),
            beacon_ranges: Vec::new(),
        }
    }

    pub fn time(&self) -> f64 {
        self.rs.time()
    }

    /// Run one control step: the run state's step start, then phases A, B, C.
    pub fn step(&mut self, host: &mut dyn AgentHost<L>) {
        self.rs.poll_host(&mut *self.world, host);
        self.rs.begin_step(&mut *self.world, host);
        self.phase_a_broadcast();
        self.phase_b_hear(host);
        self.phase_b_move(host);
        self.phase_c_hear();
        self.phase_c_update(host);
        self.rs.end_step(&*self.world);
    }

    /// Phase A: every alive beacon's broadcast goes on air (noise of 5.9); |F(k)|.
    fn phase_a_broadcast(&mut self) {
        let (k, seed) = (self.rs.step, self.rs.seed);
        let n = self.rs.len();
        let parallel = n >= self.parallel_from;
        {
            let (live, snaps) = (self.rs.liveness_all(), &self.rs.snaps);
            let (world, radio) = (&*self.world, &self.radio);
            collect_some(&mut self.beacon_ids, n, parallel, |i| {
                let sends = live[i] == Liveness::Alive && snaps[i].state.is_beacon();
                (sends && world.on_air(i)).then_some(i as u32)
            });
            let ids = &self.beacon_ids;
            collect_some_pairs(
                &mut self.beacon_pos,
                &mut self.beacon_air,
                ids.len(),
                parallel,
                |j| {
                    let m = snaps[ids[j] as usize].broadcast()?;
                    let on_air = radio.on_air_beacon(seed, k, ids[j], m);
                    Some((world.position(ids[j] as usize), on_air))
                },
            );
        }
        self.rs.count_foragers(parallel);
        self.rs.messages.beacon_sent += self.beacon_air.len() as u64;
        let half = self.world.geometry().half;
        self.bgrid.build(half, self.radio.range, &self.beacon_pos);
    }

    /// Phase B, listening: every alive forager hears the beacons within δ; the requests.
    fn phase_b_hear(&mut self, host: &mut dyn AgentHost<L>) {
        let range = self.radio.range;
        let n = self.rs.len();
        {
            let (live, snaps, world) = (self.rs.liveness_all(), &self.rs.snaps, &*self.world);
            collect_some(&mut self.ids, n, n >= self.parallel_from, |i| {
                let listens =
                    live[i] == Liveness::Alive && !snaps[i].state.is_beacon() && world.on_air(i);
                listens.then_some(i as u32)
            });
        }
        {
            let (world, grid) = (&*self.world, &self.bgrid);
            gather(
                &self.ids,
                self.parallel_from,
                |id, out: &mut Vec<u32>| {
                    let p = world.position(id as usize);
                    grid.for_each_within(p, range, |s| out.push(s));
                    world.region(id as usize)
                },
                &mut self.regions,
                &mut self.heard_b,
            );
        }
        {
            let (world, ids, regions) = (&*self.world, &self.ids, &self.regions);
            collect_some(
                &mut self.freq,
                ids.len(),
                ids.len() >= self.parallel_from,
                |j| {
                    let (id, (region, heard)) = (ids[j], regions[j]);
                    Some(ForagerReq {
                        id,
                        compass: world.compass(id as usize),
                        region,
                        heard,
                    })
                },
            );
        }
        self.rs.messages.beacon_delivered += self.heard_b.len() as u64;
        self.frep.clear();
        let heard = Heard {
            air: &self.beacon_air,
            slots: &self.heard_b,
        };
        host.forager_round(self.rs.step, &self.freq, heard, &mut self.frep);
    }

    /// Phase B, acting: the movers' broadcasts go on air (sent before the move), then the
    /// world moves them.
    fn phase_b_move(&mut self, host: &mut dyn AgentHost<L>) {
        let (k, seed) = (self.rs.step, self.rs.seed);
        self.round_ids.clear();
        self.round_ids.extend(self.freq.iter().map(|r| r.id));
        let answered = |r: &Reply<ForagerAction, L>| (r.out.is_some(), r.snap);
        self.rs
            .take_replies(&self.round_ids, &self.frep, self.parallel_from, answered);
        {
            let (freq, frep, world, radio) = (&self.freq, &self.frep, &*self.world, &self.radio);
            let parallel = freq.len() >= self.parallel_from;
            collect_some(&mut self.moves, freq.len(), parallel, |j| {
                match frep[j].out {
                    Some(ForagerAction::Move { velocity, .. }) => Some((freq[j].id, velocity)),
                    _ => None,
                }
            });
            let (pos, air) = (&mut self.forager_pos, &mut self.forager_air);
            collect_some_pairs(pos, air, freq.len(), parallel, |j| match frep[j].out {
                Some(ForagerAction::Move {
                    broadcast: Some(m), ..
                }) => {
                    let id = freq[j].id;
                    let on_air = radio.on_air_forager(seed, k, id, m);
                    Some((world.position(id as usize), on_air))
                }
                _ => None,
            });
        }
        let mut motor =
            |t: u64, r: &[crate::world::MotorReq], o: &mut Vec<[f64; 2]>| host.motor_round(t, r, o);
        self.world
            .move_foragers(&self.moves, self.rs.tau, &mut motor);
    }

    /// Phase C, listening: the movers' post-move reports; every beacon hears the forager
    /// broadcasts of phase B within δ (at most n_buf, a random subset) and, with moving
    /// beacons, the other beacons' phase-A broadcasts.
    fn phase_c_hear(&mut self) {
        let (k, seed, range) = (self.rs.step, self.rs.seed, self.radio.range);
        {
            let (world, moves) = (&*self.world, &self.moves);
            collect_some(
                &mut self.post,
                moves.len(),
                moves.len() >= self.parallel_from,
                |j| {
                    let id = moves[j].0;
                    let i = id as usize;
                    Some(PostMoveReq {
                        id,
                        compass: world.compass(i),
                        region: world.region(i),
                    })
                },
            );
        }
        let half = self.world.geometry().half;
        self.fgrid.build(half, range, &self.forager_pos);
        // slots 0..beacons, indexing beacon_ids / beacon_pos / beacon_air
        self.ids.clear();
        self.ids.extend(0..self.beacon_ids.len() as u32);
        {
            let (grid, pos, bids, radio) =
                (&self.fgrid, &self.beacon_pos, &self.beacon_ids, &self.radio);
            gather(
                &self.ids,
                self.parallel_from,
                |slot, out: &mut Vec<u32>| {
                    let start = out.len();
                    grid.for_each_within(pos[slot as usize], range, |s| out.push(s));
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
        let dropped = self.dropped.iter().map(|d| d.0).sum::<u64>();
        self.rs.counters.buffer_dropped += dropped;
        let m = &mut self.rs.messages;
        m.forager_sent += self.forager_air.len() as u64;
        m.forager_delivered += self.heard_f.len() as u64 + dropped;
        self.heard_bb.clear();
        self.beacon_ranges.clear();
        if self.rs.params.moving_beacons {
            let (grid, pos) = (&self.bgrid, &self.beacon_pos);
            gather(
                &self.ids,
                self.parallel_from,
                |slot, out: &mut Vec<u32>| {
                    grid.for_each_within(pos[slot as usize], range, |s| {
                        if s != slot {
                            out.push(s)
                        }
                    });
                },
                &mut self.beacon_ranges,
                &mut self.heard_bb,
            );
            self.rs.messages.beacon_delivered += self.heard_bb.len() as u64;
        }
        let (world, bids, dropped, ranges, air, pushed) = (
            &*self.world,
            &self.beacon_ids,
            &self.dropped,
            &self.beacon_ranges,
            &self.beacon_air,
            &self.rs.pushed,
        );
        collect_some(
            &mut self.breq,
            bids.len(),
            bids.len() >= self.parallel_from,
            |slot| {
                let id = bids[slot];
                Some(BeaconReq {
                    id,
                    compass: world.compass(id as usize),
                    foragers: dropped[slot].1,
                    beacons: ranges.get(slot).map(|r| r.1).unwrap_or((0, 0)),
                    own_on_air: air[slot].weight_sum(),
                    pushed: !pushed.is_empty() && pushed.binary_search(&id).is_ok(),
                })
            },
        );
    }

    /// Phase C, acting: trips of the movers (checked against the state they moved in), the
    /// beacons' updates and moves.
    fn phase_c_update(&mut self, host: &mut dyn AgentHost<L>) {
        let k = self.rs.step;
        self.post_rep.clear();
        self.brep.clear();
        let heard_f = Heard {
            air: &self.forager_air,
            slots: &self.heard_f,
        };
        let heard_b = Heard {
            air: &self.beacon_air,
            slots: &self.heard_bb,
        };
        host.beacon_round(
            k,
            &self.post,
            &self.breq,
            heard_f,
            heard_b,
            &mut self.post_rep,
            &mut self.brep,
        );
        let t_end = (k + 1) as f64 * self.rs.tau;
        // a trip is checked against the state the mover moved in: read before its reply
        // is taken
        self.claims.clear();
        for (req, rep) in self.post.iter().zip(self.post_rep.iter()) {
            if let Some(Some(trip)) = rep.out {
                let i = req.id as usize;
                self.claims.push((i, self.rs.snaps[i].state, trip));
            }
        }
        let pf = self.parallel_from;
        self.round_ids.clear();
        self.round_ids.extend(self.post.iter().map(|r| r.id));
        let answered = |r: &Reply<Option<Trip>, L>| (r.out.is_some(), r.snap);
        self.rs
            .take_replies(&self.round_ids, &self.post_rep, pf, answered);
        for &(i, before, trip) in &self.claims {
            self.rs.claim_trip(i, t_end, before, trip);
        }
        self.round_ids.clear();
        self.round_ids.extend(self.breq.iter().map(|r| r.id));
        let answered = |r: &Reply<BeaconAction, L>| (r.out.is_some(), r.snap);
        self.rs
            .take_replies(&self.round_ids, &self.brep, pf, answered);
        for (req, rep) in self.breq.iter().zip(self.brep.iter()) {
            let i = req.id as usize;
            if let Some(v) = rep.out.and_then(|a| a.velocity) {
                if !self.world.move_beacon(i, v, self.rs.tau) {
                    self.rs.counters.beacon_moves_blocked += 1;
                }
            }
        }
    }

    /// Run all configured steps.
    pub fn run(&mut self, host: &mut dyn AgentHost<L>, mut progress: impl FnMut(u64)) {
        while self.rs.step < self.rs.steps {
            self.step(host);
            progress(self.rs.step);
        }
    }

    /// Positions of the alive foragers now.
    pub fn forager_positions(&self) -> Vec<[f64; 2]> {
        self.rs.forager_positions(&*self.world)
    }

    /// Number of beacons in the run now.
    pub fn beacon_count(&self) -> usize {
        self.rs.beacon_count()
    }
}
