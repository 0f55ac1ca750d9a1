//! The Elisa-3 world timed alone: robots doing a random walk (a new uniform heading every
//! control period) with the reflex and Algorithm 6, in the symmetric-obstacle world scaled to
//! keep the density of 101 robots in 3 × 2.5 m. Each physics tick reads every robot's IR
//! sensors, runs every motor loop and steps the physics; the time of each part is kept.

use rand::Rng;
use rayon::prelude::*;
use std::f64::consts::PI;
use std::time::{Duration, Instant};
use swarm_controller::reflex::{Reflex, ReflexParams};
use swarm_controller::seeding::{rng_for, Stream, SwarmRng};
use swarm_controller::Vec2;
use swarm_engine::elisa3::{Elisa3Params, Elisa3World};
use swarm_engine::geometry::{Disc, Geometry, Polygon};

fn v(x: f64, y: f64) -> Vec2 {
    Vec2::new(x, y)
}

/// The symmetric-obstacle world of Table 5.2, scaled by `k` about the origin.
pub fn symmetric_world(k: f64) -> Geometry {
    let o = Polygon::new(
        [(-0.3, -0.45), (-0.3, 0.45), (0.3, 0.45), (0.3, -0.45)]
            .iter()
            .map(|&(x, y)| v(x * k, y * k))
            .collect(),
    )
    .expect("the scaled obstacle is a valid polygon");
    Geometry::new(
        v(3.0 * k, 2.5 * k),
        vec![o],
        Disc {
            centre: v(-k, 0.0),
            radius: 0.2,
        },
        Disc {
            centre: v(k, 0.0),
            radius: 0.2,
        },
    )
}

/// The scale that keeps the density of 101 robots in 3 × 2.5 m for `robots` robots.
pub fn density_scale(robots: usize) -> f64 {
    (robots as f64 / 101.0).sqrt().max(1.0)
}

/// Place the robots uniformly at random in the free space, headings uniform, no two closer
/// than a body diameter plus 1 cm; indices follow a Z curve, so that neighbours in space
/// are neighbours in memory.
pub fn spread(w: &mut Elisa3World, g: &Geometry, seed: u64) -> Result<(), String> {
    let r = w.params().body_radius;
    let min = 2.0 * r + 0.01;
    let mut rng = rng_for(seed, Stream::WorldInit, 0, 0);
    let mut grid: std::collections::BTreeMap<(i64, i64), Vec<Vec2>> = Default::default();
    let key = |p: Vec2| ((p.x / min).floor() as i64, (p.y / min).floor() as i64);
    let mut poses = Vec::with_capacity(w.len());
    for i in 0..w.len() {
        let mut placed = false;
        for _ in 0..10_000 {
            let p = g.sample_free(&mut rng);
            let far_from_walls = g
                .segments()
                .iter()
                .all(|s| swarm_engine::geometry::point_segment_distance(p, s) >= r + 0.005);
            let (kx, ky) = key(p);
            let crowded = (-1..=1).any(|dx| {
                (-1..=1).any(|dy| {
                    grid.get(&(kx + dx, ky + dy))
                        .is_some_and(|c| c.iter().any(|q: &Vec2| (q - p).norm() < min))
                })
            });
            if far_from_walls && !crowded {
                grid.entry((kx, ky)).or_default().push(p);
                poses.push((i, p, rng.random_range(-PI..PI)));
                placed = true;
                break;
            }
        }
        if !placed {
            return Err(format!("could not place robot {i} in the free space"));
        }
    }
    let (lo, cell) = (-g.half, 0.1);
    let z = |p: Vec2| -> u64 {
        let (x, y) = (((p.x - lo.x) / cell) as u64, ((p.y - lo.y) / cell) as u64);
        (0..32).fold(0, |m, b| {
            m | ((x >> b & 1) << (2 * b)) | ((y >> b & 1) << (2 * b + 1))
        })
    };
    let mut spots: Vec<(Vec2, f64)> = poses.iter().map(|&(_, p, h)| (p, h)).collect();
    spots.sort_by_key(|&(p, _)| z(p));
    for (k, (p, h)) in spots.into_iter().enumerate() {
        poses[k] = (k, p, h);
    }
    w.set_poses(&poses).map_err(|e| e.to_string())
}

/// Where the time of the ticks went.
#[derive(Clone, Copy, Debug, Default)]
pub struct Split {
    /// Physics steps.
    pub physics: Duration,
    /// IR readings of every robot.
    pub ir: Duration,
    /// Motor loops (the reflex) and wheel commands.
    pub reflex: Duration,
}

impl Split {
    /// All three.
    pub fn busy(&self) -> Duration {
        self.physics + self.ir + self.reflex
    }
}

/// A random walk of Elisa-3 robots, ready to tick.
pub struct Walk {
    /// The world.
    pub world: Elisa3World,
    /// Physics ticks per control period (a new heading every period).
    pub ticks_per_step: u64,
    reflex: Vec<Reflex>,
    rngs: Vec<SwarmRng>,
    target: Vec<f64>,
    ir: Vec<[f64; 8]>,
    wheels: Vec<[f64; 2]>,
    tick: u64,
    /// The time of the ticks so far.
    pub split: Split,
}

impl Walk {
    /// `robots` robots in `geometry` (spread uniformly, or in the start formation at the
    /// nest), a new heading every `tau` seconds, the physics in `regions` regions.
    pub fn new(
        geometry: &Geometry,
        robots: usize,
        tau: f64,
        seed: u64,
        formation: bool,
        regions: usize,
    ) -> Result<Walk, String> {
        let params = Elisa3Params {
            regions,
            ..Elisa3Params::default()
        };
        if let Some((key, rule)) = params.validate(tau).into_iter().next() {
            return Err(format!("invalid parameter `{key}`: {rule}"));
        }
        let mut world =
            Elisa3World::new(geometry, robots, &params, seed).map_err(|e| e.to_string())?;
        if !formation {
            spread(&mut world, geometry, seed)?;
        }
        let n = world.len();
        let dt = params.physics_dt;
        let rp = ReflexParams {
            dt,
            trigger_threshold: params.trigger_threshold,
            wheel_track: params.wheel_track,
            max_wheel_speed: params.max_wheel_speed,
            ..Default::default()
        };
        Ok(Walk {
            world,
            ticks_per_step: (tau / dt).round().max(1.0) as u64,
            reflex: (0..n).map(|_| Reflex::new(rp.clone())).collect(),
            rngs: (0..n)
                .map(|i| rng_for(seed, Stream::Agent, i as u64, 0))
                .collect(),
            target: vec![0.0; n],
            ir: Vec::with_capacity(n),
            wheels: Vec::with_capacity(n),
            tick: 0,
            split: Split::default(),
        })
    }

    /// One physics tick: IR readings, motor loops (on all cores), physics.
    pub fn tick(&mut self) {
        if self.tick.is_multiple_of(self.ticks_per_step) {
            for (x, rng) in self.target.iter_mut().zip(self.rngs.iter_mut()) {
                *x = rng.random_range(-PI..PI);
            }
        }
        let s = Instant::now();
        self.world.read_ir_all(self.tick, &mut self.ir);
        let s2 = Instant::now();
        let (w, ir, target) = (&self.world, &self.ir, &self.target);
        self.reflex
            .par_iter_mut()
            .enumerate()
            .with_min_len(256)
            .map(|(i, r)| r.tick(target[i], w.compass(i), &ir[i], true))
            .collect_into_vec(&mut self.wheels);
        for (i, &[l, r]) in self.wheels.iter().enumerate() {
            self.world.set_wheels(i, l, r);
        }
        let s3 = Instant::now();
        self.world.step();
        let s4 = Instant::now();
        self.split.ir += s2 - s;
        self.split.reflex += s3 - s2;
        self.split.physics += s4 - s3;
        self.tick += 1;
    }
}
