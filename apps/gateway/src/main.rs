//! `gateway`: the hardware gateway, started by `orchestrator run --world gateway` in the
//! world-server's place. It speaks to the agent processes exactly as the world-server does
//! (it is the same host loop, `swarm_fleet::serve`: services, frames, validation, failure
//! handling, both clocks, the live view), but its world is the real robots: poses from the
//! tracker's UDP stream, IR readings from the base station's acks, wheel speeds to the
//! robots through the base station ([`swarm_hardware::gateway::GatewayWorld`]).
//!
//! Whatever ends the run — its end, SIGINT / SIGTERM, an error — every robot is sent stops
//! before the process exits (docs/guide/hardware.md says what SIGKILL cannot give).

use anyhow::{bail, Context, Result};
use clap::Parser;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;
use swarm_controller::step::Snapshot;
use swarm_engine::config::Config;
use swarm_engine::sim;
use swarm_engine::world::World;
use swarm_fleet::serve::{self, Clock, FleetArgs, FleetHooks, FleetWorld};
use swarm_hardware::gateway::{GatewayHandle, GatewayWorld};
use swarm_hardware::lab::{LabConfig, LinkKind};
use swarm_hardware::transport::{BaseStation, UnixBaseStation};

#[derive(Parser, Debug)]
#[command(
    name = "gateway",
    version,
    about = "The hardware gateway: Elisa-3 robots in the world-server's place (started by \
             `orchestrator run --world gateway`)",
    long_about = "The hardware gateway: Elisa-3 robots in the world-server's place (started \
                  by `orchestrator run --world gateway`). It takes the world-server's flags \
                  (the same host loop); --config needs a [lab] section. With --clock lockstep \
                  phase B is τ of wall time (/ lab.time_scale) of motor ticks; with --clock \
                  realtime the world ticks at every physics tick (1/elisa3.physics_dt Hz of \
                  simulated time) and --speed must equal lab.time_scale."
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
    match serve::serve(&args.fleet, stop, |cfg| {
        gateway_world(&args.fleet, cfg, stop.clone())
    }) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // stderr may be a pipe nobody reads any more (the orchestrator is gone): a
            // failed write is no reason to panic
            let _ = writeln!(std::io::stderr(), "gateway: error: {e:#}");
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

/// What the gateway adds to the host loop: the pids of the agents and the orchestrator's
/// notices of their ends (a gone agent's robot is stopped, wherever the agent ran), the
/// stops at the end, its counters in `fleet.json`.
struct GatewayHooks(GatewayHandle);

impl FleetHooks for GatewayHooks {
    fn agents_ready(&mut self, pids: &[Option<u32>]) {
        self.0.set_pids(pids);
    }
    fn death_notices(&mut self, notices: swarm_fleet::host::DeathNotices) {
        self.0.watch_deaths(notices);
    }
    fn finished(&mut self) {
        if !self.0.stop_and_wait(Duration::from_secs(2)) {
            tracing::warn!("the base station did not confirm the shutdown stops");
        }
    }
    fn report(&self, into: &mut serde_json::Map<String, serde_json::Value>) {
        into.insert(
            "gateway".into(),
            serde_json::to_value(self.0.counters()).unwrap_or_default(),
        );
    }
}

/// The robots as the run's world: started (every robot tracked and reachable) before any
/// agent may join.
fn gateway_world(args: &FleetArgs, cfg: &Config, interrupt: Arc<AtomicBool>) -> Result<FleetWorld> {
    let file = args.config.display().to_string();
    let lab = LabConfig::of(cfg, &file)?;
    if args.clock == Clock::Realtime && (args.speed - lab.time_scale).abs() > 1e-9 {
        bail!(
            "{file}: `lab.time_scale` = {} but --speed {}: with robots the realtime clock runs \
             at the lab's time scale (give both the same value)",
            lab.time_scale,
            args.speed
        );
    }
    let link = open_link(&lab)?;
    let mut world =
        GatewayWorld::start(cfg, &lab, link, interrupt).context("starting the gateway")?;
    // lockstep: phase B paces its motor ticks; realtime: the driver's world tick is the tick
    world.set_self_paced(args.clock == Clock::Lockstep);
    let headings: Vec<f64> = (0..cfg.swarm.agents as usize)
        .map(|i| World::compass(&world, i))
        .collect();
    let agents = sim::initial_agents(cfg, &headings);
    let hooks = GatewayHooks(world.handle());
    Ok(FleetWorld {
        world: Box::new(world),
        snaps: agents.iter().map(Snapshot::of).collect(),
        hooks: Box::new(hooks),
        name: "gateway",
    })
}
