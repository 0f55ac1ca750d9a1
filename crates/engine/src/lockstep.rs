//! The lockstep driver: docs/spec.md §3's phases A, B, C as barriers, run against any
//! [`World`] through any [`AgentHost`] (the in-process host of [`crate::host`], the process
//! fleet of `swarm-fleet`, the gateway of `swarm-hardware`). Everything a step decides is
//! simultaneous; no order depends on memory addresses or hashing.
//!
//! Each phase is a few tight loops over the agents of the phase, in chunks on all cores
//! for large swarms, with the chunks' buffers kept from step to step. A host that holds its
//! agents in this process lends them to the driver ([`AgentHost::local`]): the phase's loop
//! then calls each agent where it would otherwise build its request, and takes its answer
//! where it would otherwise take the reply. Both schedules share the code that builds a
//! request and the code that takes an answer, so they give the same run (tested).

use crate::agent_host::{AgentHost, BeaconReq, BeaconRound, ForagerReq, Heard, PostMoveReq, Reply};
use crate::config::{Config, StartPlacement};
use crate::host::{LocalAgents, Robot};
use crate::par::{
    concat_map, prefetch, split_at_cuts, Collected, Gathered, Parts, AHEAD, PARALLEL_FROM,
};
use crate::radio::{NeighbourGrid, RadioParams};
use crate::run_state::{take_one, RunState, TakeInto};
use crate::world::{Sensing, World};
use rand::Rng;
use std::ops::Range;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use swarm_controller::seeding::{rng_for, Stream};
use swarm_controller::step::Snapshot;
use swarm_controller::{
    Beacon, BeaconAction, ForagerAction, ForagerMsg, State, Trip, Vec2, MAX_LEGS,
};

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
    if cfg.swarm.start == StartPlacement::Uniform && n > 2 {
        z_order(geo.half, &mut pos[1..], &mut head[1..]);
    }
    (pos, head)
}

/// Reorder `pos` (with `head`) along a Z-order (Morton) curve over the arena of half
/// extents `half`: 16 bits per axis, ties kept in sampling order.
fn z_order(half: Vec2, pos: &mut [Vec2], head: &mut [f64]) {
    fn spread(v: u64) -> u64 {
        let mut x = v & 0xffff;
        x = (x | (x << 8)) & 0x00ff_00ff;
        x = (x | (x << 4)) & 0x0f0f_0f0f;
        x = (x | (x << 2)) & 0x3333_3333;
        (x | (x << 1)) & 0x5555_5555
    }
    let q = |v: f64, h: f64| (((v + h) / (2.0 * h)).clamp(0.0, 1.0) * 65535.0) as u64;
    let key = |p: Vec2| spread(q(p.x, half.x)) | (spread(q(p.y, half.y)) << 1);
    let mut order: Vec<(u64, usize)> = pos.iter().enumerate().map(|(i, &p)| (key(p), i)).collect();
    order.sort_unstable();
    let (p0, h0) = (pos.to_vec(), head.to_vec());
    for (j, &(_, i)) in order.iter().enumerate() {
        pos[j] = p0[i];
        head[j] = h0[i];
    }
}

/// A trip claimed in phase C: the mover, the state it moved in, the trip.
type Claim = (usize, State, Trip);

/// Phase B's movers: their moves, and their broadcasts on air with positions.
type Movers = (Vec<(u32, Vec2)>, Vec<(Vec2, ForagerMsg)>);

/// What an agent heard in the last step ([`Lockstep::heard_last_step`]).
#[derive(Clone, Debug, PartialEq)]
pub enum HeardLast<const L: usize = MAX_LEGS> {
    /// A forager: the beacon broadcasts of phase B (sender id, broadcast as heard).
    Forager {
        /// (beacon id, its broadcast with the radio's noise).
        beacons: Vec<(u32, Beacon<L>)>,
    },
    /// A beacon: the forager broadcasts of phase C its buffer kept, and how many beacon
    /// broadcasts it heard (moving beacons).
    Beacon {
        /// The forager messages.
        foragers: Vec<ForagerMsg>,
        /// Beacon broadcasts heard.
        beacons: usize,
    },
}

/// A chunk of the step's roles: the beacons on air (ids, and positions with broadcasts),
/// the foragers listening, and the count of alive foragers (|F(k)|, on air or not).
type RoleChunk<const L: usize> = (Vec<u32>, Vec<(Vec2, Beacon<L>)>, Vec<u32>, u32);

/// A chunk of a phase's answers: what the phase collects from them (`out`), the messages
/// its agents heard, dropped and the deadlines they missed, and (in-process agents) the
/// buffers for one agent's messages.
#[derive(Default)]
struct Chunk<P, const L: usize> {
    out: P,
    heard: u64,
    heard_b: u64,
    dropped: u64,
    missed: u64,
    slots: [Vec<u32>; 2],
    slots_b: Vec<u32>,
    beacons: Vec<Beacon<L>>,
    foragers: Vec<ForagerMsg>,
    /// What the watched agent heard, if this chunk holds it ([`Lockstep::watch_hearing`]).
    watched: Option<HeardLast<L>>,
}

impl<P, const L: usize> Chunk<P, L> {
    /// Ready for a new scan (`clear` empties `out`).
    fn reset(&mut self, clear: impl FnOnce(&mut P)) {
        clear(&mut self.out);
        self.watched = None;
        self.heard = 0;
        self.heard_b = 0;
        self.dropped = 0;
        self.missed = 0;
    }
}

/// The sums of a phase's chunks: messages heard (foragers', beacons'), dropped, missed
/// deadlines.
fn totals<P, const L: usize>(parts: &[Chunk<P, L>]) -> [u64; 4] {
    parts.iter().fold([0; 4], |t, c| {
        [
            t[0] + c.heard,
            t[1] + c.heard_b,
            t[2] + c.dropped,
            t[3] + c.missed,
        ]
    })
}

/// The lockstep driver: the run state, the world, the radio and the phases' scratch buffers.
/// `L`: the legs of its beacon records (see [`AgentHost`]).
pub struct Lockstep<const L: usize = MAX_LEGS> {
    /// Releases, failures, liveness, snapshots, trips, |F(k)|, trace, counters.
    pub rs: RunState<L>,
    /// The radio: range, buffer and message noise.
    pub radio: RadioParams,
    /// The world model the agents move in.
    pub world: Box<dyn World>,
    /// Phases with at least this many agents run their world side on all cores (tests
    /// lower it to check that the result does not depend on it).
    pub parallel_from: usize,
    /// Keep what every agent heard in the step ([`Lockstep::record_hearing`]).
    record_hearing: AtomicBool,
    /// The one agent whose hearing the phases' scans keep ([`Lockstep::watch_hearing`];
    /// `u32::MAX`: none).
    watch: AtomicU32,
    /// What the agent watched in the last step heard, when its phases ran on the scans
    /// (None: it was not on air, or no one is watched).
    watched: Option<HeardLast<L>>,
    /// Whether the last step's agents answered inside the phases' scans (no rounds), and
    /// whom that step watched.
    scanned: bool,
    watched_in_step: u32,
    bgrid: NeighbourGrid,
    fgrid: NeighbourGrid,
    /// The step's roles, from one scan of the agents (see [`RoleChunk`]).
    roles: Parts<RoleChunk<L>>,
    /// Phase A: the beacons on air (ids), their positions and broadcasts (slot order).
    beacon_ids: Vec<u32>,
    beacon_pos: Vec<Vec2>,
    beacon_air: Vec<Beacon<L>>,
    /// Phase B: the listening foragers, their requests with slots into `beacon_air`.
    listeners: Vec<u32>,
    freq: Gathered<ForagerReq, u32>,
    frep: Vec<Reply<ForagerAction, L>>,
    /// Phase B's answers, chunk by chunk: the movers and their broadcasts.
    movers: Parts<Chunk<Movers, L>>,
    moves: Vec<(u32, Vec2)>,
    /// The movers' broadcasts (positions and messages, sent before the move).
    forager_pos: Vec<Vec2>,
    forager_air: Vec<ForagerMsg>,
    post: Collected<PostMoveReq>,
    /// Phase C: the beacons' requests with slots into `forager_air`, and (moving beacons)
    /// the ranges of slots into `beacon_air`.
    breq: Gathered<BeaconReq, u32>,
    heard_bb: Gathered<(u32, u32), u32>,
    post_rep: Vec<Reply<Option<Trip>, L>>,
    brep: Vec<Reply<BeaconAction, L>>,
    /// Phase C's answers, chunk by chunk: the movers' trip claims with the state each moved
    /// in, and the beacons' moves (moving beacons, 3.15).
    claims: Parts<Chunk<Vec<Claim>, L>>,
    beacon_moves: Parts<Chunk<Vec<(usize, Vec2)>, L>>,
}

/// What phase B reads to build a forager's request and to take its answer.
struct PhaseB<'a, const L: usize> {
    sense: Sensing<'a>,
    grid: &'a NeighbourGrid,
    radio: &'a RadioParams,
    seed: u64,
    step: u64,
}

impl<const L: usize> PhaseB<'_, L> {
    /// Forager `id`'s position and request (without what it heard: the beacons within δ
    /// of the position).
    #[inline(always)]
    fn request(&self, id: u32) -> (Vec2, ForagerReq) {
        let (p, compass, region) = self.sense.sense(id as usize);
        let req = ForagerReq {
            id,
            compass,
            region,
            heard: (0, 0),
        };
        (p, req)
    }

    /// Forager `id`'s answer `act`: a move, and the broadcast that goes on air with it (sent
    /// from where it stands, before the move).
    #[inline]
    fn take(&self, id: u32, act: &Option<ForagerAction>, out: &mut Movers) {
        if let Some(ForagerAction::Move {
            velocity,
            broadcast,
        }) = *act
        {
            out.0.push((id, velocity));
            if let Some(m) = broadcast {
                let on_air = self.radio.on_air_forager(self.seed, self.step, id, m);
                out.1.push((self.sense.position(id as usize), on_air));
            }
        }
    }
}

/// What phase C reads to build a beacon's request.
struct PhaseC<'a, const L: usize> {
    sense: Sensing<'a>,
    fgrid: &'a NeighbourGrid,
    bgrid: &'a NeighbourGrid,
    radio: &'a RadioParams,
    seed: u64,
    step: u64,
    /// The beacons on air: ids, positions, broadcasts (slot order).
    ids: &'a [u32],
    pos: &'a [Vec2],
    air: &'a [Beacon<L>],
    /// Beacons an obstacle pushed aside this step (ascending ids).
    pushed: &'a [u32],
}

impl<const L: usize> PhaseC<'_, L> {
    /// The request of the beacon in phase-A slot `slot`: the forager broadcasts it heard
    /// are appended to `heard` (at most n_buf of them, a random subset); also how many the
    /// buffer dropped.
    #[inline]
    fn request(&self, slot: usize, heard: &mut Vec<u32>) -> (BeaconReq, u64) {
        let start = heard.len();
        self.fgrid
            .append_within(self.pos[slot], self.radio.range, heard);
        let mut dropped = 0;
        if self.over_buffer(heard.len() - start) {
            let (kept, d) = self.limit(slot, heard.split_off(start));
            heard.extend(kept);
            dropped = d;
        }
        (self.request_of(slot), dropped)
    }

    /// [`PhaseC::request`] into the start of `buf` (a buffer that only grows, see
    /// [`NeighbourGrid::within`]): the request, how many the buffer dropped and how many
    /// slots of `buf` it heard.
    #[inline]
    fn request_into(&self, slot: usize, buf: &mut Vec<u32>) -> (BeaconReq, u64, usize) {
        let mut heard = self.fgrid.within(self.pos[slot], self.radio.range, buf);
        let mut dropped = 0;
        if self.over_buffer(heard) {
            let (kept, d) = self.limit(slot, buf[..heard].to_vec());
            buf[..kept.len()].copy_from_slice(&kept);
            (heard, dropped) = (kept.len(), d);
        }
        (self.request_of(slot), dropped, heard)
    }

    /// Whether `heard` messages exceed the listening buffer.
    #[inline]
    fn over_buffer(&self, heard: usize) -> bool {
        self.radio.n_buf.is_some_and(|c| heard > c as usize)
    }

    /// The listening buffer of the beacon in slot `slot` applied to what it heard: the
    /// messages kept and how many were dropped.
    fn limit(&self, slot: usize, mut heard: Vec<u32>) -> (Vec<u32>, u64) {
        let id = self.ids[slot];
        let dropped = self
            .radio
            .limit_buffer(self.seed, self.step, id, &mut heard);
        (heard, dropped as u64)
    }

    /// The request of the beacon in slot `slot`, without what it heard.
    #[inline]
    fn request_of(&self, slot: usize) -> BeaconReq {
        let id = self.ids[slot];
        BeaconReq {
            id,
            compass: self.sense.compass(id as usize),
            foragers: (0, 0),
            beacons: (0, 0),
            own_on_air: self.air[slot].weight_sum(),
            pushed: !self.pushed.is_empty() && self.pushed.binary_search(&id).is_ok(),
        }
    }

    /// Moving beacons: the slots of the other beacons' phase-A broadcasts the beacon in
    /// slot `slot` heard, appended to `heard`.
    #[inline]
    fn beacons_heard(&self, slot: usize, heard: &mut Vec<u32>) {
        self.bgrid
            .for_each_within(self.pos[slot], self.radio.range, |s| {
                if s != slot as u32 {
                    heard.push(s)
                }
            });
    }
}

/// The in-process agents and snapshots of a chunk of a round (ids from `.2` on), cut at the
/// first agent of each chunk of `ranges` (`ids(j)`: the agent of the round's entry `j`,
/// strictly increasing).
type AgentRun<'a, const L: usize> = (&'a mut [Robot<L>], &'a mut [Snapshot<L>], usize);

fn agent_runs<'a, const L: usize>(
    robots: &'a mut [Robot<L>],
    snaps: &'a mut [Snapshot<L>],
    ranges: &[Range<usize>],
    ids: impl Fn(usize) -> u32,
    n: usize,
) -> Vec<AgentRun<'a, L>> {
    let cuts: Vec<usize> = ranges
        .iter()
        .map(|r| {
            if r.start < n {
                ids(r.start) as usize
            } else {
                0
            }
        })
        .collect();
    split_at_cuts(robots, &cuts)
        .into_iter()
        .zip(split_at_cuts(snaps, &cuts))
        .zip(cuts)
        .map(|((r, s), c)| (r, s, c))
        .collect()
}

impl<const L: usize> Lockstep<L> {
    /// A driver for `cfg` over `world`; `snaps` are the agents' initial snapshots.
    pub fn new(
        cfg: &Config,
        world: Box<dyn World>,
        snaps: Vec<Snapshot<L>>,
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
            record_hearing: AtomicBool::new(false),
            watch: AtomicU32::new(u32::MAX),
            watched: None,
            scanned: false,
            watched_in_step: u32::MAX,
            bgrid: NeighbourGrid::default(),
            fgrid: NeighbourGrid::default(),
            roles: Parts::default(),
            beacon_ids: Vec::new(),
            beacon_pos: Vec::new(),
            beacon_air: Vec::new(),
            listeners: Vec::new(),
            freq: Gathered::default(),
            frep: Vec::new(),
            movers: Parts::default(),
            moves: Vec::new(),
            forager_pos: Vec::new(),
            forager_air: Vec::new(),
            post: Collected::default(),
            breq: Gathered::default(),
            heard_bb: Gathered::default(),
            post_rep: Vec::new(),
            brep: Vec::new(),
            claims: Parts::default(),
            beacon_moves: Parts::default(),
        }
    }

    /// Simulated time (s).
    pub fn time(&self) -> f64 {
        self.rs.time()
    }

    /// Run one control step: the run state's step start, then phases A, B, C.
    pub fn step(&mut self, host: &mut dyn AgentHost<L>) {
        self.rs.poll_host(&mut *self.world, host);
        self.rs.begin_step(&mut *self.world, host);
        self.phase_a_broadcast();
        self.watched = None;
        self.watched_in_step = self.watch.load(Ordering::Relaxed);
        let mut local = false;
        if !self.record_hearing.load(Ordering::Relaxed) {
            if let Some(agents) = host.local() {
                self.phase_b_local(agents);
                local = true;
            }
        }
        self.scanned = local;
        if !local {
            self.phase_b_round(host);
        }
        self.phase_b_move(host);
        if local {
            if let Some(agents) = host.local() {
                self.phase_c_local(agents);
            }
        } else {
            self.phase_c_air();
            self.phase_c_hear();
            self.phase_c_round(host);
        }
        self.phase_c_finish();
        self.rs.end_step(&*self.world);
    }

    /// The chunk size of the phases' parallel scans (smaller when tests lower
    /// `parallel_from`, so that they check that chunking does not change a result).
    fn grain(&self) -> usize {
        (PARALLEL_FROM / 4).min(self.parallel_from).max(1)
    }

    /// Phase A: the step's roles (one scan of the agents: the beacons on air, the
    /// listening foragers of phase B, |F(k)|); every alive beacon's broadcast goes on air
    /// (noise of 5.9).
    fn phase_a_broadcast(&mut self) {
        let (k, seed, grain) = (self.rs.step, self.rs.seed, self.grain());
        let n = self.rs.len();
        let parallel = n >= self.parallel_from;
        {
            let (roles, snaps) = (self.rs.roles(), &self.rs.snaps);
            let (world, radio) = (&*self.world, &self.radio);
            let sense = Sensing::of(world);
            self.roles.run(n, grain, parallel, |r, part| {
                let (beacons, air, listeners, foragers) = part;
                beacons.clear();
                air.clear();
                listeners.clear();
                *foragers = 0;
                for i in r {
                    let Some(beacon) = roles.alive_role(i) else {
                        continue;
                    };
                    *foragers += u32::from(!beacon);
                    if !sense.on_air(i) {
                        continue;
                    }
                    let id = i as u32;
                    if !beacon {
                        listeners.push(id);
                    } else if let Some(m) = snaps[i].broadcast() {
                        beacons.push(id);
                        air.push((sense.position(i), radio.on_air_beacon(seed, k, id, m)));
                    }
                }
            });
            let used = self.roles.used();
            concat_map(&mut self.beacon_ids, used, parallel, |p| &p.0, |_, &x| x);
            concat_map(&mut self.beacon_pos, used, parallel, |p| &p.1, |_, x| x.0);
            concat_map(&mut self.beacon_air, used, parallel, |p| &p.1, |_, x| x.1);
            concat_map(&mut self.listeners, used, parallel, |p| &p.2, |_, &x| x);
            self.rs.record_foragers(used.iter().map(|p| p.3).sum());
        }
        self.rs.messages.beacon_sent += self.beacon_air.len() as u64;
        let half = self.world.geometry().half;
        self.bgrid.build(half, self.radio.range, &self.beacon_pos);
    }

    /// Phase B as a round: every alive forager hears the beacons within δ; the requests go
    /// to the host, its replies are taken (snapshots, missed deadlines, the movers).
    fn phase_b_round(&mut self, host: &mut dyn AgentHost<L>) {
        let grain = self.grain();
        let b = PhaseB::<L> {
            sense: Sensing::of(&*self.world),
            grid: &self.bgrid,
            radio: &self.radio,
            seed: self.rs.seed,
            step: self.rs.step,
        };
        let ids = &self.listeners;
        let parallel = ids.len() >= self.parallel_from;
        self.freq.gather(
            ids.len(),
            grain,
            parallel,
            |j, out: &mut Vec<u32>| {
                let (p, req) = b.request(ids[j]);
                b.grid.append_within(p, b.radio.range, out);
                req
            },
            |r, heard| ForagerReq { heard, ..r },
        );
        self.rs.messages.beacon_delivered += self.freq.buf.len() as u64;
        let heard = Heard {
            air: &self.beacon_air,
            slots: &self.freq.buf,
        };
        host.forager_round(self.rs.step, &self.freq.out, heard, &mut self.frep);
        let freq = &self.freq.out;
        let answered = |r: &Reply<ForagerAction, L>| (r.out.is_some(), r.snap);
        let take = TakeInto {
            id: &|j| freq[j].id,
            reply: &answered,
            reset: &|c: &mut Chunk<Movers, L>| c.reset(clear_movers),
            also: &|j, r: &Reply<ForagerAction, L>, _: &Snapshot<L>, c: &mut Chunk<Movers, L>| {
                b.take(freq[j].id, &r.out, &mut c.out)
            },
        };
        self.rs
            .take_replies_into(&self.frep, self.parallel_from, &mut self.movers, &take);
    }

    /// Phase B with the agents in this process: the same requests and answers as
    /// [`Lockstep::phase_b_round`], each agent called inside the scan.
    fn phase_b_local(&mut self, agents: LocalAgents<'_, L>) {
        let grain = self.grain();
        let b = PhaseB::<L> {
            sense: Sensing::of(&*self.world),
            grid: &self.bgrid,
            radio: &self.radio,
            seed: self.rs.seed,
            step: self.rs.step,
        };
        let (ids, air, params) = (&self.listeners, &self.beacon_air, agents.params);
        let (watch, air_ids) = (self.watched_in_step, &self.beacon_ids);
        let n = ids.len();
        let (live, snaps, _) = self.rs.take_view();
        let parallel = n >= self.parallel_from;
        let ranges = self.movers.plan(n, grain, parallel);
        let runs = agent_runs(agents.robots, snaps, ranges, |j| ids[j], n);
        self.movers
            .run_planned(parallel, runs, |range, c, (robots, snaps, base)| {
                c.reset(clear_movers);
                let hear = |j: usize, buf: &mut Vec<u32>| {
                    let (p, req) = b.request(ids[j]);
                    let heard = b.grid.within(p, b.radio.range, buf);
                    for &s in &buf[..heard] {
                        prefetch(&air[s as usize]);
                    }
                    (req, heard)
                };
                let mut slots = std::mem::take(&mut c.slots);
                pipelined(range, &mut slots, hear, |j, (req, heard), buf| {
                    ahead(robots, snaps, base, ids.get(j + AHEAD));
                    let i = req.id as usize;
                    c.heard += heard as u64;
                    c.beacons.clear();
                    c.beacons
                        .extend(buf[..heard].iter().map(|&s| air[s as usize]));
                    if req.id == watch {
                        let beacons = buf[..heard].iter().map(|&s| s as usize);
                        c.watched = Some(HeardLast::Forager {
                            beacons: beacons.map(|s| (air_ids[s], air[s])).collect(),
                        });
                    }
                    let robot = &mut robots[i - base];
                    let act = robot.forager_act(params, &c.beacons, req.region);
                    b.take(req.id, &act, &mut c.out);
                    let snap = Some(robot.snapshot());
                    c.missed += take_one(live[i], act.is_some(), snap, &mut snaps[i - base]);
                });
                c.slots = slots;
            });
        let [heard, _, _, missed] = totals(self.movers.used());
        self.rs.messages.beacon_delivered += heard;
        self.rs.counters.missed_deadlines += missed;
        if watch != u32::MAX {
            self.watched = self.movers.used().iter().find_map(|c| c.watched.clone());
        }
    }

    /// Phase B, acting: the movers' broadcasts go on air (sent before the move), then the
    /// world moves them.
    fn phase_b_move(&mut self, host: &mut dyn AgentHost<L>) {
        let used = self.movers.used();
        let parallel = self.listeners.len() >= self.parallel_from;
        concat_map(&mut self.moves, used, parallel, |p| &p.out.0, |_, &x| x);
        concat_map(
            &mut self.forager_pos,
            used,
            parallel,
            |p| &p.out.1,
            |_, x| x.0,
        );
        concat_map(
            &mut self.forager_air,
            used,
            parallel,
            |p| &p.out.1,
            |_, x| x.1,
        );
        let mut motor =
            |t: u64, r: &[crate::world::MotorReq], o: &mut Vec<[f64; 2]>| host.motor_round(t, r, o);
        self.world
            .move_foragers(&self.moves, self.rs.tau, &mut motor);
    }

    /// Phase C's radio: the grid of the movers' broadcasts (phase B, sent before the move).
    fn phase_c_air(&mut self) {
        let half = self.world.geometry().half;
        self.fgrid.build(half, self.radio.range, &self.forager_pos);
        self.rs.messages.forager_sent += self.forager_air.len() as u64;
    }

    /// Phase C as a round, listening: the movers' post-move reports; every beacon hears the
    /// forager broadcasts of phase B within δ (at most n_buf, a random subset) and, with
    /// moving beacons, the other beacons' phase-A broadcasts.
    fn phase_c_hear(&mut self) {
        let grain = self.grain();
        {
            let (sense, moves) = (Sensing::of(&*self.world), &self.moves);
            self.post
                .collect_some(moves.len(), grain, moves.len() >= self.parallel_from, |j| {
                    let id = moves[j].0;
                    let i = id as usize;
                    Some(PostMoveReq {
                        id,
                        compass: sense.compass(i),
                        region: sense.region(i),
                    })
                });
        }
        let dropped = std::sync::atomic::AtomicU64::new(0);
        let n = self.beacon_ids.len();
        let parallel = n >= self.parallel_from;
        let moving = self.rs.params.moving_beacons;
        {
            let c = PhaseC::<L> {
                sense: Sensing::of(&*self.world),
                fgrid: &self.fgrid,
                bgrid: &self.bgrid,
                radio: &self.radio,
                seed: self.rs.seed,
                step: self.rs.step,
                ids: &self.beacon_ids,
                pos: &self.beacon_pos,
                air: &self.beacon_air,
                pushed: &self.rs.pushed,
            };
            let d = &dropped;
            self.breq.gather(
                n,
                grain,
                parallel,
                |slot, out: &mut Vec<u32>| {
                    let (req, dropped) = c.request(slot, out);
                    d.fetch_add(dropped, std::sync::atomic::Ordering::Relaxed);
                    req
                },
                |r, foragers| BeaconReq { foragers, ..r },
            );
            if moving {
                self.heard_bb.gather(
                    n,
                    grain,
                    parallel,
                    |slot, out: &mut Vec<u32>| {
                        c.beacons_heard(slot, out);
                        (0, 0)
                    },
                    |_, range| range,
                );
            }
        }
        let dropped = dropped.into_inner();
        self.rs.counters.buffer_dropped += dropped;
        self.rs.messages.forager_delivered += self.breq.buf.len() as u64 + dropped;
        if moving {
            self.rs.messages.beacon_delivered += self.heard_bb.buf.len() as u64;
            for (q, r) in self.breq.out.iter_mut().zip(&self.heard_bb.out) {
                q.beacons = *r;
            }
        } else {
            self.heard_bb.out.clear();
            self.heard_bb.buf.clear();
        }
    }

    /// Phase C as a round, acting: the host's answers to the movers' reports (trips,
    /// checked against the state each moved in) and to the beacons (updates, moves).
    fn phase_c_round(&mut self, host: &mut dyn AgentHost<L>) {
        let heard_f = Heard {
            air: &self.forager_air,
            slots: &self.breq.buf,
        };
        let heard_b = Heard {
            air: &self.beacon_air,
            slots: &self.heard_bb.buf,
        };
        let round = BeaconRound {
            post: &self.post.out,
            reqs: &self.breq.out,
            heard_f,
            heard_b,
        };
        host.beacon_round(self.rs.step, round, &mut self.post_rep, &mut self.brep);
        let pf = self.parallel_from;
        let post = &self.post.out;
        let answered = |r: &Reply<Option<Trip>, L>| (r.out.is_some(), r.snap);
        let take = TakeInto {
            id: &|j| post[j].id,
            reply: &answered,
            reset: &|c: &mut Chunk<Vec<Claim>, L>| c.reset(Vec::clear),
            also: &|j,
                    r: &Reply<Option<Trip>, L>,
                    before: &Snapshot<L>,
                    c: &mut Chunk<Vec<Claim>, L>| {
                claim(post[j].id, &r.out, before, &mut c.out)
            },
        };
        self.rs
            .take_replies_into(&self.post_rep, pf, &mut self.claims, &take);
        let breq = &self.breq.out;
        let answered = |r: &Reply<BeaconAction, L>| (r.out.is_some(), r.snap);
        let take = TakeInto {
            id: &|j| breq[j].id,
            reply: &answered,
            reset: &|c: &mut Chunk<Vec<(usize, Vec2)>, L>| c.reset(Vec::clear),
            also: &|j,
                    r: &Reply<BeaconAction, L>,
                    _: &Snapshot<L>,
                    c: &mut Chunk<Vec<(usize, Vec2)>, L>| {
                beacon_move(breq[j].id, &r.out, &mut c.out)
            },
        };
        self.rs
            .take_replies_into(&self.brep, pf, &mut self.beacon_moves, &take);
    }

    /// Phase C with the agents in this process: the same requests and answers as
    /// [`Lockstep::phase_c_hear`] and [`Lockstep::phase_c_round`], each agent called inside
    /// the scan: first the movers' post-move reports, then the beacons.
    fn phase_c_local(&mut self, agents: LocalAgents<'_, L>) {
        let grain = self.grain();
        let (pf, params) = (self.parallel_from, agents.params);
        let (seed, step) = (self.rs.seed, self.rs.step);
        let moving = self.rs.params.moving_beacons;
        let (live, snaps, _) = self.rs.take_view();
        let (moves, f_air) = (&self.moves, &self.forager_air);
        let sense = Sensing::of(&*self.world);
        let robots = agents.robots;
        let n = moves.len();
        let ranges = self.claims.plan(n, grain, n >= pf);
        let runs = agent_runs(&mut *robots, &mut *snaps, ranges, |j| moves[j].0, n);
        let claims = &mut self.claims;
        let post = || {
            claims.run_planned(n >= pf, runs, |range, ch, (robots, snaps, base)| {
                ch.reset(Vec::clear);
                for j in range {
                    ahead(robots, snaps, base, moves.get(j + AHEAD).map(|m| &m.0));
                    let id = moves[j].0;
                    let i = id as usize;
                    let robot = &mut robots[i - base];
                    let rep = robot.after_move(params, sense.compass(i), sense.region(i));
                    let slot = &mut snaps[i - base];
                    claim(id, &rep, slot, &mut ch.out);
                    ch.missed += take_one(live[i], rep.is_some(), Some(robot.snapshot()), slot);
                }
            })
        };
        // the grid of the movers' broadcasts is built while the movers report
        let (fgrid, half) = (&mut self.fgrid, sense.geometry().half);
        let (range, sent) = (self.radio.range, &self.forager_pos);
        let mut air = || fgrid.build(half, range, sent);
        if n >= pf {
            rayon::join(air, post);
        } else {
            air();
            post();
        }
        self.rs.messages.forager_sent += self.forager_air.len() as u64;
        let (live, snaps, pushed) = self.rs.take_view();
        let c = PhaseC::<L> {
            sense,
            fgrid: &self.fgrid,
            bgrid: &self.bgrid,
            radio: &self.radio,
            seed,
            step,
            ids: &self.beacon_ids,
            pos: &self.beacon_pos,
            air: &self.beacon_air,
            pushed,
        };
        let n = c.ids.len();
        let watch = self.watched_in_step;
        let ranges = self.beacon_moves.plan(n, grain, n >= pf);
        let runs = agent_runs(robots, snaps, ranges, |j| c.ids[j], n);
        self.beacon_moves
            .run_planned(n >= pf, runs, |range, ch, (robots, snaps, base)| {
                ch.reset(Vec::clear);
                let hear = |slot: usize, buf: &mut Vec<u32>| {
                    let (req, dropped, heard) = c.request_into(slot, buf);
                    for &s in &buf[..heard] {
                        prefetch(&f_air[s as usize]);
                    }
                    (req, dropped, heard)
                };
                let mut slots = std::mem::take(&mut ch.slots);
                pipelined(
                    range,
                    &mut slots,
                    hear,
                    |slot, (req, dropped, heard), buf| {
                        ahead(robots, snaps, base, c.ids.get(slot + AHEAD));
                        ch.heard += heard as u64;
                        ch.dropped += dropped;
                        ch.foragers.clear();
                        ch.foragers
                            .extend(buf[..heard].iter().map(|&s| f_air[s as usize]));
                        ch.beacons.clear();
                        if moving {
                            ch.slots_b.clear();
                            c.beacons_heard(slot, &mut ch.slots_b);
                            ch.heard_b += ch.slots_b.len() as u64;
                            ch.beacons
                                .extend(ch.slots_b.iter().map(|&s| c.air[s as usize]));
                        }
                        if req.id == watch {
                            ch.watched = Some(HeardLast::Beacon {
                                foragers: ch.foragers.clone(),
                                beacons: ch.beacons.len(),
                            });
                        }
                        let i = req.id as usize;
                        let robot = &mut robots[i - base];
                        let act = robot.beacon_update(params, &req, &ch.foragers, &ch.beacons);
                        beacon_move(req.id, &act, &mut ch.out);
                        let snap = Some(robot.snapshot());
                        ch.missed += take_one(live[i], act.is_some(), snap, &mut snaps[i - base]);
                    },
                );
                ch.slots = slots;
            });
        let [_, _, _, missed_post] = totals(self.claims.used());
        let [heard, heard_b, dropped, missed] = totals(self.beacon_moves.used());
        let m = &mut self.rs.messages;
        m.forager_delivered += heard + dropped;
        m.beacon_delivered += heard_b;
        self.rs.counters.buffer_dropped += dropped;
        self.rs.counters.missed_deadlines += missed_post + missed;
        if watch != u32::MAX && self.watched.is_none() {
            self.watched = self
                .beacon_moves
                .used()
                .iter()
                .find_map(|c| c.watched.clone());
        }
    }

    /// The end of phase C: the movers' trips (in id order) and the beacons' moves.
    fn phase_c_finish(&mut self) {
        let t_end = (self.rs.step + 1) as f64 * self.rs.tau;
        for part in self.claims.used() {
            for &(i, before, trip) in &part.out {
                self.rs.claim_trip(i, t_end, before, trip);
            }
        }
        for part in self.beacon_moves.used() {
            for &(i, v) in &part.out {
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

    /// What agent `id` heard in the last step (the live view's inspector): `None` when it
    /// did not listen then (not alive, not on air, or a driver that keeps no such record,
    /// as the realtime clock).
    pub fn heard_last_step(&self, id: u32) -> Option<HeardLast<L>> {
        if self.scanned {
            // the phases' scans keep only the watched agent's
            return self.watched.clone().filter(|_| self.watched_in_step == id);
        }
        if let Ok(j) = self.freq.out.binary_search_by_key(&id, |r| r.id) {
            let (a, b) = self.freq.out[j].heard;
            let slots = self.freq.buf.get(a as usize..b as usize)?;
            let beacons = slots
                .iter()
                .filter_map(|&s| {
                    Some((
                        *self.beacon_ids.get(s as usize)?,
                        *self.beacon_air.get(s as usize)?,
                    ))
                })
                .collect();
            return Some(HeardLast::Forager { beacons });
        }
        let j = self.breq.out.binary_search_by_key(&id, |r| r.id).ok()?;
        let (a, b) = self.breq.out[j].foragers;
        let foragers = self
            .breq
            .buf
            .get(a as usize..b as usize)?
            .iter()
            .filter_map(|&s| self.forager_air.get(s as usize).copied())
            .collect();
        let (c, d) = self.breq.out[j].beacons;
        Some(HeardLast::Beacon {
            foragers,
            beacons: d.saturating_sub(c) as usize,
        })
    }

    /// Whether the last step's phases ran here (so [`Lockstep::heard_last_step`] knows who
    /// heard what): false before the first step and under the realtime clock.
    pub fn keeps_hearing(&self) -> bool {
        self.scanned || !self.freq.out.is_empty() || !self.breq.out.is_empty()
    }

    /// Whether the last step kept what agent `id` heard (everyone's in rounds; on the
    /// phases' scans only the watched agent's, see [`Lockstep::watch_hearing`]).
    pub fn keeps_hearing_of(&self, id: u32) -> bool {
        if self.scanned {
            self.watched_in_step == id
        } else {
            self.keeps_hearing()
        }
    }

    /// Keep what every agent hears from the next step on ([`Lockstep::heard_last_step`]):
    /// in-process agents then answer in rounds, as a fleet's do, instead of inside the
    /// phases' scans (slower). The run is the same either way. The live view asks for it
    /// while a run is paused, so that any robot a person clicks shows what it heard.
    pub fn record_hearing(&self, all: bool) {
        self.record_hearing.store(all, Ordering::Relaxed);
    }

    /// Whether [`Lockstep::record_hearing`] is on.
    pub fn records_hearing(&self) -> bool {
        self.record_hearing.load(Ordering::Relaxed)
    }

    /// Keep what agent `id` hears from the next step on, also when in-process agents answer
    /// inside the phases' scans (the fast path, which keeps no one else's): the live view's
    /// inspected robot. `None`: no one (the default). A fleet's rounds keep everyone's.
    pub fn watch_hearing(&self, id: Option<u32>) {
        self.watch.store(id.unwrap_or(u32::MAX), Ordering::Relaxed);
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

/// `visit(j, hear(j), heard)` for every `j` of `range`, `hear` running one entry ahead
/// (into the other of two buffers): what an agent heard is known, and its messages asked
/// for, while the agent before it is visited.
#[inline(always)]
fn pipelined<Q: Copy>(
    range: Range<usize>,
    bufs: &mut [Vec<u32>; 2],
    mut hear: impl FnMut(usize, &mut Vec<u32>) -> Q,
    mut visit: impl FnMut(usize, Q, &[u32]),
) {
    let Some(first) = range.clone().next() else {
        return;
    };
    let mut next = hear(first, &mut bufs[0]);
    let mut cur = 0;
    for j in range.clone() {
        let q = next;
        if j + 1 < range.end {
            next = hear(j + 1, &mut bufs[1 - cur]);
        }
        visit(j, q, &bufs[cur]);
        cur = 1 - cur;
    }
}

/// A hint that the in-process agent `id` (of a chunk whose agents start at `base`) and its
/// snapshot will be visited soon: the agents of a round are sparse (beacons are a third of a
/// large swarm), so the hardware prefetcher does not see the pattern.
#[inline(always)]
fn ahead<const L: usize>(
    robots: &[Robot<L>],
    snaps: &[Snapshot<L>],
    base: usize,
    id: Option<&u32>,
) {
    if let Some(i) = id.and_then(|&id| (id as usize).checked_sub(base)) {
        if let (Some(r), Some(s)) = (robots.get(i), snaps.get(i)) {
            prefetch(r);
            prefetch(s);
        }
    }
}

/// Empties phase B's movers.
fn clear_movers(m: &mut Movers) {
    m.0.clear();
    m.1.clear();
}

/// A mover's post-move answer: a trip it claims, with the state it moved in (`before`,
/// its snapshot before the answer is taken: the trip is checked against it).
#[inline]
fn claim<const L: usize>(
    id: u32,
    rep: &Option<Option<Trip>>,
    before: &Snapshot<L>,
    out: &mut Vec<Claim>,
) {
    if let Some(Some(trip)) = *rep {
        out.push((id as usize, before.state, trip));
    }
}

/// A beacon's answer: its move (moving beacons, 3.15), if any.
#[inline]
fn beacon_move(id: u32, act: &Option<BeaconAction>, out: &mut Vec<(usize, Vec2)>) {
    if let Some(v) = act.and_then(|a| a.velocity) {
        out.push((id as usize, v));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::workspace_configs_dir;
    use std::f64::consts::PI;

    #[test]
    fn a_uniform_start_hands_out_places_so_that_neighbouring_ids_start_close() {
        let sets = [
            "swarm.start=\"uniform\"".to_string(),
            "swarm.agents=2000".to_string(),
        ];
        let cfg = Config::load(&workspace_configs_dir().join("symmetric.toml"), &sets).unwrap();
        let (pos, head) = initial_poses(&cfg);
        let geo = cfg.geometry();
        assert_eq!(pos.len(), 2000);
        assert_eq!(
            pos[0], geo.nest.centre,
            "the first beacon stays at the nest centre"
        );
        assert!(pos.iter().all(|&p| geo.is_free(p)));
        assert!(head.iter().all(|h| (-PI..PI).contains(h)));
        // consecutive ids along the curve against the mean distance of two random points
        // of a 3 × 2.5 m arena (≈ 1.1 m): a Z-order walk of 2000 points steps ~0.1 m
        let step: f64 = pos[1..]
            .windows(2)
            .map(|w| (w[1] - w[0]).norm())
            .sum::<f64>()
            / (pos.len() - 2) as f64;
        assert!(
            step < 0.2,
            "mean distance between consecutive ids {step:.3} m"
        );
        // the same places as sampled, in another order
        let mut rng = rng_for(cfg.run.seed, Stream::WorldInit, 0, 0);
        let mut sampled: Vec<(u64, u64)> = (0..2000)
            .map(|i| {
                let p = if i == 0 {
                    geo.nest.centre
                } else {
                    geo.sample_free(&mut rng)
                };
                let _: f64 = rng.random_range(-PI..PI);
                (p.x.to_bits(), p.y.to_bits())
            })
            .collect();
        let mut got: Vec<(u64, u64)> = pos.iter().map(|p| (p.x.to_bits(), p.y.to_bits())).collect();
        sampled.sort_unstable();
        got.sort_unstable();
        assert_eq!(got, sampled);
    }
}
