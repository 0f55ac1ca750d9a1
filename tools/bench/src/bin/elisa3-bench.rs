//! Benchmark of the Elisa-3 world: robots doing a random walk (a new uniform heading every
//! control period) with the reflex and Algorithm 6, in the symmetric-obstacle world scaled
//! to keep the density of 101 robots in 3 × 2.5 m. Prints the real-time factor, where
//! the time goes (physics step, IR ray casts, reflex) and a digest of the final poses (the
//! same digest: every robot moved the same way, whatever the build or `--threads`).
//!
//! ```text
//! cargo run --release -p swarm-bench --bin elisa3-bench -- --robots 101 --seconds 60
//! cargo run --release -p swarm-bench --bin elisa3-bench -- --robots 10000 --seconds 10
//! ```

use clap::Parser;
use std::time::{Duration, Instant};
use swarm_bench::elisa3_walk::{density_scale, symmetric_world, Walk};
use swarm_controller::Vec2;
use swarm_engine::elisa3::Elisa3World;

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
    /// Physics regions stepped in parallel (`elisa3.regions`): 1 is one rapier world.
    #[arg(long, default_value_t = 1)]
    regions: usize,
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

fn main() {
    let a = Args::parse();
    if let Err(e) = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads.max(1))
        .build_global()
    {
        eprintln!("rayon pool: {e}");
    }
    let k = a.scale.unwrap_or_else(|| density_scale(a.robots));
    let geometry = symmetric_world(k);
    let t0 = Instant::now();
    let mut walk = match Walk::new(&geometry, a.robots, a.tau, a.seed, a.formation, a.regions) {
        Ok(w) => w,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(2);
        }
    };
    let build = t0.elapsed();
    let n = walk.world.len();
    let dt = walk.world.params().physics_dt;
    let ticks = (a.seconds / dt).round() as u64;
    let mut worst_overlap: f64 = 0.0;
    println!(
        "elisa3-bench: {n} robots, arena {:.2} × {:.2} m (scale {k:.3}), dt {dt} s, τ {} s, {} threads, {} physics region(s)",
        3.0 * k,
        2.5 * k,
        a.tau,
        a.threads,
        walk.world.regions()
    );
    let wall = Instant::now();
    let report_every = (10.0 / dt).round() as u64;
    for t in 0..ticks {
        walk.tick();
        if (t + 1) % report_every == 0 {
            let lap = wall.elapsed().as_secs_f64();
            println!(
                "  t = {:6.1} s: cumulative real-time factor {:.1}×",
                (t + 1) as f64 * dt,
                (t + 1) as f64 * dt / lap
            );
        }
        if a.overlap && t % walk.ticks_per_step == 0 {
            worst_overlap = worst_overlap.max(deepest_overlap(&walk.world));
        }
    }
    let elapsed = wall.elapsed();
    let sim = ticks as f64 * dt;
    let split = walk.split;
    let busy = split.busy().as_secs_f64();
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
        per_tick(split.physics),
        pct(split.physics),
        per_tick(split.ir),
        pct(split.ir),
        per_tick(split.reflex),
        pct(split.reflex)
    );
    if a.overlap {
        println!(
            "deepest robot–robot overlap seen (sampled every τ): {:.2} mm",
            worst_overlap * 1e3
        );
    }
    println!("poses digest {:016x}", pose_digest(&walk.world));
}

/// FNV-1a over every robot's final position and heading, bit for bit: two builds, or two
/// thread counts, that print the same digest moved every robot the same way.
fn pose_digest(w: &Elisa3World) -> u64 {
    let bytes: Vec<u8> = (0..w.len())
        .flat_map(|i| {
            let (p, heading) = w.pose(i);
            [p.x, p.y, heading]
        })
        .flat_map(|x| x.to_bits().to_le_bytes())
        .collect();
    swarm_experiments::study::fnv1a(&bytes)
}
