//! `orchestrator sweep STUDY`: run every job of a study file on the in-process engine, in
//! parallel, resumably, into `results/<study>/runs.csv` (one row per run).
//!
//! Files of a results directory:
//! - `runs.csv` — one row per run: `key` (the job's identity: a hash of its block name and
//!   whole configuration), the cell (`block, variant, world, model, baseline, seed`, one
//!   column per swept key), the summary metrics, the `commit` of the code that ran it, and
//!   the forager entropy series (`entropy_every_s`, `entropy_series`: `;`-separated values at
//!   t = 0, E, 2E, …; empty where no forager was out).
//! - `study.toml` — a copy of the study file (the report reads it).
//! - `sweep.json` — one entry per sweep session: commit, jobs run and skipped, wall time.
//! - `runs/…/seed-S/` — per-run files when the study keeps them.
//!
//! Resumption: rows are appended (one write and flush per finished run, from the main thread)
//! as runs finish; a restart reads the complete rows already there, skips their jobs, and at
//! the end rewrites the file in job order, so its content does not depend on `--jobs` or on
//! interruptions.

use crate::study::{describe, Job, Keep, Study};
use anyhow::{anyhow, bail, Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use std::collections::{HashMap, HashSet};
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use swarm_controller::seeding::{rng_for, Stream};
use swarm_engine::config::Config;
use swarm_engine::output;
use swarm_engine::sim::{self, Summary};
use swarm_engine::TraceRow;

/// The arguments of `orchestrator sweep`.
#[derive(Args, Debug)]
pub struct SweepArgs {
    /// The study file, e.g. experiments/5.3-parameters.toml.
    pub study: PathBuf,
    /// Results directory (default: results/STUDY, the study file's stem).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Runs in parallel (default: all cores; at most 1024).
    #[arg(long, value_name = "J")]
    pub jobs: Option<usize>,
    /// Run at most K seeds per cell (the first K of the study's; a later full sweep reuses
    /// them). Default: the study's (thesis) run counts.
    #[arg(long, value_name = "K")]
    pub runs: Option<u32>,
    /// Only these world models (comma-separated, e.g. particle); default: the study's.
    #[arg(long, value_name = "LIST", value_delimiter = ',')]
    pub models: Vec<String>,
    /// Delete the results directory's runs.csv, sweep.json and kept per-run files first and
    /// recompute everything.
    #[arg(long)]
    pub fresh: bool,
    /// Build and check every job, print the plan, run nothing.
    #[arg(long)]
    pub dry_run: bool,
}

/// The fixed leading columns of runs.csv.
const LEAD: &[&str] = &[
    "key", "block", "variant", "world", "model", "baseline", "seed",
];
/// The summary columns before the d_min columns.
const METRIC_COLS: &[&str] = &[
    "agents",
    "duration_s",
    "window_k0_s",
    "window_t_s",
    "trips",
    "trips_in_window",
    "first_food_time_s",
    "convergence_time_s",
    "nav_delay_all_s",
    "nav_delay_foragers_s",
    "beacons_final",
    "foragers_final",
    "entropy_final",
    "entropy_raw_final",
    "lower_bound_m",
    "lower_bound_s",
    "messages_sent",
    "messages_delivered",
    "forager_messages_sent",
    "forager_messages_delivered",
];
/// The columns after the d_min columns.
const TAIL_COLS: &[&str] = &[
    "missed_deadlines",
    "buffer_dropped",
    "beacon_moves_blocked",
    "commit",
    "entropy_every_s",
    "entropy_series",
];

/// The header of a study's runs.csv.
pub fn header(study: &Study) -> Vec<String> {
    let mut h: Vec<String> = LEAD.iter().map(|s| s.to_string()).collect();
    h.extend(study.axis_columns.iter().cloned());
    h.extend(METRIC_COLS.iter().map(|s| s.to_string()));
    for [n, m] in &study.dmin {
        h.push(format!("dmin_{n}_{m}_s"));
    }
    if study.events {
        h.extend(crate::study::EVENT_METRICS.iter().map(|s| s.to_string()));
    }
    if study.tours {
        h.extend(crate::study::TOUR_METRICS.iter().map(|s| s.to_string()));
    }
    if study.routes {
        h.extend(crate::study::ROUTE_METRICS.iter().map(|s| s.to_string()));
    }
    h.extend(TAIL_COLS.iter().map(|s| s.to_string()));
    h
}

fn opt(x: Option<f64>) -> String {
    x.map(|v| v.to_string()).unwrap_or_default()
}

/// The cell-describing columns of a job (those regenerated from the study).
fn lead_fields(job: &Job, study: &Study) -> HashMap<String, String> {
    let mut m = HashMap::new();
    m.insert("key".into(), job.key.clone());
    m.insert("block".into(), study.blocks[job.block].name.clone());
    m.insert("variant".into(), job.variant.clone().unwrap_or_default());
    m.insert("world".into(), job.world.clone());
    m.insert("model".into(), job.model.clone());
    m.insert(
        "baseline".into(),
        if job.baseline.is_some() {
            "random".into()
        } else {
            String::new()
        },
    );
    m.insert("seed".into(), job.seed.to_string());
    for (k, v) in &job.values {
        m.insert(k.clone(), v.clone());
    }
    m
}

/// The measured columns of a finished run.
fn metric_fields(
    s: &Summary,
    commit: &str,
    entropy: Option<(f64, &[Option<f64>])>,
) -> HashMap<String, String> {
    let mut m = HashMap::new();
    let mut put = |k: &str, v: String| {
        m.insert(k.to_string(), v);
    };
    put("agents", s.agents.to_string());
    put("duration_s", s.duration_s.to_string());
    put("window_k0_s", s.window_s[0].to_string());
    put("window_t_s", s.window_s[1].to_string());
    put("trips", s.trips.to_string());
    put("trips_in_window", s.trips_in_window.to_string());
    put("first_food_time_s", opt(s.first_food_time_s));
    put("convergence_time_s", opt(s.convergence_time_s));
    put("nav_delay_all_s", opt(s.nav_delay_all_s));
    put("nav_delay_foragers_s", opt(s.nav_delay_foragers_s));
    put("beacons_final", s.beacons_final.to_string());
    put("foragers_final", s.foragers_final.to_string());
    put("entropy_final", opt(s.entropy_final));
    put("entropy_raw_final", opt(s.entropy_raw_final));
    put("lower_bound_m", opt(s.lower_bound_m));
    put("lower_bound_s", opt(s.lower_bound_s));
    put("messages_sent", s.messages.sent().to_string());
    put("messages_delivered", s.messages.delivered().to_string());
    put("forager_messages_sent", s.messages.forager_sent.to_string());
    put(
        "forager_messages_delivered",
        s.messages.forager_delivered.to_string(),
    );
    for d in &s.dmin {
        put(&format!("dmin_{}_{}_s", d.n, d.m), opt(d.value_s));
    }
    if let Some(e) = s.events.first() {
        put("event_recovery_time_s", opt(e.recovery_time_s));
        put("event_delay_before_s", opt(e.delay_before_s));
        put("event_delay_after_s", opt(e.delay_after_s));
        put("event_trips_after", e.trips_after.to_string());
    }
    if let (Some(t), Some(w)) = (s.tours, s.tours_in_window) {
        put("tours", t.to_string());
        put("tours_in_window", w.to_string());
    }
    let route_total: u64 = s.route_occupancy.iter().sum();
    if route_total > 0 {
        put(
            "route_share",
            (s.route_occupancy[0] as f64 / route_total as f64).to_string(),
        );
    }
    put("missed_deadlines", s.counters.missed_deadlines.to_string());
    put("buffer_dropped", s.counters.buffer_dropped.to_string());
    put(
        "beacon_moves_blocked",
        s.counters.beacon_moves_blocked.to_string(),
    );
    put("commit", commit.to_string());
    if let Some((every, series)) = entropy {
        put("entropy_every_s", every.to_string());
        put(
            "entropy_series",
            series
                .iter()
                .map(|v| v.map(|x| format!("{x:.6}")).unwrap_or_default())
                .collect::<Vec<_>>()
                .join(";"),
        );
    }
    m
}

/// One CSV line (with its newline) of `fields` in `header` order.
pub fn csv_line(header: &[String], fields: &HashMap<String, String>) -> Result<Vec<u8>> {
    let mut w = csv::WriterBuilder::new()
        .terminator(csv::Terminator::Any(b'\n'))
        .from_writer(Vec::new());
    w.write_record(
        header
            .iter()
            .map(|h| fields.get(h).map(|s| s.as_str()).unwrap_or("")),
    )?;
    w.into_inner().map_err(|e| anyhow!("csv: {e}"))
}

/// The complete rows of a runs.csv (by column name); a last line without its newline (an
/// interrupted write) and rows with the wrong number of fields are ignored.
pub fn read_rows(path: &Path) -> Result<(Vec<HashMap<String, String>>, usize)> {
    let text = match std::fs::read(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok((Vec::new(), 0)),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    let complete = match text.iter().rposition(|&b| b == b'\n') {
        Some(i) => &text[..=i],
        None => &text[..0],
    };
    let partial = usize::from(complete.len() < text.len());
    let mut rd = csv::ReaderBuilder::new()
        .flexible(true)
        .from_reader(complete);
    let headers: Vec<String> = match rd.headers() {
        Ok(h) => h.iter().map(String::from).collect(),
        Err(_) => return Ok((Vec::new(), partial)),
    };
    let mut rows = Vec::new();
    let mut bad = partial;
    for rec in rd.records() {
        let Ok(rec) = rec else {
            bad += 1;
            continue;
        };
        if rec.len() != headers.len() || rec.get(0).is_none_or(|k| k.is_empty()) {
            bad += 1;
            continue;
        }
        rows.push(
            headers
                .iter()
                .cloned()
                .zip(rec.iter().map(String::from))
                .collect(),
        );
    }
    Ok((rows, bad))
}

/// The commit of the code (`git rev-parse HEAD` in the source tree, `+dirty` when tracked
/// code, configs or experiments differ from it), or "unknown".
pub fn code_commit() -> String {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let dir = if dir.exists() {
        dir
    } else {
        PathBuf::from(".")
    };
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .arg("-C")
            .arg(&dir)
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    let Some(head) = git(&["rev-parse", "HEAD"]) else {
        return "unknown".into();
    };
    let dirty = git(&[
        "status",
        "--porcelain",
        "--untracked-files=no",
        "--",
        "crates",
        "apps",
        "configs",
        "experiments",
        "Cargo.toml",
        "Cargo.lock",
    ])
    .is_some_and(|s| !s.is_empty());
    if dirty {
        format!("{head}+dirty")
    } else {
        head
    }
}

/// The normalised forager entropy at every snapshot of `trace` whose step is a multiple of
/// `every_steps` (t = 0, E, 2E, …, T). S_max is cached per forager count (it depends only on
/// the run seed and the count, exactly as in the run summary).
pub fn entropy_series(cfg: &Config, trace: &[TraceRow], every_steps: u64) -> Vec<Option<f64>> {
    let geo = cfg.geometry();
    let tau = cfg.run.tau;
    let steps = cfg.steps();
    let mut cache: HashMap<usize, f64> = HashMap::new();
    let mut out = Vec::new();
    let mut i = 0;
    let mut k = 0;
    while k <= steps {
        let t = k as f64 * tau;
        while i < trace.len() && trace[i].time_s < t - 1e-9 {
            i += 1;
        }
        let mut pts = Vec::new();
        while i < trace.len() && (trace[i].time_s - t).abs() < 1e-9 {
            let r = &trace[i];
            if !r.dead && !r.snap.state.is_beacon() {
                pts.push([r.pos.x, r.pos.y]);
            }
            i += 1;
        }
        let v = if pts.is_empty() || pts.len() > cfg.metrics.entropy_max_agents as usize {
            None
        } else {
            let n = pts.len();
            let s_max = *cache.entry(n).or_insert_with(|| {
                let mut rng = rng_for(cfg.run.seed, Stream::Metrics, n as u64, 0);
                swarm_metrics::max_random_entropy(
                    n,
                    cfg.metrics.entropy_samples as usize,
                    cfg.metrics.robot_diameter,
                    &mut rng,
                    |r| {
                        let p = geo.sample_free(r);
                        [p.x, p.y]
                    },
                )
            });
            let s = swarm_metrics::social_entropy(&pts, cfg.metrics.robot_diameter);
            swarm_metrics::normalised_entropy(s, s_max)
        };
        out.push(v);
        k += every_steps;
    }
    out
}

/// A safe path segment.
fn slug(s: &str) -> String {
    let s: String = s
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "._=-".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.is_empty() {
        "default".into()
    } else {
        s
    }
}

/// Where a job keeps its per-run files.
pub fn run_dir(out: &Path, study: &Study, job: &Job) -> PathBuf {
    let mut cell: Vec<String> = Vec::new();
    if let Some(v) = &job.variant {
        cell.push(v.clone());
    }
    for (k, v) in &job.values {
        let short = k.rsplit('.').next().unwrap_or(k);
        cell.push(format!("{short}={v}"));
    }
    out.join("runs")
        .join(slug(&study.blocks[job.block].name))
        .join(slug(&format!("{}-{}", job.world, job.model)))
        .join(slug(&cell.join("_")))
        .join(format!("seed-{}", job.seed))
}

/// What a worker needs besides the job.
struct Exec<'a> {
    study: &'a Study,
    out: &'a Path,
    commit: String,
    keep: Vec<Keep>,
}

impl Exec<'_> {
    fn run(&self, job: &Job) -> Result<HashMap<String, String>> {
        let cfg = &job.cfg;
        let keep_files = self.study.keeps_files(job.seed_index);
        let keep_trace = keep_files && self.keep.contains(&Keep::Trace);
        let trace_every = self.study.trace_every(cfg, job.seed_index);
        let entropy_steps = self.study.entropy_steps(cfg);
        let o = sim::run(cfg, trace_every, |_| {});
        let series = entropy_steps.map(|e| entropy_series(cfg, &o.trace, e));
        if keep_files {
            let dir = run_dir(self.out, self.study, job);
            std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
            let w = |name: &str, text: String| {
                std::fs::write(dir.join(name), text)
                    .with_context(|| format!("writing {}", dir.join(name).display()))
            };
            w(
                "config.toml",
                toml::to_string(cfg).context("serialising the configuration")?,
            )?;
            if self.keep.contains(&Keep::Summary) {
                w(
                    "summary.json",
                    output::summary_json(std::slice::from_ref(&o.summary)),
                )?;
            }
            if self.keep.contains(&Keep::Trips) {
                w("trips.csv", output::trips_csv(&o.trips))?;
            }
            if keep_trace {
                let tau = cfg.run.tau;
                let k = self.study.keep_trace_steps();
                let rows: Vec<TraceRow> = o
                    .trace
                    .iter()
                    .filter(|r| ((r.time_s / tau).round() as u64).is_multiple_of(k))
                    .copied()
                    .collect();
                w("trace.csv", output::trace_csv(&rows, cfg.controller.legs))?;
            }
        }
        let every_s = entropy_steps.map(|e| e as f64 * cfg.run.tau);
        let mut fields = lead_fields(job, self.study);
        fields.extend(metric_fields(
            &o.summary,
            &self.commit,
            every_s.zip(series.as_deref()),
        ));
        Ok(fields)
    }
}

/// One sweep session, appended to sweep.json.
#[derive(serde::Serialize, serde::Deserialize, Clone, Debug)]
pub struct Session {
    /// When the session started (Unix time, s).
    pub started_unix_s: u64,
    /// The code's commit (`+dirty` when the tree differs from it).
    pub commit: String,
    /// Runs in parallel.
    pub threads: usize,
    /// `--runs`: at most that many seeds per cell (`None`: the study's counts).
    pub runs_cap: Option<u32>,
    /// `--models`: the world models selected (empty: the study's).
    pub models: Vec<String>,
    /// Jobs in the whole study.
    pub jobs_in_study: usize,
    /// Jobs selected by `--runs` and `--models`.
    pub jobs_selected: usize,
    /// Selected jobs already in runs.csv.
    pub jobs_already_done: usize,
    /// Jobs run in this session.
    pub jobs_run: usize,
    /// Wall-clock time of the session (s).
    pub wall_s: f64,
    /// Whether every job to run ran without error.
    pub completed: bool,
}

/// sweep.json.
#[derive(serde::Serialize, serde::Deserialize, Default, Debug)]
pub struct SweepLog {
    /// The study file's path.
    pub study: String,
    /// Every session, in order.
    pub sessions: Vec<Session>,
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming into {}", path.display()))
}

fn write_sweep_log(out: &Path, study: &Study, session: Session) -> Result<()> {
    let p = out.join("sweep.json");
    let mut log: SweepLog = swarm_engine::config::read_input(&p)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default();
    log.study = study.path.display().to_string();
    log.sessions.push(session);
    write_atomic(&p, serde_json::to_string_pretty(&log)?.as_bytes())
}

/// Rows in final order: the study's jobs in job order, then rows of world models this
/// session did not select (kept as they are).
fn final_text(
    header: &[String],
    study: &Study,
    done: &HashMap<String, HashMap<String, String>>,
    others: &[HashMap<String, String>],
) -> Result<Vec<u8>> {
    let mut text = csv_line(
        header,
        &header.iter().map(|h| (h.clone(), h.clone())).collect(),
    )?;
    for j in &study.jobs {
        if let Some(row) = done.get(&j.key) {
            let mut row = row.clone();
            row.extend(lead_fields(j, study));
            text.extend(csv_line(header, &row)?);
        }
    }
    for row in others {
        text.extend(csv_line(header, row)?);
    }
    Ok(text)
}

/// `--fresh`: delete runs.csv, sweep.json and the kept per-run files in `out`.
fn remove_results(out: &Path) {
    for f in ["runs.csv", "sweep.json"] {
        let _ = std::fs::remove_file(out.join(f));
    }
    let _ = std::fs::remove_dir_all(out.join("runs"));
}

/// The jobs of `selected` still to run.
fn todo_jobs<'a>(
    study: &'a Study,
    selected: &[usize],
    done: &HashMap<String, HashMap<String, String>>,
    out: &Path,
) -> Vec<&'a Job> {
    // A job is done when its row is there and, if the study keeps its files, they are too
    // (so adding `keep` to a study re-runs just the jobs whose files are wanted).
    let keeps = |j: &Job| study.keeps_files(j.seed_index);
    selected
        .iter()
        .map(|&i| &study.jobs[i])
        .filter(|j| {
            !done.contains_key(&j.key)
                || (keeps(j) && !run_dir(out, study, j).join("config.toml").exists())
        })
        .collect()
}

/// The commit the rows are marked with ([`code_commit`]), with a warning when it is dirty.
fn sweep_commit() -> String {
    let commit = code_commit();
    if let Some(head) = commit.strip_suffix("+dirty") {
        eprintln!(
            "warning: the code, configs or studies differ from commit {head}; rows are marked \
             `+dirty`"
        );
    }
    commit
}

/// The Unix time (s) `wall` seconds ago: when the session started.
fn started_unix_s(wall: f64) -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
        .saturating_sub(wall as u64)
}

/// The rows of an existing runs.csv, sorted against the study.
struct Sorted {
    /// Rows of jobs of the study, by job key.
    done: HashMap<String, HashMap<String, String>>,
    /// Rows of world models this session did not select (kept as they are).
    others: Vec<HashMap<String, String>>,
    /// Rows that match no job of the study as it is now.
    stale: Vec<HashMap<String, String>>,
}

/// Sort `rows` into done, others and stale (`models_chosen`: `--models` was given).
fn sort_rows(rows: Vec<HashMap<String, String>>, study: &Study, models_chosen: bool) -> Sorted {
    let keys: HashSet<&str> = study.jobs.iter().map(|j| j.key.as_str()).collect();
    let models: HashSet<&str> = study.jobs.iter().map(|j| j.model.as_str()).collect();
    let mut done: HashMap<String, HashMap<String, String>> = HashMap::new();
    let mut others = Vec::new();
    let mut stale = Vec::new();
    for r in rows {
        let key = r.get("key").cloned().unwrap_or_default();
        let model = r.get("model").cloned().unwrap_or_default();
        if keys.contains(key.as_str()) {
            done.insert(key, r);
        } else if !models.contains(model.as_str()) && models_chosen {
            others.push(r);
        } else {
            stale.push(r);
        }
    }
    Sorted {
        done,
        others,
        stale,
    }
}

/// `--dry-run`: the cells and jobs of every block.
fn print_plan(study: &Study) {
    for (bi, b) in study.blocks.iter().enumerate() {
        let n = study.jobs.iter().filter(|j| j.block == bi).count();
        let cells: HashSet<(usize, &str, &str)> = study
            .jobs
            .iter()
            .filter(|j| j.block == bi)
            .map(|j| (j.cell, j.world.as_str(), j.model.as_str()))
            .collect();
        eprintln!("  grid `{}`: {} cells, {} jobs", b.name, cells.len(), n);
    }
}

/// Append the `stale` rows of `runs_path` to runs.stale.csv in `out` (with a header of
/// their columns), and say so.
fn move_stale(out: &Path, runs_path: &Path, stale: &[HashMap<String, String>]) -> Result<()> {
    let stale_path = out.join("runs.stale.csv");
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&stale_path)?;
    let sh: Vec<String> = stale[0].keys().cloned().collect();
    let mut sh = sh;
    sh.sort();
    f.write_all(&csv_line(
        &sh,
        &sh.iter().map(|h| (h.clone(), h.clone())).collect(),
    )?)?;
    for r in stale {
        f.write_all(&csv_line(&sh, r)?)?;
    }
    eprintln!(
        "warning: {} rows of {} match no job of the study as it is now (its file or a base \
         configuration changed); moved to {}",
        stale.len(),
        runs_path.display(),
        stale_path.display()
    );
    Ok(())
}

/// The jobs a session runs and where their rows go.
struct Todo<'a> {
    jobs: &'a [&'a Job],
    header: &'a [String],
    /// runs.csv, appended to as runs finish.
    runs_path: &'a Path,
    /// `--jobs` (None or 0: all cores).
    threads: Option<usize>,
}

/// What a session's runs came to.
struct Ran {
    threads: usize,
    ran: usize,
    /// The first failed job or row write (the session stops there).
    first_err: Option<anyhow::Error>,
}

/// Run the jobs of `todo` in parallel, appending each finished run's row to runs.csv (from
/// this thread) and into `done`.
fn run_todo(
    exec: &Exec,
    todo: &Todo,
    done: &mut HashMap<String, HashMap<String, String>>,
) -> Result<Ran> {
    let Todo {
        jobs: todo,
        header,
        runs_path,
        threads,
    } = *todo;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.unwrap_or(0))
        .build()
        .context("building the worker pool")?;
    let threads = pool.current_num_threads();
    let bar = ProgressBar::new(todo.len() as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} {bar:40} {pos}/{len} runs  {per_sec}  eta {eta}",
        )
        .unwrap_or(ProgressStyle::default_bar()),
    );
    let mut file = std::fs::OpenOptions::new()
        .append(true)
        .open(runs_path)
        .with_context(|| format!("opening {}", runs_path.display()))?;
    let stop = AtomicBool::new(false);
    let mut first_err: Option<anyhow::Error> = None;
    let mut ran = 0usize;
    let (tx, rx) = std::sync::mpsc::channel::<(usize, Result<HashMap<String, String>>)>();
    std::thread::scope(|s| {
        let stop = &stop;
        s.spawn(move || {
            pool.install(|| {
                todo.par_iter()
                    .enumerate()
                    .for_each_with(tx, |tx, (i, job)| {
                        if stop.load(Ordering::Relaxed) {
                            return;
                        }
                        let r = exec
                            .run(job)
                            .with_context(|| format!("job {}", describe(job)));
                        let _ = tx.send((i, r));
                    })
            })
        });
        for (i, r) in rx {
            match r.and_then(|fields| {
                let line = csv_line(header, &fields)?;
                file.write_all(&line)?;
                file.flush()?;
                Ok(fields)
            }) {
                Ok(fields) => {
                    done.insert(todo[i].key.clone(), fields);
                    ran += 1;
                    bar.inc(1);
                }
                Err(e) => {
                    stop.store(true, Ordering::Relaxed);
                    if first_err.is_none() {
                        first_err = Some(e);
                    }
                }
            }
        }
    });
    bar.finish_and_clear();
    Ok(Ran {
        threads,
        ran,
        first_err,
    })
}

/// Run the study's jobs not yet in runs.csv, appending each result as it completes.
pub fn run(args: SweepArgs) -> Result<()> {
    let t0 = std::time::Instant::now();
    if args.runs == Some(0) {
        bail!("--runs must be at least 1");
    }
    check_jobs_flag(args.jobs)?;
    let study = Study::load(&args.study, &args.models)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| Path::new("results").join(&study.name));
    let header = header(&study);
    let selected: Vec<usize> = (0..study.jobs.len())
        .filter(|&i| args.runs.is_none_or(|k| study.jobs[i].seed_index < k))
        .collect();
    let runs_path = out.join("runs.csv");
    if args.fresh && !args.dry_run {
        remove_results(&out);
    }
    let (rows, bad) = read_rows(&runs_path)?;
    let Sorted {
        mut done,
        others,
        stale,
    } = sort_rows(rows, &study, !args.models.is_empty());
    let todo = todo_jobs(&study, &selected, &done, &out);
    let already = selected.len() - todo.len();
    let blocks = study.blocks.len();
    eprintln!(
        "{}: {} blocks, {} jobs in the study; {} selected{}, {} already in {}, {} to run",
        study.path.display(),
        blocks,
        study.jobs.len(),
        selected.len(),
        args.runs
            .map(|k| format!(" (--runs {k})"))
            .unwrap_or_default(),
        already,
        runs_path.display(),
        todo.len()
    );
    if args.dry_run {
        print_plan(&study);
        return Ok(());
    }
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    std::fs::copy(&args.study, out.join("study.toml"))
        .with_context(|| format!("copying the study into {}", out.display()))?;
    if !stale.is_empty() {
        move_stale(&out, &runs_path, &stale)?;
    }
    if bad > 0 {
        eprintln!(
            "note: {bad} incomplete row(s) in {} (an interrupted write) will be recomputed",
            runs_path.display()
        );
    }
    // A clean file with the current header before appending.
    write_atomic(&runs_path, &final_text(&header, &study, &done, &others)?)?;

    let commit = sweep_commit();
    let exec = Exec {
        study: &study,
        out: &out,
        commit: commit.clone(),
        keep: study.file.keep.clone(),
    };
    let Ran {
        threads,
        ran,
        first_err,
    } = run_todo(
        &exec,
        &Todo {
            jobs: &todo,
            header: &header,
            runs_path: &runs_path,
            threads: args.jobs,
        },
        &mut done,
    )?;
    let completed = first_err.is_none();
    if completed {
        write_atomic(&runs_path, &final_text(&header, &study, &done, &others)?)?;
    }
    let wall = t0.elapsed().as_secs_f64();
    write_sweep_log(
        &out,
        &study,
        Session {
            started_unix_s: started_unix_s(wall),
            commit,
            threads,
            runs_cap: args.runs,
            models: args.models.clone(),
            jobs_in_study: study.jobs.len(),
            jobs_selected: selected.len(),
            jobs_already_done: already,
            jobs_run: ran,
            wall_s: wall,
            completed,
        },
    )?;
    if let Some(e) = first_err {
        return Err(e);
    }
    eprintln!(
        "ran {ran} runs in {wall:.1} s on {threads} threads ({already} were already done); rows in {}",
        runs_path.display()
    );
    Ok(())
}

/// The most worker threads `--jobs` may ask for.
pub const MAX_JOBS: usize = 1024;

/// Refuse a `--jobs` above [`MAX_JOBS`] (0 or absent = all cores).
pub fn check_jobs_flag(jobs: Option<usize>) -> Result<()> {
    match jobs {
        Some(j) if j > MAX_JOBS => bail!(
            "--jobs {j}: at most {MAX_JOBS} worker threads (default: one per core, {})",
            std::thread::available_parallelism().map_or(1, |n| n.get())
        ),
        _ => Ok(()),
    }
}
