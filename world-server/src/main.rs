//! `world-server`: owns the world of a process-fleet run — physics, the clock and radio
//! delivery — and drives the agent processes over iceoryx2. Started by `orchestrator run`.

use anyhow::{bail, Context, Result};
use clap::{Parser, ValueEnum};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use swarm_protocol::{Limits, RunId, TransportOptions, WorldTransport};
use swarm_world::config::{Config, WorldModel};
use swarm_world::fleet::FleetHost;
use swarm_world::lockstep::{AgentSnapshot, Lockstep};
use swarm_world::{output, realtime, sim};

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
enum Clock {
    /// SPEC section 3's phases as barriers: the same run as `orchestrator sim`.
    Lockstep,
    /// No barriers: agents step on their own timers, the world ticks at τ/4 on wall time × speed.
    Realtime,
}

#[derive(Parser, Debug)]
#[command(
    name = "world-server",
    version,
    about = "The world of a process-fleet run (started by `orchestrator run`)"
)]
struct Args {
    /// Run id: names the run's iceoryx2 services and files.
    #[arg(long)]
    run: String,
    /// The run's resolved configuration (TOML).
    #[arg(long)]
    config: PathBuf,
    /// Directory for summary.json, trips.csv, trace.csv.
    #[arg(long)]
    out: PathBuf,
    /// Trace every K steps (0 = none).
    #[arg(long, default_value_t = 0)]
    trace_every: u64,
    /// Phase deadline: an agent that has not answered by then is silent and still that step.
    #[arg(long, default_value_t = 2000)]
    deadline_ms: u64,
    /// Created once every service exists (agents may start then).
    #[arg(long)]
    ready_file: Option<PathBuf>,
    /// One agent pid per line, written by the orchestrator after spawning (for pause failures).
    #[arg(long)]
    pids_file: Option<PathBuf>,
    /// Parent of the per-run iceoryx2 directory (default: the transport's).
    #[arg(long)]
    iox_root: Option<PathBuf>,
    /// lockstep or realtime.
    #[arg(long, value_enum, default_value_t = Clock::Lockstep)]
    clock: Clock,
    /// Realtime clock: simulated seconds per wall second.
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// How long to wait for every agent's hand-shake.
    #[arg(long, default_value_t = 60)]
    ready_timeout_s: u64,
    /// Live view: send frames to the orchestrator over this Unix socket (lockstep clock).
    #[arg(long)]
    view_socket: Option<PathBuf>,
}

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

fn install_signal_handlers() {
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
    }
}

fn read_pids(path: &PathBuf, n: usize, timeout: Duration) -> Result<Vec<Option<u32>>> {
    let t0 = Instant::now();
    loop {
        if let Ok(text) = std::fs::read_to_string(path) {
            let pids: Vec<Option<u32>> = text.lines().map(|l| l.trim().parse().ok()).collect();
            if pids.len() == n {
                return Ok(pids);
            }
        }
        if t0.elapsed() > timeout {
            bail!(
                "{}: no complete pid list after {:?}",
                path.display(),
                timeout
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .init();
    install_signal_handlers();
    match run(Args::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("world-server: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(args: Args) -> Result<()> {
    let cfg = Config::load(&args.config, &[])?;
    if args.clock == Clock::Realtime && cfg.world.model == WorldModel::Elisa3 {
        bail!(
            "--clock realtime is not supported with world.model = \"elisa3\" \
             (the Elisa-3 world runs only in lockstep); use --clock lockstep"
        );
    }
    let n = cfg.swarm.agents as usize;
    let run = RunId::new(&args.run).context("run id")?;
    let mut opts = TransportOptions::default();
    if let Some(root) = &args.iox_root {
        opts.root_base = root.clone();
    }
    let c = &cfg.controller;
    // commanded velocities, and with bodies also wheel-speed pairs [left, right]
    let mut max_speed = c.v0.max(2.0 * c.vb0);
    if cfg.world.model == swarm_world::config::WorldModel::Elisa3 {
        max_speed = max_speed.max(cfg.elisa3.max_wheel_speed * std::f64::consts::SQRT_2);
    }
    opts.limits = Some(Limits {
        max_speed: max_speed * (1.0 + 1e-6),
        max_weight: 1e6,
    });
    let t_start = Instant::now();
    let mut link = WorldTransport::create(&run, n, opts).context("creating the run's services")?;
    if let Some(f) = &args.ready_file {
        std::fs::write(f, format!("{}\n", std::process::id()))
            .with_context(|| format!("writing {}", f.display()))?;
    }
    link.wait_ready(Duration::from_secs(args.ready_timeout_s))
        .context("waiting for every agent's hand-shake")?;
    let startup = t_start.elapsed();
    tracing::info!(agents = n, ?startup, "fleet ready");
    let pids = match &args.pids_file {
        Some(p) => read_pids(p, n, Duration::from_secs(10))?,
        None => vec![None; n],
    };
    let mut host = FleetHost::new(link, Duration::from_millis(args.deadline_ms), pids);
    let (world, agents) = sim::build_start(&cfg).context("building the world")?;
    let snaps = agents.iter().map(AgentSnapshot::of).collect();
    let mut ls = Lockstep::new(&cfg, world, snaps, args.trace_every);
    // [view hook] frames for orchestrator run --view
    let mut view = match &args.view_socket {
        Some(p) => Some(
            swarm_world::view_link::ViewLink::connect(p)
                .with_context(|| format!("connecting the view socket {}", p.display()))?,
        ),
        None => None,
    };
    let t0 = Instant::now();
    let mut interrupted = false;
    let mut rt_stats: Option<realtime::RealtimeStats> = None;
    match args.clock {
        Clock::Lockstep => {
            while ls.step < ls.steps {
                if STOP.load(Ordering::SeqCst) {
                    interrupted = true;
                    break;
                }
                ls.step(&mut host);
                host.poll_respawns();
                if let Some(v) = &mut view {
                    v.after_step(&ls, |i| host.is_dead(i), &host.counters); // [view hook]
                }
            }
        }
        Clock::Realtime => {
            // Barrier-free: agents step on their own τ timers, the world ticks at τ/4.
            let st = realtime::run(&mut ls, &mut host, args.speed, &STOP);
            interrupted = st.interrupted;
            rt_stats = Some(st);
        }
    }
    let wall = rt_stats
        .map(|s| s.wall_s)
        .unwrap_or_else(|| t0.elapsed().as_secs_f64());
    let mut summary = sim::summarise(&cfg, &ls);
    let hc = host.counters;
    summary.counters.rejected_messages = hc.rejected_messages;
    summary.counters.dead_agents = hc.dead_agents;
    summary.counters.respawned_agents = hc.respawned_agents;
    summary.timing = sim::Timing {
        wall_time_s: wall,
        agent_steps_per_s: n as f64 * ls.step as f64 / wall.max(1e-12),
    };
    output::write_run_files(
        &args.out,
        std::slice::from_ref(&summary),
        &[&ls.trips],
        &[&ls.trace],
    )
    .with_context(|| format!("writing results into {}", args.out.display()))?;
    std::fs::write(
        args.out.join("fleet.json"),
        serde_json::json!({
            "startup_s": startup.as_secs_f64(),
            "realtime_factor": ls.time() / wall.max(1e-12),
            "interrupted": interrupted,
            "clock": format!("{:?}", args.clock).to_lowercase(),
            "speed_requested": (args.clock == Clock::Realtime).then_some(args.speed),
            "downlink_overflow": ls.counters.downlink_overflow,
            "realtime": rt_stats.map(|s| serde_json::json!({
                "world_ticks": s.world_ticks,
                "late_ticks": s.late_ticks,
                "uplinks": s.uplinks,
                "broadcasts": s.broadcasts,
                "deliveries": s.deliveries,
                "frames_sent": s.frames_sent,
                "downlink_overflow": s.downlink_overflow,
                "revived": s.revived,
            })),
            "transport": format!("{:?}", host.link.stats()),
        })
        .to_string(),
    )?;
    let clean = host.shutdown();
    if !clean {
        tracing::warn!("some of the run's iceoryx2 files could not be removed");
    }
    if interrupted {
        bail!("interrupted at step {}", ls.step);
    }
    Ok(())
}
