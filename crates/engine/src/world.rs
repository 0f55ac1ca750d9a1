//! The world-model interface the lockstep driver moves agents through, and the particle
//! world (5.1.2): point agents, no agent–agent collisions, mirror law on walls and obstacles.

use crate::geometry::{Geometry, MoveResult};
use rayon::prelude::*;
use swarm_controller::{Region, Vec2};

/// One robot's motor-tick input: its compass and IR readings (worlds with bodies).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotorReq {
    /// The robot's agent id.
    pub id: u32,
    /// Its compass reading (rad).
    pub compass: f64,
    /// Its eight IR proximity readings, ps0…ps7.
    pub ir: [f64; 8],
}

/// A motor round, answered by the agents' robot side: `(tick, requests, wheel speeds out)`.
pub type MotorFn<'a> = dyn FnMut(u64, &[MotorReq], &mut Vec<[f64; 2]>) + 'a;

/// A world model: it owns positions and headings; agents never read them.
pub trait World: Send + Sync {
    /// The arena, obstacles and regions.
    fn geometry(&self) -> &Geometry;
    /// The number of robots.
    fn len(&self) -> usize;
    /// Whether the world has no robots.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The position of agent `i` (m).
    fn position(&self, i: usize) -> Vec2;
    /// The compass reading of agent `i` (rad).
    fn compass(&self, i: usize) -> f64;
    /// The region flags of agent `i` at its position.
    fn region(&self, i: usize) -> Region {
        self.geometry().region(self.position(i))
    }
    /// Phase B: move each `(agent, velocity)` for `tau`; every other agent stands still. A
    /// world with bodies instead runs its physics for `tau`, asking the robots' motor loops
    /// (`motor`) for wheel speeds every tick.
    fn move_foragers(&mut self, moves: &[(u32, Vec2)], tau: f64, motor: &mut MotorFn);
    /// Phase C: a moving beacon's step; returns false (and does not move) when blocked.
    fn move_beacon(&mut self, i: usize, velocity: Vec2, tau: f64) -> bool;
    /// Agent `i` is released and enabled (`true`) or not yet released / disabled: a world
    /// with bodies keeps inactive robots as fixed obstacles.
    fn set_active(&mut self, _i: usize, _active: bool) {}
    /// Worlds with bodies: the motor tick (s), whose motor loops run once per tick (the
    /// realtime driver ticks the world at it). `None`: a world without motor loops.
    fn motor_dt(&self) -> Option<f64> {
        None
    }
    /// Whether robot `i` takes part in the radio now: `false` (the hardware gateway: a robot
    /// whose tracked pose is stale) makes it silent, unheard and still, as a robot that
    /// missed its deadline, until it is back.
    fn on_air(&self, _i: usize) -> bool {
        true
    }
    /// Dynamic worlds ([`crate::dynamics`]): the geometry to change; `None` for a world that
    /// does not support changes (the configuration refuses events for it).
    fn geometry_mut(&mut self) -> Option<&mut Geometry> {
        None
    }
    /// Dynamic worlds: put robot `i` at the free point `p` (pushed out of an obstacle).
    fn place(&mut self, _i: usize, _p: Vec2) {}
    /// Every robot's position and compass reading as slices, for a world that keeps them so
    /// (the particle world), so that the driver's phases read them in tight loops. A world
    /// that returns them promises that `position(i)`, `compass(i)` and `region(i)` are
    /// `pos[i]`, `compass[i]` and `geometry().region(pos[i])`, and that every robot is on
    /// air. `None` (the default): the driver asks robot by robot.
    fn poses(&self) -> Option<(&[Vec2], &[f64])> {
        None
    }
}

/// What the driver's phases read of a world: its poses as slices when it keeps them so
/// ([`World::poses`]), else robot by robot through the trait.
#[derive(Clone, Copy)]
pub(crate) struct Sensing<'a> {
    world: &'a dyn World,
    geo: &'a Geometry,
    poses: Option<(&'a [Vec2], &'a [f64])>,
}

impl<'a> Sensing<'a> {
    /// The sensing of `world` now.
    pub(crate) fn of(world: &'a dyn World) -> Sensing<'a> {
        Sensing {
            world,
            geo: world.geometry(),
            poses: world.poses(),
        }
    }
    /// The world's geometry.
    #[inline(always)]
    pub(crate) fn geometry(&self) -> &'a Geometry {
        self.geo
    }
    /// Whether agent `i` takes part in the radio now.
    #[inline(always)]
    pub(crate) fn on_air(&self, i: usize) -> bool {
        self.poses.is_some() || self.world.on_air(i)
    }
    /// The position of agent `i`.
    #[inline(always)]
    pub(crate) fn position(&self, i: usize) -> Vec2 {
        match self.poses {
            Some((p, _)) => p[i],
            None => self.world.position(i),
        }
    }
    /// The compass reading of agent `i`.
    #[inline(always)]
    pub(crate) fn compass(&self, i: usize) -> f64 {
        match self.poses {
            Some((_, c)) => c[i],
            None => self.world.compass(i),
        }
    }
    /// The region flags of agent `i`.
    #[inline(always)]
    pub(crate) fn region(&self, i: usize) -> Region {
        match self.poses {
            Some((p, _)) => self.geo.region(p[i]),
            None => self.world.region(i),
        }
    }
    /// The position, compass reading and region flags of agent `i`.
    #[inline(always)]
    pub(crate) fn sense(&self, i: usize) -> (Vec2, f64, Region) {
        match self.poses {
            Some((p, c)) => (p[i], c[i], self.geo.region(p[i])),
            None => (
                self.world.position(i),
                self.world.compass(i),
                self.world.region(i),
            ),
        }
    }
}

/// The particle world.
#[derive(Clone, Debug)]
pub struct ParticleWorld {
    geo: Geometry,
    pos: Vec<Vec2>,
    heading: Vec<f64>,
}

impl ParticleWorld {
    /// A particle world in `geo` with agent `i` at `pos[i]`, heading `heading[i]` (rad).
    pub fn new(geo: Geometry, pos: Vec<Vec2>, heading: Vec<f64>) -> ParticleWorld {
        ParticleWorld { geo, pos, heading }
    }
}

impl World for ParticleWorld {
    fn geometry(&self) -> &Geometry {
        &self.geo
    }
    fn len(&self) -> usize {
        self.pos.len()
    }
    #[inline]
    fn position(&self, i: usize) -> Vec2 {
        self.pos[i]
    }
    #[inline]
    fn compass(&self, i: usize) -> f64 {
        self.heading[i]
    }
    fn move_foragers(&mut self, moves: &[(u32, Vec2)], tau: f64, _motor: &mut MotorFn) {
        let geo = &self.geo;
        // each mover's new position and compass reading (its atan2) in place, on all cores
        // for large rounds: the moves are in id order, so chunks of them own disjoint runs
        // of the pose arrays
        let step = |pos: &mut [Vec2], head: &mut [f64], base: usize, chunk: &[(u32, Vec2)]| {
            for &(i, v) in chunk {
                let i = i as usize - base;
                let r: MoveResult = geo.particle_move(pos[i], v * tau);
                pos[i] = r.pos;
                head[i] = r.dir.y.atan2(r.dir.x);
            }
        };
        let ordered = moves.windows(2).all(|w| w[0].0 < w[1].0);
        if moves.len() >= crate::par::PARALLEL_FROM && ordered {
            let chunks: Vec<&[(u32, Vec2)]> = moves.chunks(crate::par::PARALLEL_FROM / 4).collect();
            let cuts: Vec<usize> = chunks.iter().map(|c| c[0].0 as usize).collect();
            let pos = crate::par::split_at_cuts(&mut self.pos, &cuts);
            let head = crate::par::split_at_cuts(&mut self.heading, &cuts);
            pos.into_par_iter()
                .zip(head)
                .zip(chunks.into_par_iter().zip(cuts.par_iter()))
                .for_each(|((p, h), (c, &base))| step(p, h, base, c));
        } else {
            step(&mut self.pos, &mut self.heading, 0, moves);
        }
    }
    fn poses(&self) -> Option<(&[Vec2], &[f64])> {
        Some((&self.pos, &self.heading))
    }
    fn geometry_mut(&mut self) -> Option<&mut Geometry> {
        Some(&mut self.geo)
    }
    fn place(&mut self, i: usize, p: Vec2) {
        self.pos[i] = p;
    }
    fn move_beacon(&mut self, i: usize, velocity: Vec2, tau: f64) -> bool {
        let d = velocity * tau;
        if !(d.x.is_finite() && d.y.is_finite()) || self.geo.blocked(self.pos[i], d) {
            return false;
        }
        self.pos[i] += d;
        true
    }
}
