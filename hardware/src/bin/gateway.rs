//! `gateway`: the hardware gateway, started by `orchestrator run --world gateway` in the
//! world-server's place. It speaks to the agent processes exactly as the world-server does
//! (the same iceoryx2 services, frames, validation and failure handling: the fleet host and
//! the lockstep driver of `swarm-world`), but its world is the real robots: poses from the
//! tracker's UDP stream, IR readings from the base station's acks, wheel speeds to the
//! robots through the base station ([`swarm_hardware::gateway::GatewayWorld`]).
//!
//! Whatever ends the run — its end, SIGINT / SIGTERM, an error — every robot is sent stops
//! before the process exits (see the crate README for what SIGKILL cannot give).

use anyhow::{bail, Context, Result};
use clap::{Parser, ValueEnum};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use swarm_hardware::gateway::GatewayWorld;
use swarm_hardware::lab::{LabConfig, LinkKind};
use swarm_hardware::transport::{BaseStation, UnixBaseStation};
use swarm_protocol::{Limits, RunId, TransportOptions, WorldTransport};
use swarm_world::config::Config;
use swarm_world::fleet::FleetHost;
use swarm_world::lockstep::{AgentSnapshot, Lockstep};
use swarm_world::{output, sim};

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
enum Clock {
    /// SPEC section 3's phases as barriers; phase B is τ of wall time (/ lab.time_scale) of
    /// motor ticks driving the robots.
    Lockstep,
    /// Not available with robots yet (see the README): refused.
    Realtime,
}

#[derive(Parser, Debug)]
#[command(
    name = "gateway",
    version,
    about = "The hardware gateway: Elisa-3 robots in the world-server's place (started by \
             `orchestrator run --world gateway`)"
)]
struct Args {
    /// Run id: names the run's iceoryx2 services and files.
    #[arg(long)]
    run: String,
    /// The run's resolved configuration (TOML) with its [lab] section.
    #[arg(long)]
    config: PathBuf,
    /// Directory for summary.json, trips.csv, trace.csv, gateway.json.
    #[arg(long)]
    out: PathBuf,
    /// Trace every K steps (0 = none).
    #[arg(long, default_value_t = 0)]
    trace_every: u64,
    /// Phase deadline: an agent that has not answered by then is silent (its robot stopped).
    #[arg(long, default_value_t = 2000)]
    deadline_ms: u64,
    /// Created once every service exists (agents may start then).
    #[arg(long)]
    ready_file: Option<PathBuf>,
    /// Write the number of completed steps here every ~0.25 s (for the orchestrator's
    /// progress bar).
    #[arg(long)]
    progress_file: Option<PathBuf>,
    /// Read the run secret from this inherited file descriptor (the orchestrator passes 0):
    /// only agents that prove they were spawned for their slot are admitted, and end of file
    /// stops the run (robots stopped first). Without it every HELLO is admitted.
    #[arg(long, value_name = "FD")]
    secret_fd: Option<i32>,
    /// Control channel (as the world-server's): scheduled respawns are asked of the
    /// orchestrator on stdout, answered on the secret pipe.
    #[arg(long)]
    control: bool,
    /// Accepted for the orchestrator's command line; the live view is not fed by the
    /// gateway yet.
    #[arg(long)]
    view_socket: Option<PathBuf>,
    /// Parent of the per-run iceoryx2 directory (default: the transport's).
    #[arg(long)]
    iox_root: Option<PathBuf>,
    /// lockstep (realtime is refused with robots for now).
    #[arg(long, value_enum, default_value_t = Clock::Lockstep)]
    clock: Clock,
    /// Accepted for the orchestrator's command line; the pace is `lab.time_scale`.
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// How long to wait for every agent's hand-shake.
    #[arg(long, default_value_t = 60)]
    ready_timeout_s: u64,
}

static STOP: AtomicBool = AtomicBool::new(false);
static INTERRUPT: std::sync::OnceLock<Arc<AtomicBool>> = std::sync::OnceLock::new();

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
    if let Some(i) = INTERRUPT.get() {
        i.store(true, Ordering::SeqCst);
    }
}

fn install_signal_handlers() {
    INTERRUPT.get_or_init(|| Arc::new(AtomicBool::new(false)));
    // SAFETY: the handler only stores to atomics, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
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
            eprintln!("gateway: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn open_link(lab: &LabConfig) -> Result<Box<dyn BaseStation>> {
    let timeout = Duration::from_millis(500);
    Ok(match lab.link {
        LinkKind::Emulator => Box::new(
            UnixBaseStation::connect(std::path::Path::new(&lab.socket), timeout)
                .with_context(|| format!("connecting to the emulator at {}", lab.socket))?,
        ),
        #[cfg(feature = "usb")]
        LinkKind::Usb => Box::new(
            swarm_hardware::transport::usb::UsbBaseStation::open(timeout)
                .context("opening the base station")?,
        ),
        #[cfg(not(feature = "usb"))]
        LinkKind::Usb => bail!(
            "lab.link = \"usb\" needs the gateway built with `--features usb` \
             (cargo build -p swarm-hardware --features usb)"
        ),
    })
}

fn run(args: Args) -> Result<()> {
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
    if args.view_socket.is_some() {
        tracing::warn!("--view-socket: the gateway does not feed the live view yet");
    }
    let file = args.config.display().to_string();
    let cfg = Config::load(&args.config, &[])?;
    let lab = LabConfig::of(&cfg, &file)?;
    if args.clock == Clock::Realtime {
        bail!(
            "--clock realtime is not supported by the gateway yet (the realtime driver has no \
             motor rounds); use --clock lockstep"
        );
    }
    let n = cfg.swarm.agents as usize;
    let run = RunId::new(&args.run).context("run id")?;
    let mut opts = TransportOptions::default();
    if let Some(root) = &args.iox_root {
        opts.root_base = root.clone();
    }
    let c = &cfg.controller;
    let max_speed =
        c.v0.max(2.0 * c.vb0)
            .max(cfg.elisa3.max_wheel_speed * std::f64::consts::SQRT_2);
    opts.limits = Some(Limits {
        max_speed: max_speed * (1.0 + 1e-6),
        max_weight: 1e6,
    });
    let interrupt = INTERRUPT
        .get_or_init(|| Arc::new(AtomicBool::new(false)))
        .clone();
    // the robots first: no agent starts before every robot is tracked and reachable
    let link = open_link(&lab)?;
    let world = GatewayWorld::start(&cfg, &lab, link, interrupt).context("starting the gateway")?;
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
    let startup = t_start.elapsed();
    // the pids each slot proved in its HELLO (a gone agent's robot is stopped)
    let pids: Vec<Option<u32>> = (0..n).map(|i| link.agent_pid(i)).collect();
    world.set_pids(&pids);
    let mut host = FleetHost::new(link, Duration::from_millis(args.deadline_ms), pids);
    if args.control {
        host.spawner = Some(swarm_world::control::spawner(answers));
    }
    let headings: Vec<f64> = (0..n)
        .map(|i| swarm_world::world::World::compass(&world, i))
        .collect();
    let agents = sim::initial_agents(&cfg, &headings);
    let snaps = agents.iter().map(AgentSnapshot::of).collect();
    // the lockstep driver owns the world; a handle to its counters and stops stays here
    let handle = world.handle();
    let world: Box<dyn swarm_world::world::World> = Box::new(world);
    let mut ls = Lockstep::new(&cfg, world, snaps, args.trace_every);
    let t0 = Instant::now();
    let mut interrupted = false;
    let mut last_progress = Instant::now();
    while ls.rs.step < ls.rs.steps {
        if STOP.load(Ordering::SeqCst) {
            interrupted = true;
            break;
        }
        ls.step(&mut host);
        if let Some(p) = &args.progress_file {
            if last_progress.elapsed() >= Duration::from_millis(250) {
                last_progress = Instant::now();
                let _ = std::fs::write(p, format!("{}\n", ls.rs.step));
            }
        }
    }
    // safety first: every robot stopped before anything else
    if !handle.stop_and_wait(Duration::from_secs(2)) {
        tracing::warn!("the base station did not confirm the shutdown stops");
    }
    let wall = t0.elapsed().as_secs_f64();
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
            "clock": "lockstep",
            "world": "gateway",
            "gateway": handle.counters(),
            "impostors_refused": host.link.stats().impostors_refused,
            "transport": host.link.stats(),
        })
        .to_string(),
    )?;
    let step = ls.rs.step;
    drop(ls);
    let clean = host.shutdown();
    if !clean {
        tracing::warn!("some of the run's iceoryx2 files could not be removed");
    }
    if interrupted {
        bail!("interrupted at step {step}");
    }
    Ok(())
}
