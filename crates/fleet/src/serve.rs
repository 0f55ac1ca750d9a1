//! The fleet-world host loop: everything a process that plays the world of a fleet run does
//! around its [`World`] — read the run secret, create the run's table, wait for
//! every agent's hand-shake, drive the lockstep or realtime clock through the
//! [`FleetHost`], feed the live view, write the results, tell the agents to exit and remove
//! the run's files. The world-server (a simulated world) and the hardware gateway (real
//! robots) are two callers of [`serve`]: the gateway is a new speaker of the same contract,
//! not a new driver.

use crate::host::FleetHost;
use crate::{control, realtime};
use anyhow::{bail, Context, Result};
use clap::ValueEnum;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use swarm_controller::step::Snapshot;
use swarm_engine::config::{Config, WorldModel};
use swarm_engine::world::World;
use swarm_engine::Lockstep;
use swarm_engine::{output, sim};
use swarm_ipc::{Limits, RunId, TransportOptions, WorldTransport};

/// How the world-server paces a run.
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum Clock {
    /// docs/spec.md §3's phases as barriers: the same run as `orchestrator sim`.
    Lockstep,
    /// No barriers: agents step on their own timers, the world ticks on wall time × speed
    /// (τ/4, or every physics tick with bodies, whose motor loops run at 1/elisa3.physics_dt).
    Realtime,
}

/// The command-line flags every fleet world takes (the orchestrator passes them).
#[derive(clap::Args, Debug, Clone)]
pub struct FleetArgs {
    /// Run id: names the run's shared-memory table and files.
    #[arg(long)]
    pub run: String,
    /// The run's resolved configuration (TOML).
    #[arg(long)]
    pub config: PathBuf,
    /// Directory for summary.json, trips.csv, trace.csv, fleet.json.
    #[arg(long)]
    pub out: PathBuf,
    /// Trace every K steps (0 = none).
    #[arg(long, default_value_t = 0)]
    pub trace_every: u64,
    /// Phase deadline (ms, 1 to 60000): an agent that has not answered by then is silent and
    /// still that step.
    #[arg(long, default_value_t = 2000,
          value_parser = clap::value_parser!(u64).range(1..=swarm_engine::config::limits::MAX_DEADLINE_MS))]
    pub deadline_ms: u64,
    /// Lockstep: send every mover a POST_MOVE frame of its own. By default a post-move
    /// report that cannot switch the agent (outside its goal region: it only takes the
    /// compass as its heading) is answered by the world from the agent's last snapshot and
    /// handed to the agent with its next frame, which saves a frame and a wake-up per
    /// forager and step; the run is the same either way (tested).
    #[arg(long)]
    pub every_post_move: bool,
    /// Created once every service exists (agents may start then).
    #[arg(long)]
    pub ready_file: Option<PathBuf>,
    /// Write the number of completed steps here every ~0.25 s (lockstep; for a progress bar).
    #[arg(long)]
    pub progress_file: Option<PathBuf>,
    /// Read the run secret (one hex line) from this inherited file descriptor; the
    /// orchestrator passes 0, a pipe it keeps open for the whole run. With it, only agents
    /// that prove they were spawned for their slot are admitted, and end of file on the
    /// descriptor (the orchestrator is gone, however it died) stops the run cleanly.
    /// Without it every HELLO is admitted (for tests and tools).
    #[arg(long, value_name = "FD")]
    pub secret_fd: Option<i32>,
    /// Parent of the per-run folder that holds the run's table (default: the transport's,
    /// /dev/shm/swarm-iox2).
    #[arg(long)]
    pub iox_root: Option<PathBuf>,
    /// lockstep or realtime.
    #[arg(long, value_enum, default_value_t = Clock::Lockstep)]
    pub clock: Clock,
    /// Realtime clock: simulated seconds per wall second.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Control channel on stdin/stdout (line-delimited JSON): the world asks the
    /// orchestrator to respawn agents of scheduled crash failures (`{"respawn":ID}`) and
    /// reads the new pid back (`{"spawned":ID,"pid":PID}`), asks it for the signals it
    /// cannot send itself (`{"signal":ID,"sig":"stop"}`: agents on other hosts), and reads
    /// its notices of ended agent processes (`{"died":ID,"generation":G}`).
    #[arg(long)]
    pub control: bool,
    /// How long to wait for every agent's hand-shake, in seconds (the orchestrator passes a
    /// minute plus 10 ms per agent).
    #[arg(long, default_value_t = 60)]
    pub ready_timeout_s: u64,
    /// Live view: send frames to the orchestrator over this Unix socket and take the
    /// page's requests from it (what it shows, pause, step, robots paused, and with the
    /// realtime clock speed changes).
    #[arg(long)]
    pub view_socket: Option<PathBuf>,
    /// Live view: the first step waits until a page asks for a frame.
    #[arg(long, requires = "view_socket")]
    pub view_wait: bool,
}

/// What a world adds to the host loop (the simulated world needs none of it).
pub trait FleetHooks {
    /// Every agent has joined; `pids` are the process ids their HELLOs proved, of the agents
    /// that run on this machine (`None` for another host's: `--hosts`).
    fn agents_ready(&mut self, _pids: &[Option<u32>]) {}
    /// The orchestrator's notices that agents' processes ended, `(slot, generation)` (a copy
    /// of what the agent host gets; with `--control` only).
    fn death_notices(&mut self, _notices: crate::host::DeathNotices) {}
    /// The run is over (its end or a stop): called before the results are written.
    fn finished(&mut self) {}
    /// Extra keys of `fleet.json`.
    fn report(&self, _into: &mut serde_json::Map<String, serde_json::Value>) {}
}

/// The simulated world: no hooks.
pub struct NoHooks;
impl FleetHooks for NoHooks {}

/// The world a run is played in, built once the configuration is loaded.
pub struct FleetWorld {
    /// The world model.
    pub world: Box<dyn World>,
    /// The agents' snapshots at the start.
    pub snaps: Vec<Snapshot>,
    /// What the world adds to the host loop.
    pub hooks: Box<dyn FleetHooks>,
    /// `fleet.json`'s `world` (`"simulated"`, `"gateway"`).
    pub name: &'static str,
}

/// The simulated world of `cfg` (particle or Elisa-3), as the world-server plays it.
pub fn simulated(cfg: &Config) -> Result<FleetWorld> {
    let (world, agents) = sim::build_start(cfg).context("building the world")?;
    Ok(FleetWorld {
        world,
        snaps: agents.iter().map(Snapshot::of).collect(),
        hooks: Box::new(NoHooks),
        name: "simulated",
    })
}

/// Writes `step` into `path` if the last write is 0.25 s old (best effort).
fn report_progress(path: &PathBuf, step: u64, last: &mut Instant) {
    if last.elapsed() >= Duration::from_millis(250) {
        *last = Instant::now();
        let _ = std::fs::write(path, format!("{step}\n"));
    }
}

/// How long the world (or gateway) may take to end its run once the orchestrator is gone,
/// counted from the first notice (its death signal or the pipe's end of file, see
/// `swarm_ipc::process::take_run_secret`), before it is exited with status 3. Robots are
/// stopped first, results next, files last; with the orchestrator gone the files go in one
/// pass without waiting for the agents (killed with the orchestrator): ~0.1 s at N = 101,
/// 0.2–0.45 s at N = 1000 on a busy 2-core machine, most of it the agents' own exits
/// competing for the cores. The contract is "every child gone within 2 s of the
/// orchestrator's SIGKILL" (measured 0.4–1.0 s at N = 1000): the grace leaves the rest to
/// the kernel's tear-down and a loaded machine's scheduling. A world cut short by it leaves
/// the run's files to the next run's sweep.
pub const ORCHESTRATOR_GONE_GRACE: Duration = Duration::from_millis(1000);

/// The world's end of the live view (`orchestrator run --view`), if there is one: connected,
/// its page's robot events given to `host`, and (with `--view-wait page`) a page waited for.
fn open_view(
    args: &FleetArgs,
    host: &mut FleetHost,
    stop: &'static AtomicBool,
) -> Result<Option<crate::view_link::ViewLink>> {
    let Some(p) = &args.view_socket else {
        return Ok(None);
    };
    let mut v = crate::view_link::ViewLink::connect(p, args.clock == Clock::Lockstep)
        .with_context(|| format!("connecting the view socket {}", p.display()))?;
    host.outside = v.take_events();
    if args.view_wait {
        tracing::info!("waiting for a page to open the live view");
        v.wait_for_page(stop);
    }
    Ok(Some(v))
}

/// Play one fleet run: `build` makes the world from the loaded configuration (before any
/// agent may start); `stop` is set by the process's signal handlers.
pub fn serve(
    args: &FleetArgs,
    stop: &'static AtomicBool,
    build: impl FnOnce(&Config) -> Result<FleetWorld>,
) -> Result<()> {
    // the control channel's answers arrive on the secret pipe after the secret (stdin)
    let (answers_tx, answers) = std::sync::mpsc::channel();
    let secret = args
        .secret_fd
        .map(|fd| {
            swarm_ipc::process::take_run_secret(fd, stop, ORCHESTRATOR_GONE_GRACE, answers_tx)
                .context("reading the run secret")
        })
        .transpose()?;
    let answers = if secret.is_some() {
        answers
    } else {
        control::stdin_lines()
    };
    let reserve = hold_result_descriptors()?;
    let cfg = Config::load(&args.config, &[])?;
    // the orchestrator checked these; a world started by hand is held to the same rules
    cfg.check_trace(args.trace_every, 1)
        .map_err(|rule| anyhow::anyhow!("--trace-every {}: {rule}", args.trace_every))?;
    if args.clock == Clock::Realtime {
        swarm_engine::config::check_speed(args.speed)
            .map_err(|rule| anyhow::anyhow!("--speed {:?}: {rule}", args.speed))?;
    }
    let n = cfg.swarm.agents as usize;
    let run = RunId::new(&args.run).context("run id")?;
    let opts = transport_options(args, &cfg);
    // the world first: with robots, no agent starts before every robot is tracked
    let FleetWorld {
        world,
        snaps,
        mut hooks,
        name,
    } = build(&cfg)?;
    let t_start = Instant::now();
    let mut link = WorldTransport::create(&run, n, opts).context("creating the run's services")?;
    if let Some(secret) = secret {
        link.require_credentials(secret);
    }
    link.set_stop_flag(stop);
    // the control channel's lines: answers to respawn requests, and death notices (which
    // also ring the transport's doorbell, so that a phase stops waiting for a dead agent)
    let bell = swarm_ipc::Doorbell::new().context("creating the world's doorbell")?;
    link.set_doorbell(bell.clone());
    let (hooks_tx, hooks_deaths) = std::sync::mpsc::channel();
    let (answers, deaths) = control::route(answers, bell, hooks_tx);
    if let Some(f) = &args.ready_file {
        std::fs::write(f, format!("{}\n", std::process::id()))
            .with_context(|| format!("writing {}", f.display()))?;
    }
    link.wait_ready(Duration::from_secs(args.ready_timeout_s))
        .context("waiting for every agent's hand-shake")?;
    if stop.load(Ordering::SeqCst) {
        bail!("stopped while waiting for the agents");
    }
    let startup = t_start.elapsed();
    // what the world holds with every agent in: a fixed number, whatever the fleet's size
    let open_files = crate::budget::open_files_now();
    tracing::info!(agents = n, ?startup, open_files, "fleet ready");
    hooks.agents_ready(&local_pids(&link, &run));
    let mut host = FleetHost::new(link, Duration::from_millis(args.deadline_ms), vec![None; n]);
    host.skip_quiet_moves = !args.every_post_move;
    host.legs = cfg.controller.legs;
    if args.control {
        host.spawner = Some(control::spawner(answers));
        host.set_death_notices(deaths);
        host.ask_orchestrator = true;
        hooks.death_notices(hooks_deaths);
    }
    let mut ls = Lockstep::new(&cfg, world, snaps, args.trace_every);
    stream_trace(args, &cfg, &mut ls)?;
    let mut view = open_view(args, &mut host, stop)?;
    let t0 = Instant::now();
    let (interrupted, rt_stats) = drive(args, stop, &mut ls, &mut host, view.as_mut());
    // safety first (robots): stopped before anything else
    hooks.finished();
    let wall = rt_stats
        .map(|s| s.wall_s)
        .unwrap_or_else(|| t0.elapsed().as_secs_f64());
    // reported after the fleet is shut down
    let trace_done = ls.rs.finish_trace();
    let mut summary = sim::summarise(&cfg, &ls);
    summary.counters.rejected_messages += host.counters.rejected_messages;
    summary.timing = sim::Timing {
        wall_time_s: wall,
        agent_steps_per_s: n as f64 * ls.rs.step as f64 / wall.max(1e-12),
    };
    reserve.release();
    output::write_run_files(
        &args.out,
        std::slice::from_ref(&summary),
        &[&ls.rs.trips],
        &[&ls.rs.trace],
        cfg.controller.legs,
    )
    .with_context(|| format!("writing results into {}", args.out.display()))?;
    let times = RunTimes {
        startup,
        open_files,
        wall,
        interrupted,
        rt_stats,
    };
    let mut fleet = fleet_report(args, name, &ls, &host, times);
    if let Some(m) = fleet.as_object_mut() {
        hooks.report(m);
    }
    std::fs::write(args.out.join("fleet.json"), fleet.to_string())?;
    let step = ls.rs.step;
    // the world goes first (a gateway's threads end), then the agents and the services
    drop(ls);
    drop(hooks);
    let clean = host.shutdown();
    if !clean {
        tracing::warn!("some of the run's shared-memory files could not be removed");
    }
    trace_done.with_context(|| format!("writing {}", args.out.join("trace.csv").display()))?;
    if interrupted {
        bail!("interrupted at step {step}");
    }
    Ok(())
}

/// Descriptors for the results, held from the start: whatever the run opens, its end can
/// still write them. A world that cannot have them is refused before it starts.
fn hold_result_descriptors() -> Result<crate::budget::FileReserve> {
    crate::budget::FileReserve::take(crate::budget::WORLD_RESERVE).map_err(|e| {
        let (soft, hard) = crate::budget::open_files_limit();
        anyhow::anyhow!(
            "cannot hold {} descriptors for the results (open-file limit {soft}, hard {hard}): {e}",
            crate::budget::WORLD_RESERVE
        )
    })
}

/// The pid each slot proved in its HELLO (`WorldTransport::agent_pid`), when it is this
/// machine's agent of the run (another host's pid means nothing here: `--hosts`).
fn local_pids(link: &WorldTransport, run: &RunId) -> Vec<Option<u32>> {
    (0..link.n_agents())
        .map(|i| {
            link.agent_pid(i)
                .filter(|&p| swarm_ipc::process::is_agent_process(p, run.as_str(), i))
        })
        .collect()
}

/// With `--trace-every`, trace.csv is written while the run goes: memory does not grow with
/// the trace.
fn stream_trace(args: &FleetArgs, cfg: &Config, ls: &mut Lockstep) -> Result<()> {
    if args.trace_every > 0 {
        let path = args.out.join("trace.csv");
        std::fs::create_dir_all(&args.out)
            .with_context(|| format!("creating {}", args.out.display()))?;
        let w = output::TraceWriter::create(&path, cfg.controller.legs)
            .with_context(|| format!("creating {}", path.display()))?;
        ls.rs.stream_trace(Box::new(w));
    }
    Ok(())
}

/// The run's transport options: the table's folder and the uplink limits of this world (the
/// fastest commanded velocity, with bodies also wheel-speed pairs).
fn transport_options(args: &FleetArgs, cfg: &Config) -> TransportOptions {
    let mut opts = TransportOptions::default();
    if let Some(root) = &args.iox_root {
        opts.root_base = root.clone();
    }
    let c = &cfg.controller;
    // commanded velocities, and with bodies also wheel-speed pairs [left, right]
    let mut max_speed = c.v0.max(2.0 * c.vb0);
    if cfg.world.model == WorldModel::Elisa3 {
        max_speed = max_speed.max(cfg.elisa3.max_wheel_speed * std::f64::consts::SQRT_2);
    }
    opts.limits = Some(Limits {
        max_speed: max_speed * (1.0 + 1e-6),
        max_weight: 1e6,
    });
    opts
}

/// Run the steps on the chosen clock until the end or `stop`: whether it was interrupted,
/// and the realtime clock's statistics.
fn drive(
    args: &FleetArgs,
    stop: &AtomicBool,
    ls: &mut Lockstep,
    host: &mut FleetHost,
    mut view: Option<&mut crate::view_link::ViewLink>,
) -> (bool, Option<realtime::RealtimeStats>) {
    let mut interrupted = false;
    let mut rt_stats: Option<realtime::RealtimeStats> = None;
    match args.clock {
        Clock::Lockstep => {
            let mut last_progress = Instant::now();
            while ls.rs.step < ls.rs.steps {
                if let Some(v) = view.as_deref_mut() {
                    // [view hook] held between steps while the page pauses the run
                    v.hold(ls, &view_counters(host), 0.0, stop);
                }
                if stop.load(Ordering::SeqCst) {
                    interrupted = true;
                    break;
                }
                ls.step(host);
                if let Some(p) = &args.progress_file {
                    report_progress(p, ls.rs.step, &mut last_progress);
                }
                if let Some(v) = view.as_deref_mut() {
                    v.after_step(ls, &view_counters(host)); // [view hook]
                }
            }
        }
        Clock::Realtime => {
            // Barrier-free: agents step on their own τ timers, the world ticks on wall time.
            // [view hook] frames and speed changes (at most the agents' --speed) per tick
            let launch_speed = args.speed;
            let mut observe = |ls: &Lockstep, host: &FleetHost, speed: f64| {
                let v = view.as_deref_mut()?;
                let extra = view_counters(host);
                v.after_tick(ls, &extra, speed);
                // held while the page pauses the run: the world's clock stops with it and
                // goes on from the resume (a new anchor), without catching up
                let held = v.paused();
                v.hold(ls, &extra, speed, stop);
                let asked = v.take_speed().map(|s| s.min(launch_speed));
                if held {
                    return Some(asked.unwrap_or(speed));
                }
                asked
            };
            let st = realtime::run_observed(ls, host, args.speed, stop, &mut observe);
            interrupted = st.interrupted;
            rt_stats = Some(st);
        }
    }
    if let Some(v) = view {
        // [view hook] the run's last frame
        v.finish(ls, &view_counters(host), 0.0);
    }
    (interrupted, rt_stats)
}

/// The host's counters a view frame adds to the run state's (rejected uplinks).
fn view_counters(host: &FleetHost) -> swarm_engine::Counters {
    swarm_engine::Counters {
        rejected_messages: host.counters.rejected_messages,
        ..Default::default()
    }
}

/// How a fleet run went, for `fleet.json`.
struct RunTimes {
    /// From creating the table to every agent's hand-shake.
    startup: Duration,
    /// Descriptors the world held once every agent was in.
    open_files: usize,
    /// Wall time of the steps (s).
    wall: f64,
    /// Whether a signal ended the run early.
    interrupted: bool,
    /// The realtime clock's statistics (realtime runs).
    rt_stats: Option<realtime::RealtimeStats>,
}

/// `fleet.json`: what the process fleet adds to a run's summary.
fn fleet_report(
    args: &FleetArgs,
    name: &str,
    ls: &Lockstep,
    host: &FleetHost,
    times: RunTimes,
) -> serde_json::Value {
    let RunTimes {
        startup,
        open_files,
        wall,
        interrupted,
        rt_stats,
    } = times;
    serde_json::json!({
        "startup_s": startup.as_secs_f64(),
        "world_open_files": open_files,
        "realtime_factor": ls.time() / wall.max(1e-12),
        "interrupted": interrupted,
        "clock": format!("{:?}", args.clock).to_lowercase(),
        "world": name,
        "speed_requested": (args.clock == Clock::Realtime).then_some(args.speed),
        "downlink_overflow": ls.rs.counters.downlink_overflow,
        "realtime": rt_stats.map(|s| serde_json::json!({
            // docs/guide/realtime.md, "Did it hold its speed?"
            "speed_held": s.speed_held(),
            "simulated_s": ls.time(),
            "wall_s": s.wall_s,
            "scheduled_wall_s": s.scheduled_wall_s,
            "world_ticks": s.world_ticks,
            "late_ticks": s.late_ticks,
            "uplinks": s.uplinks,
            "broadcasts": s.broadcasts,
            "deliveries": s.deliveries,
            "frames_sent": s.frames_sent,
            "downlink_overflow": s.downlink_overflow,
            "revived": s.revived,
            "motor_frames": s.motor_frames,
            "motor_answers": s.motor_answers,
            "motor_late": s.motor_late,
        })),
        "post_moves_answered_by_the_world": host.quiet_moves,
        "impostors_refused": host.link.stats().impostors_refused,
        "slots": slots_report(host),
        "transport": host.link.stats(),
    })
}

/// `fleet.json`'s `slots`: who holds each slot at the end, and the slot's life as the world
/// saw it (`events`).
fn slots_report(host: &FleetHost) -> serde_json::Value {
    let slots = host.link.slot_reports();
    serde_json::Value::Array(
        slots
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let mut v = serde_json::to_value(r).unwrap_or_default();
                if let Some(m) = v.as_object_mut() {
                    m.insert(
                        "events".into(),
                        serde_json::to_value(&host.log[i]).unwrap_or_default(),
                    );
                }
                v
            })
            .collect(),
    )
}
