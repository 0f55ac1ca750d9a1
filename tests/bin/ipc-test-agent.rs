//! Test agent for the transport's integration tests: answers every downlink frame with an
//! uplink that echoes what it got, so the world can check contents end to end.
//!
//! Reply to a frame with header `h`, `nb` heard beacons and `nf` heard foragers:
//! `run_step`/`phase` echoed, `kind = FORAGER_MOVED`, `heading = h.compass`,
//! `velocity = 0.5·(cos, sin)(h.compass)`, `forager.delta = [nb, nf]`,
//! `beacon.w = [Σ heard beacon ω^{F1}, agent index]`. With `--bad` one reply (at `--bad-step`)
//! is malformed on purpose. Exits 0 on a SHUTDOWN frame, 2 if frames were lost, 3 after
//! `--max-timeouts` waits without a frame, 1 on a transport error.
//!
//! With `--world N` it is instead a minimal world for N such agents (for crash tests): it
//! creates the run, prints `ready` on stdout once all agents said HELLO, then runs rounds
//! until killed or `--max-timeouts` rounds in a row had missing agents.

use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, ValueEnum};
use swarm_ipc::{
    flags, kind, phase, state, AgentTransport, DownlinkFrame, DownlinkHeader, ForagerWire, RunId,
    TransportOptions, UplinkFrame, WorldTransport,
};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Bad {
    /// Well-behaved.
    None,
    /// Send a NaN velocity.
    NanVelocity,
    /// Send a negative beacon weight.
    NegativeWeight,
}

/// Echoing test agent for swarm-protocol integration tests.
#[derive(Debug, Parser)]
struct Args {
    /// Run id (1..=16 letters/digits).
    #[arg(long)]
    run: String,
    /// Agent index.
    #[arg(long, default_value_t = 0)]
    agent: usize,
    /// Parent of the per-run folder of the table (must match the world's).
    #[arg(long)]
    root_base: Option<std::path::PathBuf>,
    /// Wait per frame (ms) before counting a timeout.
    #[arg(long, default_value_t = 2000)]
    timeout_ms: u64,
    /// Consecutive timeouts before giving up (exit 3).
    #[arg(long, default_value_t = 15)]
    max_timeouts: u32,
    /// Misbehave once.
    #[arg(long, value_enum, default_value_t = Bad::None)]
    bad: Bad,
    /// Step at which to misbehave.
    #[arg(long, default_value_t = 0)]
    bad_step: u64,
    /// Act as the world of this many agents instead (`--agent` is ignored).
    #[arg(long)]
    world: Option<usize>,
}

fn reply(agent: usize, f: &DownlinkFrame) -> UplinkFrame {
    let h = &f.header;
    let mut u = UplinkFrame::new(h.run_step, h.phase, kind::FORAGER_MOVED);
    u.heading = h.compass;
    u.velocity = [0.5 * h.compass.cos(), 0.5 * h.compass.sin()];
    u.state = state::F1;
    u.flags = flags::FORAGER_BROADCAST;
    u.forager = ForagerWire::new(
        state::F1,
        h.in_nest(),
        [f.beacons.len() as f64, f.foragers.len() as f64],
        u.velocity,
    );
    u.beacon.w = [
        f.beacons.iter().map(|b| b.w[0]).sum(),
        agent as f64,
        0.0,
        0.0,
    ];
    u
}

fn world(
    run: &RunId,
    n: usize,
    opts: TransportOptions,
    args: &Args,
) -> swarm_ipc::Result<ExitCode> {
    let mut w = WorldTransport::create(run, n, opts)?;
    w.wait_ready(Duration::from_secs(20))?;
    println!("ready");
    let agents: Vec<usize> = (0..n).collect();
    let mut bad_rounds = 0;
    for step in 0.. {
        for &i in &agents {
            w.send_frame(i, &DownlinkHeader::new(step, phase::FORAGER_ACT), &[], &[])?;
        }
        let g = w.gather(&agents, Duration::from_millis(args.timeout_ms))?;
        if g.missing.is_empty() {
            bad_rounds = 0;
        } else {
            bad_rounds += 1;
            if bad_rounds >= args.max_timeouts {
                return Ok(ExitCode::from(3));
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn run(args: &Args) -> swarm_ipc::Result<ExitCode> {
    let run = RunId::new(&args.run)?;
    let mut opts = TransportOptions::default();
    if let Some(base) = &args.root_base {
        opts.root_base = base.clone();
    }
    if let Some(n) = args.world {
        return world(&run, n, opts, args);
    }
    let mut t = AgentTransport::open(&run, args.agent, opts)?;
    let mut frame = DownlinkFrame::default();
    let mut timeouts = 0;
    loop {
        if !t.wait_frame_into(&mut frame, Duration::from_millis(args.timeout_ms))? {
            timeouts += 1;
            if timeouts >= args.max_timeouts {
                eprintln!("agent {}: no frame after {timeouts} waits", args.agent);
                return Ok(ExitCode::from(3));
            }
            continue;
        }
        timeouts = 0;
        if frame.header.shutdown() {
            break;
        }
        let mut u = reply(args.agent, &frame);
        if frame.header.run_step == args.bad_step {
            match args.bad {
                Bad::None => {}
                Bad::NanVelocity => u.velocity[0] = f64::NAN,
                Bad::NegativeWeight => u.beacon.w[0] = -1.0,
            }
        }
        t.send_and_notify(&u)?;
    }
    let s = t.stats().clone();
    drop(t);
    if s.frames_lost > 0 || s.uplinks_undelivered > 0 {
        eprintln!("agent {}: loss {s:?}", args.agent);
        return Ok(ExitCode::from(2));
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    swarm_ipc::process::init_logging("warn");
    let args = Args::parse();
    match run(&args) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("agent {}: {e}", args.agent);
            ExitCode::from(1)
        }
    }
}
