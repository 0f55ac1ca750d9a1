//! `orchestrator run`: the process fleet. One world-server process and one `swarm-agent`
//! process per robot, talking over shared memory; the orchestrator spawns them, supervises them,
//! injects failures, and cleans up — processes and shared memory — whatever happens.

use crate::sim_cmd::{print_summary, write_config, CommonArgs};
use anyhow::{anyhow, bail, Context, Result};
use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use swarm_engine::sim::Summary;
use swarm_fleet::run_dir;
use swarm_fleet::run_dir::RunDir;
use swarm_fleet::supervisor::{AgentLaunch, Fleet};
use swarm_ipc::{purge_run, shm_leftovers, RunId, TransportOptions};

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum ClockArg {
    /// docs/spec.md §3's phases as barriers: the same run as `sim`, byte for byte.
    Lockstep,
    /// No barriers: every agent steps on its own τ/--speed timer from its receive buffer;
    /// the world ticks at τ/4 on wall time × --speed.
    Realtime,
}

/// Which process plays the world of a fleet run.
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum WorldArg {
    /// The simulated world (`world-server`).
    Server,
    /// The hardware gateway (`gateway`): Elisa-3 robots through the base station, poses from
    /// a tracker; needs the configuration's `[lab]` section (see configs/lab-elisa3.toml).
    Gateway,
}

#[derive(Args, Debug)]
pub struct RunArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// lockstep (deterministic) or realtime (asynchronous, on the wall clock).
    #[arg(long, value_enum, default_value_t = ClockArg::Lockstep)]
    pub clock: ClockArg,
    /// Realtime clock: simulated seconds per wall second, in [0.001, 10000]. A run that
    /// cannot hold it (more than 5 % of the world's ticks late, or a wall time more than 5 %
    /// over simulated time / speed) says so in its summary and in fleet.json
    /// (`realtime.speed_held`).
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    pub speed: f64,
    /// Phase deadline in ms, 1 to 60000: a later answer counts as missed (the agent is
    /// silent and still for that step; three misses in a row and it counts as dead).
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
    /// Crash test: SIGKILL this many random agents (at most the number of agents) every
    /// --kill-every seconds of wall time (drawn from every running agent, on this machine or
    /// another host's: --hosts).
    #[arg(long, default_value_t = 0)]
    pub kill: usize,
    /// Period of --kill, in [0.01, 1e6] wall seconds.
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    pub kill_every: f64,
    /// Number of --kill rounds (default: every period until the run ends).
    #[arg(long)]
    pub kill_rounds: Option<u32>,
    /// Respawn a killed agent as a fresh process (memory lost) after this many wall seconds,
    /// in [0, 1e6]. The new process proves it is the slot's (a credential handed over a pipe) and
    /// takes the slot over.
    #[arg(long, allow_negative_numbers = true)]
    pub respawn_after: Option<f64>,
    /// Who plays the world: the simulated world-server or the hardware gateway.
    #[arg(long, value_enum, default_value_t = WorldArg::Server)]
    pub world: WorldArg,
    /// Spread the agents over other machines: a TOML file of `[[host]]` entries, each with
    /// `connect = "tcp/ADDR:PORT"` (where `orchestrator host --listen` runs) and `agents = K`
    /// or `share = F`. The world (world-server or gateway) and the remaining agents stay on
    /// this machine; the hosts' builds are checked before anything is started; failures,
    /// --kill, --respawn-after and the view's buttons reach the far agents too; a lost host
    /// that answers again rejoins with fresh agents (docs/guide/multihost.md). Needs an
    /// orchestrator built with `--features multihost`. At most 1 MiB.
    #[arg(long, value_name = "FILE")]
    pub hosts: Option<PathBuf>,
    /// Testing: make agent ID send malformed uplinks (NaN velocity, negative weight).
    #[arg(long, value_name = "ID", hide = true)]
    pub misbehave: Option<usize>,
    /// Which slots run which robot program, after the configuration's [[fleet.program]]
    /// entries (repeatable; later ones win): SLOTS=ROBOT, where SLOTS is `all`, `A..B` (B
    /// excluded), `A..=B` or `A,B,C`, and ROBOT is `rust` (the swarm-agent, every slot's
    /// default) or `python:FILE.py[:NAME]` / `python:MODULE:NAME`, a Python robot
    /// (`pip install ./python`; docs/guide/python.md). E.g. --program 0..10=python:python/examples/random_walker.py
    #[arg(long = "program", value_name = "SLOTS=ROBOT")]
    pub programs: Vec<String>,
    /// The Python interpreter that runs the Python robots (one with `foraging_swarm`
    /// installed); overrides fleet.python (default: python3).
    #[arg(long, value_name = "PATH")]
    pub python: Option<PathBuf>,
    // [view hook] --view flags
    #[command(flatten)]
    pub view: swarm_view::ViewArgs,
}

/// The fleet's binaries: next to this executable, built on demand from the workspace.
fn fleet_binaries() -> Result<(PathBuf, PathBuf)> {
    let me = std::env::current_exe().context("locating the orchestrator executable")?;
    let dir = me.parent().context("executable directory")?.to_path_buf();
    let agent = dir.join("swarm-agent");
    let world = dir.join("world-server");
    let stale = |p: &Path| match (std::fs::metadata(p), std::fs::metadata(&me)) {
        (Ok(a), Ok(b)) => match (a.modified(), b.modified()) {
            (Ok(ta), Ok(tb)) => ta < tb,
            _ => false,
        },
        _ => true,
    };
    if stale(&agent) || stale(&world) {
        // A fresh clone: `cargo run -p orchestrator` builds only this binary. Build the
        // fleet's binaries with the same profile.
        let release = dir.file_name().is_some_and(|n| n == "release");
        let manifest =
            option_env!("CARGO_MANIFEST_DIR").map(|d| Path::new(d).join("../../Cargo.toml"));
        let Some(manifest) = manifest.filter(|m| m.exists()) else {
            bail!(
                "{} or {} is missing; build them with `cargo build --workspace`",
                agent.display(),
                world.display()
            );
        };
        tracing::info!("building the fleet binaries (swarm-agent, world-server)");
        let mut cmd =
            std::process::Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()));
        // Only the two fleet binaries (this one may be running), but resolved over the
        // package set this orchestrator was built in, so that dependency features unify
        // alike and nothing is rebuilt: the default members (no zenoh), or the whole
        // workspace with `multihost` (the README's test command, the tests' builds).
        cmd.args([
            "build",
            "-q",
            "--bin",
            "swarm-agent",
            "--bin",
            "world-server",
        ]);
        if cfg!(feature = "multihost") {
            cmd.args(["--workspace", "--features", "orchestrator/multihost"]);
        }
        cmd.arg("--manifest-path").arg(&manifest);
        if release {
            cmd.arg("--release");
        }
        let st = cmd
            .status()
            .context("running cargo build for the fleet binaries")?;
        if !st.success() {
            bail!("building the fleet binaries failed");
        }
    }
    Ok((agent, world))
}

/// What `run` checked before anything is spawned.
struct Plan {
    cfg: swarm_engine::config::Config,
    /// Which program each slot runs.
    programs: swarm_fleet::programs::SlotPrograms,
    /// `--hosts`: which slots run where.
    split: Option<crate::hosts::Split>,
    deadline_ms: u64,
    kill_every: Duration,
    respawn_after: Option<Duration>,
}

/// The binary that plays the world: the world-server, or the hardware gateway built next to
/// it (`cargo build -p gateway`).
fn world_binary(kind: WorldArg, world_server: PathBuf) -> Result<PathBuf> {
    match kind {
        WorldArg::Server => Ok(world_server),
        WorldArg::Gateway => {
            let gw = world_server.with_file_name("gateway");
            if !gw.exists() {
                bail!(
                    "{} is missing; build it with `cargo build -p gateway`",
                    gw.display()
                );
            }
            Ok(gw)
        }
    }
}

/// Every flag and the configuration, validated before any process is started: a bad value is
/// refused with a message naming the flag.
fn plan(args: &RunArgs) -> Result<Plan> {
    let cfg = args.common.load_config()?;
    // the rule of `sim` (the world-server streams the same rows, on either clock and world)
    let trace_every = args.common.trace_every;
    cfg.check_trace(trace_every, 1)
        .map_err(|rule| anyhow!("--trace-every {trace_every}: {rule}"))?;
    swarm_engine::config::check_speed(args.speed)
        .map_err(|rule| anyhow!("--speed {:?}: {rule}", args.speed))?;
    // at least 10 ms: a kill round signals, reaps and schedules respawns; a shorter period
    // only queues rounds behind each other (and a zero one cannot be timed)
    if !(args.kill_every.is_finite() && (0.01..=1e6).contains(&args.kill_every)) {
        bail!(
            "--kill-every must be a number of seconds in [0.01, 1e6], got {:?}",
            args.kill_every
        );
    }
    if args.kill_rounds == Some(0) {
        bail!("--kill-rounds must be at least 1 (omit it to kill every period until the run ends)");
    }
    let respawn_after = match args.respawn_after {
        None => None,
        Some(r) if r.is_finite() && (0.0..=1e6).contains(&r) => Some(Duration::from_secs_f64(r)),
        Some(r) => bail!("--respawn-after must be a number of seconds in [0, 1e6], got {r:?}"),
    };
    let n = cfg.swarm.agents as usize;
    if args.kill > n {
        bail!("--kill {}: there are only {n} agents to kill", args.kill);
    }
    // the page's address and frame rate, before the run's folder exists
    swarm_view::parse_addr(&args.view)?;
    if let Some(m) = args.misbehave {
        if m >= n {
            bail!("--misbehave {m}: there are only {n} agents (0..{n})");
        }
    }
    let mut deadline_ms = args.deadline_ms;
    if args.clock == ClockArg::Realtime {
        // every phase must fit into its share of a step
        deadline_ms = deadline_ms.min((cfg.run.tau / args.speed * 1000.0 / 3.0).max(1.0) as u64);
    }
    let split = match &args.hosts {
        Some(path) => Some(crate::hosts::plan(path, n).context("--hosts")?),
        None => None,
    };
    let programs = slot_programs(args, &cfg)?;
    if split.is_some() && !programs.python_slots().is_empty() {
        bail!("--hosts: Python robots (--program, fleet.program) run on this machine only; drop --hosts or run every slot's swarm-agent");
    }
    // what this machine must give the run, checked before anything is started (a run that
    // runs out of descriptors, tasks or memory half-way fails, or loses its results)
    let local = split.as_ref().map_or(n, |s| s.local.len());
    swarm_fleet::budget::raise_open_files();
    let machine = swarm_fleet::budget::Machine::probe(&TransportOptions::default().root_base);
    let demand = swarm_fleet::budget::Demand {
        agents: local,
        slots: n,
        max_heard: n,
    };
    if let Err(e) = demand.check(&machine) {
        bail!("the fleet cannot run on this machine: {e}");
    }
    if args.world == WorldArg::Gateway {
        // (with --hosts the gateway stops the robot of a far agent that ended on its
        // daemon's report, as it does a local one's on its pid)
        // the gateway checks it again on the run folder's copy; this names the user's file
        swarm_hardware::lab::LabConfig::of(&cfg, &args.common.config.display().to_string())?;
    }
    Ok(Plan {
        cfg,
        programs,
        split,
        deadline_ms,
        kill_every: Duration::from_secs_f64(args.kill_every),
        respawn_after,
    })
}

/// Which program each slot runs: the configuration's `[fleet]` section, then `--program`
/// and `--python`.
fn slot_programs(
    args: &RunArgs,
    cfg: &swarm_engine::config::Config,
) -> Result<swarm_fleet::programs::SlotPrograms> {
    let file = args.common.config.display().to_string();
    let mut programs = swarm_fleet::programs::SlotPrograms::of(cfg, &file)?;
    for flag in &args.programs {
        programs.apply_flag(flag)?;
    }
    if let Some(python) = &args.python {
        programs.python = python.clone();
    }
    Ok(programs)
}

/// SIGINT and SIGTERM, caught from the start of `run` (before anything is spawned) so that
/// neither can end the orchestrator without stopping the fleet.
struct Signals {
    int: tokio::signal::unix::Signal,
    term: tokio::signal::unix::Signal,
}

impl Signals {
    fn install() -> Result<Signals> {
        use tokio::signal::unix::{signal, SignalKind};
        Ok(Signals {
            int: signal(SignalKind::interrupt()).context("installing the SIGINT handler")?,
            term: signal(SignalKind::terminate()).context("installing the SIGTERM handler")?,
        })
    }

    /// Waits for either; returns what to report.
    async fn recv(&mut self) -> &'static str {
        tokio::select! {
            _ = self.int.recv() => "interrupted",
            _ = self.term.recv() => "terminated",
        }
    }

    /// A signal that already arrived, if any (does not wait).
    async fn pending(&mut self) -> Option<&'static str> {
        tokio::select! {
            biased;
            s = self.recv() => Some(s),
            _ = tokio::task::yield_now() => None,
        }
    }
}

/// `Some(speed)` when the agents run their own timers (`--clock realtime`).
fn realtime_speed(args: &RunArgs) -> Option<f64> {
    (args.clock == ClockArg::Realtime).then_some(args.speed)
}

pub fn run(args: RunArgs) -> Result<()> {
    let plan = plan(&args)?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the supervisor runtime")?;
    rt.block_on(run_async(args, plan))
}

/// The world-server's error, from the tail of its stderr.
fn world_error(tail: &str) -> String {
    let errors: Vec<&str> = tail
        .lines()
        .filter(|l| l.starts_with("world-server: error"))
        .collect();
    if tail.trim().is_empty() {
        return "(it wrote nothing to stderr)".into();
    }
    if errors.is_empty() {
        tail.lines()
            .rev()
            .take(5)
            .collect::<Vec<_>>()
            .into_iter()
            .rev()
            .collect::<Vec<_>>()
            .join("\n")
    } else {
        errors.join("\n")
    }
}

async fn run_async(args: RunArgs, plan: Plan) -> Result<()> {
    let mut signals = Signals::install()?;
    sweep_stale_runs();
    let cfg = &plan.cfg;
    let (agent_bin, world_bin) = fleet_binaries()?;
    let world_bin = world_binary(args.world, world_bin)?;
    // the other hosts first: one that cannot be reached or runs another build is refused
    // before anything is started
    let mut remote = match &plan.split {
        Some(split) => Some(crate::hosts::Remote::connect(split)?),
        None => None,
    };
    let run = RunId::generate();
    let dir = RunDir::create(&run)?;
    let config_path = dir.path().join("config.toml");
    std::fs::write(
        &config_path,
        toml::to_string(cfg).context("serialising the configuration")?,
    )?;
    let out = args
        .common
        .out
        .clone()
        .unwrap_or_else(|| dir.path().join("out"));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    // tests and tools find the run's processes and files by this id
    std::fs::write(out.join("run-id"), run.as_str())?;
    if args.common.out.is_some() {
        // so that `orchestrator render DIR` can draw the run
        write_config(&out, cfg)?;
    }
    tracing::info!(run = run.as_str(), "starting the fleet");
    // [view hook] run --view: the page, the world-server's frames, the page's commands
    let mut view = start_view(&args, cfg, &dir)?;
    let ready = dir.path().join("ready");
    let progress = dir.path().join("progress");
    let n = cfg.swarm.agents as usize;
    if let Some(s) = signals.pending().await {
        bail!("{s} before the fleet started");
    }
    let t_spawn = Instant::now();
    let paths = WorldPaths {
        run: &run,
        config: &config_path,
        out: &out,
        ready: &ready,
        progress: &progress,
        view_socket: view.is_some().then(|| dir.path().join("view.sock")),
    };
    let mut world_args = world_args(&args, &plan, &paths);
    // the agents read what they need of the validated configuration, nothing else
    let agent_setup = dir.path().join("agent.json");
    std::fs::write(&agent_setup, serde_json::to_string(&cfg.agent_setup())?)?;
    // the control channel (crate::control): requests on the world's stdout, answers on its
    // stdin after the run secret
    world_args.push("--control".into());
    let launch = AgentLaunch {
        bin: agent_bin,
        programs: plan.programs.clone(),
        config: agent_setup.clone(),
        realtime: realtime_speed(&args),
        misbehave: args.misbehave,
    };
    let mut fleet = Fleet::start(&run, &world_bin, world_args, n, launch)?;
    if let Some(split) = &plan.split {
        for (endpoint, slots) in &split.remote {
            fleet.set_remote(slots);
            tracing::info!(host = %endpoint, agents = slots.len(), "agents placed on another host");
        }
        tracing::info!(agents = split.local.len(), "agents on this machine");
    }
    // what is asked of a far slot's process goes to the daemon that runs it
    if let Some(r) = &remote {
        fleet.set_far(r.far());
    }
    tracing::debug!(world_pid = fleet.world_pid(), "world-server started");
    let sv = Supervision {
        args: &args,
        plan: &plan,
        ready: &ready,
        progress: &progress,
        t_spawn,
        agent_setup: &agent_setup,
    };
    let result = supervise(&sv, &mut fleet, &mut signals, &mut view, &mut remote).await;
    // did the world-server fail on its own (before we stop it)?
    let world_failed = fleet.world_exited().is_some_and(|s| !s.success());
    // what happened to the agents' processes during the run (not their stop at its end)
    let process_log = std::mem::take(&mut fleet.log);
    fleet.stop_all(Duration::from_secs(2)).await;
    // nothing more is asked of the far hosts
    drop(fleet.take_far());
    if let Err(e) = merge_process_log(&out, &process_log, fleet.open_files) {
        tracing::warn!(error = %e, "adding the process log to fleet.json failed");
    }
    // the relays' ports in the table go before the run's files are purged
    if let Some(r) = remote.take() {
        r.finish(&out);
    }
    // Whatever happened: no shared memory of this run may remain.
    let opts = TransportOptions::default();
    let _ = purge_run(&run, &opts);
    let left = shm_leftovers(&run, &opts).unwrap_or_default();
    if !left.is_empty() {
        tracing::warn!(?left, "shared-memory files of the run remain");
    }
    swarm_ipc::domain::remove_root_base_if_empty(&opts);
    let status = match result {
        Ok(s) => s,
        Err(e) => {
            if world_failed {
                let tail = fleet.world_stderr_tail().await;
                return Err(e.context(format!("the world-server failed: {}", world_error(&tail))));
            }
            return Err(e);
        }
    };
    if !status {
        let tail = fleet.world_stderr_tail().await;
        bail!("the world-server failed: {}", world_error(&tail));
    }
    print_results(&args, &out, n)?;
    if let Some((hub, _)) = &view {
        // an open page shows the run's last frame before the server goes away
        hub.linger();
    }
    drop(dir);
    Ok(())
}

/// Progress of the run for the bar: the world's step (lockstep, from its progress file) or
/// the wall clock (realtime).
fn progress_step(args: &RunArgs, tau: f64, progress: &Path, started: Option<Instant>) -> u64 {
    if args.clock == ClockArg::Realtime {
        return started.map_or(0, |t| {
            (t.elapsed().as_secs_f64() * args.speed / tau).max(0.0) as u64
        });
    }
    std::fs::read_to_string(progress)
        .ok()
        .and_then(|t| t.trim().parse().ok())
        .unwrap_or(0)
}

/// What supervising a fleet run needs to know (its paths and flags).
struct Supervision<'a> {
    args: &'a RunArgs,
    plan: &'a Plan,
    /// Created by the world-server once every service exists.
    ready: &'a Path,
    /// The world-server's step, for the progress bar.
    progress: &'a Path,
    /// When the world-server was spawned.
    t_spawn: Instant,
    /// The agents' setup file.
    agent_setup: &'a Path,
}

/// Start the agents once the world is ready, then watch the run until the world-server
/// ends (its success) or a signal stops it: the control channel's requests (respawns,
/// signals for far agents), the agents' ends (reaped here, or reported by their host's
/// daemon), `--kill` chaos, the view's commands, lost hosts, the progress bar.
async fn supervise(
    sv: &Supervision<'_>,
    fleet: &mut Fleet,
    signals: &mut Signals,
    view: &mut Option<swarm_view::ViewCtl>,
    remote: &mut Option<crate::hosts::Remote>,
) -> Result<bool> {
    let (args, plan) = (sv.args, sv.plan);
    wait_world_ready(fleet, signals, sv.ready).await?;
    fleet.open_files = spawn_agents(sv, fleet, signals, remote).await?;
    let progress = sv.progress;
    // 3. supervise until the world-server ends, or we are interrupted
    let steps = plan.cfg.steps();
    let bar = ProgressBar::new(steps);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} steps  eta {eta}")
            .unwrap_or(ProgressStyle::default_bar()),
    );
    let mut tick = tokio::time::interval(Duration::from_millis(50));
    let mut chaos = tokio::time::interval(plan.kill_every);
    chaos.tick().await;
    let mut chaos_rng = swarm_controller::seeding::rng_for(
        args.common.seed.unwrap_or(1),
        swarm_controller::seeding::Stream::Failures,
        u64::MAX,
        0,
    );
    let mut respawns: Vec<(tokio::time::Instant, usize)> = Vec::new();
    let mut rounds = 0u32;
    let started = Instant::now();
    let mut control = fleet.control()?;
    // far hosts' reports (their agents' ends, what came of the actions, lost hosts), and
    // the world's respawn requests for far slots that wait for one
    let mut far_events = remote.as_mut().and_then(|r| r.take_events());
    let mut world_respawns: Vec<u32> = Vec::new();
    // an agent process that ends, however, is reaped at once (no zombie) and the world told
    let mut sigchld = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::child())
        .context("installing the SIGCHLD handler")?;
    let mut ticks = 0u64;
    let result = loop {
        for (id, generation) in fleet.take_deaths() {
            control.died(id, generation);
        }
        let next_respawn = respawns.iter().map(|r| r.0).min();
        tokio::select! {
            Some(req) = control.requests.recv() => {
                on_world_request(req, fleet, &mut control, &mut world_respawns).await;
            }
            Some(ev) = next_far(&mut far_events) => {
                // the answer a world's respawn of a far slot waits for
                let answer = match &ev {
                    swarm_fleet::far::FarEvent::Spawned { slot, pid, by: "respawn", .. } => Some((*slot, Some(*pid))),
                    swarm_fleet::far::FarEvent::Failed { slot, act: swarm_fleet::far::FarAct::Respawn { .. }, .. } => Some((*slot, None)),
                    _ => None,
                };
                if let Some((slot, pid)) = answer {
                    if let Some(k) = world_respawns.iter().position(|&s| s as usize == slot) {
                        world_respawns.remove(k);
                        control.spawned(slot as u32, pid);
                    }
                }
                fleet.apply_far(ev);
            }
            s = signals.recv() => {
                bar.finish_and_clear();
                eprintln!("{s}: stopping the fleet");
                bail!("{s}");
            }
            _ = sigchld.recv() => {
                fleet.reap_exited();
            }
            _ = tick.tick() => {
                // a backstop only (SIGCHLD reaps at once): a look at every slot is a
                // waitpid each, 200 000 a second at 10 000 agents if done every tick
                ticks += 1;
                if ticks.is_multiple_of(20) {
                    fleet.reap_exited();
                }
                if let Some(r) = remote.as_mut() {
                    r.poll();
                }
                if let Some(st) = fleet.world_exited() {
                    break st.success();
                }
                bar.set_position(progress_step(args, plan.cfg.run.tau, progress, Some(started)).min(steps));
            }
            _ = chaos.tick(), if args.kill > 0 && args.kill_rounds.is_none_or(|r| rounds < r) => {
                rounds += 1;
                kill_round(args.kill, plan.respawn_after, fleet, &mut chaos_rng, &mut respawns).await;
            }
            _ = tokio::time::sleep_until(next_respawn.unwrap_or_else(tokio::time::Instant::now)), if next_respawn.is_some() => {
                let now = tokio::time::Instant::now();
                let due: Vec<usize> = respawns.iter().filter(|(t, _)| *t <= now).map(|(_, i)| *i).collect();
                respawns.retain(|(t, _)| *t > now);
                for i in due {
                    fleet.respawn_agent(i).await?;
                }
            }
            // [view hook] the page's commands: the same kill / pause / respawn as --kill
            Some(c) = swarm_view::next_control(view) => {
                on_view_control(c, fleet, view).await?;
            }
        }
    };
    bar.finish_and_clear();
    Ok(result)
}

/// One request of the world over the control channel: a scheduled crash failure's respawn
/// (the world waits for the answer: at once for a local slot, once its host reports the
/// fresh process for a far one: `pending`), or a signal it cannot send itself.
async fn on_world_request(
    req: swarm_ipc::control::Control,
    fleet: &mut Fleet,
    control: &mut swarm_fleet::channel::Channel,
    pending: &mut Vec<u32>,
) {
    use swarm_ipc::control::Control;
    match req {
        Control::Respawn { respawn: id } if (id as usize) < fleet.n_agents() => {
            match fleet.respawn_agent(id as usize).await {
                Ok(Some(pid)) => control.spawned(id, Some(pid)),
                // a far slot: its host answers later
                Ok(None) => pending.push(id),
                Err(e) => {
                    tracing::warn!(agent = id, error = %e, "scheduled respawn failed");
                    control.spawned(id, None);
                }
            }
        }
        Control::Respawn { respawn: id } => control.spawned(id, None),
        Control::Signal { signal: id, sig } if (id as usize) < fleet.n_agents() => {
            if !fleet.signal_agent(id as usize, sig) {
                tracing::debug!(agent = id, ?sig, "no process to signal");
            }
        }
        other => tracing::warn!(?other, "a control message the orchestrator does not take"),
    }
}

/// The next far event, if there are far hosts (else never).
async fn next_far(
    events: &mut Option<swarm_fleet::far::FarEvents>,
) -> Option<swarm_fleet::far::FarEvent> {
    match events {
        Some(rx) => rx.recv().await,
        None => std::future::pending().await,
    }
}

/// Wait until the world-server has created every service (its ready file).
async fn wait_world_ready(fleet: &mut Fleet, signals: &mut Signals, ready: &Path) -> Result<()> {
    let t0 = Instant::now();
    while !ready.exists() {
        if let Some(st) = fleet.world_exited() {
            bail!("the world-server exited before it was ready ({st})");
        }
        if t0.elapsed() > Duration::from_secs(60) {
            bail!("the world-server was not ready within 60 s");
        }
        tokio::select! {
            s = signals.recv() => {
                eprintln!("{s}: stopping the fleet");
                bail!("{s}");
            }
            _ = tokio::time::sleep(Duration::from_millis(10)) => {}
        }
    }
    Ok(())
}

/// One process per robot: the other hosts' first (their relays are up before their agents
/// say HELLO), then this machine's.
/// Returns the descriptors the orchestrator holds with every agent spawned.
async fn spawn_agents(
    sv: &Supervision<'_>,
    fleet: &mut Fleet,
    signals: &mut Signals,
    remote: &mut Option<crate::hosts::Remote>,
) -> Result<usize> {
    let (args, agent_setup, t_spawn) = (sv.args, sv.agent_setup, sv.t_spawn);
    let n = fleet.n_agents();
    if let Some(r) = remote.as_mut() {
        r.start(fleet.run(), n, agent_setup, realtime_speed(args), fleet)?;
    }
    for id in 0..n {
        if fleet.is_remote(id) {
            continue;
        }
        fleet.spawn_agent(id)?;
        if id % 64 == 63 {
            if let Some(s) = signals.pending().await {
                eprintln!("{s}: stopping the fleet");
                bail!("{s}");
            }
            // a world that failed (its hand-shake timed out, say) takes no more agents
            if let Some(st) = fleet.world_exited() {
                bail!("the world-server ended ({st}) while its agents were being spawned");
            }
        }
    }
    let open_files = swarm_fleet::budget::open_files_now();
    tracing::info!(
        agents = n,
        spawn_s = t_spawn.elapsed().as_secs_f64(),
        open_files,
        "fleet spawned"
    );
    Ok(open_files)
}

/// `--kill`: kill `kill` running agents chosen at random, each respawned `respawn_after`
/// later when asked.
async fn kill_round(
    kill: usize,
    respawn_after: Option<Duration>,
    fleet: &mut Fleet,
    chaos_rng: &mut swarm_controller::seeding::SwarmRng,
    respawns: &mut Vec<(tokio::time::Instant, usize)>,
) {
    let plan_respawn_after = respawn_after;
    use rand::seq::IteratorRandom;
    let running = fleet.running();
    for &i in running.iter().choose_multiple(chaos_rng, kill) {
        if fleet.kill_agent(i, "chaos").await {
            tracing::info!(agent = i, "killed");
            if let Some(after) = plan_respawn_after {
                respawns.push((tokio::time::Instant::now() + after, i));
            }
        }
    }
}

/// One of the view's commands: the same kill / pause / respawn as `--kill`; the run's
/// pause, resume and single steps go to the world-server, which holds the run between steps
/// (realtime: its clock stops too, and the agents, which keep their own time, are stopped).
async fn on_view_control(
    c: swarm_view::Control,
    fleet: &mut Fleet,
    view: &mut Option<swarm_view::ViewCtl>,
) -> Result<()> {
    use swarm_engine::view_frame::{LIVE_ALIVE, LIVE_DEAD, LIVE_PAUSED};
    use swarm_ipc::view_link::{FREEZE, PAUSE, RESUME, STEP, THAW};
    use swarm_view::Control;
    let Some(hub) = view.as_ref().map(|(h, _)| h.clone()) else {
        return Ok(());
    };
    let link = |msg: &[u8]| {
        if let Err(e) = hub.send_link(msg) {
            tracing::warn!(error = e, "view command not passed to the world-server");
        }
    };
    let with_id = |tag: u8, i: u32| {
        let mut m = vec![tag];
        m.extend_from_slice(&i.to_le_bytes());
        m
    };
    let n = fleet.n_agents();
    match c {
        Control::Kill(i) if (i as usize) < n => {
            // shown dead from the next frame on, whatever the world has heard yet
            hub.set_override(i, LIVE_DEAD);
            if fleet.kill_agent(i as usize, "view").await {
                tracing::info!(agent = i, "killed from the view");
            } else {
                hub.set_override(i, LIVE_ALIVE);
            }
        }
        Control::Freeze(i, stop) if (i as usize) < n => {
            // the world stops waiting for it before it stops answering, and waits for it
            // again once it answers
            if stop {
                link(&with_id(FREEZE, i));
            }
            if fleet.pause_agent(i as usize, stop) {
                hub.set_override(i, if stop { LIVE_PAUSED } else { LIVE_ALIVE });
                tracing::info!(agent = i, stop, "robot paused/resumed from the view");
            }
            if !stop {
                link(&with_id(THAW, i));
            }
        }
        Control::Respawn(i) if (i as usize) < n && !fleet.is_running(i as usize) => {
            fleet.respawn_agent(i as usize).await?;
            hub.set_override(i, LIVE_ALIVE);
            tracing::info!(agent = i, "respawned from the view");
        }
        Control::Pause(p) => {
            if p {
                link(&[PAUSE]);
            }
            if !hub.steppable() {
                // realtime: the agents step on their own timers; stop them too
                let frozen: Vec<u32> = hub
                    .overrides()
                    .into_iter()
                    .filter(|&(_, l)| l == LIVE_PAUSED)
                    .map(|(i, _)| i)
                    .collect();
                for i in fleet.running() {
                    if !frozen.contains(&(i as u32)) {
                        fleet.pause_agent(i, p);
                    }
                }
            }
            if !p {
                link(&[RESUME]);
            }
            tracing::info!(paused = p, "run paused/resumed from the view");
        }
        Control::Step => link(&[STEP]),
        _ => tracing::warn!(
            ?c,
            "view command ignored (no such robot, or not applicable)"
        ),
    }
    Ok(())
}

/// `run --view`: the page's server, the world-server's frames (the run folder's view
/// socket) and the page's commands.
fn start_view(
    args: &RunArgs,
    cfg: &swarm_engine::config::Config,
    dir: &RunDir,
) -> Result<Option<swarm_view::ViewCtl>> {
    Ok(match swarm_view::parse_addr(&args.view)? {
        Some(addr) => {
            let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
            let hub = swarm_view::Hub::new(
                cfg,
                swarm_view::Mode::Run,
                swarm_view::Pacing::Max,
                args.view.view_fps,
                Some(tx),
            )?;
            let hub = match realtime_speed(args) {
                Some(v) => hub.with_realtime(cfg, v),
                None => hub,
            };
            let hub = std::sync::Arc::new(hub);
            swarm_view::fleet::bridge(hub.clone(), &dir.path().join("view.sock"))?;
            swarm_view::serve(&hub, addr)?;
            if args.view.waits() {
                eprintln!("view: the run starts when a page opens (--view-wait no: at once)");
            }
            Some((hub, rx))
        }
        None => None,
    })
}

/// Adds the orchestrator's log of the agents' processes (this machine's and, as their
/// daemons reported them, other hosts') to the world's `fleet.json`: each entry joins its
/// slot's `events` (in time order, next to what the world saw), and `processes` counts
/// them (`killed` by `--kill` or the view, `exited` on their own or by another's signal,
/// `lost` with their host, `respawned`: spawned into a slot that had a process, of which
/// `rejoined` when a lost host came back).
fn merge_process_log(
    out: &Path,
    log: &[swarm_fleet::supervisor::ProcessEvent],
    open_files: usize,
) -> Result<()> {
    let path = out.join("fleet.json");
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Ok(()); // the world wrote none (it failed): nothing to add to
    };
    let mut fleet: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    if let Some(slots) = fleet["slots"].as_array_mut() {
        for e in log {
            let Some(events) = slots
                .get_mut(e.slot)
                .and_then(|s| s.get_mut("events"))
                .and_then(|v| v.as_array_mut())
            else {
                continue;
            };
            events.push(serde_json::to_value(e)?);
            events.sort_by(|a, b| {
                let t = |v: &serde_json::Value| v["at_unix_s"].as_f64().unwrap_or(0.0);
                t(a).total_cmp(&t(b))
            });
        }
    }
    let count = |ev: &str, by: Option<&str>| {
        log.iter()
            .filter(|e| e.event == ev && by.is_none_or(|b| e.by == Some(b)))
            .count()
    };
    fleet["processes"] = serde_json::json!({
        "killed": count("killed", None),
        "killed_by_chaos": count("killed", Some("chaos")),
        "killed_by_view": count("killed", Some("view")),
        "exited": count("exited", None),
        "lost": count("lost", None),
        "respawned": count("spawned", Some("respawn")) + count("spawned", Some("rejoin")),
        "rejoined": count("spawned", Some("rejoin")),
    });
    // what the orchestrator held with every agent spawned: a fixed number, whatever the
    // fleet's size
    fleet["orchestrator_open_files"] = serde_json::json!(open_files);
    std::fs::write(&path, fleet.to_string()).with_context(|| format!("writing {}", path.display()))
}

/// Print the run's summary (or its JSON) and the fleet's counters; a realtime run says
/// whether it held its speed (with `--json`, one that did not says so on stderr).
fn print_results(args: &RunArgs, out: &Path, n: usize) -> Result<()> {
    let text = std::fs::read_to_string(out.join("summary.json"))
        .context("reading the world-server's summary.json")?;
    let summaries: Vec<Summary> = serde_json::from_str(&text).context("parsing summary.json")?;
    let fleet = std::fs::read_to_string(out.join("fleet.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .unwrap_or_default();
    let impostors = fleet["impostors_refused"].as_u64().unwrap_or(0);
    let pace = realtime_pace(&fleet);
    if args.common.json {
        println!("{text}");
        if let Some((false, line)) = &pace {
            eprintln!("warning: {line}");
        }
    } else if let Some(s) = summaries.first() {
        print_summary(s);
        let c = &s.counters;
        println!(
            "  fleet: {} agent processes, {} missed deadlines, {} rejected messages, {} dead, {} respawned, {} impostors refused",
            n, c.missed_deadlines, c.rejected_messages, c.dead_agents, c.respawned_agents, impostors
        );
        if let Some((_, line)) = &pace {
            println!("  {line}");
        }
    }
    Ok(())
}

/// A realtime run's pace from `fleet.json`: whether it held its speed, and the line that says
/// so (`None` for lockstep runs).
fn realtime_pace(fleet: &serde_json::Value) -> Option<(bool, String)> {
    let rt = fleet.get("realtime").filter(|r| r.is_object())?;
    let held = rt["speed_held"].as_bool()?;
    let (ticks, late) = (
        rt["world_ticks"].as_u64().unwrap_or(0),
        rt["late_ticks"].as_u64().unwrap_or(0),
    );
    let requested = fleet["speed_requested"].as_f64().unwrap_or(f64::NAN);
    let achieved = fleet["realtime_factor"].as_f64().unwrap_or(f64::NAN);
    if held {
        return Some((
            true,
            format!("speed held: {requested}x ({late} of {ticks} world ticks late)"),
        ));
    }
    let share = 100.0 * late as f64 / ticks.max(1) as f64;
    Some((
        false,
        format!(
            "speed not held: {share:.0} % of world ticks late ({late} of {ticks}); simulated \
             {:.1} s in {:.2} s wall ({}x of the requested {requested}x)",
            rt["simulated_s"].as_f64().unwrap_or(f64::NAN),
            rt["wall_s"].as_f64().unwrap_or(f64::NAN),
            three_digits(achieved),
        ),
    ))
}

/// `x` with three significant digits (35.2, 0.351, 1230).
fn three_digits(x: f64) -> String {
    if !(x.is_finite() && x > 0.0) {
        return format!("{x}");
    }
    let decimals = (2 - x.log10().floor() as i64).clamp(0, 12) as usize;
    format!("{x:.decimals$}")
}

/// Remove what earlier runs left behind (their processes are gone), and say so.
fn sweep_stale_runs() {
    let swept = run_dir::sweep_stale_runs();
    if swept.runs + swept.folders > 0 {
        tracing::info!(
            runs = swept.runs,
            files = swept.files,
            folders = swept.folders,
            "removed what earlier runs left behind"
        );
    }
}

/// Where the world-server reads and writes a run's files.
struct WorldPaths<'a> {
    run: &'a RunId,
    config: &'a Path,
    out: &'a Path,
    ready: &'a Path,
    progress: &'a Path,
    /// `--view`: the socket its frames go to.
    view_socket: Option<PathBuf>,
}

/// The world-server's command line.
fn world_args(args: &RunArgs, plan: &Plan, paths: &WorldPaths<'_>) -> Vec<std::ffi::OsString> {
    let mut world_args: Vec<std::ffi::OsString> = vec!["--run".into(), paths.run.as_str().into()];
    world_args.extend([
        "--config".into(),
        paths.config.to_path_buf().into_os_string(),
    ]);
    world_args.extend(["--out".into(), paths.out.to_path_buf().into_os_string()]);
    world_args.extend([
        "--trace-every".into(),
        args.common.trace_every.to_string().into(),
        "--deadline-ms".into(),
        plan.deadline_ms.to_string().into(),
    ]);
    if args.every_post_move {
        world_args.push("--every-post-move".into());
    }
    world_args.extend([
        "--ready-file".into(),
        paths.ready.to_path_buf().into_os_string(),
    ]);
    world_args.extend([
        "--progress-file".into(),
        paths.progress.to_path_buf().into_os_string(),
    ]);
    let clock = if args.clock == ClockArg::Lockstep {
        "lockstep"
    } else {
        "realtime"
    };
    world_args.extend(["--clock".into(), clock.into()]);
    world_args.extend(["--speed".into(), args.speed.to_string().into()]);
    // every agent's hand-shake: a minute, and 10 ms more per agent (spawning one costs
    // 1-3 ms of this 2-core machine's time; 10 000 take 10-30 s)
    let n = plan.cfg.swarm.agents as u64;
    world_args.extend([
        "--ready-timeout-s".into(),
        (60 + n / 100).to_string().into(),
    ]);
    if let Some(sock) = &paths.view_socket {
        // [view hook] the world-server streams frames to the view's socket
        world_args.extend(["--view-socket".into(), sock.clone().into_os_string()]);
        if args.view.waits() {
            world_args.push("--view-wait".into());
        }
    }
    world_args
}
