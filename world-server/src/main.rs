//! `world-server`: owns the world of a process-fleet run — physics, the clock and radio
//! delivery — and drives the agent processes over iceoryx2. Started by `orchestrator run`.
//! The host loop is [`swarm_world::serve`], shared with the hardware gateway.

use clap::Parser;
use std::sync::atomic::{AtomicBool, Ordering};
use swarm_world::serve::{self, FleetArgs};

#[derive(Parser, Debug)]
#[command(
    name = "world-server",
    version,
    about = "The world of a process-fleet run (started by `orchestrator run`)"
)]
struct Args {
    #[command(flatten)]
    fleet: FleetArgs,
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

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .init();
    install_signal_handlers();
    let args = Args::parse();
    match serve::serve(&args.fleet, &STOP, serve::simulated) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("world-server: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
