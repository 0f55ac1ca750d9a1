//! Engine throughput benchmark (`cargo bench -p swarm-bench --bench engine`).
//!
//! Prints agent-steps per second of the in-process engine for N = 101 in the symmetric world
//! and N = 100 000 in `configs/large-100k.toml`, the wall time of a 50-seed batch of the
//! symmetric world on all cores, and the peak memory per agent.

use rayon::prelude::*;
use std::time::Instant;
use swarm_engine::config::{workspace_configs_dir, Config};
use swarm_engine::sim;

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

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    // N = 101, symmetric world, 300 s: repeated single-thread runs.
    let cfg = load("symmetric.toml", &[]);
    let reps = if quick { 3 } else { 20 };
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

    // 50 seeds on all cores (what `orchestrator sim --runs 50` does).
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

    // N = 100 000 in the large world.
    let rss0 = peak_rss_kib().unwrap_or(0);
    let duration = if quick { "20" } else { "100" };
    let big = load(
        "large-100k.toml",
        &[
            &format!("run.duration={duration}"),
            "run.metric_window=[10, 20]",
        ],
    );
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
