//! The benchmark harness (`cargo bench -p swarm-bench --bench engine`): every figure of
//! docs/benchmarks.md that one process can measure, as a list of named benches run in
//! order, each printing its own lines.
//!
//! ```text
//! cargo bench -p swarm-bench                                       # every figure: this, then the fleet's
//! cargo bench -p swarm-bench --bench engine                        # every bench of this harness
//! cargo bench -p swarm-bench --bench engine -- engine-100k elisa3   # the benches named so (or by a prefix)
//! cargo bench -p swarm-bench --bench engine -- --quick              # shorter runs (a smoke test)
//! cargo bench -p swarm-bench --bench engine -- --list               # the benches and what each measures
//! ```

use rayon::prelude::*;
use std::time::Instant;
use swarm_bench::elisa3_walk::{density_scale, symmetric_world, Walk};
use swarm_bench::plain_step::PlainStep;
use swarm_engine::config::{workspace_configs_dir, Config};
use swarm_engine::sim;

/// How the benches run.
struct Opts {
    /// Shorter runs.
    quick: bool,
}

/// One named bench: what it measures, and the function that measures and prints it.
struct Bench {
    name: &'static str,
    about: &'static str,
    run: fn(&Opts),
}

/// Every bench, in the order they run.
const BENCHES: &[Bench] = &[
    Bench {
        name: "engine-101",
        about: "in-process engine, N = 101, symmetric world, 300 s, repeated runs on one thread",
        run: engine_101,
    },
    Bench {
        name: "engine-101x50",
        about: "50 seeds of N = 101 (what `sim --runs 50` does), on all cores",
        run: engine_101_batch,
    },
    Bench {
        name: "engine-100k",
        about: "N = 100 000, configs/large-100k.toml, 100 s, on all cores; peak memory per agent",
        run: engine_100k,
    },
    Bench {
        name: "engine-floor",
        about: "N = 100 000 on one thread: the driver against the same step as one plain loop (swarm_bench::plain_step), alternating",
        run: engine_floor,
    },
    Bench {
        name: "elisa3-10k",
        about: "Elisa-3 world alone, 10 000 robots random-walking with the reflex, on all cores: one physics region, then two (elisa3.regions = 2)",
        run: elisa3_10k,
    },
];

fn load(name: &str, sets: &[&str]) -> Config {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Config::load(&workspace_configs_dir().join(name), &sets).expect("benchmark config")
}

fn peak_rss_kib() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    s.lines()
        .find(|l| l.starts_with("VmHWM:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

fn engine_101(o: &Opts) {
    let cfg = load("symmetric.toml", &[]);
    let reps = if o.quick { 3 } else { 20 };
    let t = Instant::now();
    let mut agent_steps = 0.0;
    for s in 0..reps {
        let mut c = cfg.clone();
        c.run.seed = 1 + s;
        sim::run(&c, 0, |_| {});
        agent_steps += c.swarm.agents as f64 * c.steps() as f64;
    }
    let dt = t.elapsed().as_secs_f64();
    println!(
        "N=101 symmetric, 300 s, {reps} runs, 1 thread: {:.3e} agent-steps/s ({:.2} ms per run)",
        agent_steps / dt,
        1e3 * dt / reps as f64
    );
}

fn engine_101_batch(_: &Opts) {
    let cfg = load("symmetric.toml", &[]);
    let t = Instant::now();
    let outs: Vec<_> = (1..=50u64)
        .into_par_iter()
        .map(|s| {
            let mut c = cfg.clone();
            c.run.seed = s;
            sim::run(&c, 0, |_| {}).summary.trips
        })
        .collect();
    println!(
        "50 seeds N=101 symmetric 300 s on {} threads: {:.3} s wall ({} trips in all)",
        rayon::current_num_threads(),
        t.elapsed().as_secs_f64(),
        outs.iter().sum::<u64>()
    );
}

/// configs/large-100k.toml for 100 s (20 s with `--quick`).
fn large_run(o: &Opts) -> Config {
    let duration = if o.quick { "20" } else { "100" };
    load(
        "large-100k.toml",
        &[
            &format!("run.duration={duration}"),
            "run.metric_window=[10, 20]",
        ],
    )
}

fn engine_100k(o: &Opts) {
    let rss0 = peak_rss_kib().unwrap_or(0);
    let big = large_run(o);
    let t = Instant::now();
    let out = sim::run(&big, 0, |_| {});
    let dt = t.elapsed().as_secs_f64();
    let rss1 = peak_rss_kib().unwrap_or(0);
    println!(
        "N={} large world, {} s: {:.3e} agent-steps/s on {} threads ({:.2} s wall; {} beacons at end, {} trips)",
        big.swarm.agents,
        big.run.duration,
        big.swarm.agents as f64 * big.steps() as f64 / dt,
        rayon::current_num_threads(),
        dt,
        out.summary.beacons_final,
        out.summary.trips
    );
    println!(
        "peak RSS {:.1} MiB (before the large run {:.1} MiB): {:.0} bytes per agent",
        rss1 as f64 / 1024.0,
        rss0 as f64 / 1024.0,
        (rss1.saturating_sub(rss0)) as f64 * 1024.0 / big.swarm.agents as f64
    );
}

/// The driver's share of a step: the large run through `sim` and through the plain loop of
/// the same step, alternating on one thread (start-up included in both).
fn engine_floor(o: &Opts) {
    let big = large_run(o);
    let pool = match rayon::ThreadPoolBuilder::new().num_threads(1).build() {
        Ok(p) => p,
        Err(e) => {
            println!("engine-floor: no thread pool: {e}");
            return;
        }
    };
    let rounds = if o.quick { 1 } else { 3 };
    let (mut driver, mut plain) = (Vec::new(), Vec::new());
    let mut trips = (0, 0);
    for _ in 0..rounds {
        let round = pool.install(|| {
            let t = Instant::now();
            trips.0 = sim::run(&big, 0, |_| {}).summary.trips;
            driver.push(t.elapsed().as_secs_f64());
            let t = Instant::now();
            let mut p = PlainStep::<2>::new(&big)?;
            for _ in 0..big.steps() {
                p.step();
            }
            trips.1 = p.trips.len() as u64;
            plain.push(t.elapsed().as_secs_f64());
            Ok::<(), String>(())
        });
        if let Err(e) = round {
            println!("engine-floor: {e}");
            return;
        }
    }
    let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    let per = |s: f64| s * 1e9 / (big.swarm.agents as f64 * big.steps() as f64);
    println!(
        "N={} large world, {} s, 1 thread, best of {rounds}: driver {:.0} ns per agent-step ({} trips), plain loop {:.0} ns ({} trips); plain / driver {:.2}",
        big.swarm.agents,
        big.run.duration,
        per(min(&driver)),
        trips.0,
        per(min(&plain)),
        trips.1,
        min(&plain) / min(&driver)
    );
}

fn elisa3_10k(o: &Opts) {
    for regions in [1, 2] {
        elisa3_10k_in(o, regions);
    }
}

/// 10 000 Elisa-3 robots walking, the physics in `regions` regions.
fn elisa3_10k_in(o: &Opts, regions: usize) {
    let robots = 10_000;
    let geometry = symmetric_world(density_scale(robots));
    let mut walk = match Walk::new(&geometry, robots, 1.0, 1, false, regions) {
        Ok(w) => w,
        Err(e) => {
            println!("elisa3-10k: {e}");
            return;
        }
    };
    let dt = walk.world.params().physics_dt;
    let seconds = if o.quick { 2.0 } else { 10.0 };
    let ticks = (seconds / dt).round() as u64;
    let t = Instant::now();
    for _ in 0..ticks {
        walk.tick();
    }
    let wall = t.elapsed().as_secs_f64();
    let s = walk.split;
    let pct = |d: std::time::Duration| 100.0 * d.as_secs_f64() / s.busy().as_secs_f64();
    println!(
        "Elisa-3 {robots} robots, {seconds} s on {} threads, {regions} physics region(s): {:.2}× real time ({:.3} s wall; physics {:.0} %, IR rays {:.0} %, reflex {:.0} %)",
        rayon::current_num_threads(),
        seconds / wall,
        wall,
        pct(s.physics),
        pct(s.ir),
        pct(s.reflex)
    );
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let opts = Opts {
        quick: args.iter().any(|a| a == "--quick"),
    };
    if args.iter().any(|a| a == "--list") {
        for b in BENCHES {
            println!("{:<16} {}", b.name, b.about);
        }
        return;
    }
    // names (or prefixes) select benches; flags (`--bench`, which cargo passes, `--quick`) do not
    let names: Vec<&str> = args
        .iter()
        .filter(|a| !a.starts_with('-'))
        .map(String::as_str)
        .collect();
    let chosen: Vec<&Bench> = BENCHES
        .iter()
        .filter(|b| names.is_empty() || names.iter().any(|n| b.name.starts_with(n)))
        .collect();
    if chosen.is_empty() {
        // `cargo bench -p swarm-bench -- NAME` gives the names to every harness of the
        // package: a name of the fleet's is not an error here
        eprintln!(
            "engine: no bench here is named {names:?} (these are: {})",
            BENCHES
                .iter()
                .map(|b| b.name)
                .collect::<Vec<_>>()
                .join(", ")
        );
        return;
    }
    for b in chosen {
        (b.run)(&opts);
    }
}
