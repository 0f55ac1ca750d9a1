//! `world-server`: owns the world of a process-fleet run — physics, the clock and radio
//! delivery — and drives the agent processes over shared memory. Started by `orchestrator run`.
//! The host loop is [`swarm_fleet::serve`], shared with the hardware gateway.

use clap::Parser;
use swarm_fleet::serve::{self, FleetArgs};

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

fn main() -> std::process::ExitCode {
    use std::io::Write;
    swarm_ipc::process::init_logging("warn");
    let stop = swarm_ipc::process::stop_on_signals();
    let args = Args::parse();
    match serve::serve(&args.fleet, stop, serve::simulated) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // stderr may be a pipe nobody reads any more (the orchestrator is gone): a
            // failed write is no reason to panic
            let _ = writeln!(std::io::stderr(), "world-server: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
