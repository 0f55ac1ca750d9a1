//! Run configuration: one TOML file (see `configs/`), every key checked. Unknown keys are
//! rejected; every error names the file, the key and the rule broken.

pub mod events;

use crate::geometry::{
    CompassReading, Disc, Geometry, ParticleLaw, Polygon, WallLaw, MIN_FREE_FRACTION,
};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use swarm_controller::{ControllerParams, Vec2};

/// The world model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WorldModel {
    /// Point particles with the mirror law (5.1.2).
    Particle,
    /// Elisa-3 bodies with differential drive and IR sensing (5.1.3).
    Elisa3,
}

/// The `[world]` section: arena, regions, obstacles and the world model's laws.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldConfig {
    /// A name for reports.
    #[serde(default)]
    pub name: String,
    /// The world model (default: particles).
    #[serde(default = "default_model")]
    pub model: WorldModel,
    /// Width and height of the arena (m), centred on the origin.
    pub size: [f64; 2],
    /// Centre of the nest S.
    pub nest: [f64; 2],
    /// Centre of the food T (R_1). With `waypoints` it may be left out (it is the first
    /// waypoint).
    pub food: [f64; 2],
    /// Tours between waypoints (thesis 6.2): the centres of R_1, R_2, … in visiting
    /// order (S → R_1 → R_2 → … → S), each of radius `region_radius`; R_1 is the food T.
    /// Empty (absent): the thesis's two regions, S and T = `food`. At most
    /// [`swarm_controller::MAX_LEGS`] − 1 entries.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub waypoints: Vec<[f64; 2]>,
    /// δ_S,T: radius of both regions (m).
    #[serde(default = "default_region_radius")]
    pub region_radius: f64,
    /// Obstacles: simple polygons, each a list of corners [x, y].
    #[serde(default)]
    pub obstacles: Vec<Vec<[f64; 2]>>,
    /// Particle world: what a particle does at a wall ("reflect", the mirror law on every
    /// surface, or "mirror_or_reverse", the thesis author's code).
    #[serde(default)]
    pub wall: WallLaw,
    /// Particle world: what the compass reads after a move ("travel": the direction of travel
    /// after the last reflection; "displacement": the direction from start to end point).
    #[serde(default)]
    pub compass: CompassReading,
    /// Dynamic worlds: what a beacon pushed out of an obstacle (added or moving, see
    /// `[[events]]`) does: "stays" a beacon, or returns to foraging ("forager", thesis 6.3).
    #[serde(default)]
    pub pushed_beacon: events::PushedBeacon,
}

fn default_model() -> WorldModel {
    WorldModel::Particle
}
fn default_region_radius() -> f64 {
    0.2
}

/// Where the foragers start.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StartPlacement {
    /// Uniformly in the nest disc (the thesis).
    Nest,
    /// Uniformly over the whole free space (for scale benchmarks at a fixed density). The
    /// sampled places are handed to the foragers along a Z-order curve, so that agents with
    /// nearby ids start near each other: ids are exchangeable (every agent's generator is
    /// derived from its id alone), and the engine's per-agent arrays are then visited in
    /// roughly spatial order.
    Uniform,
}

/// The `[swarm]` section: how many agents and where they start.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SwarmConfig {
    /// N, the number of agents (one starts as a beacon, the others as F1 foragers).
    pub agents: u32,
    /// Agents released from the nest per control step (particle world).
    pub release_per_step: u32,
    /// Where the foragers start (the first beacon always stands at the nest centre).
    pub start: StartPlacement,
}

impl Default for SwarmConfig {
    fn default() -> Self {
        SwarmConfig {
            agents: 101,
            release_per_step: 2,
            start: StartPlacement::Nest,
        }
    }
}

/// The `[radio]` section: broadcast range, receive buffer and message noise.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RadioConfig {
    /// δ, the one-hop broadcast range (m).
    pub range: f64,
    /// n_buf: the most forager messages a beacon takes in one step (absent = unlimited).
    pub n_buf: Option<u32>,
    /// σ_ω of the multiplicative weight noise (5.9); 0 = off.
    pub sigma_w: f64,
    /// σ_v of the angular velocity noise (rad, 5.9); 0 = off.
    pub sigma_v: f64,
}

impl Default for RadioConfig {
    fn default() -> Self {
        RadioConfig {
            range: 0.4,
            n_buf: None,
            sigma_w: 0.0,
            sigma_v: 0.0,
        }
    }
}

/// The `[failures]` section: periodic disabling (n_off, τ_off) and crashes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FailureConfig {
    /// n_off: agents disabled every τ_off (0 = no failures).
    pub n_off: u32,
    /// τ_off (s): period and duration of a failure.
    pub tau_off: f64,
    /// Crash failures (permanent, memory lost), each with an optional respawn.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub crash: Vec<CrashConfig>,
}

impl Default for FailureConfig {
    fn default() -> Self {
        FailureConfig {
            n_off: 0,
            tau_off: 20.0,
            crash: Vec::new(),
        }
    }
}

/// Which agents a `count` crash may choose among.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CrashRole {
    /// Any alive agent.
    #[default]
    Any,
    /// Only beacons.
    Beacon,
    /// Only foragers.
    Forager,
}

/// One `[[failures.crash]]` entry: at simulated time `at`, the listed `agents` (or `count`
/// alive agents of `role` chosen by the run's seeded failure stream) crash: they leave the
/// run, memory lost, their bodies stay where they stopped. With `respawn_after`, each comes
/// back that many seconds later as a fresh agent (initial state, zero memory) where its body
/// is. `orchestrator run` kills the agent's process (SIGKILL) and starts a new one.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CrashConfig {
    /// Simulated time of the crash (s), rounded to a control step.
    pub at: f64,
    /// The agents that crash (ids 0..N).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub agents: Vec<u32>,
    /// Or: how many alive agents crash, chosen at random.
    pub count: Option<u32>,
    /// With `count`: choose among beacons, foragers or any agent.
    pub role: CrashRole,
    /// Respawn delay (s); none = the crash is permanent.
    pub respawn_after: Option<f64>,
}

/// The `[run]` section: τ, duration, seed and the metric window.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// τ, the control period (s).
    pub tau: f64,
    /// Simulated duration (s).
    pub duration: f64,
    /// The run seed.
    pub seed: u64,
    /// [k0, T] of the navigation-delay window (s); absent = the second half of the run.
    pub metric_window: Option<[f64; 2]>,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            tau: 1.0,
            duration: 300.0,
            seed: 1,
            metric_window: None,
        }
    }
}

/// The `[metrics]` section: entropy, d_min, event-window and route-occupancy settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MetricsConfig {
    /// δ_r, the robot diameter: the lower limit of the entropy integral (m).
    pub robot_diameter: f64,
    /// Random placements for the entropy normalisation S_max.
    pub entropy_samples: u32,
    /// Skip the entropy (O(n²)) above this many foragers.
    pub entropy_max_agents: u32,
    /// d_min(n, m) to report, as [n, m] pairs.
    pub dmin: Vec<[u32; 2]>,
    /// Dynamic worlds: the window W (s) of the per-event metrics (trips and delay before
    /// and after, recovery time; see [`crate::dynamics::EventSummary`]).
    pub event_window: f64,
    /// Route occupancy: rectangles `[x0, y0, x1, y1]` (m), e.g. the gaps of the
    /// two routes of a double bridge. At the end of every step in the metric window each
    /// alive forager inside a rectangle adds one to its count (summary `route_occupancy`);
    /// the sweep's `route_share` is the first rectangle's share of the total.
    pub routes: Vec<[f64; 4]>,
}

impl Default for MetricsConfig {
    fn default() -> Self {
        MetricsConfig {
            robot_diameter: 0.054,
            entropy_samples: 20,
            entropy_max_agents: 5000,
            dmin: Vec::new(),
            event_window: 50.0,
            routes: Vec::new(),
        }
    }
}

/// A whole run configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// The `[world]` section.
    pub world: WorldConfig,
    /// The `[swarm]` section.
    #[serde(default)]
    pub swarm: SwarmConfig,
    /// The `[controller]` section: the agents' controller parameters.
    #[serde(default)]
    pub controller: ControllerParams,
    /// The `[radio]` section.
    #[serde(default)]
    pub radio: RadioConfig,
    /// The `[failures]` section.
    #[serde(default)]
    pub failures: FailureConfig,
    /// The `[run]` section.
    #[serde(default)]
    pub run: RunConfig,
    /// The `[metrics]` section.
    #[serde(default)]
    pub metrics: MetricsConfig,
    /// The Elisa-3 world's physical parameters (used when `world.model = "elisa3"`).
    #[serde(default)]
    pub elisa3: crate::elisa3::Elisa3Params,
    /// The hardware gateway's `[lab]` section (roster, tracker, base station, emulator),
    /// carried through unread here and validated by `swarm-hardware`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lab: Option<toml::Table>,
    /// Dynamic worlds: `[[events]]` that change the world at given times (see
    /// [`crate::dynamics`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub events: Vec<events::EventConfig>,
    /// The process fleet's `[fleet]` section (which agent slots run which robot program),
    /// carried through unread here and validated by `swarm-fleet` (`orchestrator run`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fleet: Option<toml::Table>,
}

/// Size limits: a configuration (or flag) above one is refused with a message naming the
/// key (or flag), before anything is allocated. Each bounds the memory or the time of one
/// run to a multiple of what the largest documented use needs (docs/configuration.md, "Limits").
pub mod limits {
    /// `swarm.agents`: 10 × the 100 000-agent benchmark world (≈ 670 bytes per agent, so
    /// ≈ 0.7 GB at the limit).
    pub const MAX_AGENTS: u32 = 1_000_000;
    /// `run.duration / run.tau`: the per-step counters take 4 bytes a step (40 MB at the
    /// limit); 10⁷ steps are 116 days at τ = 1 s, 28 h at τ = 10 ms.
    pub const MAX_STEPS: u64 = 10_000_000;
    /// Obstacle vertices in total (`world.obstacles`; one polygon has at most
    /// [`crate::geometry::MAX_POLYGON_VERTICES`]): the lower bound's visibility graph is
    /// O(V³) in the worst case (obstacles shaped as combs: 2000 vertices ≈ 8 s in the test
    /// profile); scattered or round obstacles cost milliseconds.
    pub const MAX_OBSTACLE_VERTICES: usize = 2000;
    /// `metrics.entropy_max_agents`: the entropy is O(n²) per placement.
    pub const MAX_ENTROPY_AGENTS: u32 = 20_000;
    /// `metrics.entropy_samples`: random placements for S_max.
    pub const MAX_ENTROPY_SAMPLES: u32 = 1000;
    /// (entropy_samples + 1) · n² for n = min(swarm.agents, entropy_max_agents): the point
    /// pairs the final entropy and S_max visit. The defaults need at most 21 · 5000² ≈
    /// 5 · 10⁸ (≈ 22 s of CPU in a debug build); the limit is 8 times that.
    pub const MAX_ENTROPY_PAIRS: u128 = 4_000_000_000;
    /// The most `metrics.routes` rectangles (each costs a test per forager and step).
    pub const MAX_ROUTES: usize = 8;
    /// Elisa-3 physics ticks per control step (τ / physics_dt).
    pub const MAX_PHYSICS_TICKS_PER_STEP: u64 = 10_000;
    /// Elisa-3 physics ticks of a whole run (steps · τ / physics_dt).
    pub const MAX_PHYSICS_TICKS: u64 = 1_000_000_000;
    /// Trace rows (agents × snapshots) that one command may produce: ≈ 120 bytes each in
    /// trace.csv (1.2 GB at the limit) and about as many in memory.
    pub const MAX_TRACE_ROWS: u64 = 10_000_000;
    /// `run.seed` (and the last seed of a batch of runs): 2⁶³ − 1. TOML integers are signed
    /// 64-bit, and every run's configuration is written back as TOML (config.toml), so a
    /// larger seed could be given on the command line but not recorded.
    pub const MAX_SEED: u64 = i64::MAX as u64;
    /// Bytes of one input file the command line reads whole (a configuration, a study file,
    /// a `--hosts` file, a study's `sweep.json`): 1 MiB, 70 × the largest shipped
    /// configuration (`configs/large-100k.toml`, 14.5 kB), so that a wrong path (`/dev/zero`,
    /// a trace) is refused at once instead of filling memory. See [`super::read_input`].
    pub const MAX_INPUT_BYTES: u64 = 1 << 20;
    /// `run --clock realtime --speed`, the live view's speed (the page's menu, `sim
    /// --view-speed`): simulated seconds per wall second, at least 10⁻³ (a τ = 1 s step then
    /// takes 17 min of wall time; slower is a pause, which the view has)...
    pub const MIN_SPEED: f64 = 1e-3;
    /// ...and at most 10⁴: a world tick (τ/4) then has 25 µs of wall time at τ = 1 s, about
    /// what one tick of the 101-agent world costs in a release build, and an agent's timer
    /// (τ / speed, never below 100 µs) cannot keep a faster pace. Runs that cannot hold a
    /// speed in this range say so (`speed_held` in fleet.json, docs/guide/realtime.md).
    pub const MAX_SPEED: f64 = 1e4;
    /// `run --deadline-ms`: at most 60 s. An agent alive and late is waited for this long each
    /// phase (three phases a step, three misses before it counts as dead), so a longer
    /// deadline lets one stuck process stop the whole swarm for minutes.
    pub const MAX_DEADLINE_MS: u64 = 60_000;
}

/// The rule of [`limits::MIN_SPEED`] and [`limits::MAX_SPEED`] for a speed (simulated s per
/// wall s); `Err` is the rule, for the caller to prefix with the flag or field.
pub fn check_speed(speed: f64) -> Result<(), String> {
    if speed.is_finite() && (limits::MIN_SPEED..=limits::MAX_SPEED).contains(&speed) {
        Ok(())
    } else {
        Err(format!(
            "must be a number of simulated seconds per wall second in [{}, {}]",
            limits::MIN_SPEED,
            limits::MAX_SPEED
        ))
    }
}

/// An input file that cannot be read whole: which file, and why.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {rule}")]
pub struct InputError {
    /// The file as given.
    pub file: String,
    /// What is wrong with it.
    pub rule: String,
}

/// Read the text file `path` whole, refusing what is not a regular file or is larger than
/// [`limits::MAX_INPUT_BYTES`] without reading it whole: its metadata is checked first, and
/// the read is bounded, so a file that grows after the check cannot pass it. Every TOML and
/// JSON file the command line reads goes through here.
pub fn read_input(path: &Path) -> Result<String, InputError> {
    use std::io::Read;
    let fail = |rule: String| InputError {
        file: path.display().to_string(),
        rule,
    };
    let max = limits::MAX_INPUT_BYTES;
    let check = |meta: &std::fs::Metadata| {
        use std::os::unix::fs::FileTypeExt;
        let t = meta.file_type();
        let kind = if t.is_file() {
            None
        } else if t.is_dir() {
            Some("a directory")
        } else if t.is_char_device() {
            Some("a character device")
        } else if t.is_block_device() {
            Some("a block device")
        } else if t.is_fifo() {
            Some("a named pipe")
        } else if t.is_socket() {
            Some("a socket")
        } else {
            Some("not a file")
        };
        if let Some(kind) = kind {
            return Err(fail(format!(
                "cannot read: not a regular file ({kind}); give the path of a file"
            )));
        }
        if meta.len() > max {
            return Err(too_large(path, Some(meta.len())));
        }
        Ok(())
    };
    // the path first: opening a named pipe would wait for a writer
    check(&std::fs::metadata(path).map_err(|e| fail(format!("cannot read: {e}")))?)?;
    let file = std::fs::File::open(path).map_err(|e| fail(format!("cannot read: {e}")))?;
    // the file opened (the path may have been replaced in between)
    check(
        &file
            .metadata()
            .map_err(|e| fail(format!("cannot read: {e}")))?,
    )?;
    let mut bytes = Vec::new();
    file.take(max + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| fail(format!("cannot read: {e}")))?;
    if bytes.len() as u64 > max {
        return Err(too_large(path, None));
    }
    String::from_utf8(bytes).map_err(|e| {
        fail(format!(
            "cannot read: not UTF-8 text (byte {})",
            e.utf8_error().valid_up_to()
        ))
    })
}

/// `len`: the size the file's metadata gave (`None`: the bounded read found it larger).
fn too_large(path: &Path, len: Option<u64>) -> InputError {
    let max = limits::MAX_INPUT_BYTES;
    InputError {
        file: path.display().to_string(),
        rule: format!(
            "cannot read: {}; an input file may have at most {max} bytes (1 MiB)",
            match len {
                Some(len) => format!("{len} bytes"),
                None => format!("more than {max} bytes"),
            }
        ),
    }
}

/// The rule of [`limits::MAX_SEED`] for `runs` runs with seeds `first`, `first + 1`, … (the
/// batches of `--runs` and of a study's `seed0`): `Err` names the last seed when it passes
/// the limit.
pub fn check_seeds(first: u64, runs: u64) -> Result<(), String> {
    match first.checked_add(runs.saturating_sub(1)) {
        Some(last) if last <= limits::MAX_SEED => Ok(()),
        _ => Err(format!(
            "the seeds {first} … {first} + {} pass the largest seed, 2^63 - 1 = {} (TOML \
             integers are signed 64-bit)",
            runs.saturating_sub(1),
            limits::MAX_SEED
        )),
    }
}

/// The least free fraction of the nest disc: [`Geometry::sample_disc`] falls back to the
/// centre after 10⁴ misses, which at 1 % free happens with probability ≈ e⁻¹⁰⁰.
pub const MIN_NEST_FREE_FRACTION: f64 = 0.01;

/// A configuration error: which file, which key, which rule.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{file}: `{key}`: {rule}")]
pub struct ConfigError {
    /// The configuration file.
    pub file: String,
    /// The key at fault (e.g. `world.food`; `-`: the file as a whole).
    pub key: String,
    /// The rule it breaks.
    pub rule: String,
}

/// Tours: `world.waypoints` (if given) fills in `world.food` (the first waypoint; if both
/// are given they must agree) and fixes `controller.legs` (K, if both are given they must
/// agree). Returns K when the table has waypoints.
fn tour_legs(table: &mut toml::Table, file: &str) -> Result<Option<usize>, ConfigError> {
    let Some(toml::Value::Table(world)) = table.get_mut("world") else {
        return Ok(None);
    };
    let Some(wps) = world.get("waypoints") else {
        return Ok(None);
    };
    let toml::Value::Array(list) = wps else {
        return Err(err(
            file,
            "world.waypoints",
            "must be a list of [x, y] centres",
        ));
    };
    let Some(first) = list.first().cloned() else {
        return Err(err(
            file,
            "world.waypoints",
            "must list at least one region (leave the key out for the thesis's two regions)",
        ));
    };
    let legs = 1 + list.len();
    match world.get("food") {
        None => {
            world.insert("food".into(), first);
        }
        Some(food) if *food == first => {}
        Some(_) => {
            return Err(err(
                file,
                "world.food",
                "with world.waypoints the food is the first waypoint: leave world.food out",
            ))
        }
    }
    if let Some(toml::Value::Table(c)) = table.get("controller") {
        if let Some(v) = c.get("legs") {
            if v.as_integer() != Some(legs as i64) {
                return Err(err(
                    file,
                    "controller.legs",
                    format!(
                        "is the number of regions of the tour ({legs}, from world.waypoints); \
                         leave it out"
                    ),
                ));
            }
        }
    }
    Ok(Some(legs))
}

fn err(file: &str, key: impl Into<String>, rule: impl Into<String>) -> ConfigError {
    ConfigError {
        file: file.to_string(),
        key: key.into(),
        rule: rule.into(),
    }
}

/// A region centre (`key`) must be finite, inside the arena and outside every obstacle.
fn check_region_centre(
    file: &str,
    key: &str,
    c: [f64; 2],
    geo: &Geometry,
) -> Result<(), ConfigError> {
    let p = Vec2::new(c[0], c[1]);
    if !(c[0].is_finite() && c[1].is_finite() && geo.in_arena(p)) {
        return Err(err(
            file,
            key,
            "the region centre must lie inside the arena",
        ));
    }
    if !geo.is_free(p) {
        return Err(err(file, key, "the region centre lies inside an obstacle"));
    }
    Ok(())
}

/// Parse a `--set` value: a TOML value (number, bool, array, quoted string) or, failing that,
/// a bare string.
fn parse_set_value(raw: &str) -> toml::Value {
    let doc = format!("v = {raw}");
    match doc.parse::<toml::Table>() {
        Ok(mut t) => t
            .remove("v")
            .unwrap_or_else(|| toml::Value::String(raw.to_string())),
        Err(_) => toml::Value::String(raw.to_string()),
    }
}

/// The named controllers `controller.preset` chooses between, and the keys each sets:
/// `"thesis"`, the controller as the thesis runs it (uniform random turns, no stall escape);
/// `"extended"`, the controller that finds short paths in the harder worlds (turns drawn
/// from N(0, σ_p²) and a random move after 10 steps without a stronger weight).
pub const PRESETS: [(&str, [(&str, PresetValue); 2]); 2] = [
    (
        "thesis",
        [
            ("random_turn", PresetValue::Str("uniform")),
            ("stall_steps", PresetValue::Int(0)),
        ],
    ),
    (
        "extended",
        [
            ("random_turn", PresetValue::Str("normal")),
            ("stall_steps", PresetValue::Int(10)),
        ],
    ),
];

/// A value a preset gives one `[controller]` key.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PresetValue {
    /// A string value (an enum's name).
    Str(&'static str),
    /// An integer value.
    Int(i64),
}

/// Replace `controller.preset` in `table` by the keys it names, unless a key is in
/// `set_keys` (given on the command line, which wins).
fn expand_preset(
    table: &mut toml::Table,
    file: &str,
    set_keys: &[&str],
) -> Result<(), ConfigError> {
    let Some(toml::Value::Table(controller)) = table.get_mut("controller") else {
        return Ok(());
    };
    let Some(preset) = controller.remove("preset") else {
        return Ok(());
    };
    let names = || PRESETS.map(|(n, _)| format!("\"{n}\"")).join(" or ");
    let Some(name) = preset.as_str() else {
        return Err(err(
            file,
            "controller.preset",
            format!("must be {}", names()),
        ));
    };
    let Some((_, keys)) = PRESETS.iter().find(|(n, _)| *n == name) else {
        return Err(err(
            file,
            "controller.preset",
            format!("unknown preset \"{name}\": must be {}", names()),
        ));
    };
    for (key, value) in keys {
        if set_keys.contains(&format!("controller.{key}").as_str()) {
            continue;
        }
        let value = match *value {
            PresetValue::Str(v) => toml::Value::String(v.into()),
            PresetValue::Int(v) => toml::Value::Integer(v),
        };
        controller.insert((*key).into(), value);
    }
    Ok(())
}

/// The `--set` assignments that the command line's shorthand flags stand for, in the order
/// they apply: `--controller P` first (so that a `--set` of a key it names still wins), then
/// the user's `sets`, then `--seed`, `--agents` and `--duration` (which keeps the default
/// metric window, the second half, unless a `run.metric_window` is set). `orchestrator sim`
/// and `run` and the Python bindings build their configurations through this one function.
pub fn shorthand_sets(
    controller: Option<&str>,
    seed: Option<u64>,
    agents: Option<u32>,
    duration: Option<f64>,
    sets: &[String],
) -> Vec<String> {
    let mut out = Vec::with_capacity(sets.len() + 5);
    if let Some(preset) = controller {
        out.push(format!("controller.preset={preset}"));
    }
    out.extend(sets.iter().cloned());
    if let Some(s) = seed {
        out.push(format!("run.seed={s}"));
    }
    if let Some(a) = agents {
        out.push(format!("swarm.agents={a}"));
    }
    if let Some(d) = duration {
        out.push(format!("run.duration={d}"));
        // `--duration 0` is then exactly `--set run.duration=0` (the window follows it)
        if d > 0.0 && !sets.iter().any(|s| s.starts_with("run.metric_window")) {
            out.push(format!("run.metric_window=[{}, {}]", d / 2.0, d));
        }
    }
    out
}

/// Apply `dotted.key=value` to a TOML table.
pub fn apply_set(table: &mut toml::Table, assignment: &str, file: &str) -> Result<(), ConfigError> {
    let Some((key, raw)) = assignment.split_once('=') else {
        return Err(err(
            file,
            assignment,
            "a --set needs the form dotted.key=value",
        ));
    };
    let key = key.trim();
    let parts: Vec<&str> = key.split('.').collect();
    if key.is_empty() || parts.iter().any(|p| p.is_empty()) {
        return Err(err(
            file,
            key,
            "a --set key must be a dotted path like `radio.range`",
        ));
    }
    let mut cur = table;
    for part in &parts[..parts.len() - 1] {
        let entry = cur
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        match entry {
            toml::Value::Table(t) => cur = t,
            _ => return Err(err(file, key, format!("`{part}` is not a table"))),
        }
    }
    cur.insert(
        parts[parts.len() - 1].to_string(),
        parse_set_value(raw.trim()),
    );
    Ok(())
}

impl Config {
    fn validate_crash(&self, file: &str, i: usize, c: &CrashConfig) -> Result<(), ConfigError> {
        let key = |k: &str| format!("failures.crash[{i}].{k}");
        if !(c.at.is_finite() && c.at >= 0.0) {
            return Err(err(file, key("at"), "must be >= 0 and finite"));
        }
        match (c.agents.is_empty(), c.count) {
            (true, None) => {
                return Err(err(file, key("agents"), "give `agents = [..]` or `count`"));
            }
            (false, Some(_)) => {
                return Err(err(file, key("count"), "give either `agents` or `count`"));
            }
            (true, Some(n)) if n == 0 || n > self.swarm.agents => {
                return Err(err(file, key("count"), "must be in 1..=swarm.agents"));
            }
            _ => {}
        }
        if let Some(&a) = c.agents.iter().find(|&&a| a >= self.swarm.agents) {
            return Err(err(
                file,
                key("agents"),
                format!("agent {a} does not exist (ids are 0..swarm.agents)"),
            ));
        }
        if c.role != CrashRole::Any && c.count.is_none() {
            return Err(err(file, key("role"), "only applies with `count`"));
        }
        if let Some(r) = c.respawn_after {
            if !(r.is_finite() && r > 0.0) {
                return Err(err(file, key("respawn_after"), "must be > 0 and finite"));
            }
        }
        Ok(())
    }

    /// What an agent process needs of this (validated) configuration.
    pub fn agent_setup(&self) -> swarm_controller::setup::AgentSetup {
        swarm_controller::setup::AgentSetup {
            seed: self.run.seed,
            tau: self.run.tau,
            n_buf: self.radio.n_buf,
            controller: self.controller.clone(),
            reflex: crate::elisa3::reflex_params(self),
        }
    }

    /// Load `path`, apply `sets` (`dotted.key=value`) and validate.
    pub fn load(path: &Path, sets: &[String]) -> Result<Config, ConfigError> {
        let file = path.display().to_string();
        let text = read_input(path).map_err(|e| err(&file, "-", e.rule))?;
        Self::from_toml_str(&text, &file, sets)
    }

    /// Parse TOML text (named `file` in errors), apply `sets` and validate. A
    /// `controller.preset` (in the file or a `--set`) replaces the file's values of the keys
    /// it names; a `--set` of one of those keys still wins over the preset.
    pub fn from_toml_str(text: &str, file: &str, sets: &[String]) -> Result<Config, ConfigError> {
        let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| {
            err(file, "-", format!("not valid TOML: {}", e.message()))
        })?;
        for s in sets {
            apply_set(&mut table, s, file)?;
        }
        let set_keys: Vec<&str> = sets
            .iter()
            .filter_map(|s| s.split_once('=').map(|(k, _)| k.trim()))
            .collect();
        expand_preset(&mut table, file, &set_keys)?;
        Self::from_table(table, file)
    }

    /// Deserialize a TOML table and validate it (a `controller.preset` in it replaces the
    /// table's values of the keys it names).
    pub fn from_table(mut table: toml::Table, file: &str) -> Result<Config, ConfigError> {
        expand_preset(&mut table, file, &[])?;
        let legs = tour_legs(&mut table, file)?;
        let value = toml::Value::Table(table);
        let mut cfg: Config = serde_path_to_error::deserialize(value).map_err(|e| {
            let key = e.path().to_string();
            err(
                file,
                if key == "." { "-".into() } else { key },
                e.into_inner().message().to_string(),
            )
        })?;
        if let Some(legs) = legs {
            cfg.controller.legs = legs;
        }
        cfg.validate(file)?;
        Ok(cfg)
    }

    /// K, the number of regions of a tour (2: the thesis's S and T).
    pub fn legs(&self) -> usize {
        1 + self.world.waypoints.len().max(1)
    }

    /// Check every rule; the first broken one is returned.
    pub fn validate(&self, file: &str) -> Result<(), ConfigError> {
        let geo = self.validate_world(file)?;
        self.validate_swarm(file)?;
        self.validate_radio(file)?;
        self.validate_failures(file)?;
        let steps = self.validate_run(file)?;
        self.validate_metrics(file)?;
        if self.world.model == WorldModel::Elisa3 {
            self.validate_elisa3(file, &geo, steps)?;
        }
        Ok(())
    }

    /// `[world]`: the arena, the obstacles, nest, food and waypoints; the world's geometry.
    fn validate_world(&self, file: &str) -> Result<Geometry, ConfigError> {
        let fin = |x: f64| x.is_finite();
        let w = &self.world;
        if !(w.size.iter().all(|&s| fin(s) && s > 0.0)) {
            return Err(err(
                file,
                "world.size",
                "width and height must be > 0 and finite",
            ));
        }
        if !(fin(w.region_radius) && w.region_radius > 0.0) {
            return Err(err(file, "world.region_radius", "must be > 0 and finite"));
        }
        let vertices: usize = w.obstacles.iter().map(Vec::len).sum();
        if vertices > limits::MAX_OBSTACLE_VERTICES {
            return Err(err(
                file,
                "world.obstacles",
                format!(
                    "{vertices} vertices in all; at most {} (the shortest-path lower bound is \
                     O(V³))",
                    limits::MAX_OBSTACLE_VERTICES
                ),
            ));
        }
        let half = Vec2::new(w.size[0], w.size[1]) * 0.5;
        let mut polys = Vec::new();
        for (i, o) in w.obstacles.iter().enumerate() {
            let pts = o.iter().map(|p| Vec2::new(p[0], p[1])).collect();
            let poly = Polygon::new(pts)
                .map_err(|e| err(file, format!("world.obstacles[{i}]"), e.to_string()))?;
            let (lo, hi) = poly.bbox();
            if lo.x >= half.x || lo.y >= half.y || hi.x <= -half.x || hi.y <= -half.y {
                return Err(err(
                    file,
                    format!("world.obstacles[{i}]"),
                    "the obstacle lies entirely outside the arena",
                ));
            }
            polys.push(poly);
        }
        let geo = self.geometry_from(polys);
        for (key, c) in [("world.nest", w.nest), ("world.food", w.food)] {
            check_region_centre(file, key, c, &geo)?;
        }
        let d = (Vec2::new(w.nest[0], w.nest[1]) - Vec2::new(w.food[0], w.food[1])).norm();
        if d <= 2.0 * w.region_radius {
            return Err(err(file, "world.food", "nest and food regions overlap"));
        }
        self.validate_waypoints(file, &geo)?;
        let free = geo.arena_free_fraction();
        if free < MIN_FREE_FRACTION {
            return Err(err(
                file,
                "world.obstacles",
                format!(
                    "the obstacles leave {:.3} % of the arena free; at least {} % is needed to \
                     place agents and sample the entropy normalisation",
                    free * 100.0,
                    MIN_FREE_FRACTION * 100.0
                ),
            ));
        }
        let nest_free = geo.disc_free_fraction(&geo.nest);
        if nest_free < MIN_NEST_FREE_FRACTION {
            return Err(err(
                file,
                "world.nest",
                format!(
                    "only {:.3} % of the nest disc is free of obstacles; at least {} % is \
                     needed to place the foragers in it",
                    nest_free * 100.0,
                    MIN_NEST_FREE_FRACTION * 100.0
                ),
            ));
        }
        Ok(geo)
    }

    /// `[swarm]` and `[controller]`.
    fn validate_swarm(&self, file: &str) -> Result<(), ConfigError> {
        if self.swarm.agents < 1 {
            return Err(err(file, "swarm.agents", "must be at least 1"));
        }
        if self.swarm.agents > limits::MAX_AGENTS {
            return Err(err(
                file,
                "swarm.agents",
                format!(
                    "{} agents; at most {}",
                    self.swarm.agents,
                    limits::MAX_AGENTS
                ),
            ));
        }
        if self.swarm.release_per_step < 1 {
            return Err(err(file, "swarm.release_per_step", "must be at least 1"));
        }
        if let Some(e) = self.controller.validate().into_iter().next() {
            return Err(err(file, format!("controller.{}", e.key), e.rule));
        }
        Ok(())
    }

    /// `[radio]`.
    fn validate_radio(&self, file: &str) -> Result<(), ConfigError> {
        let fin = |x: f64| x.is_finite();
        let r = &self.radio;
        if !(fin(r.range) && r.range > 0.0) {
            return Err(err(file, "radio.range", "δ must be > 0 and finite"));
        }
        if r.n_buf == Some(0) {
            return Err(err(
                file,
                "radio.n_buf",
                "must be at least 1 (omit it for unlimited)",
            ));
        }
        for (k, s) in [("radio.sigma_w", r.sigma_w), ("radio.sigma_v", r.sigma_v)] {
            if !(fin(s) && s >= 0.0) {
                return Err(err(file, k, "must be >= 0 and finite"));
            }
        }
        Ok(())
    }

    /// `[failures]` and `[[failures.crash]]`.
    fn validate_failures(&self, file: &str) -> Result<(), ConfigError> {
        let fin = |x: f64| x.is_finite();
        let f = &self.failures;
        if f.n_off > 0 && !(fin(f.tau_off) && f.tau_off > 0.0) {
            return Err(err(file, "failures.tau_off", "must be > 0 and finite"));
        }
        if f.n_off > self.swarm.agents {
            return Err(err(file, "failures.n_off", "cannot exceed swarm.agents"));
        }
        for (i, c) in f.crash.iter().enumerate() {
            self.validate_crash(file, i, c)?;
        }
        Ok(())
    }

    /// `[run]`; the run's number of control steps (duration / τ, not yet rounded).
    fn validate_run(&self, file: &str) -> Result<f64, ConfigError> {
        let fin = |x: f64| x.is_finite();
        let run = &self.run;
        check_seeds(run.seed, 1).map_err(|rule| err(file, "run.seed", rule))?;
        if !(fin(run.tau) && run.tau > 0.0) {
            return Err(err(file, "run.tau", "must be > 0 and finite"));
        }
        if !(fin(run.duration) && run.duration >= 0.0) {
            return Err(err(file, "run.duration", "must be >= 0 and finite"));
        }
        let q = run.duration / run.tau;
        if q > limits::MAX_STEPS as f64 {
            return Err(err(
                file,
                "run.duration",
                format!(
                    "{:?} s at τ = {:?} s is {q:.3e} control steps; at most {}",
                    run.duration,
                    run.tau,
                    limits::MAX_STEPS
                ),
            ));
        }
        if (q - q.round()).abs() > 1e-6 * q.max(1.0) || (run.duration > 0.0 && q.round() < 1.0) {
            return Err(err(
                file,
                "run.duration",
                format!(
                    "must be a whole number of control periods τ = {:?} s ({:?} s is {q:?} τ)",
                    run.tau, run.duration
                ),
            ));
        }
        if let Some([a, b]) = run.metric_window {
            if !(fin(a) && fin(b) && 0.0 <= a && a < b) {
                return Err(err(
                    file,
                    "run.metric_window",
                    "must be [k0, T] with 0 <= k0 < T",
                ));
            }
        }
        Ok(q)
    }

    /// `[metrics]` and `[[events]]`.
    fn validate_metrics(&self, file: &str) -> Result<(), ConfigError> {
        let fin = |x: f64| x.is_finite();
        let m = &self.metrics;
        if !(fin(m.robot_diameter) && m.robot_diameter >= 0.0) {
            return Err(err(
                file,
                "metrics.robot_diameter",
                "must be >= 0 and finite",
            ));
        }
        if m.entropy_max_agents > limits::MAX_ENTROPY_AGENTS {
            return Err(err(
                file,
                "metrics.entropy_max_agents",
                format!(
                    "at most {} (the entropy is O(n²))",
                    limits::MAX_ENTROPY_AGENTS
                ),
            ));
        }
        if m.entropy_samples > limits::MAX_ENTROPY_SAMPLES {
            return Err(err(
                file,
                "metrics.entropy_samples",
                format!("at most {}", limits::MAX_ENTROPY_SAMPLES),
            ));
        }
        let n_eff = self.swarm.agents.min(m.entropy_max_agents);
        let pairs = self.entropy_pairs();
        if pairs > limits::MAX_ENTROPY_PAIRS {
            return Err(err(
                file,
                "metrics.entropy_samples",
                format!(
                    "{} placements of {n_eff} foragers visit {pairs:.3e} point pairs; at most \
                     {:.0e} (lower metrics.entropy_samples or metrics.entropy_max_agents)",
                    m.entropy_samples,
                    limits::MAX_ENTROPY_PAIRS as f64
                ),
            ));
        }
        if !(fin(m.event_window) && m.event_window > 0.0) {
            return Err(err(file, "metrics.event_window", "must be > 0 and finite"));
        }
        events::validate(self, file)?;
        if m.routes.len() > limits::MAX_ROUTES {
            return Err(err(
                file,
                "metrics.routes",
                format!(
                    "{} rectangles; at most {}",
                    m.routes.len(),
                    limits::MAX_ROUTES
                ),
            ));
        }
        for (i, r) in m.routes.iter().enumerate() {
            if !(r.iter().all(|v| fin(*v)) && r[0] < r[2] && r[1] < r[3]) {
                return Err(err(
                    file,
                    format!("metrics.routes[{i}]"),
                    "must be [x0, y0, x1, y1] with finite x0 < x1 and y0 < y1 (m)",
                ));
            }
        }
        if m.dmin.iter().any(|[n, k]| *n == 0 || *k == 0) {
            return Err(err(
                file,
                "metrics.dmin",
                "each [n, m] needs n >= 1 and m >= 1",
            ));
        }
        Ok(())
    }

    /// `[elisa3]` (Elisa-3 worlds): the physics parameters, the run's tick budget, and that
    /// the bodies can be built (the formation fits at the nest).
    fn validate_elisa3(&self, file: &str, geo: &Geometry, q: f64) -> Result<(), ConfigError> {
        let run = &self.run;
        if let Some((key, rule)) = self.elisa3.validate(run.tau).into_iter().next() {
            return Err(err(file, format!("elisa3.{key}"), rule));
        }
        let per_step = (run.tau / self.elisa3.physics_dt).round();
        if per_step > limits::MAX_PHYSICS_TICKS_PER_STEP as f64 {
            return Err(err(
                file,
                "elisa3.physics_dt",
                format!(
                    "τ / physics_dt = {per_step:.3e} physics ticks per control step; at \
                     most {}",
                    limits::MAX_PHYSICS_TICKS_PER_STEP
                ),
            ));
        }
        let ticks = per_step * q.round();
        if ticks > limits::MAX_PHYSICS_TICKS as f64 {
            return Err(err(
                file,
                "run.duration",
                format!(
                    "{ticks:.3e} Elisa-3 physics ticks (steps × τ / physics_dt); at most \
                     {:.0e}",
                    limits::MAX_PHYSICS_TICKS as f64
                ),
            ));
        }
        // the bodies can be built: the formation fits at the nest, every obstacle is solid
        crate::elisa3::check_layout(geo, self.swarm.agents as usize, &self.elisa3).map_err(
            |e| {
                use crate::elisa3::Elisa3Error as E;
                let key = match &e {
                    E::TooManyRobots { .. } => "swarm.agents".to_string(),
                    E::FormationDoesNotFit { .. } => "world.nest".to_string(),
                    E::InvalidParam { key, .. } => format!("elisa3.{key}"),
                    E::BadObstacle { index } => format!("world.obstacles[{index}]"),
                    E::NotFree { .. } => "world".to_string(),
                };
                err(file, key, e.to_string())
            },
        )?;
        Ok(())
    }

    /// Tours: at most `MAX_LEGS − 1` waypoints, each centre in the arena and free, no two
    /// regions (the nest included) overlapping, `controller.legs` = K.
    fn validate_waypoints(&self, file: &str, geo: &Geometry) -> Result<(), ConfigError> {
        let w = &self.world;
        let max = swarm_controller::MAX_LEGS - 1;
        if w.waypoints.len() > max {
            return Err(err(
                file,
                "world.waypoints",
                format!(
                    "{} waypoints; a tour visits at most {max} regions besides the nest",
                    w.waypoints.len()
                ),
            ));
        }
        if self.controller.legs != self.legs() {
            return Err(err(
                file,
                "controller.legs",
                format!(
                    "is the number of regions of the tour ({}, from world.waypoints); leave it \
                     out",
                    self.legs()
                ),
            ));
        }
        let centre = |c: [f64; 2]| Vec2::new(c[0], c[1]);
        let mut seen = vec![("world.nest".to_string(), centre(w.nest))];
        for (i, &c) in w.waypoints.iter().enumerate() {
            let key = format!("world.waypoints[{i}]");
            let p = centre(c);
            check_region_centre(file, &key, c, geo)?;
            if let Some((other, _)) = seen
                .iter()
                .find(|(_, q)| (p - q).norm() <= 2.0 * w.region_radius)
            {
                return Err(err(
                    file,
                    key,
                    format!("overlaps the region of {other} (centres closer than 2·region_radius)"),
                ));
            }
            seen.push((key, p));
        }
        Ok(())
    }

    fn geometry_from(&self, obstacles: Vec<Polygon>) -> Geometry {
        let w = &self.world;
        let waypoints = w
            .waypoints
            .iter()
            .skip(1)
            .map(|c| Disc {
                centre: Vec2::new(c[0], c[1]),
                radius: w.region_radius,
            })
            .collect();
        Geometry::new(
            Vec2::new(w.size[0], w.size[1]),
            obstacles,
            Disc {
                centre: Vec2::new(w.nest[0], w.nest[1]),
                radius: w.region_radius,
            },
            Disc {
                centre: Vec2::new(w.food[0], w.food[1]),
                radius: w.region_radius,
            },
        )
        .with_law(ParticleLaw {
            wall: w.wall,
            compass: w.compass,
        })
        .with_waypoints(waypoints)
    }

    /// The world geometry (the configuration must have been validated).
    pub fn geometry(&self) -> Geometry {
        let polys = self
            .world
            .obstacles
            .iter()
            .filter_map(|o| Polygon::new(o.iter().map(|p| Vec2::new(p[0], p[1])).collect()).ok())
            .collect();
        self.geometry_from(polys)
    }

    /// Point pairs one entropy evaluation with its S_max normalisation visits at most:
    /// (entropy_samples + 1) · n² with n = min(swarm.agents, metrics.entropy_max_agents).
    pub fn entropy_pairs(&self) -> u128 {
        let n = self.swarm.agents.min(self.metrics.entropy_max_agents) as u128;
        (self.metrics.entropy_samples as u128 + 1) * n * n
    }

    /// Trace rows of one run snapshotting every agent every `every` steps (0 = none).
    pub fn trace_rows(&self, every: u64) -> u64 {
        if every == 0 {
            return 0;
        }
        (self.steps() / every + 1).saturating_mul(self.swarm.agents as u64)
    }

    /// Refuse `runs` runs traced every `every` steps when their rows exceed
    /// [`limits::MAX_TRACE_ROWS`]; the error is the rule, for the caller to prefix with the
    /// flag or key that asked for the trace.
    pub fn check_trace(&self, every: u64, runs: u64) -> Result<(), String> {
        let rows = self.trace_rows(every).saturating_mul(runs);
        if rows > limits::MAX_TRACE_ROWS {
            let min_every = (self.steps().saturating_mul(self.swarm.agents as u64))
                .saturating_mul(runs)
                / limits::MAX_TRACE_ROWS
                + 1;
            return Err(format!(
                "{} agents × {} steps / {every}{} is {rows} trace rows; at most {} (trace \
                 every {min_every} steps or more)",
                self.swarm.agents,
                self.steps(),
                if runs > 1 {
                    format!(" × {runs} runs")
                } else {
                    String::new()
                },
                limits::MAX_TRACE_ROWS
            ));
        }
        Ok(())
    }

    /// Number of control steps.
    pub fn steps(&self) -> u64 {
        (self.run.duration / self.run.tau).round() as u64
    }

    /// The metric window [k0, T] in seconds.
    pub fn window(&self) -> [f64; 2] {
        self.run
            .metric_window
            .unwrap_or([self.run.duration / 2.0, self.run.duration])
    }
}

/// The `configs/` directory of the workspace (for tests and defaults).
pub fn workspace_configs_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs")
}

#[cfg(test)]
mod tests {
    use super::*;

    const BASE: &str = r#"
[world]
size = [3.0, 2.5]
nest = [-1.0, 0.0]
food = [1.0, 0.0]
obstacles = [[[-0.3, -0.45], [-0.3, 0.45], [0.3, 0.45], [0.3, -0.45]]]
"#;

    fn load(extra: &str, sets: &[&str]) -> Result<Config, ConfigError> {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        Config::from_toml_str(&format!("{BASE}{extra}"), "test.toml", &sets)
    }

    #[test]
    fn the_extended_preset_replaces_the_files_turns_and_stall_escape() {
        let file =
            "[controller]\nrandom_turn = \"uniform\"\nstall_steps = 0\npreset = \"extended\"\n";
        let c = load(file, &[]).unwrap();
        assert_eq!(
            c.controller.random_turn,
            swarm_controller::RandomTurn::Normal
        );
        assert_eq!(c.controller.stall_steps, 10);
        // the same from the command line, on a file that names the thesis's values
        let c = load(
            "[controller]\nstall_steps = 0\n",
            &["controller.preset=extended"],
        )
        .unwrap();
        assert_eq!(c.controller.stall_steps, 10);
        let c = load("", &["controller.preset=thesis"]).unwrap();
        assert_eq!(
            c.controller.random_turn,
            swarm_controller::RandomTurn::Uniform
        );
        assert_eq!(c.controller.stall_steps, 0);
    }

    #[test]
    fn a_set_of_a_preset_key_wins_over_the_preset() {
        let c = load(
            "",
            &["controller.stall_steps=4", "controller.preset=extended"],
        )
        .unwrap();
        assert_eq!(c.controller.stall_steps, 4);
        assert_eq!(
            c.controller.random_turn,
            swarm_controller::RandomTurn::Normal
        );
    }

    #[test]
    fn an_unknown_preset_is_refused_naming_the_key() {
        let e = load("[controller]\npreset = \"fast\"\n", &[])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("controller.preset") && e.contains("extended"),
            "{e}"
        );
        let e = load("[controller]\npreset = 3\n", &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("controller.preset"), "{e}");
    }

    #[test]
    fn minimal_config_takes_table_5_1_defaults() {
        let c = load("", &[]).unwrap();
        assert_eq!(c.radio.range, 0.4);
        assert_eq!(c.swarm.agents, 101);
        assert_eq!(c.controller.lambda, 0.8);
        assert_eq!(c.window(), [150.0, 300.0]);
    }

    #[test]
    fn unknown_key_is_rejected_with_its_path() {
        let e = load("[radio]\nrange = 0.4\nrnage = 1\n", &[]).unwrap_err();
        assert_eq!(e.file, "test.toml");
        assert!(e.key.starts_with("radio"), "{e}");
        assert!(e.rule.contains("unknown field"), "{e}");
    }

    #[test]
    fn out_of_range_values_name_key_and_rule() {
        let cases = [
            ("controller.rho_w=1.5", "controller.rho_w"),
            ("radio.range=0", "radio.range"),
            ("radio.range=-1", "radio.range"),
            ("swarm.agents=0", "swarm.agents"),
            ("world.nest=[5.0, 0.0]", "world.nest"),
            ("world.food=[0.0, 0.0]", "world.food"),
            ("world.food=[-0.9, 0.0]", "world.food"),
            ("run.tau=-1", "run.tau"),
            ("radio.n_buf=0", "radio.n_buf"),
        ];
        for (set, key) in cases {
            let e = load("", &[set]).unwrap_err();
            assert_eq!(e.key, key, "{set}: {e}");
        }
        let e = load("", &["swarm.agents=-3"]).unwrap_err();
        assert_eq!(e.key, "swarm.agents", "{e}");
    }

    #[test]
    fn bad_waypoints_are_rejected_naming_the_key() {
        let tour = |wps: &str, extra: &str| {
            let text = BASE.replace("food = [1.0, 0.0]", &format!("waypoints = {wps}"));
            Config::from_toml_str(&format!("{text}{extra}"), "tour.toml", &[])
        };
        let c = tour("[[1.0, 0.0], [0.0, 0.9]]", "").unwrap();
        assert_eq!((c.controller.legs, c.world.food), (3, [1.0, 0.0]));
        assert_eq!(c.geometry().waypoints.len(), 1);
        let cases = [
            (
                "[[1.0, 0.0], [1.1, 0.1]]",
                "",
                "world.waypoints[1]",
                "overlaps",
            ),
            (
                "[[1.0, 0.0], [-0.9, 0.2]]",
                "",
                "world.waypoints[1]",
                "overlaps",
            ),
            (
                "[[1.0, 0.0], [5.0, 0.0]]",
                "",
                "world.waypoints[1]",
                "inside the arena",
            ),
            (
                "[[1.0, 0.0], [0.0, 0.0]]",
                "",
                "world.waypoints[1]",
                "obstacle",
            ),
            (
                "[[1.0, 0.0], [0.0, 0.9], [0.0, -0.9], [1.0, 0.9]]",
                "",
                "world.waypoints",
                "at most",
            ),
            ("[]", "", "world.waypoints", "at least one"),
            ("3", "", "world.waypoints", "list"),
            (
                "[[1.0, 0.0], [0.0, 0.9]]",
                "food = [1.0, 0.1]\n",
                "world.food",
                "first waypoint",
            ),
            (
                "[[1.0, 0.0], [0.0, 0.9]]",
                "[controller]\nlegs = 2\n",
                "controller.legs",
                "tour",
            ),
            (
                "[[1.0, 0.0], [0.0, \"a\"]]",
                "",
                "world.waypoints[1][1]",
                "invalid type",
            ),
        ];
        for (wps, extra, key, rule) in cases {
            let e = tour(wps, extra).unwrap_err();
            assert_eq!(
                (e.file.as_str(), e.key.as_str()),
                ("tour.toml", key),
                "{wps}: {e}"
            );
            assert!(e.rule.contains(rule), "{wps}: {e}");
        }
        // legs without waypoints, and a misspelt key
        let e = load("[controller]\nlegs = 3\n", &[]).unwrap_err();
        assert_eq!(e.key, "controller.legs", "{e}");
        let e = load("", &["world.waypionts=[[1.0, 0.0]]"]).unwrap_err();
        assert!(
            e.key.starts_with("world") && e.rule.contains("unknown field"),
            "{e}"
        );
    }

    #[test]
    fn bad_route_rectangles_are_rejected_naming_the_key() {
        for (set, key) in [
            (
                "metrics.routes=[[0.3, 0.0, -0.3, 1.0]]",
                "metrics.routes[0]",
            ),
            (
                "metrics.routes=[[0, 0, 1, 1], [0.0, 1.0, 1.0, 1.0]]",
                "metrics.routes[1]",
            ),
            ("metrics.routes=[[0.0, 0.0, 1.0, nan]]", "metrics.routes[0]"),
            ("metrics.routes=[[0.0, 0.0, 1.0]]", "metrics"),
        ] {
            let e = load("", &[set]).unwrap_err();
            assert!(e.key.starts_with(key), "{set}: {e}");
        }
        let many = format!("metrics.routes=[{}]", ["[0, 0, 1, 1]"; 9].join(", "));
        let e = load("", &[&many]).unwrap_err();
        assert_eq!(e.key, "metrics.routes", "{e}");
        assert!(load("", &["metrics.routes=[[0, 0, 1, 1]]"]).is_ok());
    }

    #[test]
    fn bad_polygons_are_rejected() {
        let e = load("", &["world.obstacles=[[[0,0],[1,1],[1,0],[0,1.5]]]"]).unwrap_err();
        assert_eq!(e.key, "world.obstacles[0]");
        assert!(e.rule.contains("not simple"), "{e}");
        let e = load("", &["world.obstacles=[[[0,0],[1,0]]]"]).unwrap_err();
        assert!(e.rule.contains("at least 3"), "{e}");
    }

    #[test]
    fn malformed_set_is_an_error_not_a_panic() {
        assert_eq!(load("", &["radio.range"]).unwrap_err().key, "radio.range");
        assert!(load("", &["=3"]).is_err());
        assert!(load("", &["radio..range=3"]).is_err());
        assert!(load("", &["radio.range.x=3"]).is_err());
        let e = load("", &["radio.range=abc"]).unwrap_err();
        assert_eq!(e.key, "radio.range");
    }

    #[test]
    fn set_overrides_nested_keys() {
        let c = load(
            "",
            &["controller.epsilon=0.25", "radio.n_buf=5", "run.seed=9"],
        )
        .unwrap();
        assert_eq!(c.controller.epsilon, 0.25);
        assert_eq!(c.radio.n_buf, Some(5));
        assert_eq!(c.run.seed, 9);
    }

    #[test]
    fn seeds_past_the_largest_toml_integer_are_refused_by_name() {
        let mut c = load("", &[]).unwrap();
        c.run.seed = limits::MAX_SEED;
        assert!(c.validate("f.toml").is_ok());
        c.run.seed = limits::MAX_SEED + 1;
        let e = c.validate("f.toml").unwrap_err();
        assert_eq!((e.file.as_str(), e.key.as_str()), ("f.toml", "run.seed"));
        assert!(check_seeds(limits::MAX_SEED - 9, 10).is_ok());
        let e = check_seeds(limits::MAX_SEED - 9, 11).unwrap_err();
        assert!(e.contains("+ 10"), "{e}");
        assert!(check_seeds(u64::MAX, 2).is_err());
        assert!(check_seeds(1, 0).is_ok());
    }

    #[test]
    fn input_files_that_are_not_small_regular_files_are_refused_by_name() {
        let dir = std::env::temp_dir().join(format!("swarm-input-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let ok = dir.join("ok.toml");
        std::fs::write(&ok, "a = 1\n").unwrap();
        assert_eq!(read_input(&ok).unwrap(), "a = 1\n");
        // exactly the limit is read; one byte more is refused from the metadata
        let edge = dir.join("edge.toml");
        std::fs::write(&edge, vec![b'#'; limits::MAX_INPUT_BYTES as usize]).unwrap();
        assert_eq!(
            read_input(&edge).unwrap().len() as u64,
            limits::MAX_INPUT_BYTES
        );
        let big = dir.join("big.toml");
        std::fs::write(&big, vec![b'#'; limits::MAX_INPUT_BYTES as usize + 1]).unwrap();
        let e = read_input(&big).unwrap_err();
        assert!(
            e.to_string().contains("big.toml") && e.rule.contains("1048577 bytes"),
            "{e}"
        );
        // a device is refused without a read (/dev/zero would never end)
        let e = read_input(Path::new("/dev/zero")).unwrap_err();
        assert!(
            e.to_string().starts_with("/dev/zero: ") && e.rule.contains("character device"),
            "{e}"
        );
        let e = read_input(&dir).unwrap_err();
        assert!(e.rule.contains("a directory"), "{e}");
        let bin = dir.join("bin.toml");
        std::fs::write(&bin, [b'a', 0xff, b'b']).unwrap();
        assert!(read_input(&bin).unwrap_err().rule.contains("not UTF-8"));
        let e = Config::load(&dir.join("missing.toml"), &[]).unwrap_err();
        assert_eq!(e.key, "-");
        assert!(e.rule.starts_with("cannot read: "), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn speeds_outside_the_stated_range_are_refused() {
        for ok in [limits::MIN_SPEED, 1.0, limits::MAX_SPEED] {
            assert!(check_speed(ok).is_ok(), "{ok}");
        }
        for bad in [0.0, -1.0, 1e-4, 1e9, 1e308, f64::NAN, f64::INFINITY] {
            let e = check_speed(bad).unwrap_err();
            assert!(e.contains("[0.001, 10000]"), "{bad}: {e}");
        }
    }
}
