//! `orchestrator run`: the process fleet. One world-server process and one `swarm-agent`
//! process per robot, talking over iceoryx2; the orchestrator spawns them, supervises them,
//! injects failures, and cleans up — processes and shared memory — whatever happens.

use crate::sim_cmd::{print_summary, CommonArgs};
use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};
use swarm_protocol::{purge_run, shm_leftovers, RunId, TransportOptions};
use swarm_world::sim::Summary;
use tokio::process::{Child, Command};

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum ClockArg {
    /// SPEC section 3's phases as barriers: the same run as `sim`, byte for byte.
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
    /// Realtime clock: simulated seconds per wall second.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Phase deadline in ms: a later answer counts as missed (the agent is silent and still
    /// for that step).
    #[arg(long, default_value_t = 2000)]
    pub deadline_ms: u64,
    /// Crash test: SIGKILL this many random agents every --kill-every seconds of wall time.
    #[arg(long, default_value_t = 0)]
    pub kill: usize,
    /// Period of --kill (wall seconds).
    #[arg(long, default_value_t = 1.0)]
    pub kill_every: f64,
    /// Number of --kill rounds (default: every period until the run ends).
    #[arg(long)]
    pub kill_rounds: Option<u32>,
    /// Respawn a killed agent as a fresh process (memory lost) after this many wall seconds.
    #[arg(long)]
    pub respawn_after: Option<f64>,
    /// Who plays the world: the simulated world-server or the hardware gateway.
    #[arg(long, value_enum, default_value_t = WorldArg::Server)]
    pub world: WorldArg,
    /// Testing: make agent ID send malformed uplinks (NaN velocity, negative weight).
    #[arg(long, value_name = "ID", hide = true)]
    pub misbehave: Option<usize>,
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
            option_env!("CARGO_MANIFEST_DIR").map(|d| Path::new(d).join("..").join("Cargo.toml"));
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
        cmd.args([
            "build",
            "-q",
            "-p",
            "swarm-agent",
            "-p",
            "swarm-world",
            "--bins",
            "--manifest-path",
        ])
        .arg(&manifest);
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

/// The binary that plays the world: the world-server, or the hardware gateway built next to
/// it (`cargo build -p swarm-hardware`).
fn world_binary(kind: WorldArg, world_server: PathBuf) -> Result<PathBuf> {
    match kind {
        WorldArg::Server => Ok(world_server),
        WorldArg::Gateway => {
            let gw = world_server.with_file_name("gateway");
            if !gw.exists() {
                bail!(
                    "{} is missing; build it with `cargo build -p swarm-hardware`",
                    gw.display()
                );
            }
            Ok(gw)
        }
    }
}

fn kill(pid: u32, sig: libc::c_int) {
    // SAFETY: signalling a child process we spawned.
    unsafe {
        libc::kill(pid as libc::pid_t, sig);
    }
}

struct Fleet {
    world: Child,
    agents: Vec<Option<Child>>,
}

impl Fleet {
    /// Stop everything: SIGTERM, then SIGKILL after `grace`; reap every child.
    async fn stop_all(&mut self, grace: Duration) {
        if let Some(pid) = self.world.id() {
            kill(pid, libc::SIGTERM);
        }
        for a in self.agents.iter().flatten() {
            if let Some(pid) = a.id() {
                kill(pid, libc::SIGCONT);
                kill(pid, libc::SIGTERM);
            }
        }
        let t0 = Instant::now();
        while t0.elapsed() < grace {
            let world_done = matches!(self.world.try_wait(), Ok(Some(_)));
            let agents_done = self
                .agents
                .iter_mut()
                .flatten()
                .all(|a| matches!(a.try_wait(), Ok(Some(_))));
            if world_done && agents_done {
                break;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let _ = self.world.start_kill();
        let _ = self.world.wait().await;
        for a in self.agents.iter_mut().flatten() {
            let _ = a.start_kill();
            let _ = a.wait().await;
        }
    }
}

fn spawn_agent(
    bin: &Path,
    run: &RunId,
    id: usize,
    config: &Path,
    world_pid: u32,
    misbehave: bool,
    realtime: Option<f64>,
) -> Result<Child> {
    let mut cmd = Command::new(bin);
    cmd.args([
        "--run",
        run.as_str(),
        "--id",
        &id.to_string(),
        "--world-pid",
        &world_pid.to_string(),
        "--config",
    ])
    .arg(config);
    if misbehave {
        cmd.arg("--misbehave");
    }
    if let Some(speed) = realtime {
        cmd.args(["--clock", "realtime", "--speed", &speed.to_string()]);
    }
    cmd.stdin(Stdio::null())
        .kill_on_drop(true)
        .spawn()
        .with_context(|| format!("spawning agent {id}"))
}

/// `Some(speed)` when the agents run their own timers (`--clock realtime`).
fn realtime_speed(args: &RunArgs) -> Option<f64> {
    (args.clock == ClockArg::Realtime).then_some(args.speed)
}

pub fn run(args: RunArgs) -> Result<()> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the supervisor runtime")?;
    rt.block_on(run_async(args))
}

async fn run_async(args: RunArgs) -> Result<()> {
    let cfg = args.common.load_config()?;
    if args.clock == ClockArg::Realtime
        && cfg.world.model == swarm_world::config::WorldModel::Elisa3
    {
        bail!(
            "--clock realtime is not supported with world.model = \"elisa3\" \
             (the Elisa-3 world runs only in lockstep); use --clock lockstep"
        );
    }
    if args.clock == ClockArg::Realtime && !(args.speed.is_finite() && args.speed > 0.0) {
        bail!("--speed must be a positive number, got {}", args.speed);
    }
    let (agent_bin, world_bin) = fleet_binaries()?;
    let world_bin = world_binary(args.world, world_bin)?;
    let run = RunId::generate();
    let dir = std::env::temp_dir().join(format!("swarm-run-{}", run.as_str()));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let config_path = dir.join("config.toml");
    std::fs::write(
        &config_path,
        toml::to_string(&cfg).context("serialising the configuration")?,
    )?;
    let out = args.common.out.clone().unwrap_or_else(|| dir.join("out"));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    // tests and tools find the run's processes and files by this id
    std::fs::write(out.join("run-id"), run.as_str())?;
    tracing::info!(run = run.as_str(), "starting the fleet");
    let ready = dir.join("ready");
    let pids_file = dir.join("pids");
    let n = cfg.swarm.agents as usize;
    let mut deadline = args.deadline_ms;
    if args.clock == ClockArg::Realtime {
        // every phase must fit into its share of a step
        deadline =
            deadline.min((cfg.run.tau / args.speed.max(1e-6) * 1000.0 / 3.0).max(1.0) as u64);
    }
    let t_spawn = Instant::now();
    let world = Command::new(&world_bin)
        .args(["--run", run.as_str(), "--config"])
        .arg(&config_path)
        .arg("--out")
        .arg(&out)
        .args([
            "--trace-every",
            &args.common.trace_every.to_string(),
            "--deadline-ms",
            &deadline.to_string(),
        ])
        .arg("--ready-file")
        .arg(&ready)
        .arg("--pids-file")
        .arg(&pids_file)
        .args([
            "--clock",
            if args.clock == ClockArg::Lockstep {
                "lockstep"
            } else {
                "realtime"
            },
        ])
        .args(["--speed", &args.speed.to_string()])
        .stdin(Stdio::null())
        .kill_on_drop(true)
        .spawn()
        .context("spawning the world-server")?;
    let world_pid = world.id().context("world-server pid")?;
    let mut fleet = Fleet {
        world,
        agents: Vec::with_capacity(n),
    };
    let result = supervise(
        &args,
        &mut fleet,
        &run,
        n,
        world_pid,
        &agent_bin,
        &config_path,
        &ready,
        &pids_file,
        t_spawn,
    )
    .await;
    fleet.stop_all(Duration::from_secs(2)).await;
    // Whatever happened: no shared memory of this run may remain.
    let opts = TransportOptions::default();
    let _ = purge_run(&run, &opts);
    let left = shm_leftovers(&run, &opts).unwrap_or_default();
    if !left.is_empty() {
        tracing::warn!(?left, "iceoryx2 files of the run remain");
    }
    let status = result?;
    if !status {
        bail!("the world-server failed (see its error above)");
    }
    let text = std::fs::read_to_string(out.join("summary.json"))
        .context("reading the world-server's summary.json")?;
    let summaries: Vec<Summary> = serde_json::from_str(&text).context("parsing summary.json")?;
    if args.common.json {
        println!("{text}");
    } else if let Some(s) = summaries.first() {
        print_summary(s);
        let c = &s.counters;
        println!(
            "  fleet: {} agent processes, {} missed deadlines, {} rejected messages, {} dead, {} respawned",
            n, c.missed_deadlines, c.rejected_messages, c.dead_agents, c.respawned_agents
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

#[allow(clippy::too_many_arguments)]
async fn supervise(
    args: &RunArgs,
    fleet: &mut Fleet,
    run: &RunId,
    n: usize,
    world_pid: u32,
    agent_bin: &Path,
    config: &Path,
    ready: &Path,
    pids_file: &Path,
    t_spawn: Instant,
) -> Result<bool> {
    // 1. wait until the world-server has created every service
    let t0 = Instant::now();
    while !ready.exists() {
        if let Ok(Some(st)) = fleet.world.try_wait() {
            bail!("the world-server exited before it was ready ({st})");
        }
        if t0.elapsed() > Duration::from_secs(60) {
            bail!("the world-server was not ready within 60 s");
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    // 2. one process per robot
    for id in 0..n {
        fleet.agents.push(Some(spawn_agent(
            agent_bin,
            run,
            id,
            config,
            world_pid,
            args.misbehave == Some(id),
            realtime_speed(args),
        )?));
    }
    let pids: Vec<String> = fleet
        .agents
        .iter()
        .map(|a| {
            a.as_ref()
                .and_then(|c| c.id())
                .map(|p| p.to_string())
                .unwrap_or_default()
        })
        .collect();
    let tmp = pids_file.with_extension("tmp");
    std::fs::write(&tmp, pids.join("\n") + "\n")?;
    std::fs::rename(&tmp, pids_file)?;
    tracing::info!(
        agents = n,
        spawn_s = t_spawn.elapsed().as_secs_f64(),
        "fleet spawned"
    );
    // 3. supervise until the world-server ends, or we are interrupted
    let mut sigterm = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .context("installing the SIGTERM handler")?;
    let mut chaos = tokio::time::interval(Duration::from_secs_f64(args.kill_every.max(0.01)));
    chaos.tick().await;
    let mut chaos_rng = swarm_agent::seeding::rng_for(
        args.common.seed.unwrap_or(1),
        swarm_agent::seeding::Stream::Failures,
        u64::MAX,
        0,
    );
    let mut respawns: Vec<(Instant, usize)> = Vec::new();
    let mut rounds = 0u32;
    loop {
        tokio::select! {
            st = fleet.world.wait() => {
                let st = st.context("waiting for the world-server")?;
                return Ok(st.success());
            }
            _ = tokio::signal::ctrl_c() => {
                eprintln!("interrupted: stopping the fleet");
                bail!("interrupted");
            }
            _ = sigterm.recv() => {
                eprintln!("terminated: stopping the fleet");
                bail!("terminated");
            }
            _ = chaos.tick(), if args.kill > 0 && args.kill_rounds.is_none_or(|r| rounds < r) => {
                rounds += 1;
                use rand::seq::IteratorRandom;
                let alive: Vec<usize> = (0..n).filter(|&i| fleet.agents[i].is_some()).collect();
                for &i in alive.iter().choose_multiple(&mut chaos_rng, args.kill) {
                    if let Some(mut c) = fleet.agents[i].take() {
                        let _ = c.start_kill();
                        let _ = c.wait().await;
                        tracing::info!(agent = i, "killed");
                        if let Some(after) = args.respawn_after {
                            respawns.push((Instant::now() + Duration::from_secs_f64(after), i));
                        }
                    }
                }
                let now = Instant::now();
                let due: Vec<usize> = respawns.iter().filter(|(t, _)| *t <= now).map(|(_, i)| *i).collect();
                respawns.retain(|(t, _)| *t > now);
                for i in due {
                    fleet.agents[i] = Some(spawn_agent(
                        agent_bin,
                        run,
                        i,
                        config,
                        world_pid,
                        false,
                        realtime_speed(args),
                    )?);
                    tracing::info!(agent = i, "respawned");
                }
            }
        }
    }
}
