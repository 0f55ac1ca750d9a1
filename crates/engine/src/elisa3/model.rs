//! The Elisa-3 world as a [`World`] for the lockstep driver: a control step of τ is τ/dt
//! physics ticks. Every tick each enabled robot's compass and IR readings go to its robot
//! side — the motor loop of `swarm_controller::reflex` (turn on the spot to the commanded heading,
//! drive straight, Algorithm 6), run by the agent host: in the agent's own process in the
//! fleet, in the in-process host otherwise — and the wheel speeds it answers drive the
//! rapier bodies. The world never learns a robot's commanded heading, only its wheels.

use super::{Elisa3Error, Elisa3Params, Elisa3World};
use crate::config::Config;
use crate::geometry::Geometry;
use crate::world::{MotorFn, MotorReq, World};
use swarm_controller::reflex::ReflexParams;
use swarm_controller::{Region, Vec2};

/// The robot-side motor-loop parameters of a configuration (used by every host).
pub fn reflex_params(cfg: &Config) -> ReflexParams {
    let e = &cfg.elisa3;
    ReflexParams::for_robot(
        cfg.controller.v0,
        e.physics_dt,
        e.wheel_track,
        e.max_wheel_speed,
        e.trigger_threshold,
    )
}

/// The Elisa-3 world as a lockstep [`World`]: the rapier physics plus each robot's latest IR
/// readings and wheel speeds.
pub struct Elisa3Model {
    world: Elisa3World,
    ir: Vec<[f64; 8]>,
    reqs: Vec<MotorReq>,
    wheels: Vec<[f64; 2]>,
    tick: u64,
}

impl Elisa3Model {
    /// Robots in formation at the nest, all disabled (fixed) until released.
    pub fn new(
        geo: &Geometry,
        n: usize,
        params: &Elisa3Params,
        _tau: f64,
        seed: u64,
    ) -> Result<Self, Elisa3Error> {
        let mut world = Elisa3World::new(geo, n, params, seed)?;
        for i in 0..n {
            world.set_enabled(i, false);
        }
        Ok(Elisa3Model {
            world,
            ir: Vec::with_capacity(n),
            reqs: Vec::with_capacity(n),
            wheels: Vec::with_capacity(n),
            tick: 0,
        })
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
    /// Phase B: τ of physics; the robots drive what their motor loops command (the movers
    /// their new headings, moving beacons their phase-C command of the previous step).
    /// `tau` is τ in lockstep, one physics tick in realtime.
    fn move_foragers(&mut self, _moves: &[(u32, Vec2)], tau: f64, motor: &mut MotorFn) {
        let n = self.world.len();
        let ticks = (tau / self.world.params().physics_dt).round().max(1.0) as u64;
        for _ in 0..ticks {
            self.world.read_ir_all(self.tick, &mut self.ir);
            self.reqs.clear();
            for i in 0..n {
                if self.world.is_enabled(i) {
                    self.reqs.push(MotorReq {
                        id: i as u32,
                        compass: self.world.compass(i),
                        ir: self.ir[i],
                    });
                }
            }
            motor(self.tick, &self.reqs, &mut self.wheels);
            for (r, w) in self.reqs.iter().zip(self.wheels.iter()) {
                self.world.set_wheels(r.id as usize, w[0], w[1]);
            }
            self.world.step();
            self.tick += 1;
        }
    }
    /// Phase C: a moving beacon's command is kept by its robot side and driven during the
    /// next interval; the body (and its reflex) decide whether it gets anywhere.
    fn move_beacon(&mut self, _i: usize, velocity: Vec2, _tau: f64) -> bool {
        let speed = velocity.norm();
        speed.is_finite() && speed > 0.0
    }
    fn set_active(&mut self, i: usize, active: bool) {
        self.world.set_enabled(i, active);
    }
    fn motor_dt(&self) -> Option<f64> {
        Some(self.world.params().physics_dt)
    }
}
