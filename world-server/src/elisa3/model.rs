//! The Elisa-3 world as a [`World`] for the lockstep driver: a control step of τ is τ/dt
//! physics ticks; every tick each robot's IR readings go through its motor loop
//! ([`swarm_agent::reflex`]: turn on the spot to the commanded heading, drive straight,
//! Algorithm 6), whose wheel speeds drive the rapier bodies.
//!
//! Where the reflex runs: the robot side of the contract is the agent crate's `Reflex`. In
//! this model the world calls it for every robot at the physics rate (in-process and in the
//! world-server alike), so both hosts give the same run; a hardware gateway would run it on
//! the robot.

use super::{Elisa3Error, Elisa3Params, Elisa3World};
use crate::geometry::Geometry;
use crate::world::World;
use swarm_agent::reflex::{Reflex, ReflexParams};
use swarm_agent::{Region, Vec2};

pub struct Elisa3Model {
    world: Elisa3World,
    reflex: Vec<Reflex>,
    /// This interval's command of each robot: (heading, speed); speed 0 = stand.
    command: Vec<(f64, f64)>,
    ir: Vec<[f64; 8]>,
    ticks_per_step: u64,
    tick: u64,
}

impl Elisa3Model {
    /// Robots in formation at the nest, all disabled (fixed) until released.
    pub fn new(
        geo: &Geometry,
        n: usize,
        params: &Elisa3Params,
        v0: f64,
        tau: f64,
        seed: u64,
    ) -> Result<Self, Elisa3Error> {
        let mut world = Elisa3World::new(geo, n, params, seed)?;
        for i in 0..n {
            world.set_enabled(i, false);
        }
        let rp = ReflexParams {
            v0,
            wheel_track: params.wheel_track,
            max_wheel_speed: params.max_wheel_speed,
            dt: params.physics_dt,
            trigger_threshold: params.trigger_threshold,
            ..ReflexParams::default()
        };
        Ok(Elisa3Model {
            world,
            reflex: (0..n).map(|_| Reflex::new(rp.clone())).collect(),
            command: vec![(0.0, 0.0); n],
            ir: Vec::with_capacity(n),
            ticks_per_step: (tau / params.physics_dt).round().max(1.0) as u64,
            tick: 0,
        })
    }

    /// Run one control interval of physics with the current commands.
    fn advance(&mut self) {
        let n = self.world.len();
        for _ in 0..self.ticks_per_step {
            self.world.read_ir_all(self.tick, &mut self.ir);
            for i in 0..n {
                if !self.world.is_enabled(i) {
                    continue;
                }
                let (heading, speed) = self.command[i];
                let w = self.reflex[i].tick_at(heading, self.world.compass(i), &self.ir[i], speed);
                self.world.set_wheels(i, w[0], w[1]);
            }
            self.world.step();
            self.tick += 1;
        }
        for c in &mut self.command {
            *c = (0.0, 0.0);
        }
    }
}

impl World for Elisa3Model {
    fn geometry(&self) -> &Geometry {
        self.world.geometry()
    }
    fn len(&self) -> usize {
        self.world.len()
    }
    fn position(&self, i: usize) -> Vec2 {
        self.world.position(i)
    }
    fn compass(&self, i: usize) -> f64 {
        self.world.compass(i)
    }
    fn region(&self, i: usize) -> Region {
        self.world.region(i)
    }
    /// Phase B: the movers drive their commanded heading (the beacons their moving-beacon
    /// command of the previous phase C) for τ; everyone else stands.
    fn move_foragers(&mut self, moves: &[(u32, Vec2)], _tau: f64) {
        for &(i, v) in moves {
            let speed = v.norm();
            if speed.is_finite() && speed > 0.0 {
                self.command[i as usize] = (v.y.atan2(v.x), speed);
            }
        }
        self.advance();
    }
    /// Phase C: a moving beacon's command is driven during the next interval (the body and its
    /// reflex decide whether it is blocked).
    fn move_beacon(&mut self, i: usize, velocity: Vec2, _tau: f64) -> bool {
        let speed = velocity.norm();
        if !(speed.is_finite() && speed > 0.0) {
            return false;
        }
        self.command[i] = (velocity.y.atan2(velocity.x), speed);
        true
    }
    fn set_active(&mut self, i: usize, active: bool) {
        self.world.set_enabled(i, active);
    }
}
