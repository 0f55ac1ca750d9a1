//! Test agent for the transport's integration tests: answers every downlink frame with an
//! uplink that echoes what it got, so the world can check contents end to end.
//!
//! Reply to a frame with header `h`, `nb` heard beacons and `nf` heard foragers:
//! `run_step`/`phase` echoed, `kind = FORAGER_MOVED`, `heading = h.compass`,
//! `velocity = 0.5·(cos, sin)(h.compass)`, `forager.delta = [nb, nf]`,
//! `beacon.w = [Σ heard beacon ω^{F1}, agent index]`. With `--bad` one reply (at `--bad-step`)
//! is malformed on purpose. Exits 0 on a SHUTDOWN frame, 2 if frames were lost, 3 after
//! `--max-timeouts` waits without a frame, 1 on a transport error.

use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, ValueEnum};
use swarm_protocol::{
    flags, kind, state, AgentTransport, DownlinkFrame, ForagerWire, RunId, TransportOptions,
    UplinkFrame,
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
    #[arg(long)]
    agent: usize,
    /// Per-run iceoryx2 root parent (must match the world's).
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
    u.beacon.w = [f.beacons.iter().map(|b| b.w[0]).sum(), agent as f64];
    u
}

fn run(args: &Args) -> swarm_protocol::Result<ExitCode> {
    let run = RunId::new(&args.run)?;
    let mut opts = TransportOptions::default();
    if let Some(base) = &args.root_base {
        opts.root_base = base.clone();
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
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .try_init();
    let args = Args::parse();
    match run(&args) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("agent {}: {e}", args.agent);
            ExitCode::from(1)
        }
    }
}
