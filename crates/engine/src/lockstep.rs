//! The lockstep driver: docs/spec.md §3's phases A, B, C as barriers, run against any
//! [`World`] through any [`AgentHost`] (the in-process host of [`crate::host`], the process
//! fleet of `swarm-fleet`, the gateway of `swarm-hardware`). Everything a step decides is simultaneous; no order depends on memory
//! addresses or hashing.

use crate::config::{Config, StartPlacement};
use crate::par::{concat_map, Collected, Gathered, Parts};
use crate::radio::{NeighbourGrid, RadioParams};
use crate::world::World;
use rand::Rng;
use swarm_controller::seeding::{rng_for, Stream};
use swarm_controller::step::Snapshot;
use swarm_controller::{Beacon, BeaconAction, ForagerAction, ForagerMsg, Trip, Vec2, MAX_LEGS};

use crate::agent_host::{AgentHost, BeaconReq, BeaconRound, ForagerReq, Heard, PostMoveReq, Reply};
use crate::par::PARALLEL_FROM;
use crate::run_state::RunState;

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

/// A chunk of phase B's movers: their moves, and their broadcasts on air with positions.
type MoverChunk = (Vec<(u32, Vec2)>, Vec<(Vec2, ForagerMsg)>);

/// A chunk of the step's roles: the beacons on air (ids, and positions with broadcasts),
/// the foragers listening, and the count of alive foragers (|F(k)|, on air or not).
type RoleChunk<const L: usize> = (Vec<u32>, Vec<(Vec2, Beacon<L>)>, Vec<u32>, u32);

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
    moves: Vec<(u32, Vec2)>,
    /// The movers' broadcasts (positions and messages, sent before the move).
    forager_pos: Vec<Vec2>,
    forager_air: Vec<ForagerMsg>,
    /// Phase B's one scan of the replies: each chunk's moves and broadcasts on air.
    b_parts: Parts<MoverChunk>,
    post: Collected<PostMoveReq>,
    /// Phase C: the beacons' requests with slots into `forager_air`, and (moving beacons)
    /// the ranges of slots into `beacon_air`.
    breq: Gathered<BeaconReq, u32>,
    heard_bb: Gathered<(u32, u32), u32>,
    post_rep: Vec<Reply<Option<Trip>, L>>,
    brep: Vec<Reply<BeaconAction, L>>,
    /// Phase C: the movers' trip claims with the state each moved in, and the beacons'
    /// moves (moving beacons, 3.15).
    claims: Collected<(usize, swarm_controller::State, Trip)>,
    beacon_moves: Collected<(usize, Vec2)>,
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
            bgrid: NeighbourGrid::default(),
            fgrid: NeighbourGrid::default(),
            roles: Parts::default(),
            beacon_ids: Vec::new(),
            beacon_pos: Vec::new(),
            beacon_air: Vec::new(),
            listeners: Vec::new(),
            freq: Gathered::default(),
            frep: Vec::new(),
            moves: Vec::new(),
            b_parts: Parts::default(),
            forager_pos: Vec::new(),
            forager_air: Vec::new(),
            post: Collected::default(),
            breq: Gathered::default(),
            heard_bb: Gathered::default(),
            post_rep: Vec::new(),
            brep: Vec::new(),
            claims: Collected::default(),
            beacon_moves: Collected::default(),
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
        self.phase_b_hear(host);
        self.phase_b_move(host);
        self.phase_c_hear();
        self.phase_c_update(host);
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
                    if !world.on_air(i) {
                        continue;
                    }
                    let id = i as u32;
                    if !beacon {
                        listeners.push(id);
                    } else if let Some(m) = snaps[i].broadcast() {
                        beacons.push(id);
                        air.push((world.position(i), radio.on_air_beacon(seed, k, id, m)));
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

    /// Phase B, listening: every alive forager hears the beacons within δ; the requests.
    fn phase_b_hear(&mut self, host: &mut dyn AgentHost<L>) {
        let (range, grain) = (self.radio.range, self.grain());
        {
            let (world, grid, ids) = (&*self.world, &self.bgrid, &self.listeners);
            self.freq.gather(
                ids.len(),
                grain,
                ids.len() >= self.parallel_from,
                |j, out: &mut Vec<u32>| {
                    let id = ids[j];
                    let i = id as usize;
                    let p = world.position(i);
                    grid.append_within(p, range, out);
                    ForagerReq {
                        id,
                        compass: world.compass(i),
                        region: world.region(i),
                        heard: (0, 0),
                    }
                },
                |r, heard| ForagerReq { heard, ..r },
            );
        }
        self.rs.messages.beacon_delivered += self.freq.buf.len() as u64;
        let heard = Heard {
            air: &self.beacon_air,
            slots: &self.freq.buf,
        };
        host.forager_round(self.rs.step, &self.freq.out, heard, &mut self.frep);
    }

    /// Phase B, acting: the movers' broadcasts go on air (sent before the move), then the
    /// world moves them.
    fn phase_b_move(&mut self, host: &mut dyn AgentHost<L>) {
        let (k, seed, grain) = (self.rs.step, self.rs.seed, self.grain());
        let freq = &self.freq.out;
        let answered = |r: &Reply<ForagerAction, L>| (r.out.is_some(), r.snap);
        self.rs
            .take_replies(|j| freq[j].id, &self.frep, self.parallel_from, answered);
        {
            let (frep, world, radio) = (&self.frep, &*self.world, &self.radio);
            let parallel = freq.len() >= self.parallel_from;
            self.b_parts
                .run(freq.len(), grain, parallel, |r, (mv, air)| {
                    mv.clear();
                    air.clear();
                    for j in r {
                        if let Some(ForagerAction::Move {
                            velocity,
                            broadcast,
                        }) = frep[j].out
                        {
                            let id = freq[j].id;
                            mv.push((id, velocity));
                            if let Some(m) = broadcast {
                                let on_air = radio.on_air_forager(seed, k, id, m);
                                air.push((world.position(id as usize), on_air));
                            }
                        }
                    }
                });
            let used = self.b_parts.used();
            concat_map(&mut self.moves, used, parallel, |p| &p.0, |_, &x| x);
            concat_map(&mut self.forager_pos, used, parallel, |p| &p.1, |_, x| x.0);
            concat_map(&mut self.forager_air, used, parallel, |p| &p.1, |_, x| x.1);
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
        let (k, seed, range, grain) = (self.rs.step, self.rs.seed, self.radio.range, self.grain());
        {
            let (world, moves) = (&*self.world, &self.moves);
            self.post
                .collect_some(moves.len(), grain, moves.len() >= self.parallel_from, |j| {
                    let id = moves[j].0;
                    let i = id as usize;
                    Some(PostMoveReq {
                        id,
                        compass: world.compass(i),
                        region: world.region(i),
                    })
                });
        }
        let half = self.world.geometry().half;
        self.fgrid.build(half, range, &self.forager_pos);
        let dropped = std::sync::atomic::AtomicU64::new(0);
        let bids = &self.beacon_ids;
        let parallel = bids.len() >= self.parallel_from;
        {
            let (grid, pos, radio, world) =
                (&self.fgrid, &self.beacon_pos, &self.radio, &*self.world);
            let (air, pushed, dropped) = (&self.beacon_air, &self.rs.pushed, &dropped);
            self.breq.gather(
                bids.len(),
                grain,
                parallel,
                |slot, out: &mut Vec<u32>| {
                    let start = out.len();
                    grid.append_within(pos[slot], range, out);
                    let id = bids[slot];
                    if radio.n_buf.is_some_and(|c| out.len() - start > c as usize) {
                        let mut heard = out.split_off(start);
                        let d = radio.limit_buffer(seed, k, id, &mut heard);
                        out.extend(heard);
                        dropped.fetch_add(d as u64, std::sync::atomic::Ordering::Relaxed);
                    }
                    BeaconReq {
                        id,
                        compass: world.compass(id as usize),
                        foragers: (0, 0),
                        beacons: (0, 0),
                        own_on_air: air[slot].weight_sum(),
                        pushed: !pushed.is_empty() && pushed.binary_search(&id).is_ok(),
                    }
                },
                |r, foragers| BeaconReq { foragers, ..r },
            );
        }
        let dropped = dropped.into_inner();
        self.rs.counters.buffer_dropped += dropped;
        let m = &mut self.rs.messages;
        m.forager_sent += self.forager_air.len() as u64;
        m.forager_delivered += self.breq.buf.len() as u64 + dropped;
        if self.rs.params.moving_beacons {
            let (grid, pos) = (&self.bgrid, &self.beacon_pos);
            self.heard_bb.gather(
                bids.len(),
                grain,
                parallel,
                |slot, out: &mut Vec<u32>| {
                    grid.for_each_within(pos[slot], range, |s| {
                        if s != slot as u32 {
                            out.push(s)
                        }
                    });
                    (0, 0)
                },
                |_, range| range,
            );
            self.rs.messages.beacon_delivered += self.heard_bb.buf.len() as u64;
            for (q, r) in self.breq.out.iter_mut().zip(&self.heard_bb.out) {
                q.beacons = *r;
            }
        } else {
            self.heard_bb.out.clear();
            self.heard_bb.buf.clear();
        }
    }

    /// Phase C, acting: trips of the movers (checked against the state they moved in), the
    /// beacons' updates and moves.
    fn phase_c_update(&mut self, host: &mut dyn AgentHost<L>) {
        let k = self.rs.step;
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
        host.beacon_round(k, round, &mut self.post_rep, &mut self.brep);
        let t_end = (k + 1) as f64 * self.rs.tau;
        let (pf, grain) = (self.parallel_from, self.grain());
        // a trip is checked against the state the mover moved in: read before its reply
        // is taken
        {
            let (post, reps, snaps) = (&self.post.out, &self.post_rep, &self.rs.snaps);
            self.claims
                .collect_some(post.len(), grain, post.len() >= pf, |j| {
                    let Some(Some(trip)) = reps[j].out else {
                        return None;
                    };
                    let i = post[j].id as usize;
                    Some((i, snaps[i].state, trip))
                });
        }
        let answered = |r: &Reply<Option<Trip>, L>| (r.out.is_some(), r.snap);
        let post = &self.post.out;
        self.rs
            .take_replies(|j| post[j].id, &self.post_rep, pf, answered);
        for &(i, before, trip) in &self.claims.out {
            self.rs.claim_trip(i, t_end, before, trip);
        }
        let answered = |r: &Reply<BeaconAction, L>| (r.out.is_some(), r.snap);
        let breq = &self.breq.out;
        self.rs
            .take_replies(|j| breq[j].id, &self.brep, pf, answered);
        let brep = &self.brep;
        self.beacon_moves
            .collect_some(breq.len(), grain, breq.len() >= pf, |j| {
                let v = brep[j].out.and_then(|a| a.velocity)?;
                Some((breq[j].id as usize, v))
            });
        for &(i, v) in &self.beacon_moves.out {
            if !self.world.move_beacon(i, v, self.rs.tau) {
                self.rs.counters.beacon_moves_blocked += 1;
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
        !self.freq.out.is_empty() || !self.breq.out.is_empty()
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
