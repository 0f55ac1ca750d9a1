//! `orchestrator sim`: the in-process engine.

use anyhow::{bail, Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use swarm_engine::config::Config;
use swarm_engine::output;
use swarm_engine::sim::{self, RunOutput, Summary};

/// Flags shared by `sim` and `run`.
#[derive(Args, Debug, Clone)]
pub struct CommonArgs {
    /// The run configuration (TOML, a regular file of at most 1 MiB), e.g.
    /// configs/symmetric.toml.
    pub config: PathBuf,
    /// Seed of the (first) run, 0 … 2^63 - 1 (TOML's integers); overrides run.seed.
    #[arg(long, value_parser = clap::value_parser!(u64).range(..=swarm_engine::config::limits::MAX_SEED))]
    pub seed: Option<u64>,
    /// Number of agents N; overrides swarm.agents.
    #[arg(long)]
    pub agents: Option<u32>,
    /// Simulated duration in seconds; overrides run.duration.
    #[arg(long)]
    pub duration: Option<f64>,
    /// The controller: "thesis" (uniform random turns, no stall escape) or "extended"
    /// (turns from N(0, σ_p²), a random move after 10 steps without a stronger weight: finds
    /// short paths in the harder worlds). Sets `controller.preset`, which replaces the file's
    /// `controller.random_turn` and `controller.stall_steps`; a --set of either still wins.
    #[arg(long, value_name = "PRESET", value_parser = ["thesis", "extended"])]
    pub controller: Option<String>,
    /// Override any configuration key, e.g. --set controller.epsilon=0.1 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Write summary.json, trips.csv (and trace.csv, runs.csv) into this directory.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Snapshot every agent every K steps into trace.csv (0 = no trace; refused when the
    /// trace would exceed 10⁷ rows).
    #[arg(long, value_name = "K", default_value_t = 0)]
    pub trace_every: u64,
    /// Also report d_min(n, m), e.g. --dmin 2,20 (repeatable; adds to metrics.dmin).
    #[arg(long, value_name = "N,M")]
    pub dmin: Vec<String>,
    /// Emit the summary as JSON on stdout instead of the text table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Args, Debug)]
pub struct SimArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Number of runs with seeds seed, seed+1, …; aggregated with median and quartiles
    /// (at most 10 000).
    #[arg(long, default_value_t = 1)]
    pub runs: u32,
    /// Runs in parallel (default: all cores; at most 1024).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// `random`: every agent a random-walking forager (ε = 1, no beacons), the upper bound
    /// of thesis 5.2.1.
    #[arg(long, value_name = "KIND")]
    pub baseline: Option<String>,
    // [view hook] --view flags
    #[command(flatten)]
    pub view: swarm_view::ViewArgs,
}

impl CommonArgs {
    /// The configuration with every flag applied and validated.
    pub fn load_config(&self) -> Result<Config> {
        let sets = swarm_engine::config::shorthand_sets(
            self.controller.as_deref(),
            self.seed,
            self.agents,
            self.duration,
            &self.sets,
        );
        let mut cfg = Config::load(&self.config, &sets)?;
        for d in &self.dmin {
            let parts: Vec<&str> = d.split(',').collect();
            let parsed: Option<Vec<u32>> = parts.iter().map(|p| p.trim().parse().ok()).collect();
            match parsed.as_deref() {
                Some([n, m]) if *n > 0 && *m > 0 => cfg.metrics.dmin.push([*n, *m]),
                _ => bail!("--dmin {d}: expected N,M with positive integers, e.g. 2,20"),
            }
        }
        Ok(cfg)
    }
}

/// The most runs one `sim --runs` may ask for (summaries are aggregated in memory and, with
/// `--out`, each run writes its own trips file).
pub const MAX_RUNS: u32 = 10_000;
fn fmt_opt(x: Option<f64>, unit: &str) -> String {
    match x {
        Some(v) if v.is_finite() => format!("{v:.2}{unit}"),
        _ => "none".into(),
    }
}

/// Print one run's summary as a table.
pub fn print_summary(s: &Summary) {
    println!(
        "world {} ({}), N = {}, {} s, seed {}",
        s.world, s.model, s.agents, s.duration_s, s.seed
    );
    println!(
        "  first food found          {}",
        fmt_opt(s.first_food_time_s, " s")
    );
    println!(
        "  convergence (S->T->S)     {}",
        fmt_opt(s.convergence_time_s, " s")
    );
    println!(
        "  trips (total / window)    {} / {}",
        s.trips, s.trips_in_window
    );
    println!(
        "  nav. delay all / foragers {} / {}   (window {}-{} s)",
        fmt_opt(s.nav_delay_all_s, " s"),
        fmt_opt(s.nav_delay_foragers_s, " s"),
        s.window_s[0],
        s.window_s[1]
    );
    for d in &s.dmin {
        println!(
            "  d_min({}, {})               {}",
            d.n,
            d.m,
            fmt_opt(d.value_s, " s")
        );
    }
    println!("  beacons at end            {}", s.beacons_final);
    println!(
        "  entropy at end (norm.)    {}",
        fmt_opt(s.entropy_final, "")
    );
    println!(
        "  lower bound (one way)     {}",
        fmt_opt(s.lower_bound_s, " s")
    );
    if s.counters.missed_deadlines + s.counters.buffer_dropped > 0 {
        println!(
            "  missed deadlines {}, buffer drops {}",
            s.counters.missed_deadlines, s.counters.buffer_dropped
        );
    }
    println!(
        "  wall time {:.3} s ({:.3e} agent-steps/s)",
        s.timing.wall_time_s, s.timing.agent_steps_per_s
    );
}

/// A metric read off a summary.
type Metric = fn(&Summary) -> Option<f64>;

fn print_aggregate(runs: &[Summary]) {
    println!(
        "{} runs, seeds {}..{}",
        runs.len(),
        runs[0].seed,
        runs[runs.len() - 1].seed
    );
    println!(
        "  {:<26}{:>10}{:>10}{:>10}{:>8}",
        "metric", "q1", "median", "q3", "defined"
    );
    let rows: [(&str, Metric); 7] = [
        ("first food (s)", |s| s.first_food_time_s),
        ("convergence (s)", |s| s.convergence_time_s),
        ("trips in window", |s| Some(s.trips_in_window as f64)),
        ("nav. delay all (s)", |s| s.nav_delay_all_s),
        ("nav. delay foragers (s)", |s| s.nav_delay_foragers_s),
        ("beacons at end", |s| Some(s.beacons_final as f64)),
        ("entropy at end", |s| s.entropy_final),
    ];
    for (name, f) in rows {
        let vals: Vec<f64> = runs.iter().filter_map(f).collect();
        let defined = vals.len();
        match swarm_experiments::stats::finite_quartiles(vals) {
            Some([a, b, c]) => println!("  {name:<26}{a:>10.2}{b:>10.2}{c:>10.2}{defined:>8}"),
            None => println!(
                "  {name:<26}{:>10}{:>10}{:>10}{defined:>8}",
                "none", "none", "none"
            ),
        }
    }
    println!(
        "  lower bound (one way)     {}",
        fmt_opt(runs[0].lower_bound_s, " s")
    );
}

/// Write the output files of `outs` into `dir`, and `cfg` (the configuration of the first
/// run) as `config.toml`, so that `orchestrator render DIR` can draw the world.
pub fn write_outputs(dir: &Path, outs: &[RunOutput], cfg: &Config) -> Result<()> {
    let summaries: Vec<Summary> = outs.iter().map(|o| o.summary.clone()).collect();
    let trips: Vec<_> = outs.iter().map(|o| o.trips.as_slice()).collect();
    let traces: Vec<_> = outs.iter().map(|o| o.trace.as_slice()).collect();
    output::write_run_files(dir, &summaries, &trips, &traces, cfg.controller.legs)
        .with_context(|| format!("writing results into {}", dir.display()))?;
    write_config(dir, cfg)
}

/// Write `cfg` as `dir/config.toml` (what `orchestrator render DIR` reads to draw the world).
pub fn write_config(dir: &Path, cfg: &Config) -> Result<()> {
    let text = toml::to_string(cfg).context("serialising the configuration")?;
    std::fs::write(dir.join("config.toml"), text)
        .with_context(|| format!("writing {}", dir.join("config.toml").display()))
}

/// Where the trace of a run goes: streamed into `dir/name` while the run goes (so memory
/// does not grow with the trace) when there is an output directory and a trace; `None`
/// otherwise (the rows, if any, stay in memory).
fn trace_sink(
    dir: Option<&Path>,
    trace_every: u64,
    name: &str,
    legs: usize,
) -> Result<Option<Box<dyn swarm_engine::TraceSink>>> {
    let Some(dir) = dir.filter(|_| trace_every > 0) else {
        return Ok(None);
    };
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let path = dir.join(name);
    let w = output::TraceWriter::create(&path, legs)
        .with_context(|| format!("creating {}", path.display()))?;
    Ok(Some(Box::new(w)))
}

pub fn run(args: SimArgs) -> Result<()> {
    let mut cfg = args.common.load_config()?;
    match args.baseline.as_deref() {
        None => {}
        Some("random") => cfg = sim::random_baseline(&cfg),
        Some(other) => bail!("--baseline {other}: the only baseline is `random`"),
    }
    if args.runs == 0 {
        bail!("--runs must be at least 1");
    }
    if args.runs > MAX_RUNS {
        bail!(
            "--runs {}: at most {MAX_RUNS} runs in one command (every summary is kept for the \
             aggregate; use `orchestrator sweep` for larger batches)",
            args.runs
        );
    }
    swarm_experiments::sweep::check_jobs_flag(args.jobs)?;
    swarm_engine::config::check_seeds(cfg.run.seed, args.runs as u64)
        .map_err(|rule| anyhow::anyhow!("--runs {}: {rule}", args.runs))?;
    let trace_every = args.common.trace_every;
    cfg.check_trace(trace_every, args.runs as u64)
        .map_err(|rule| anyhow::anyhow!("--trace-every {trace_every}: {rule}"))?;
    let seeded = |i: u64| sim::seeded(&cfg, i);
    let keep_files = args.common.out.is_some();
    // [view hook] sim --view: serve the page, observe every step
    let view = match swarm_view::parse_addr(&args.view)? {
        Some(_) if args.runs > 1 => bail!("--view shows one run: drop --runs"),
        Some(addr) => {
            let pacing =
                swarm_view::Pacing::parse(&args.view.view_speed).context("--view-speed")?;
            let hub = std::sync::Arc::new(swarm_view::Hub::new(
                &seeded(0),
                swarm_view::Mode::Sim,
                pacing,
                args.view.view_fps,
                None,
            )?);
            swarm_view::serve(&hub, addr)?;
            Some(swarm_view::SimObserver::new(hub, args.view.waits()))
        }
        None => None,
    };
    let out_dir = args.common.out.as_deref();
    let outs: Vec<RunOutput> = if let Some(mut obs) = view {
        let sink = trace_sink(out_dir, trace_every, "trace.csv", cfg.controller.legs)?;
        vec![sim::run_observed_with(
            &seeded(0),
            trace_every,
            sink,
            |_| {},
            |ls| obs.after_step(ls),
        )
        .context("running the world")?]
    } else if args.runs == 1 {
        let c = seeded(0);
        let steps = c.steps();
        let bar = if steps.saturating_mul(c.swarm.agents as u64) > 20_000_000 {
            ProgressBar::new(steps)
        } else {
            ProgressBar::hidden()
        };
        bar.set_style(
            ProgressStyle::with_template("{bar:40} {pos}/{len} steps  eta {eta}")
                .unwrap_or(ProgressStyle::default_bar()),
        );
        let sink = trace_sink(out_dir, trace_every, "trace.csv", cfg.controller.legs)?;
        let o = sim::run_with(&c, trace_every, sink, |k| bar.set_position(k))
            .context("running the world")?;
        bar.finish_and_clear();
        vec![o]
    } else {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(args.jobs.unwrap_or(0))
            .build()
            .context("building the worker pool")?;
        let bar = ProgressBar::new(args.runs as u64);
        bar.set_style(
            ProgressStyle::with_template("{bar:40} {pos}/{len} runs  eta {eta}")
                .unwrap_or(ProgressStyle::default_bar()),
        );
        let outs: Result<Vec<RunOutput>> = pool.install(|| {
            (0..args.runs as u64)
                .into_par_iter()
                .map(|i| {
                    let c = seeded(i);
                    let name = format!("trace-{}.csv", c.run.seed);
                    let sink = trace_sink(out_dir, trace_every, &name, cfg.controller.legs)?;
                    let mut o = sim::run_with(&c, trace_every, sink, |_| {})
                        .with_context(|| format!("run with seed {}", c.run.seed))?;
                    if !keep_files {
                        // only the summaries are printed: do not hold every run's rows
                        o.trips = Vec::new();
                        o.trace = Vec::new();
                    }
                    bar.inc(1);
                    Ok(o)
                })
                .collect()
        });
        bar.finish_and_clear();
        outs?
    };
    if let Some(dir) = &args.common.out {
        write_outputs(dir, &outs, &seeded(0))?;
    }
    let summaries: Vec<Summary> = outs.iter().map(|o| o.summary.clone()).collect();
    if args.common.json {
        println!("{}", output::summary_json(&summaries));
    } else if summaries.len() == 1 {
        print_summary(&summaries[0]);
    } else {
        print_aggregate(&summaries);
    }
    Ok(())
}
