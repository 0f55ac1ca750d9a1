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
}

/// The particle world.
#[derive(Clone, Debug)]
pub struct ParticleWorld {
    geo: Geometry,
    pos: Vec<Vec2>,
    heading: Vec<f64>,
    /// A phase's moves worked out before they are applied (kept from step to step).
    moved: Vec<(Vec2, f64)>,
}

impl ParticleWorld {
    /// A particle world in `geo` with agent `i` at `pos[i]`, heading `heading[i]` (rad).
    pub fn new(geo: Geometry, pos: Vec<Vec2>, heading: Vec<f64>) -> ParticleWorld {
        ParticleWorld {
            geo,
            pos,
            heading,
            moved: Vec::new(),
        }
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
        let pos = &self.pos;
        // the compass reading (its atan2) is worked out with the move, on all cores
        let step = |&(i, v): &(u32, Vec2)| {
            let r: MoveResult = geo.particle_move(pos[i as usize], v * tau);
            (r.pos, r.dir.y.atan2(r.dir.x))
        };
        if moves.len() >= 4096 {
            moves.par_iter().map(step).collect_into_vec(&mut self.moved);
        } else {
            self.moved.clear();
            self.moved.extend(moves.iter().map(step));
        }
        for (&(i, _), &(p, heading)) in moves.iter().zip(&self.moved) {
            self.pos[i as usize] = p;
            self.heading[i as usize] = heading;
        }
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
