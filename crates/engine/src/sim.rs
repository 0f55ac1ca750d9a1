//! One run of the in-process engine from a configuration, and its summary (docs/spec.md §7).

use crate::config::{Config, WorldModel};
use crate::host::InProcessHost;
use crate::lockstep::{initial_poses, Lockstep};
use crate::run_state::{Counters, MessageCounts, TraceRow, TripRecord};
use crate::run_state::{RunState, TraceSink};
use crate::world::{ParticleWorld, World};
use serde::{Deserialize, Serialize};
use swarm_controller::seeding::{rng_for, Stream};
use swarm_controller::step::Snapshot;
use swarm_controller::{initial_state, Agent, Foraging, MAX_LEGS};

/// d_min(n, m) of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DminValue {
    /// n: consecutive trips per window.
    pub n: u32,
    /// m: how many of the smallest windows are averaged.
    pub m: u32,
    /// d_min(n, m) (s); `None` when no agent made n + 1 trips.
    pub value_s: Option<f64>,
}

/// Wall-clock figures: excluded from determinism comparisons.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    /// Wall-clock time of the run (s).
    pub wall_time_s: f64,
    /// Agent steps (N × control steps) per wall-clock second.
    pub agent_steps_per_s: f64,
}

/// The summary of one run (`summary.json`); `None` is written as null.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// The run seed.
    pub seed: u64,
    /// The world's name (`world.name`).
    pub world: String,
    /// The world model: `"particle"` or `"elisa3"`.
    pub model: String,
    /// N, the number of agents.
    pub agents: u32,
    /// Simulated time run (s).
    pub duration_s: f64,
    /// The metric window [k0, T] (s).
    pub window_s: [f64; 2],
    /// Trips completed in the whole run.
    pub trips: u64,
    /// Trips completed in the metric window (k0, T].
    pub trips_in_window: u64,
    /// When the first forager reached the food (s; the first F1 trip).
    pub first_food_time_s: Option<f64>,
    /// When an agent first got back to the nest after reaching the food (s).
    pub convergence_time_s: Option<f64>,
    /// Average navigation delay over all agents (s, 5.3); `None` without trips.
    pub nav_delay_all_s: Option<f64>,
    /// Average navigation delay over the foragers only (s); `None` without trips.
    pub nav_delay_foragers_s: Option<f64>,
    /// Beacons at the end (alive or paused).
    pub beacons_final: u64,
    /// Alive foragers at the end.
    pub foragers_final: u64,
    /// Normalised social entropy S̄ of the final foragers (5.8); `None` when skipped.
    pub entropy_final: Option<f64>,
    /// Social entropy S(A, δ_r) of the final foragers, before normalisation.
    pub entropy_raw_final: Option<f64>,
    /// The shortest obstacle-free path between the regions (m).
    pub lower_bound_m: Option<f64>,
    /// That path's length over v0 (s).
    pub lower_bound_s: Option<f64>,
    /// d_min(n, m) for each pair of `metrics.dmin`.
    pub dmin: Vec<DminValue>,
    /// The run's counters.
    pub counters: Counters,
    /// Radio messages sent and delivered.
    #[serde(default)]
    pub messages: MessageCounts,
    /// Dynamic worlds: one entry per applied `[[events]]` entry (absent without events).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub events: Vec<crate::dynamics::EventSummary>,
    /// Tours between waypoints (K > 2 only, absent for the thesis's two regions): tours
    /// completed (legs 1..K in order by one agent, see `swarm_metrics::count_tours`), in
    /// all and in the metric window.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tours: Option<u64>,
    /// Tours completed in the metric window (K > 2 only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tours_in_window: Option<u64>,
    /// Route occupancy (`metrics.routes`, absent without): forager-steps inside each
    /// rectangle over the metric window.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub route_occupancy: Vec<u64>,
    /// Wall-clock figures.
    pub timing: Timing,
}

/// Everything a run produces.
#[derive(Clone, Debug)]
pub struct RunOutput {
    /// The run's summary.
    pub summary: Summary,
    /// Every trip, in order.
    pub trips: Vec<TripRecord>,
    /// The trace rows kept in memory (empty when streamed or not traced).
    pub trace: Vec<TraceRow>,
}

/// The starting agents of a run (the same in every host).
pub fn initial_agents(cfg: &Config, headings: &[f64]) -> Vec<Agent> {
    initial_agents_with(cfg, headings)
}

/// [`initial_agents`] with beacon memories of `L` legs.
fn initial_agents_with<const L: usize>(cfg: &Config, headings: &[f64]) -> Vec<Agent<L>> {
    (0..cfg.swarm.agents as usize)
        .map(|i| {
            let state = initial_state(i as u64, &cfg.controller);
            Agent::with_legs(cfg.run.seed, i as u64, state, headings[i])
        })
        .collect()
}

/// The world of a run. Fails only for a configuration that did not pass
/// [`Config::validate`].
pub fn build_world(cfg: &Config) -> Result<Box<dyn World>, crate::elisa3::Elisa3Error> {
    Ok(match cfg.world.model {
        WorldModel::Particle => {
            let (pos, head) = initial_poses(cfg);
            Box::new(ParticleWorld::new(cfg.geometry(), pos, head))
        }
        WorldModel::Elisa3 => Box::new(crate::elisa3::Elisa3Model::new(
            &cfg.geometry(),
            cfg.swarm.agents as usize,
            &cfg.elisa3,
            cfg.run.tau,
            cfg.run.seed,
        )?),
    })
}

/// The world, the agents' start headings (their first compass reading) and the agents.
pub fn build_start(
    cfg: &Config,
) -> Result<(Box<dyn World>, Vec<Agent>), crate::elisa3::Elisa3Error> {
    build_start_with(cfg)
}

/// [`build_start`] with beacon memories of `L` legs.
pub fn build_start_with<const L: usize>(
    cfg: &Config,
) -> Result<(Box<dyn World>, Vec<Agent<L>>), crate::elisa3::Elisa3Error> {
    let world = build_world(cfg)?;
    let headings: Vec<f64> = (0..world.len()).map(|i| world.compass(i)).collect();
    let agents = initial_agents_with(cfg, &headings);
    Ok((world, agents))
}

/// A configuration turned into the random-swarm baseline (5.2.1): ε = 1, no beacons.
pub fn random_baseline(cfg: &Config) -> Config {
    let mut c = cfg.clone();
    c.controller.epsilon = 1.0;
    c.controller.beacons = false;
    c
}

/// Run `i` (from 0) of a batch of runs of `cfg`: the same configuration with seed
/// `run.seed + i` (`orchestrator sim --runs`, the Python bindings' batches).
pub fn seeded(cfg: &Config, i: u64) -> Config {
    let mut c = cfg.clone();
    c.run.seed = cfg.run.seed.wrapping_add(i);
    c
}

/// Run `cfg` in-process. `trace_every` > 0 snapshots all agents every that many steps.
/// Panics only for a configuration that did not pass [`Config::validate`] (use
/// [`try_run`] for one built by hand).
pub fn run(cfg: &Config, trace_every: u64, progress: impl FnMut(u64)) -> RunOutput {
    try_run(cfg, trace_every, progress).expect("a configuration that passed Config::validate")
}

/// [`run`], returning the world-building error instead of panicking.
pub fn try_run(
    cfg: &Config,
    trace_every: u64,
    mut progress: impl FnMut(u64),
) -> Result<RunOutput, crate::elisa3::Elisa3Error> {
    run_unobserved(cfg, trace_every, None, &mut progress).map(|(out, _)| out)
}

/// A run without an observer. Without a tour (K = 2: the thesis's runs) the engine holds
/// its beacon records with exactly 2 legs instead of [`MAX_LEGS`] (half the memory traffic
/// of a step); the numbers, and so the outputs, are the same either way (tested).
///
/// The callbacks are trait objects from here down, so the driver is compiled once, in this
/// crate, and not again in every crate that runs the engine with a closure of its own.
fn run_unobserved(
    cfg: &Config,
    trace_every: u64,
    sink: Option<Box<dyn TraceSink>>,
    progress: &mut dyn FnMut(u64),
) -> Result<(RunOutput, std::io::Result<()>), crate::elisa3::Elisa3Error> {
    if cfg.controller.legs <= 2 {
        run_observed::<2>(cfg, trace_every, sink, progress, None)
    } else {
        run_observed::<MAX_LEGS>(cfg, trace_every, sink, progress, None)
    }
}

/// Why a run with a streamed trace failed.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The world could not be built.
    #[error(transparent)]
    World(#[from] crate::elisa3::Elisa3Error),
    /// Writing the streamed trace failed.
    #[error("writing the trace: {0}")]
    Trace(#[from] std::io::Error),
}

/// [`try_run`], streaming the trace into `sink` (when given) instead of keeping it in
/// [`RunOutput::trace`] (which is then empty): memory stays bounded for any duration.
pub fn run_with(
    cfg: &Config,
    trace_every: u64,
    sink: Option<Box<dyn TraceSink>>,
    mut progress: impl FnMut(u64),
) -> Result<RunOutput, RunError> {
    let (out, trace) = run_unobserved(cfg, trace_every, sink, &mut progress)?;
    trace?;
    Ok(out)
}

/// [`try_run`] with `observe(&driver)` called at the start (step 0) and after every step
/// (the live view's hook: it may block, which pauses the run).
pub fn try_run_observed(
    cfg: &Config,
    trace_every: u64,
    mut progress: impl FnMut(u64),
    mut observe: impl FnMut(&Lockstep),
) -> Result<RunOutput, crate::elisa3::Elisa3Error> {
    run_observed(cfg, trace_every, None, &mut progress, Some(&mut observe)).map(|(out, _)| out)
}

/// [`try_run_observed`] streaming the trace into `sink` as [`run_with`] does.
pub fn run_observed_with(
    cfg: &Config,
    trace_every: u64,
    sink: Option<Box<dyn TraceSink>>,
    mut progress: impl FnMut(u64),
    mut observe: impl FnMut(&Lockstep),
) -> Result<RunOutput, RunError> {
    let (out, trace) = run_observed(cfg, trace_every, sink, &mut progress, Some(&mut observe))?;
    trace?;
    Ok(out)
}

/// A run, and how finishing its streamed trace went (always `Ok` without a sink).
fn run_observed<const L: usize>(
    cfg: &Config,
    trace_every: u64,
    sink: Option<Box<dyn TraceSink>>,
    progress: &mut dyn FnMut(u64),
    mut observe: Option<&mut dyn FnMut(&Lockstep<L>)>,
) -> Result<(RunOutput, std::io::Result<()>), crate::elisa3::Elisa3Error> {
    let t0 = std::time::Instant::now();
    let (world, agents) = build_start_with::<L>(cfg)?;
    let snaps = agents.iter().map(Snapshot::of).collect();
    let mut host = InProcessHost::new(cfg, agents);
    let mut ls = Lockstep::new(cfg, world, snaps, trace_every);
    if let Some(sink) = sink {
        ls.rs.stream_trace(sink);
    }
    // an observer (the live view) asks what one agent heard: `Lockstep::watch_hearing`
    // the observer sees the start (step 0) and every step after it; what it waits at the
    // start (the live view: for a page to open) is not the run's wall time
    let waited = std::time::Instant::now();
    if let Some(observe) = observe.as_mut() {
        observe(&ls);
    }
    let t0 = t0 + waited.elapsed();
    while ls.rs.step < ls.rs.steps {
        ls.step(&mut host);
        progress(ls.rs.step);
        if let Some(observe) = observe.as_mut() {
            observe(&ls);
        }
    }
    let trace = ls.rs.finish_trace();
    let mut summary = summarise(cfg, &ls);
    let wall = t0.elapsed().as_secs_f64();
    summary.timing = Timing {
        wall_time_s: wall,
        agent_steps_per_s: (cfg.swarm.agents as f64 * ls.rs.steps as f64) / wall.max(1e-12),
    };
    let out = RunOutput {
        summary,
        trips: std::mem::take(&mut ls.rs.trips),
        trace: std::mem::take(&mut ls.rs.trace),
    };
    Ok((out, trace))
}

/// The metrics of a finished run (docs/spec.md §7).
pub fn summarise<const L: usize>(cfg: &Config, ls: &Lockstep<L>) -> Summary {
    summarise_state(cfg, &ls.rs, &*ls.world)
}

/// The metrics of a finished run from its run state and world (docs/spec.md §7).
pub fn summarise_state<const L: usize>(
    cfg: &Config,
    rs: &RunState<L>,
    world: &dyn World,
) -> Summary {
    let n = cfg.swarm.agents as usize;
    let tau = cfg.run.tau;
    let [k0, t_end] = cfg.window();
    let trips_in_window = rs
        .trips
        .iter()
        .filter(|t| t.time_s > k0 && t.time_s <= t_end)
        .count() as u64;
    let forager_seconds: f64 = rs
        .foragers_per_step
        .iter()
        .enumerate()
        .filter(|(k, _)| {
            let t = *k as f64 * tau;
            t >= k0 && t < t_end
        })
        .map(|(_, &f)| f as f64 * tau)
        .sum();
    let first_food = rs
        .trips
        .iter()
        .find(|t| t.from == Foraging::F1)
        .map(|t| t.time_s);
    let mut saw_food = vec![false; n];
    let mut convergence = None;
    let mut per_agent: Vec<Vec<f64>> = vec![Vec::new(); n];
    for t in &rs.trips {
        let a = t.agent as usize;
        per_agent[a].push(t.time_s);
        // leg 1 ends in the food; a trip back into the nest (F1 again) closes the tour
        if t.from == Foraging::F1 {
            saw_food[a] = true;
        } else if t.to == Foraging::F1 && saw_food[a] && convergence.is_none() {
            convergence = Some(t.time_s);
        }
    }
    let geo = world.geometry();
    let foragers = rs.forager_positions(world);
    let (entropy, entropy_raw) =
        if !foragers.is_empty() && foragers.len() <= cfg.metrics.entropy_max_agents as usize {
            let s = swarm_metrics::social_entropy(&foragers, cfg.metrics.robot_diameter);
            let mut rng = rng_for(cfg.run.seed, Stream::Metrics, foragers.len() as u64, 0);
            let s_max = swarm_metrics::max_random_entropy(
                foragers.len(),
                cfg.metrics.entropy_samples as usize,
                cfg.metrics.robot_diameter,
                &mut rng,
                |r| {
                    let p = geo.sample_free(r);
                    [p.x, p.y]
                },
            );
            (swarm_metrics::normalised_entropy(s, s_max), Some(s))
        } else {
            (None, None)
        };
    let lower_m = geo.shortest_path_between_regions();
    Summary {
        seed: cfg.run.seed,
        world: cfg.world.name.clone(),
        model: match cfg.world.model {
            WorldModel::Particle => "particle".into(),
            WorldModel::Elisa3 => "elisa3".into(),
        },
        agents: cfg.swarm.agents,
        duration_s: rs.step as f64 * tau,
        window_s: [k0, t_end],
        trips: rs.trips.len() as u64,
        trips_in_window,
        first_food_time_s: first_food,
        convergence_time_s: convergence,
        nav_delay_all_s: swarm_metrics::nav_delay_all(n, t_end - k0, trips_in_window),
        nav_delay_foragers_s: swarm_metrics::nav_delay_foragers(forager_seconds, trips_in_window),
        beacons_final: rs.beacon_count() as u64,
        foragers_final: foragers.len() as u64,
        entropy_final: entropy,
        entropy_raw_final: entropy_raw,
        lower_bound_m: lower_m,
        lower_bound_s: lower_m.map(|d| d / cfg.controller.v0),
        dmin: cfg
            .metrics
            .dmin
            .iter()
            .map(|&[dn, dm]| DminValue {
                n: dn,
                m: dm,
                value_s: swarm_metrics::d_min(&per_agent, dn as usize, dm as usize),
            })
            .collect(),
        counters: rs.counters,
        messages: rs.messages,
        events: match &rs.dynamics {
            Some(d) => {
                let times: Vec<f64> = rs.trips.iter().map(|t| t.time_s).collect();
                crate::dynamics::summaries(
                    &d.records,
                    &times,
                    &rs.foragers_per_step,
                    tau,
                    rs.step as f64 * tau,
                    cfg.metrics.event_window,
                )
            }
            None => Vec::new(),
        },
        tours: (cfg.controller.legs > 2).then(|| count_tours_until(rs, cfg, f64::INFINITY)),
        tours_in_window: (cfg.controller.legs > 2)
            .then(|| count_tours_until(rs, cfg, t_end) - count_tours_until(rs, cfg, k0)),
        route_occupancy: rs.route_counts.clone(),
        timing: Timing::default(),
    }
}

/// Tours completed by `t` (a tour counts when its last leg ends).
fn count_tours_until<const L: usize>(rs: &RunState<L>, cfg: &Config, t: f64) -> u64 {
    let legs = rs
        .trips
        .iter()
        .take_while(|r| r.time_s <= t)
        .map(|r| (r.agent, r.from.idx(), r.to.idx()));
    swarm_metrics::count_tours(legs, cfg.swarm.agents as usize, cfg.controller.legs)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::workspace_configs_dir;
    use crate::lockstep::HeardLast;

    fn without_timing(mut s: Summary) -> Summary {
        s.timing = Timing::default();
        s
    }

    /// The live view's inspector on the fast path: a run whose agents answer inside the
    /// phases' scans keeps what the watched agent heard, the same record as a run whose
    /// agents answer in rounds (which keeps everyone's) for every agent watched in turn, and
    /// the two runs are the same run. Also with noise, a listening buffer and moving beacons
    /// (what a beacon hears from beacons), and with the scans in parallel chunks.
    #[test]
    fn a_watched_agent_hears_on_the_fast_path_what_it_hears_in_rounds() {
        let cases: [&[&str]; 2] = [
            &[],
            &[
                "radio.sigma_w=0.1",
                "radio.n_buf=3",
                "controller.switching=true",
                "controller.moving_beacons=true",
            ],
        ];
        for (case, sets) in cases.iter().enumerate() {
            let mut sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
            sets.push("run.duration=150".into());
            let cfg = Config::load(&workspace_configs_dir().join("symmetric.toml"), &sets)
                .expect("test config");
            let start = || {
                let (world, agents) = build_start_with::<2>(&cfg).unwrap();
                let snaps = agents.iter().map(Snapshot::of).collect();
                let host = InProcessHost::new(&cfg, agents);
                let mut ls = Lockstep::<2>::new(&cfg, world, snaps, 10);
                // the second case in chunks, as a large swarm's scans run
                ls.parallel_from = if case == 1 { 8 } else { ls.parallel_from };
                (ls, host)
            };
            let (mut rounds, mut rh) = start();
            rounds.record_hearing(true);
            let (mut fast, mut fh) = start();
            let n = cfg.swarm.agents;
            let (mut kept, mut foragers, mut beacons) = (0, 0, 0);
            while rounds.rs.step < rounds.rs.steps {
                // a new agent every 7 steps, as a person clicks robots
                let watched = (rounds.rs.step as u32 / 7 * 13) % n;
                fast.watch_hearing(Some(watched));
                rounds.step(&mut rh);
                fast.step(&mut fh);
                let step = rounds.rs.step;
                assert!(fast.keeps_hearing_of(watched), "case {case} step {step}");
                let want = rounds.heard_last_step(watched);
                assert_eq!(
                    fast.heard_last_step(watched),
                    want,
                    "case {case} step {step}"
                );
                // no one else's is kept on the fast path
                assert_eq!(fast.heard_last_step((watched + 1) % n), None);
                kept += usize::from(want.is_some());
                match want {
                    Some(HeardLast::Forager { beacons: b }) => foragers += b.len(),
                    Some(HeardLast::Beacon { foragers: f, .. }) => beacons += f.len(),
                    None => {}
                }
            }
            assert!(kept > 100, "case {case}: {kept} steps with a record");
            assert!(
                foragers > 0 && beacons > 0,
                "case {case}: {foragers} {beacons}"
            );
            assert!(
                !rounds.rs.trips.is_empty(),
                "case {case}: the run makes trips"
            );
            assert_eq!(rounds.rs.trips, fast.rs.trips, "case {case}");
            assert_eq!(
                without_timing(summarise(&cfg, &rounds)),
                without_timing(summarise(&cfg, &fast)),
                "case {case}"
            );
        }
    }

    /// Without a tour the engine holds its beacon records with 2 legs: every output is the
    /// same as with records for every leg (the fleet's), also with radio noise, a listening
    /// buffer, double updating, switching and moving beacons (3.16's sums, 3.15's velocity).
    #[test]
    fn two_leg_records_give_the_same_run_as_records_for_every_leg() {
        let cases: [&[&str]; 2] = [
            &["radio.sigma_w=0.1", "radio.sigma_v=0.2", "radio.n_buf=3"],
            &[
                "controller.switching=true",
                "controller.moving_beacons=true",
                "controller.double_update=\"mirrored\"",
            ],
        ];
        for sets in cases {
            let mut sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
            sets.push("run.duration=150".into());
            let cfg = Config::load(&workspace_configs_dir().join("symmetric.toml"), &sets)
                .expect("test config");
            let (two, _) =
                run_observed::<2>(&cfg, 10, None, &mut |_| {}, Some(&mut |_: &Lockstep<2>| {}))
                    .unwrap();
            let (all, _) = run_observed::<MAX_LEGS>(&cfg, 10, None, &mut |_| {}, None).unwrap();
            assert!(!two.trips.is_empty(), "{sets:?}: the run makes trips");
            assert_eq!(two.trips, all.trips, "{sets:?}");
            assert_eq!(two.trace, all.trace, "{sets:?}");
            assert_eq!(without_timing(two.summary), without_timing(all.summary));
        }
    }
}
