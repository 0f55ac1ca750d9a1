//! `orchestrator`: run the self-guided swarm.
//!
//! * `orchestrator sim CONFIG` — the in-process engine (one or many seeds).
//! * `orchestrator run CONFIG` — the process fleet over shared memory.
//! * `orchestrator sweep STUDY`, `report DIR`, `render RUN` — the experiments (docs/guide/experiments.md).
//! * `orchestrator cover` — cover time on grid polygons against Theorem 1 (chapter 4).

// several machines: the daemon and `run --hosts`; without the `multihost` feature, stand-ins
// that refuse both with the command that builds them in
#[cfg(not(feature = "multihost"))]
#[path = "host_cmd_off.rs"]
mod host_cmd;
#[cfg(not(feature = "multihost"))]
#[path = "hosts_off.rs"]
mod hosts;
#[cfg(feature = "multihost")]
use swarm_multihost::{daemon as host_cmd, hosts};
mod run_cmd;
mod sim_cmd;

use clap::{Parser, Subcommand};
use swarm_experiments::{cover as cover_cmd, render, report, sweep};
use swarm_view as view;

#[derive(Parser, Debug)]
#[command(
    name = "orchestrator",
    version,
    about = "Run the self-guided foraging swarm: in-process (sim) or as a process fleet",
    long_about = "Run the self-guided foraging swarm of Adams (TU Delft, 2021).\n\n\
        `sim` runs the fast in-process engine; `sweep`, `report` and `render` run and draw \
        the thesis's experiments (see docs/guide/experiments.md). `sim` reads a TOML configuration \
        (see configs/) whose keys can be overridden with --set dotted.key=value.\n\
        Logs go to stderr; set RUST_LOG=debug for more."
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Run the in-process engine and print a summary.
    Sim(sim_cmd::SimArgs),
    /// Run the process fleet (one world-server + one process per robot over shared memory) and
    /// print the same summary.
    Run(run_cmd::RunArgs),
    /// Run a study file (experiments/*.toml) into results/STUDY/runs.csv, resumably.
    Sweep(sweep::SweepArgs),
    /// Draw a study's figures (SVG, PNG) and report.md from its results directory.
    Report(report::ReportArgs),
    /// Draw a run's trace (trace.csv + config.toml) as a PNG snapshot and/or a GIF.
    Render(render::RenderArgs),
    /// Cover time of the exploring walk on grid polygons against the thesis's Theorem 1
    /// (chapter 4): CSV, table and figures.
    Cover(cover_cmd::CoverArgs),
    /// The host daemon of a fleet spread over machines: runs the agents that
    /// `orchestrator run --hosts` places on this machine, relayed over zenoh (needs a
    /// build with `--features multihost`).
    Host(host_cmd::HostArgs),
    /// Replay a finished run's trace (trace.csv + config.toml) in the browser.
    View(view::replay::ReplayArgs),
}

fn main() -> std::process::ExitCode {
    swarm_ipc::process::init_logging("warn,zenoh=error");
    let cli = Cli::parse();
    let result = match cli.cmd {
        Cmd::Sim(a) => sim_cmd::run(a),
        Cmd::Run(a) => run_cmd::run(a),
        Cmd::Sweep(a) => sweep::run(a),
        Cmd::Report(a) => report::run(a),
        Cmd::Render(a) => render::run(a),
        Cmd::View(a) => view::replay::run(a),
        Cmd::Cover(a) => cover_cmd::run(a),
        Cmd::Host(a) => host_cmd::run(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
