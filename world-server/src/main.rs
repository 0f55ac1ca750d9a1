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
use swarm_world::{control, output, realtime, sim};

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
    /// Write the number of completed steps here every ~0.25 s (lockstep; for a progress bar).
    #[arg(long)]
    progress_file: Option<PathBuf>,
    /// Read the run secret (one hex line) from this inherited file descriptor; the
    /// orchestrator passes 0, a pipe it keeps open for the whole run. With it, only agents
    /// that prove they were spawned for their slot are admitted, and end of file on the
    /// descriptor (the orchestrator is gone, however it died) stops the run cleanly.
    /// Without it every HELLO is admitted (for tests and tools).
    #[arg(long, value_name = "FD")]
    secret_fd: Option<i32>,
    /// Parent of the per-run iceoryx2 directory (default: the transport's).
    #[arg(long)]
    iox_root: Option<PathBuf>,
    /// lockstep or realtime.
    #[arg(long, value_enum, default_value_t = Clock::Lockstep)]
    clock: Clock,
    /// Realtime clock: simulated seconds per wall second.
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// Control channel on stdin/stdout (line-delimited JSON): the world asks the
    /// orchestrator to respawn agents of scheduled crash failures (`{"respawn":ID}`) and
    /// reads the new pid back (`{"spawned":ID,"pid":PID}`).
    #[arg(long)]
    control: bool,
    /// How long to wait for every agent's hand-shake.
    #[arg(long, default_value_t = 60)]
    ready_timeout_s: u64,
    /// Live view: send frames to the orchestrator over this Unix socket (and, with the
    /// realtime clock, take speed changes from it).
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

/// Writes `step` into `path` if the last write is 0.25 s old (best effort).
fn report_progress(path: &PathBuf, step: u64, last: &mut Instant) {
    if last.elapsed() >= Duration::from_millis(250) {
        *last = Instant::now();
        let _ = std::fs::write(path, format!("{step}\n"));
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
    // the control channel's answers arrive on the secret pipe after the secret (stdin)
    let (answers_tx, answers) = std::sync::mpsc::channel();
    let secret = args
        .secret_fd
        .map(|fd| {
            swarm_protocol::process::take_run_secret(
                fd,
                &STOP,
                Duration::from_millis(1800),
                answers_tx,
            )
            .context("reading the run secret")
        })
        .transpose()?;
    let answers = if secret.is_some() {
        answers
    } else {
        control::stdin_lines()
    };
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
    if let Some(secret) = secret {
        link.require_credentials(secret);
    }
    link.set_stop_flag(&STOP);
    if let Some(f) = &args.ready_file {
        std::fs::write(f, format!("{}\n", std::process::id()))
            .with_context(|| format!("writing {}", f.display()))?;
    }
    link.wait_ready(Duration::from_secs(args.ready_timeout_s))
        .context("waiting for every agent's hand-shake")?;
    if STOP.load(Ordering::SeqCst) {
        bail!("stopped while waiting for the agents");
    }
    let startup = t_start.elapsed();
    tracing::info!(agents = n, ?startup, "fleet ready");
    // pause failures signal the pid each slot proved in its HELLO (`WorldTransport::agent_pid`)
    let mut host = FleetHost::new(link, Duration::from_millis(args.deadline_ms), vec![None; n]);
    if args.control {
        host.spawner = Some(control::spawner(answers));
    }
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
            let mut last_progress = Instant::now();
            while ls.rs.step < ls.rs.steps {
                if STOP.load(Ordering::SeqCst) {
                    interrupted = true;
                    break;
                }
                ls.step(&mut host);
                if let Some(p) = &args.progress_file {
                    report_progress(p, ls.rs.step, &mut last_progress);
                }
                if let Some(v) = &mut view {
                    let extra = swarm_world::run_state::Counters {
                        rejected_messages: host.counters.rejected_messages,
                        ..Default::default()
                    };
                    v.after_step(&ls, &extra); // [view hook]
                }
            }
        }
        Clock::Realtime => {
            // Barrier-free: agents step on their own τ timers, the world ticks at τ/4.
            // [view hook] frames and speed changes (at most the agents' --speed) per tick
            let launch_speed = args.speed;
            let mut observe = |ls: &Lockstep, host: &FleetHost, speed: f64| {
                let v = view.as_mut()?;
                let extra = swarm_world::run_state::Counters {
                    rejected_messages: host.counters.rejected_messages,
                    ..Default::default()
                };
                v.after_tick(ls, &extra, speed);
                v.take_speed().map(|s| s.min(launch_speed))
            };
            let st = realtime::run_observed(&mut ls, &mut host, args.speed, &STOP, &mut observe);
            interrupted = st.interrupted;
            rt_stats = Some(st);
        }
    }
    let wall = rt_stats
        .map(|s| s.wall_s)
        .unwrap_or_else(|| t0.elapsed().as_secs_f64());
    let mut summary = sim::summarise(&cfg, &ls);
    summary.counters.rejected_messages += host.counters.rejected_messages;
    summary.timing = sim::Timing {
        wall_time_s: wall,
        agent_steps_per_s: n as f64 * ls.rs.step as f64 / wall.max(1e-12),
    };
    output::write_run_files(
        &args.out,
        std::slice::from_ref(&summary),
        &[&ls.rs.trips],
        &[&ls.rs.trace],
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
            "downlink_overflow": ls.rs.counters.downlink_overflow,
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
            "impostors_refused": host.link.stats().impostors_refused,
            "slots": host.link.slot_reports(),
            "transport": host.link.stats(),
        })
        .to_string(),
    )?;
    let clean = host.shutdown();
    if !clean {
        tracing::warn!("some of the run's iceoryx2 files could not be removed");
    }
    if interrupted {
        bail!("interrupted at step {}", ls.rs.step);
    }
    Ok(())
}
