//! Benchmark of the Elisa-3 world: robots doing a random walk (a new uniform heading every
//! control period) with the reflex and Algorithm 6, in the symmetric-obstacle world scaled
//! to keep the density of 101 robots in 3 × 2.5 m. Prints the real-time factor and where
//! the time goes (physics step, IR ray casts, reflex).
//!
//! ```text
//! cargo run --release -p swarm-world --bin elisa3-bench -- --robots 101 --seconds 60
//! cargo run --release -p swarm-world --bin elisa3-bench -- --robots 10000 --seconds 10
//! ```

use clap::Parser;
use rand::Rng;
use std::f64::consts::PI;
use std::time::{Duration, Instant};
use swarm_controller::reflex::{Reflex, ReflexParams};
use swarm_controller::seeding::{rng_for, Stream, SwarmRng};
use swarm_controller::Vec2;
use swarm_engine::elisa3::{Elisa3Params, Elisa3World};
use swarm_engine::geometry::{Disc, Geometry, Polygon};

#[derive(Parser, Debug)]
#[command(about = "Real-time factor of the Elisa-3 world (random walk with the reflex)")]
struct Args {
    /// Number of robots.
    #[arg(long, default_value_t = 101)]
    robots: usize,
    /// Simulated seconds.
    #[arg(long, default_value_t = 60.0)]
    seconds: f64,
    /// Control period τ (s): a new random heading every τ.
    #[arg(long, default_value_t = 1.0)]
    tau: f64,
    /// Threads of the rayon pool (IR ray casts of worlds with ≥ 256 robots).
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Run seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Arena scale factor; default √(robots/101), the density of 101 robots in 3 × 2.5 m.
    #[arg(long)]
    scale: Option<f64>,
    /// Measure the deepest robot–robot overlap every second (costs extra time, not counted
    /// in the split).
    #[arg(long)]
    overlap: bool,
    /// Start from the square formation at the nest (all robots released at once) instead of
    /// uniformly spread over the free space.
    #[arg(long)]
    formation: bool,
}

fn v(x: f64, y: f64) -> Vec2 {
    Vec2::new(x, y)
}

/// The symmetric-obstacle world of Table 5.2, scaled by `k` about the origin.
fn symmetric_world(k: f64) -> Geometry {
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

/// Deepest overlap of two robot discs (m), via a uniform grid of cell 2r.
fn deepest_overlap(w: &Elisa3World) -> f64 {
    let r = w.params().body_radius;
    let cell = 2.0 * r;
    let mut grid: std::collections::BTreeMap<(i64, i64), Vec<usize>> = Default::default();
    let pos: Vec<Vec2> = (0..w.len()).map(|i| w.position(i)).collect();
    for (i, p) in pos.iter().enumerate() {
        let key = ((p.x / cell).floor() as i64, (p.y / cell).floor() as i64);
        grid.entry(key).or_default().push(i);
    }
    let mut worst: f64 = 0.0;
    for (i, p) in pos.iter().enumerate() {
        let (cx, cy) = ((p.x / cell).floor() as i64, (p.y / cell).floor() as i64);
        for dx in -1..=1 {
            for dy in -1..=1 {
                for &j in grid.get(&(cx + dx, cy + dy)).into_iter().flatten() {
                    if j < i {
                        worst = worst.max(2.0 * r - (pos[j] - p).norm());
                    }
                }
            }
        }
    }
    worst
}

/// Place the robots uniformly at random in the free space, headings uniform, no two closer
/// than a body diameter plus 1 cm.
fn spread(w: &mut Elisa3World, g: &Geometry, seed: u64) -> Result<(), String> {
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
    // index order along a Z curve, so neighbours in space are neighbours in memory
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

fn main() {
    let a = Args::parse();
    if let Err(e) = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads.max(1))
        .build_global()
    {
        eprintln!("rayon pool: {e}");
    }
    let k = a
        .scale
        .unwrap_or_else(|| (a.robots as f64 / 101.0).sqrt().max(1.0));
    let geometry = symmetric_world(k);
    let params = Elisa3Params::default();
    let problems = params.validate(a.tau);
    if !problems.is_empty() {
        for (key, rule) in problems {
            eprintln!("invalid parameter `{key}`: {rule}");
        }
        std::process::exit(2);
    }
    let t0 = Instant::now();
    let mut w = match Elisa3World::new(&geometry, a.robots, &params, a.seed) {
        Ok(w) => w,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(2);
        }
    };
    if !a.formation {
        if let Err(e) = spread(&mut w, &geometry, a.seed) {
            eprintln!("{e}");
            std::process::exit(2);
        }
    }
    let build = t0.elapsed();
    let n = w.len();
    let dt = params.physics_dt;
    let ticks_per_step = (a.tau / dt).round() as u64;
    let ticks = (a.seconds / dt).round() as u64;
    let rp = ReflexParams {
        dt,
        trigger_threshold: params.trigger_threshold,
        wheel_track: params.wheel_track,
        max_wheel_speed: params.max_wheel_speed,
        ..Default::default()
    };
    let mut reflex: Vec<Reflex> = (0..n).map(|_| Reflex::new(rp.clone())).collect();
    let mut rngs: Vec<SwarmRng> = (0..n)
        .map(|i| rng_for(a.seed, Stream::Agent, i as u64, 0))
        .collect();
    let mut target = vec![0.0; n];
    let mut ir = Vec::with_capacity(n);
    let (mut t_phys, mut t_ir, mut t_reflex) = (Duration::ZERO, Duration::ZERO, Duration::ZERO);
    let mut worst_overlap: f64 = 0.0;
    println!(
        "elisa3-bench: {n} robots, arena {:.2} × {:.2} m (scale {k:.3}), dt {dt} s, τ {} s, {} threads",
        3.0 * k,
        2.5 * k,
        a.tau,
        a.threads
    );
    let wall = Instant::now();
    for t in 0..ticks {
        if t % ticks_per_step == 0 {
            for (x, rng) in target.iter_mut().zip(rngs.iter_mut()) {
                *x = rng.random_range(-PI..PI);
            }
        }
        let s = Instant::now();
        w.read_ir_all(t, &mut ir);
        let s2 = Instant::now();
        for i in 0..n {
            let [l, r] = reflex[i].tick(target[i], w.compass(i), &ir[i], true);
            w.set_wheels(i, l, r);
        }
        let s3 = Instant::now();
        w.step();
        let s4 = Instant::now();
        t_ir += s2 - s;
        t_reflex += s3 - s2;
        t_phys += s4 - s3;
        let report_every = (10.0 / dt).round() as u64;
        if (t + 1) % report_every == 0 {
            let lap = wall.elapsed().as_secs_f64();
            println!(
                "  t = {:6.1} s: cumulative real-time factor {:.1}×",
                (t + 1) as f64 * dt,
                (t + 1) as f64 * dt / lap
            );
        }
        if a.overlap && t % ticks_per_step == 0 {
            worst_overlap = worst_overlap.max(deepest_overlap(&w));
        }
    }
    let elapsed = wall.elapsed();
    let sim = ticks as f64 * dt;
    let busy = (t_phys + t_ir + t_reflex).as_secs_f64();
    let pct = |d: Duration| 100.0 * d.as_secs_f64() / busy;
    let per_tick = |d: Duration| 1e6 * d.as_secs_f64() / ticks as f64;
    println!("build {:.3} s", build.as_secs_f64());
    println!(
        "simulated {sim:.1} s ({ticks} ticks) in {:.3} s wall: real-time factor {:.1}×",
        elapsed.as_secs_f64(),
        sim / elapsed.as_secs_f64()
    );
    println!(
        "per tick: physics {:.1} µs ({:.1} %), IR rays {:.1} µs ({:.1} %), reflex {:.1} µs ({:.1} %)",
        per_tick(t_phys),
        pct(t_phys),
        per_tick(t_ir),
        pct(t_ir),
        per_tick(t_reflex),
        pct(t_reflex)
    );
    if a.overlap {
        println!(
            "deepest robot–robot overlap seen (sampled every τ): {:.2} mm",
            worst_overlap * 1e3
        );
    }
}
