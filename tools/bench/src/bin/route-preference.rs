//! Measurements of the harder worlds that the run summary does not carry: which of two routes the
//! foragers use, next to the usual delays, over many seeds (in parallel).
//!
//! ```text
//! cargo run --release -p swarm-bench --bin route-preference -- configs/asymmetric.toml \
//!     --seeds 50 --duration 600 --from 300 \
//!     --short=-0.3,0.15,0.3,1.25 --long=-0.3,-1.25,0.3,-0.75 --set controller.epsilon=0.01
//! ```
//!
//! For every seed it counts the forager positions (sampled every `--every` steps from
//! `--from` on) inside the `--short` and `--long` rectangles; a seed "prefers the short
//! route" when the short count is the larger. It prints one line per seed and a summary: the
//! fraction of seeds preferring the short route, how many found food, and the medians of the
//! forager delay, d_min(2, 20) and the lower bound.

use anyhow::Context;
use clap::Parser;
use rayon::prelude::*;
use std::path::PathBuf;
use swarm_engine::config::Config;
use swarm_engine::sim;

#[derive(Parser, Debug)]
#[command(about = "Route preference and delays of a configuration over many seeds")]
struct Args {
    /// The run configuration (TOML).
    config: PathBuf,
    /// Number of seeds (seed0 … seed0 + seeds − 1).
    #[arg(long, default_value_t = 12)]
    seeds: u64,
    /// First seed.
    #[arg(long, default_value_t = 1)]
    seed0: u64,
    /// Simulated duration (s); overrides run.duration and sets the metric window to its
    /// second half.
    #[arg(long)]
    duration: Option<f64>,
    /// Count forager positions from this time on (s).
    #[arg(long, default_value_t = 0.0)]
    from: f64,
    /// Sample positions every this many steps.
    #[arg(long, default_value_t = 10)]
    every: u64,
    /// The short route's rectangle x0,y0,x1,y1 (m); omit both rectangles to skip counting.
    #[arg(long)]
    short: Option<String>,
    /// The long route's rectangle x0,y0,x1,y1 (m).
    #[arg(long)]
    long: Option<String>,
    /// Also run the random swarm (ε = 1, no beacons) on the same seeds.
    #[arg(long)]
    random: bool,
    /// Configuration overrides, `dotted.key=value` (repeatable).
    #[arg(long = "set")]
    sets: Vec<String>,
    /// Print an ASCII map of the first seed at the last sampled time: `#` wall, `b` beacon,
    /// `1` / `2` F1 / F2 foragers (the most numerous in the cell), `N` / `F` nest / food.
    #[arg(long)]
    ascii: bool,
    /// Threads (default 2).
    #[arg(long, default_value_t = 2)]
    threads: usize,
}

type Rect = [f64; 4];

fn rect(s: &Option<String>) -> anyhow::Result<Option<Rect>> {
    let Some(s) = s else { return Ok(None) };
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("rectangle `{s}`: four numbers x0,y0,x1,y1"))?;
    anyhow::ensure!(v.len() == 4, "rectangle `{s}`: four numbers x0,y0,x1,y1");
    Ok(Some([v[0], v[1], v[2], v[3]]))
}

fn inside(r: &Rect, x: f64, y: f64) -> bool {
    x >= r[0] && x <= r[2] && y >= r[1] && y <= r[3]
}

struct Row {
    seed: u64,
    short: u64,
    long: u64,
    food: Option<f64>,
    delay: f64,
    dmin: f64,
    trips: u64,
    beacons: u64,
    random_delay: f64,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

fn print_map(cfg: &Config, trace: &[swarm_engine::TraceRow]) {
    let Some(last) = trace.last().map(|r| r.time_s) else {
        return;
    };
    let g = cfg.geometry();
    let cell = 0.125 * (cfg.world.size[0] / 3.0).max(1.0);
    let (nx, ny) = (
        (cfg.world.size[0] / cell).ceil() as usize,
        (cfg.world.size[1] / cell).ceil() as usize,
    );
    let mut counts = vec![[0u32; 3]; nx * ny];
    for r in trace.iter().filter(|r| r.time_s == last) {
        let x = ((r.pos.x + g.half.x) / cell) as usize;
        let y = ((r.pos.y + g.half.y) / cell) as usize;
        let k = match r.snap.state {
            swarm_controller::State::Beacon => 0,
            swarm_controller::State::Forager(swarm_controller::Foraging::F1) => 1,
            swarm_controller::State::Forager(_) => 2,
        };
        counts[y.min(ny - 1) * nx + x.min(nx - 1)][k] += 1;
    }
    eprintln!("t = {last} s, seed {}", cfg.run.seed);
    for y in (0..ny).rev() {
        let line: String = (0..nx)
            .map(|x| {
                let c = counts[y * nx + x];
                let p = swarm_controller::Vec2::new(
                    (x as f64 + 0.5) * cell - g.half.x,
                    (y as f64 + 0.5) * cell - g.half.y,
                );
                if c[1] + c[2] > 0 {
                    if c[1] >= c[2] {
                        '1'
                    } else {
                        '2'
                    }
                } else if c[0] > 0 {
                    'b'
                } else if !g.is_free(p) {
                    '#'
                } else if g.nest.contains(p) {
                    'N'
                } else if g.food.contains(p) {
                    'F'
                } else {
                    '.'
                }
            })
            .collect();
        eprintln!("{line}");
    }
}

fn main() -> anyhow::Result<()> {
    let a = Args::parse();
    let mut sets = a.sets.clone();
    if let Some(d) = a.duration {
        sets.push(format!("run.duration={d}"));
        sets.push(format!("run.metric_window=[{}, {d}]", d / 2.0));
    }
    let base = Config::load(&a.config, &sets).map_err(|e| anyhow::anyhow!("{e}"))?;
    let (short, long) = (rect(&a.short)?, rect(&a.long)?);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads.max(1))
        .build()?;
    let seeds: Vec<u64> = (a.seed0..a.seed0 + a.seeds).collect();
    let t0 = std::time::Instant::now();
    let rows: Vec<Row> = pool.install(|| {
        seeds
            .par_iter()
            .map(|&seed| {
                let mut cfg = base.clone();
                cfg.run.seed = seed;
                let count = short.is_some() || long.is_some() || a.ascii;
                let o = sim::run(&cfg, if count { a.every } else { 0 }, |_| {});
                let (mut ns, mut nl) = (0, 0);
                for r in o.trace.iter().filter(|r| r.time_s >= a.from) {
                    if r.snap.state.is_beacon() {
                        continue;
                    }
                    if short.is_some_and(|s| inside(&s, r.pos.x, r.pos.y)) {
                        ns += 1;
                    }
                    if long.is_some_and(|l| inside(&l, r.pos.x, r.pos.y)) {
                        nl += 1;
                    }
                }
                if a.ascii && seed == a.seed0 {
                    print_map(&cfg, &o.trace);
                }
                let s = &o.summary;
                let random_delay = if a.random {
                    sim::run(&sim::random_baseline(&cfg), 0, |_| {})
                        .summary
                        .nav_delay_foragers_s
                        .unwrap_or(f64::INFINITY)
                } else {
                    f64::NAN
                };
                Row {
                    seed,
                    short: ns,
                    long: nl,
                    food: s.first_food_time_s,
                    delay: s.nav_delay_foragers_s.unwrap_or(f64::INFINITY),
                    dmin: s
                        .dmin
                        .first()
                        .and_then(|d| d.value_s)
                        .unwrap_or(f64::INFINITY),
                    trips: s.trips,
                    beacons: s.beacons_final,
                    random_delay,
                }
            })
            .collect()
    });
    println!(
        "seed\tshort\tlong\tfirst_food_s\tforager_delay_s\tdmin_s\ttrips\tbeacons\trandom_delay_s"
    );
    for r in &rows {
        println!(
            "{}\t{}\t{}\t{}\t{:.1}\t{:.1}\t{}\t{}\t{:.1}",
            r.seed,
            r.short,
            r.long,
            r.food.map_or("-".into(), |t| format!("{t:.0}")),
            r.delay,
            r.dmin,
            r.trips,
            r.beacons,
            r.random_delay
        );
    }
    let n = rows.len();
    let short_wins = rows.iter().filter(|r| r.short > r.long).count();
    let found = rows.iter().filter(|r| r.food.is_some()).count();
    let lb = base
        .geometry()
        .shortest_path_between_regions()
        .map(|m| m / base.controller.v0);
    println!(
        "summary: runs {n}; short route busier {short_wins}/{n}; food found {found}/{n}; \
         median first food {:.0} s; median forager delay {:.1} s; median random delay {:.1} s; \
         median d_min {:.1} s; lower bound {:.2} s; median trips {:.0}; median beacons {:.0}; \
         wall {:.1} s",
        median(rows.iter().filter_map(|r| r.food).collect()),
        median(rows.iter().map(|r| r.delay).collect()),
        median(rows.iter().map(|r| r.random_delay).collect()),
        median(rows.iter().map(|r| r.dmin).collect()),
        lb.unwrap_or(f64::NAN),
        median(rows.iter().map(|r| r.trips as f64).collect()),
        median(rows.iter().map(|r| r.beacons as f64).collect()),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}
