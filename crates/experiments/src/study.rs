//! Study files (`experiments/*.toml`): a grid of parameters × worlds × world models × seeds
//! on one base configuration, and the plan of jobs it expands to.
//!
//! The format is documented in the header of every file under `experiments/` and in
//! `docs/guide/experiments.md`. In short:
//!
//! ```toml
//! title = "…"                 # for the report
//! thesis = "5.3"              # the thesis section it reproduces (optional)
//! description = "…"           # optional, copied into the report
//! base = "../configs/symmetric.toml"   # run configuration, relative to this file
//! worlds = ["../configs/symmetric.toml", "../configs/no-obstacle.toml"]  # optional: each
//!                             # file's [world] table replaces the base's [world]
//! models = ["particle"]       # optional world.model values (default: the base's)
//! runs = 50                   # seeds per cell, or per model: { particle = 50, elisa3 = 10 }
//! seed0 = 1                   # seeds seed0 … seed0 + runs − 1
//! duration = 300.0            # run.duration (s)
//! metric_window = [150.0, 300.0]   # optional run.metric_window (default: second half)
//! set = { "metrics.dmin" = [[2, 20], [3, 20]] }  # optional overrides for every job
//! random_baseline = true      # optional: add random-swarm jobs (ε = 1, no beacons) for
//!                             # every world × model × N of the study, drawn as reference
//! reference = "reference"     # optional: a block whose median is drawn in every figure
//! entropy_every = 10.0        # optional: keep the forager entropy every that many seconds
//! keep = ["summary", "trips", "trace"]  # optional per-run files under runs/
//! keep_runs = 1               # optional: keep files of the first K seeds of each cell only
//! trace_every = 10            # optional: steps between kept trace snapshots (default 10)
//! metrics = ["nav_delay_all_s"]   # what the report plots (see METRICS)
//!
//! [[grid]]                    # blocks are concatenated; within a block: cartesian product
//! name = "eps-rho_w"
//! title = "ε × ρ_w"           # optional
//! set = { "swarm.agents" = 101 }   # optional overrides for the block
//! axes = [
//!   { key = "controller.epsilon", values = [0, 0.001, 0.01, 0.125, 0.25], label = "ε" },
//!   { key = ["radio.sigma_w", "radio.sigma_v"], values = [0.1, 1] },  # keys set together
//! ]
//! variants = [ { name = "Switch", set = { "controller.switching" = true } } ]  # optional
//! variant_label = "extension" # optional axis label of the variants
//! baseline = "random"         # optional: every job of the block is a random swarm
//! runs = 12                   # optional: overrides the study's runs for this block
//! ```

use anyhow::{anyhow, bail, Context, Result};
use serde::Deserialize;
use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};
use swarm_engine::config::{apply_set, Config, WorldModel};
use swarm_engine::sim;

/// Seeds per cell: one count, or one per world model.
#[derive(Clone, Debug, Deserialize)]
#[serde(untagged)]
pub enum Runs {
    /// The same count for every world model.
    All(u32),
    /// A count per world model name (`{ particle = 50, elisa3 = 10 }`).
    PerModel(BTreeMap<String, u32>),
}

impl Runs {
    fn for_model(&self, model: &str) -> Option<u32> {
        match self {
            Runs::All(n) => Some(*n),
            Runs::PerModel(m) => m.get(model).copied(),
        }
    }

    /// The largest count (0 for an empty table): the batch that reaches the highest seed.
    fn most(&self) -> u32 {
        match self {
            Runs::All(n) => *n,
            Runs::PerModel(m) => m.values().copied().max().unwrap_or(0),
        }
    }
}

/// One key or several keys set to the same value.
#[derive(Clone, Debug, Deserialize)]
#[serde(untagged)]
pub enum Keys {
    /// A single key.
    One(String),
    /// Several keys, all set to the same value.
    Many(Vec<String>),
}

impl Keys {
    /// The keys, in order.
    pub fn list(&self) -> Vec<String> {
        match self {
            Keys::One(k) => vec![k.clone()],
            Keys::Many(v) => v.clone(),
        }
    }
}

/// A swept configuration key (or keys) and its values.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Axis {
    /// The configuration key(s) swept, dotted (`controller.epsilon`).
    pub key: Keys,
    /// The values the key(s) take.
    pub values: Vec<toml::Value>,
    /// Axis label in figures (default: a known symbol, else the key).
    pub label: Option<String>,
    /// Unit in figures (default: a known unit, else none).
    pub unit: Option<String>,
}

impl Axis {
    /// The first key: the column the report reads.
    pub fn column(&self) -> String {
        self.key.list()[0].clone()
    }
    /// The axis label in figures.
    pub fn label(&self) -> String {
        self.label
            .clone()
            .unwrap_or_else(|| key_symbol(&self.column()).to_string())
    }
    /// The axis unit in figures, if any.
    pub fn unit(&self) -> Option<String> {
        self.unit
            .clone()
            .or_else(|| key_unit(&self.column()).map(String::from))
    }
    /// The values as the text written into `runs.csv`.
    pub fn value_texts(&self) -> Vec<String> {
        self.values.iter().map(value_text).collect()
    }
}

/// A named set of overrides (one value of the block's "variant" axis).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Variant {
    /// The variant's name (its value on the variant axis).
    pub name: String,
    /// The overrides it applies (dotted keys).
    #[serde(default)]
    pub set: toml::Table,
}

/// What every job of a block is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Baseline {
    /// Every agent a random-walking forager (ε = 1, no beacons): thesis 5.2.1.
    Random,
}

/// A `[[grid]]` block.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Block {
    /// The block's name (in runs.csv and the report).
    pub name: String,
    /// Its title in the report (default: the name).
    pub title: Option<String>,
    /// The swept axes (their cartesian product).
    #[serde(default)]
    pub axes: Vec<Axis>,
    /// Named override sets, one more axis of the product.
    #[serde(default)]
    pub variants: Vec<Variant>,
    /// Axis label of the variants in figures.
    pub variant_label: Option<String>,
    /// Overrides for every job of the block.
    #[serde(default)]
    pub set: toml::Table,
    /// `Some`: every job of the block is a baseline.
    pub baseline: Option<Baseline>,
    /// Seeds per cell, overriding the study's `runs`.
    pub runs: Option<Runs>,
}

/// Per-run files a study may keep.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Keep {
    /// `summary.json`.
    Summary,
    /// `trips.csv`.
    Trips,
    /// `trace.csv` (snapshots every `trace_every` steps).
    Trace,
}

/// A study file as written.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudyFile {
    /// The study's title (for the report).
    pub title: String,
    /// The thesis section it reproduces.
    pub thesis: Option<String>,
    /// A description copied into the report.
    pub description: Option<String>,
    /// The base run configuration, relative to the study file.
    pub base: PathBuf,
    /// World files: each one's `[world]` replaces the base's (empty: the base's world only).
    #[serde(default)]
    pub worlds: Vec<PathBuf>,
    /// `world.model` values to run (empty: the base's).
    #[serde(default)]
    pub models: Vec<String>,
    /// Seeds per cell.
    pub runs: Runs,
    /// The first seed: seeds run seed0 … seed0 + runs − 1.
    #[serde(default = "one")]
    pub seed0: u64,
    /// `run.duration` of every job (s).
    pub duration: f64,
    /// `run.metric_window` [k0, T] of every job (s; default: the second half).
    pub metric_window: Option<[f64; 2]>,
    /// Overrides for every job.
    #[serde(default)]
    pub set: toml::Table,
    /// Add random-swarm jobs for every world × model × N of the study.
    #[serde(default)]
    pub random_baseline: bool,
    /// A block whose median is drawn in every figure.
    pub reference: Option<String>,
    /// Keep the forager entropy every that many seconds.
    pub entropy_every: Option<f64>,
    /// Per-run files to keep under runs/.
    #[serde(default)]
    pub keep: Vec<Keep>,
    /// Keep per-run files of the first K seeds of each cell only.
    pub keep_runs: Option<u32>,
    /// Steps between kept trace snapshots (default 10).
    pub trace_every: Option<u64>,
    /// The metrics the report plots (default: `nav_delay_all_s`).
    #[serde(default = "default_metrics")]
    pub metrics: Vec<String>,
    /// The `[[grid]]` blocks, concatenated.
    #[serde(default)]
    pub grid: Vec<Block>,
}

fn one() -> u64 {
    1
}
fn default_metrics() -> Vec<String> {
    vec!["nav_delay_all_s".into()]
}

/// The most jobs a study may expand to (13 × the largest study of `experiments/`, 7 500
/// jobs): each job holds its configuration in memory (≈ 1–10 kB), so the list stays below
/// ≈ 1 GB, and at ≈ 0.1–1 s a run it is already a day or more of CPU time. The count is
/// computed with checked arithmetic before anything is expanded, also for `--dry-run`.
pub const MAX_STUDY_JOBS: u64 = 100_000;

/// The most point pairs the entropy series of one job may visit (10 × the single-entropy
/// limit [`swarm_engine::config::limits::MAX_ENTROPY_PAIRS`]: S_max is computed once per
/// distinct forager count of the series).
pub const MAX_SERIES_ENTROPY_PAIRS: u128 = 10 * swarm_engine::config::limits::MAX_ENTROPY_PAIRS;

/// The name of the synthetic block holding the random-swarm reference jobs.
pub const RANDOM_BLOCK: &str = "random-baseline";

/// Metrics a study may ask the report to plot (plus `dmin_<n>_<m>_s`).
pub const METRICS: &[(&str, &str, bool)] = &[
    // (column, label, log scale)
    ("nav_delay_all_s", "navigation delay, all agents (s)", true),
    (
        "nav_delay_foragers_s",
        "navigation delay, foragers (s)",
        true,
    ),
    ("trips_in_window", "trips in the window", false),
    ("first_food_time_s", "first food found (s)", false),
    ("convergence_time_s", "convergence time S→T→S (s)", false),
    ("beacons_final", "beacons at the end", false),
    (
        "entropy_final",
        "normalised forager entropy at the end",
        false,
    ),
    ("messages_sent", "radio messages sent", true),
    ("messages_delivered", "radio messages delivered", true),
    ("forager_messages_sent", "forager messages sent", true),
    (
        "forager_messages_delivered",
        "forager messages delivered",
        true,
    ),
    // dynamic worlds: the first `[[events]]` entry's metrics (swarm_engine::dynamics)
    (
        "event_recovery_time_s",
        "recovery time after the event (s)",
        false,
    ),
    (
        "event_delay_before_s",
        "forager delay in the window before the event (s)",
        true,
    ),
    (
        "event_delay_after_s",
        "forager delay in the window after the event (s)",
        true,
    ),
    (
        "event_trips_after",
        "trips in the window after the event",
        false,
    ),
    // tours between waypoints (K > 2 regions)
    ("tours", "tours completed", false),
    ("tours_in_window", "tours completed in the window", false),
    // route occupancy (`metrics.routes`): the first rectangle's share of the forager-steps
    (
        "route_share",
        "share of route forager-steps on the first route",
        false,
    ),
];

/// The runs.csv columns of a study with events (a subset of [`METRICS`]).
pub const EVENT_METRICS: &[&str] = &[
    "event_recovery_time_s",
    "event_delay_before_s",
    "event_delay_after_s",
    "event_trips_after",
];

/// The runs.csv columns of a study with a tour of more than two regions (a subset of
/// [`METRICS`]).
pub const TOUR_METRICS: &[&str] = &["tours", "tours_in_window"];

/// The runs.csv columns of a study with `metrics.routes` (a subset of [`METRICS`]).
pub const ROUTE_METRICS: &[&str] = &["route_share"];

/// Figure label and log-scale flag of a metric column.
pub fn metric_label(col: &str) -> (String, bool) {
    if let Some((_, l, log)) = METRICS.iter().find(|(c, _, _)| *c == col) {
        return (l.to_string(), *log);
    }
    if let Some((n, m)) = parse_dmin_column(col) {
        return (format!("d_min({n}, {m}) (s)"), true);
    }
    (col.to_string(), false)
}

/// `dmin_2_20_s` → (2, 20).
pub fn parse_dmin_column(col: &str) -> Option<(u32, u32)> {
    let rest = col.strip_prefix("dmin_")?.strip_suffix("_s")?;
    let (n, m) = rest.split_once('_')?;
    Some((n.parse().ok()?, m.parse().ok()?))
}

/// A short symbol for well-known keys.
pub fn key_symbol(key: &str) -> &str {
    match key {
        "controller.epsilon" => "ε",
        "controller.rho_w" => "ρ_w",
        "controller.rho_v" => "ρ_v",
        "controller.lambda" => "λ",
        "swarm.agents" => "N",
        "radio.n_buf" => "n_buf",
        "radio.sigma_w" => "σ_ω",
        "radio.sigma_v" => "σ_v",
        "radio.range" => "δ",
        "failures.n_off" => "n_off",
        "failures.tau_off" => "τ_off",
        "controller.v0" => "v0",
        _ => key,
    }
}

fn key_unit(key: &str) -> Option<&'static str> {
    match key {
        "radio.sigma_v" => Some("rad"),
        "radio.range" => Some("m"),
        "failures.tau_off" => Some("s"),
        "controller.v0" => Some("m/s"),
        _ => None,
    }
}

/// A TOML value as text (strings unquoted).
pub fn value_text(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// Flatten `{controller = {switching = true}}` and `{"controller.switching" = true}` alike
/// into `[("controller.switching", true)]`.
fn flatten(prefix: &str, t: &toml::Table, out: &mut Vec<(String, toml::Value)>) {
    for (k, v) in t {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Table(inner) => flatten(&key, inner, out),
            other => out.push((key, other.clone())),
        }
    }
}

fn flat(t: &toml::Table) -> Vec<(String, toml::Value)> {
    let mut out = Vec::new();
    flatten("", t, &mut out);
    out
}

/// One run of a study.
#[derive(Clone, Debug)]
pub struct Job {
    /// Index of the block in [`Study::blocks`].
    pub block: usize,
    /// Index of the cell within the block and (world, model): the order of figures.
    pub cell: usize,
    /// The variant's name (`None`: the block has none).
    pub variant: Option<String>,
    /// Axis column → value text.
    pub values: Vec<(String, String)>,
    /// The world's name (world.name, else the world file's stem).
    pub world: String,
    /// The world model (`particle`, `elisa3`).
    pub model: String,
    /// `Some`: a baseline job.
    pub baseline: Option<Baseline>,
    /// The run seed.
    pub seed: u64,
    /// 0 for the first seed of the cell, 1 for the next, …
    pub seed_index: u32,
    /// The job's complete, validated run configuration.
    pub cfg: Config,
    /// Stable identity: a hash of the block name and the whole configuration.
    pub key: String,
}

/// A parsed, checked study: its blocks (with the synthetic random-baseline block last when
/// asked) and every job at the thesis's run counts.
#[derive(Clone, Debug)]
pub struct Study {
    /// The study file.
    pub path: PathBuf,
    /// The study's name: the file's stem.
    pub name: String,
    /// The file as parsed.
    pub file: StudyFile,
    /// The blocks, the synthetic random-baseline block last when asked.
    pub blocks: Vec<Block>,
    /// Every job, at the study's run counts.
    pub jobs: Vec<Job>,
    /// Axis columns of runs.csv, in order of first appearance.
    pub axis_columns: Vec<String>,
    /// d_min (n, m) pairs over all jobs, in order of first appearance.
    pub dmin: Vec<[u32; 2]>,
    /// Some job has `[[events]]` (dynamic worlds): runs.csv gets the first event's metrics
    /// ([`EVENT_METRICS`]).
    pub events: bool,
    /// Some job is a tour of more than two regions (`world.waypoints`): runs.csv gets
    /// [`TOUR_METRICS`].
    pub tours: bool,
    /// Some job counts route occupancy (`metrics.routes`): runs.csv gets [`ROUTE_METRICS`].
    pub routes: bool,
}

/// FNV-1a, 64 bit: a stable, dependency-free hash for job keys.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

fn model_name(m: WorldModel) -> &'static str {
    match m {
        WorldModel::Particle => "particle",
        WorldModel::Elisa3 => "elisa3",
    }
}

/// Parse a study file and check its structure (no configuration is built).
pub fn parse_study_file(path: &Path) -> Result<StudyFile> {
    let text = swarm_engine::config::read_input(path).context("reading the study file")?;
    parse_study_text(&text, &path.display().to_string())
}

/// Parse study text (named `file` in errors) and check its structure.
pub fn parse_study_text(text: &str, file: &str) -> Result<StudyFile> {
    let value: toml::Value = text
        .parse::<toml::Table>()
        .map(toml::Value::Table)
        .map_err(|e| anyhow!("{file}: not valid TOML: {}", e.message()))?;
    let sf: StudyFile = serde_path_to_error::deserialize(value).map_err(|e| {
        let key = e.path().to_string();
        anyhow!("{file}: `{key}`: {}", e.into_inner().message())
    })?;
    check_structure(&sf, file)?;
    Ok(sf)
}

fn check_structure(sf: &StudyFile, file: &str) -> Result<()> {
    if sf.grid.is_empty() {
        bail!("{file}: `grid`: the study has no [[grid]] block, so nothing to run");
    }
    if !(sf.duration.is_finite() && sf.duration > 0.0) {
        bail!("{file}: `duration`: must be > 0 s");
    }
    let check_runs = |r: &Runs, key: &str| -> Result<()> {
        swarm_engine::config::check_seeds(sf.seed0, r.most() as u64)
            .map_err(|rule| anyhow!("{file}: `seed0` and `{key}`: {rule}"))?;
        match r {
            Runs::All(0) => bail!("{file}: `{key}`: must be at least 1"),
            Runs::PerModel(m) if m.is_empty() => {
                bail!("{file}: `{key}`: give a count per model, e.g. {{ particle = 50 }}")
            }
            Runs::PerModel(m) => {
                for (k, v) in m {
                    if *v == 0 {
                        bail!("{file}: `{key}.{k}`: must be at least 1");
                    }
                }
                Ok(())
            }
            _ => Ok(()),
        }
    };
    check_runs(&sf.runs, "runs")?;
    if let Some(e) = sf.entropy_every {
        if !(e.is_finite() && e > 0.0) {
            bail!("{file}: `entropy_every`: must be > 0 s");
        }
    }
    if sf.trace_every == Some(0) {
        bail!("{file}: `trace_every`: must be at least 1 step");
    }
    if sf.keep_runs == Some(0) {
        bail!("{file}: `keep_runs`: must be at least 1 (omit it to keep every run)");
    }
    for m in &sf.metrics {
        if !METRICS.iter().any(|(c, _, _)| c == m) && parse_dmin_column(m).is_none() {
            let known: Vec<&str> = METRICS.iter().map(|(c, _, _)| *c).collect();
            bail!(
                "{file}: `metrics`: unknown metric `{m}` (known: {}, dmin_<n>_<m>_s)",
                known.join(", ")
            );
        }
    }
    let mut names = HashSet::new();
    for (i, b) in sf.grid.iter().enumerate() {
        let at = format!("grid[{i}]");
        if b.name.trim().is_empty() {
            bail!("{file}: `{at}.name`: a block needs a name");
        }
        if b.name == RANDOM_BLOCK {
            bail!("{file}: `{at}.name`: `{RANDOM_BLOCK}` is reserved for random_baseline");
        }
        if !names.insert(b.name.clone()) {
            bail!("{file}: `{at}.name`: block name `{}` is used twice", b.name);
        }
        if let Some(r) = &b.runs {
            check_runs(r, &format!("{at}.runs"))?;
        }
        let mut keys = HashSet::new();
        for (j, a) in b.axes.iter().enumerate() {
            let list = a.key.list();
            if list.is_empty() {
                bail!("{file}: `{at}.axes[{j}].key`: give at least one key");
            }
            for k in &list {
                // `events` (the `[[events]]` list of a dynamic world) is the one top-level key
                let top_level = *k == "events";
                if !top_level && (k.split('.').count() < 2 || k.split('.').any(|p| p.is_empty())) {
                    bail!("{file}: `{at}.axes[{j}].key`: `{k}` is not a dotted key like `controller.epsilon`");
                }
                if !keys.insert(k.clone()) {
                    bail!("{file}: `{at}.axes[{j}].key`: `{k}` is swept twice in the block");
                }
            }
            if a.values.is_empty() {
                bail!(
                    "{file}: `{at}.axes[{j}].values`: empty grid: axis `{}` has no values",
                    list.join("+")
                );
            }
            let texts = a.value_texts();
            let uniq: HashSet<&String> = texts.iter().collect();
            if uniq.len() != texts.len() {
                bail!(
                    "{file}: `{at}.axes[{j}].values`: axis `{}` repeats a value",
                    list.join("+")
                );
            }
        }
        let mut vn = HashSet::new();
        for (j, v) in b.variants.iter().enumerate() {
            if !vn.insert(v.name.clone()) {
                bail!(
                    "{file}: `{at}.variants[{j}].name`: variant `{}` is named twice",
                    v.name
                );
            }
        }
    }
    if let Some(r) = &sf.reference {
        if !sf.grid.iter().any(|b| &b.name == r) {
            bail!("{file}: `reference`: no block is named `{r}`");
        }
    }
    check_job_count(sf, file)
}

/// The jobs a block expands to at most: cells × worlds × Σ_models seeds, or `None` when
/// that overflows (`u128`, checked).
fn block_jobs(sf: &StudyFile, b: &Block) -> Option<u128> {
    let mut cells = b.variants.len().max(1) as u128;
    for a in &b.axes {
        cells = cells.checked_mul(a.values.len() as u128)?;
    }
    let runs = b.runs.as_ref().unwrap_or(&sf.runs);
    let seeds: u128 = if sf.models.is_empty() {
        match runs {
            Runs::All(n) => *n as u128,
            Runs::PerModel(m) => m.values().copied().max().unwrap_or(0) as u128,
        }
    } else {
        sf.models
            .iter()
            .map(|m| runs.for_model(m).unwrap_or(0) as u128)
            .sum()
    };
    cells
        .checked_mul(sf.worlds.len().max(1) as u128)?
        .checked_mul(seeds)
}

/// Refuse a study whose grid expands to more than [`MAX_STUDY_JOBS`] jobs, before any
/// expansion (the random-baseline block is checked when its cells are known).
fn check_job_count(sf: &StudyFile, file: &str) -> Result<()> {
    let mut total: u128 = 0;
    for (i, b) in sf.grid.iter().enumerate() {
        let n = block_jobs(sf, b);
        total = match n.and_then(|n| total.checked_add(n)) {
            Some(t) if t <= MAX_STUDY_JOBS as u128 => t,
            _ => bail!(
                "{file}: `grid[{i}]`: the study expands to {} jobs by grid `{}` (cells × \
                 worlds × models × runs); at most {MAX_STUDY_JOBS}: fewer values, worlds or runs",
                n.and_then(|n| total.checked_add(n))
                    .map(|t| format!("{t:.3e}", t = t as f64))
                    .unwrap_or_else(|| "more than 2^128".into()),
                b.name
            ),
        };
    }
    Ok(())
}

/// One cell of a block before seeds: its assignments.
struct Cell {
    variant: Option<String>,
    /// (key, value) pairs to apply, in order.
    sets: Vec<(String, toml::Value)>,
    /// (axis column, value text) for runs.csv.
    values: Vec<(String, String)>,
}

fn cells(b: &Block) -> Vec<Cell> {
    let mut out = vec![Cell {
        variant: None,
        sets: flat(&b.set),
        values: Vec::new(),
    }];
    if !b.variants.is_empty() {
        out = b
            .variants
            .iter()
            .map(|v| {
                let mut sets = flat(&b.set);
                sets.extend(flat(&v.set));
                Cell {
                    variant: Some(v.name.clone()),
                    sets,
                    values: Vec::new(),
                }
            })
            .collect();
    }
    for a in &b.axes {
        let mut next = Vec::new();
        for c in &out {
            for v in &a.values {
                let mut sets = c.sets.clone();
                for k in a.key.list() {
                    sets.push((k, v.clone()));
                }
                let mut values = c.values.clone();
                for k in a.key.list() {
                    values.push((k, value_text(v)));
                }
                next.push(Cell {
                    variant: c.variant.clone(),
                    sets,
                    values,
                });
            }
        }
        out = next;
    }
    out
}

/// The base table of one world: the base file with that world's [world] table.
struct WorldBase {
    table: toml::Table,
    label: String,
}

fn read_table(path: &Path) -> Result<toml::Table> {
    let text = swarm_engine::config::read_input(path).context("reading a configuration")?;
    text.parse::<toml::Table>()
        .map_err(|e| anyhow!("{}: not valid TOML: {}", path.display(), e.message()))
}

/// The base table of every world of study file `file` (read from `path`): the base
/// configuration, or one per entry of `worlds` with that file's [world] table.
fn world_bases(file: &StudyFile, path: &Path) -> Result<Vec<WorldBase>> {
    let dir = path.parent().unwrap_or(Path::new("."));
    let fname = path.display().to_string();
    let base_path = dir.join(&file.base);
    let base = read_table(&base_path).with_context(|| format!("{fname}: `base`"))?;
    let mut worlds = Vec::new();
    if file.worlds.is_empty() {
        worlds.push(WorldBase {
            table: base.clone(),
            label: base_path.display().to_string(),
        });
    } else {
        for (i, w) in file.worlds.iter().enumerate() {
            let p = dir.join(w);
            let t = read_table(&p).with_context(|| format!("{fname}: `worlds[{i}]`"))?;
            let Some(world) = t.get("world").cloned() else {
                bail!(
                    "{fname}: `worlds[{i}]`: {} has no [world] table",
                    p.display()
                );
            };
            let mut table = base.clone();
            table.insert("world".into(), world);
            worlds.push(WorldBase {
                table,
                label: p.display().to_string(),
            });
        }
    }
    Ok(worlds)
}

/// Refuse a study two of whose jobs have the same key (the same block and configuration).
fn check_distinct_jobs(study: &Study) -> Result<()> {
    let mut seen: BTreeMap<&str, usize> = BTreeMap::new();
    for (i, j) in study.jobs.iter().enumerate() {
        if let Some(&k) = seen.get(j.key.as_str()) {
            let a = &study.jobs[k];
            bail!(
                "{}: grid `{}`: cells {} and {} give the same configuration (seed {}); \
                 make the variants or values differ",
                study.path.display(),
                study.blocks[j.block].name,
                describe(a),
                describe(j),
                j.seed
            );
        }
        seen.insert(&j.key, i);
    }
    Ok(())
}

impl Study {
    /// Load `path` and build and validate the configuration of every job (at the study's
    /// run counts) for the world models in `only_models` (all when empty). Nothing runs.
    pub fn load(path: &Path, only_models: &[String]) -> Result<Study> {
        let file = parse_study_file(path)?;
        let name = path
            .file_stem()
            .map(|s| s.to_string_lossy().to_string())
            .unwrap_or_else(|| "study".into());
        let worlds = world_bases(&file, path)?;
        let models: Vec<Option<String>> = if file.models.is_empty() {
            vec![None]
        } else {
            file.models.iter().cloned().map(Some).collect()
        };
        for m in only_models {
            if !file.models.is_empty() && !file.models.contains(m) {
                bail!(
                    "--models {m}: the study's models are {}",
                    file.models.join(", ")
                );
            }
        }
        let mut study = Study {
            path: path.to_path_buf(),
            name,
            blocks: file.grid.clone(),
            file,
            jobs: Vec::new(),
            axis_columns: Vec::new(),
            dmin: Vec::new(),
            events: false,
            tours: false,
            routes: false,
        };
        for bi in 0..study.blocks.len() {
            study.expand_block(bi, &worlds, &models, only_models)?;
        }
        if study.file.random_baseline {
            // One reference cell per world × model × N of the study.
            let mut agents: Vec<u32> = study.jobs.iter().map(|j| j.cfg.swarm.agents).collect();
            agents.sort_unstable();
            agents.dedup();
            study.blocks.push(random_baseline_block(&agents));
            let bi = study.blocks.len() - 1;
            study.expand_block(bi, &worlds, &models, only_models)?;
        }
        check_distinct_jobs(&study)?;
        Ok(study)
    }

    /// The configuration of cell `c` of `block` on world `w` with world model `m` (the
    /// study's settings, then the block's and the cell's), and the text naming the cell.
    fn cell_config(
        &self,
        block: &Block,
        w: &WorldBase,
        m: &Option<String>,
        c: &Cell,
    ) -> Result<(Config, String)> {
        let fname = self.path.display().to_string();
        let mut table = w.table.clone();
        let mut assigned = Vec::new();
        let mut sets = Vec::new();
        if let Some(m) = m {
            sets.push(("world.model".to_string(), toml::Value::String(m.clone())));
        }
        sets.push((
            "run.duration".into(),
            toml::Value::Float(self.file.duration),
        ));
        let [k0, t] = self
            .file
            .metric_window
            .unwrap_or([self.file.duration / 2.0, self.file.duration]);
        sets.push((
            "run.metric_window".into(),
            toml::Value::Array(vec![toml::Value::Float(k0), toml::Value::Float(t)]),
        ));
        sets.extend(flat(&self.file.set));
        sets.extend(c.sets.iter().cloned());
        for (k, v) in &sets {
            if k == "run.seed" {
                bail!(
                    "{fname}: grid `{}`: `run.seed` is set by seed0 and runs, not by a grid",
                    block.name
                );
            }
            assigned.push(format!("{k}={v}"));
        }
        let ctx = format!(
            "{fname} (grid `{}`{}{}, world {})",
            block.name,
            c.variant
                .as_ref()
                .map(|v| format!(", variant `{v}`"))
                .unwrap_or_default(),
            c.values
                .iter()
                .map(|(k, v)| format!(", {k} = {v}"))
                .collect::<String>(),
            w.label
        );
        for a in &assigned {
            apply_set(&mut table, a, &ctx).map_err(|e| anyhow!("{e}"))?;
        }
        let cfg = Config::from_table(table, &ctx).map_err(|e| anyhow!("{e}"))?;
        Ok((cfg, ctx))
    }

    /// Refuse a job whose trace or entropy series the limits do not allow (`ctx`: the cell).
    fn check_series(&self, cfg: &Config, ctx: &str) -> Result<()> {
        let trace_every = self.trace_every(cfg, 0);
        cfg.check_trace(trace_every, 1)
            .map_err(|rule| anyhow!("{ctx}: `entropy_every`/`trace_every`: {rule}"))?;
        if let Some(e) = self.entropy_steps(cfg) {
            // one entropy (and at worst one S_max) per snapshot of the series
            let pairs = (cfg.steps() / e + 1) as u128 * cfg.entropy_pairs();
            if pairs > MAX_SERIES_ENTROPY_PAIRS {
                bail!(
                    "{ctx}: `entropy_every`: {} snapshots of the entropy series \
                     visit up to {pairs:.3e} point pairs; at most {:.0e} (a larger \
                     entropy_every or fewer metrics.entropy_samples)",
                    cfg.steps() / e + 1,
                    MAX_SERIES_ENTROPY_PAIRS as f64
                );
            }
        }
        Ok(())
    }

    fn expand_block(
        &mut self,
        bi: usize,
        worlds: &[WorldBase],
        models: &[Option<String>],
        only_models: &[String],
    ) -> Result<()> {
        let fname = self.path.display().to_string();
        let block = self.blocks[bi].clone();
        for a in &block.axes {
            for k in a.key.list() {
                if !self.axis_columns.contains(&k) {
                    self.axis_columns.push(k);
                }
            }
        }
        let cells = cells(&block);
        for w in worlds {
            for m in models {
                let mut cell_index = 0;
                for c in &cells {
                    let (mut cfg, ctx) = self.cell_config(&block, w, m, c)?;
                    let model = model_name(cfg.world.model).to_string();
                    if !only_models.is_empty() && !only_models.contains(&model) {
                        continue;
                    }
                    if block.baseline == Some(Baseline::Random) {
                        cfg = sim::random_baseline(&cfg);
                    }
                    self.events |= !cfg.events.is_empty();
                    self.tours |= cfg.controller.legs > 2;
                    self.routes |= !cfg.metrics.routes.is_empty();
                    for [n, mm] in &cfg.metrics.dmin {
                        if !self.dmin.contains(&[*n, *mm]) {
                            self.dmin.push([*n, *mm]);
                        }
                    }
                    let runs = block
                        .runs
                        .as_ref()
                        .unwrap_or(&self.file.runs)
                        .for_model(&model)
                        .ok_or_else(|| {
                            anyhow!("{fname}: `runs`: no run count for world model `{model}`")
                        })?;
                    let world = if cfg.world.name.is_empty() {
                        Path::new(&w.label)
                            .file_stem()
                            .map(|s| s.to_string_lossy().to_string())
                            .unwrap_or_default()
                    } else {
                        cfg.world.name.clone()
                    };
                    if self.jobs.len() as u64 + runs as u64 > MAX_STUDY_JOBS {
                        bail!(
                            "{fname}: grid `{}`: the study expands to more than \
                             {MAX_STUDY_JOBS} jobs; at most {MAX_STUDY_JOBS}",
                            block.name
                        );
                    }
                    self.check_series(&cfg, &ctx)?;
                    for s in 0..runs {
                        let mut cfg = cfg.clone();
                        cfg.run.seed = self.file.seed0.wrapping_add(s as u64);
                        let json = serde_json::to_string(&cfg).context("serialising a job")?;
                        let key = format!(
                            "{:016x}",
                            fnv1a(format!("{}\n{json}", block.name).as_bytes())
                        );
                        self.jobs.push(Job {
                            block: bi,
                            cell: cell_index,
                            variant: c.variant.clone(),
                            values: c.values.clone(),
                            world: world.clone(),
                            model: model.clone(),
                            baseline: block.baseline,
                            seed: cfg.run.seed,
                            seed_index: s,
                            cfg,
                            key,
                        });
                    }
                    cell_index += 1;
                }
            }
        }
        Ok(())
    }
}

/// The synthetic block of the random-swarm reference jobs ([`RANDOM_BLOCK`], `random_baseline
/// = true`): one cell per agent count of `agents` (sorted, without duplicates). The sweep
/// expands it into jobs; the report rebuilds it from the counts in runs.csv.
pub(crate) fn random_baseline_block(agents: &[u32]) -> Block {
    Block {
        name: RANDOM_BLOCK.into(),
        title: Some("random swarm (ε = 1, no beacons)".into()),
        axes: vec![Axis {
            key: Keys::One("swarm.agents".into()),
            values: agents
                .iter()
                .map(|&a| toml::Value::Integer(a as i64))
                .collect(),
            label: None,
            unit: None,
        }],
        variants: Vec::new(),
        variant_label: None,
        set: toml::Table::new(),
        baseline: Some(Baseline::Random),
        runs: None,
    }
}

fn gcd(a: u64, b: u64) -> u64 {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

impl Study {
    /// Steps between the entropy-series snapshots (`entropy_every` / τ, at least 1).
    pub fn entropy_steps(&self, cfg: &Config) -> Option<u64> {
        self.file
            .entropy_every
            .map(|e| ((e / cfg.run.tau).round() as u64).max(1))
    }

    /// Steps between the kept trace snapshots (`trace_every`, default 10).
    pub fn keep_trace_steps(&self) -> u64 {
        self.file.trace_every.unwrap_or(10)
    }

    /// Does the job of seed index `seed_index` keep its per-run files?
    pub fn keeps_files(&self, seed_index: u32) -> bool {
        !self.file.keep.is_empty() && self.file.keep_runs.is_none_or(|k| seed_index < k)
    }

    /// The trace period the run of `cfg` at seed index `seed_index` needs (0 = none): the
    /// entropy series and the kept trace together.
    pub fn trace_every(&self, cfg: &Config, seed_index: u32) -> u64 {
        let keep_trace = self.keeps_files(seed_index) && self.file.keep.contains(&Keep::Trace);
        match (self.entropy_steps(cfg), keep_trace) {
            (Some(e), true) => gcd(e, self.keep_trace_steps()),
            (Some(e), false) => e,
            (None, true) => self.keep_trace_steps(),
            (None, false) => 0,
        }
    }
}

/// A job's cell in words, for messages.
pub fn describe(j: &Job) -> String {
    let mut parts = Vec::new();
    if let Some(v) = &j.variant {
        parts.push(format!("variant `{v}`"));
    }
    for (k, v) in &j.values {
        parts.push(format!("{k} = {v}"));
    }
    parts.push(format!("world {}", j.world));
    parts.push(format!("model {}", j.model));
    format!("[{}]", parts.join(", "))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        std::fs::create_dir_all(dir).unwrap();
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    fn base_dir() -> String {
        swarm_engine::config::workspace_configs_dir()
            .join("symmetric.toml")
            .display()
            .to_string()
    }

    fn study(extra: &str) -> Result<Study> {
        // a folder of its own per study text: tests run in parallel threads of one process,
        // and one test's clean-up must not remove a folder another is writing into
        let dir = std::env::temp_dir().join(format!(
            "study-test-{}-{:016x}",
            std::process::id(),
            fnv1a(extra.as_bytes())
        ));
        let text = format!(
            "title = \"t\"\nbase = \"{}\"\nruns = 2\nduration = 20.0\n{extra}",
            base_dir()
        );
        let p = write(&dir, "study.toml", &text);
        let s = Study::load(&p, &[]);
        // nothing left in the temp folder
        let _ = std::fs::remove_file(&p);
        let _ = std::fs::remove_dir(&dir);
        s
    }

    #[test]
    fn cartesian_product_within_a_block_blocks_concatenated() {
        let s = study(
            "[[grid]]\nname = \"a\"\naxes = [{ key = \"controller.epsilon\", values = [0.0, 0.1] }, { key = \"swarm.agents\", values = [5, 7, 9] }]\n\
             [[grid]]\nname = \"b\"\nvariants = [{ name = \"x\" }, { name = \"y\", set = { controller = { switching = true } } }]\n",
        )
        .unwrap();
        assert_eq!(s.jobs.len(), (6 + 2) * 2);
        assert_eq!(s.axis_columns, ["controller.epsilon", "swarm.agents"]);
        let j = &s.jobs[2];
        assert_eq!(j.cfg.swarm.agents, 7);
        assert_eq!(j.seed, 1);
        assert_eq!(s.jobs[3].seed, 2);
        assert!(s.jobs[15].cfg.controller.switching);
        let keys: HashSet<&str> = s.jobs.iter().map(|j| j.key.as_str()).collect();
        assert_eq!(keys.len(), s.jobs.len());
    }

    #[test]
    fn bad_files_name_the_key() {
        let e = study("rnus = 3\n[[grid]]\nname = \"a\"\n").unwrap_err();
        assert!(format!("{e:#}").contains("rnus"), "{e:#}");
        let e = study(
            "[[grid]]\nname = \"a\"\naxes = [{ key = \"controller.epsilon\", values = [] }]\n",
        )
        .unwrap_err();
        assert!(format!("{e:#}").contains("empty grid"), "{e:#}");
        let e = study(
            "[[grid]]\nname = \"a\"\naxes = [{ key = \"controller.epsilon\", values = [2.0] }]\n",
        )
        .unwrap_err();
        assert!(format!("{e:#}").contains("controller.epsilon"), "{e:#}");
        let e = study(
            "[[grid]]\nname = \"a\"\naxes = [{ key = \"controller.epsilonn\", values = [0.1] }]\n",
        )
        .unwrap_err();
        assert!(format!("{e:#}").contains("epsilonn"), "{e:#}");
        let e = study("").unwrap_err();
        assert!(format!("{e:#}").contains("grid"), "{e:#}");
        let e = study("[[grid]]\nname = \"a\"\nvariants = [{ name = \"x\" }, { name = \"y\" }]\n")
            .unwrap_err();
        assert!(format!("{e:#}").contains("same configuration"), "{e:#}");
        // runs = 2 from seed0 = 2^63 - 1 would pass TOML's largest integer
        let e = study("seed0 = 9223372036854775807\n[[grid]]\nname = \"a\"\n").unwrap_err();
        assert!(format!("{e:#}").contains("`seed0` and `runs`"), "{e:#}");
        let ok =
            "seed0 = 9223372036854775806\n[[grid]]\nname = \"a\"\nvariants = [{ name = \"x\" }]\n";
        assert!(study(ok).is_ok());
    }

    #[test]
    fn random_baseline_adds_one_cell_per_n() {
        let s = study(
            "random_baseline = true\n[[grid]]\nname = \"a\"\naxes = [{ key = \"swarm.agents\", values = [5, 7] }]\n",
        )
        .unwrap();
        assert_eq!(s.blocks.last().unwrap().name, RANDOM_BLOCK);
        let r: Vec<&Job> = s.jobs.iter().filter(|j| j.baseline.is_some()).collect();
        assert_eq!(r.len(), 4);
        assert!(r.iter().all(|j| j.cfg.controller.epsilon == 1.0));
    }

    #[test]
    fn multi_key_axis_sets_keys_together() {
        let s = study(
            "[[grid]]\nname = \"a\"\naxes = [{ key = [\"radio.sigma_w\", \"radio.sigma_v\"], values = [0.5] }]\n",
        )
        .unwrap();
        assert_eq!(s.jobs[0].cfg.radio.sigma_w, 0.5);
        assert_eq!(s.jobs[0].cfg.radio.sigma_v, 0.5);
    }
}
