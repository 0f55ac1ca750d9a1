//! One robot as an OS process (the `swarm-agent` binary): it runs the swarm controller on the
//! frames the world process sends through the run's table and answers each with an uplink. It never
//! learns its position: only its compass, its region flags and what it heard.
//!
//! The process loop (credential, transport, lockstep frames, the realtime timer, the motor
//! loop of worlds with bodies) is one, whatever decides: the swarm controller
//! ([`Controller`]) or another [`Program`] — a Python robot (`python/`) plugs in its own and
//! speaks the same wire through the same loop ([`run_program`]).
//!
//! Started by `orchestrator run`; not meant to be run by hand.

use anyhow::{bail, Context, Result};
use clap::Parser;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use swarm_controller::reflex::Reflex;
use swarm_controller::setup::AgentSetup;
use swarm_controller::step::{step, Input, Output, Snapshot};
use swarm_controller::{initial_state, Agent, BeaconMsg, ControllerParams, ForagerMsg};
use swarm_ipc::codec::*;
use swarm_ipc::{
    kind, phase, AgentTransport, DownlinkFrame, DownlinkHeader, RunId, TransportOptions,
    UplinkFrame,
};

/// The robot process's command line (the orchestrator writes it).
#[derive(Parser, Debug)]
#[command(
    name = "swarm-agent",
    version,
    about = "One swarm robot as a process (started by `orchestrator run`)"
)]
pub struct RobotArgs {
    /// Run id: names the run's shared-memory table and files.
    #[arg(long)]
    run: String,
    /// This robot's index (0..N).
    #[arg(long)]
    id: usize,
    /// The agent setup (JSON) the orchestrator derived from the run's validated
    /// configuration (`swarm_engine::config::Config::agent_setup`).
    #[arg(long)]
    config: PathBuf,
    /// Process id of the world-server: the agent exits within 2 s once it is gone.
    #[arg(long)]
    world_pid: Option<u32>,
    /// Testing: send malformed uplinks (NaN velocity, negative weight) every other step.
    #[arg(long, hide = true)]
    misbehave: bool,
    /// Parent of the per-run folder that holds the run's table (default: the transport's,
    /// /dev/shm/swarm-iox2, on tmpfs).
    #[arg(long)]
    iox_root: Option<PathBuf>,
    /// lockstep (answer each phase frame) or realtime (own τ timer on a receive buffer).
    #[arg(long, value_enum, default_value_t = Clock::Lockstep)]
    clock: Clock,
    /// Realtime clock: simulated seconds per wall second (the timer is τ/speed wall s).
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// Read this slot's credential (one line) from this inherited file descriptor; the
    /// orchestrator passes 0, a pipe. The HELLO proves with it that this process is the one
    /// spawned for the slot. Without --lifeline-fd the pipe stays open for the whole run and
    /// its end of file (the orchestrator is gone) ends the process.
    #[arg(long, value_name = "FD")]
    secret_fd: Option<i32>,
    /// Watch this inherited descriptor instead of the --secret-fd pipe (which is then closed
    /// once the credential is read): end of file on it (the orchestrator is gone) ends the
    /// process, by a signal (SIGIO) rather than a watching thread. The orchestrator passes
    /// the read end of the run's one lifeline pipe, shared by every agent, so it holds no
    /// descriptor per agent for it.
    #[arg(long, value_name = "FD", requires = "secret_fd")]
    lifeline_fd: Option<i32>,
}

/// Set when the orchestrator is gone (the process exits at once, see `take_credential`).
static ORCHESTRATOR_GONE: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// The slot credential from the orchestrator's pipe; from then on the process dies with the
/// orchestrator (PR_SET_PDEATHSIG = SIGKILL, which also ends a paused process, plus a watch
/// on the run's lifeline — a signal at its end of file — or, without one, on the credential's
/// pipe, and the parent pid as fallback). Either way it exits where it stands, without
/// a clean-up: an agent has nothing to save once the orchestrator is gone, and the run's
/// files are the world's to remove (or the next run's, see `run_dir::sweep_stale_runs`).
fn take_credential(fd: i32, lifeline: Option<i32>) -> Result<swarm_ipc::Credential> {
    use swarm_ipc::process;
    let parent = process::set_parent_death_signal(libc::SIGKILL);
    // with a lifeline the credential's pipe is closed behind its line: read it whole
    let line = match lifeline {
        Some(_) => process::read_closed_line_from_fd(fd),
        None => process::read_line_from_fd(fd),
    }
    .context("reading the slot credential")?;
    let cred = swarm_ipc::Credential::from_line(&line)
        .context("the slot credential is not `<generation> <pid> <proof>`")?;
    match lifeline {
        Some(l) => {
            // SAFETY: closing the inherited credential pipe, which nothing else uses.
            unsafe { libc::close(fd) };
            // no thread: a signal on the lifeline's end (one task per robot, not two)
            process::watch_lifeline(l, parent).context("watching the lifeline")?;
        }
        None => process::watch_parent(fd, parent, &ORCHESTRATOR_GONE, Duration::ZERO, None),
    }
    Ok(cred)
}

#[derive(Clone, Copy, Debug, clap::ValueEnum, PartialEq, Eq)]
enum Clock {
    Lockstep,
    Realtime,
}

/// What decides a robot's steps in the process loop: the swarm controller ([`Controller`]),
/// or another program speaking the same wire (a Python robot). The loop hands it each step's
/// [`Input`] as the controller gets it, and encodes its [`Output`] and [`Snapshot`] into the
/// uplink (`swarm_ipc::codec`): the world validates that uplink like any other.
pub trait Program {
    /// The robot is switched on by its first frame: `compass` is its heading. Called once,
    /// before the first [`Program::step`].
    fn start(&mut self, compass: f64);
    /// One step on `input`: what the robot decided. An error ends the robot's process (it
    /// exits with a failure; the world counts the robot dead).
    fn step(&mut self, input: &Input<'_>) -> Result<Output>;
    /// What the robot reports of itself after a step: role, heading, beacon memory.
    fn snapshot(&self) -> Snapshot;
}

/// The swarm controller as a robot's program (the `swarm-agent` binary's).
pub struct Controller {
    seed: u64,
    id: u64,
    params: ControllerParams,
    agent: Option<Agent>,
}

impl Controller {
    /// The controller of robot `id` with the run's `setup`.
    pub fn new(setup: &AgentSetup, id: usize) -> Controller {
        Controller {
            seed: setup.seed,
            id: id as u64,
            params: setup.controller.clone(),
            agent: None,
        }
    }
}

impl Program for Controller {
    fn start(&mut self, compass: f64) {
        let (seed, id, params) = (self.seed, self.id, &self.params);
        self.agent
            .get_or_insert_with(|| Agent::new(seed, id, initial_state(id, params), compass));
    }

    fn step(&mut self, input: &Input<'_>) -> Result<Output> {
        let Controller {
            seed,
            id,
            params,
            agent,
        } = self;
        let a =
            agent.get_or_insert_with(|| Agent::new(*seed, *id, initial_state(*id, params), 0.0));
        Ok(step(a, params, input))
    }

    fn snapshot(&self) -> Snapshot {
        match &self.agent {
            Some(a) => Snapshot::of(a),
            None => Snapshot::of(&Agent::new(
                self.seed,
                self.id,
                initial_state(self.id, &self.params),
                0.0,
            )),
        }
    }
}

fn load(path: &PathBuf) -> Result<AgentSetup> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let setup: AgentSetup = serde_json::from_str(&text)
        .with_context(|| format!("{}: not an agent setup", path.display()))?;
    if let Some(e) = setup.controller.validate().first() {
        bail!("{}: controller: {e}", path.display());
    }
    Ok(setup)
}

/// How long an idle robot sleeps before it looks whether the world is still there (and how
/// often it looks while frames arrive). Every idle robot wakes once per period: at 200 ms
/// the wake-ups of 6 000 waiting robots took both cores of a 2-core machine and stalled the
/// start of a 10 000-robot fleet. The orchestrator stops the robots of a world that died at
/// once; this is the backstop for a world without one.
const IDLE_CHECK: Duration = Duration::from_secs(2);

fn alive(pid: u32) -> bool {
    // SAFETY: kill with signal 0 only checks for the process's existence.
    unsafe { libc::kill(pid as libc::pid_t, 0) == 0 }
}

/// The uplink of one step: its decisions and the robot's snapshot afterwards.
fn uplink(run_step: u64, ph: u8, snap: &Snapshot, out: &Output) -> UplinkFrame {
    let mut up = UplinkFrame::new(run_step, ph, kind::NONE);
    encode_output(&mut up, out);
    encode_snapshot_of(&mut up, snap);
    up
}

/// The robot side's answer to a `MOTOR` frame: one tick of its motor loop towards the
/// program's last command (heading, speed), from the frame's compass and IR readings.
fn motor_uplink(
    snap: &Snapshot,
    robot: &mut Reflex,
    (heading, speed): (f64, f64),
    h: &DownlinkHeader,
) -> UplinkFrame {
    let mut up = uplink(h.run_step, phase::MOTOR, snap, &Output::default());
    up.velocity = robot.tick_at(heading, h.compass, &h.ir, speed);
    up
}

/// The decoded broadcasts of a frame (kept between frames: no allocation per frame).
#[derive(Default)]
struct Heard {
    beacons: Vec<BeaconMsg>,
    foragers: Vec<ForagerMsg>,
}

/// Answer one lockstep frame: decode it into the step's input, run the program's step (or
/// the robot side's motor tick), encode the answer.
fn handle<P: Program>(
    program: &mut P,
    robot: &mut Reflex,
    command: &mut (f64, f64),
    f: &DownlinkFrame,
    heard: &mut Heard,
) -> Result<UplinkFrame> {
    let h = &f.header;
    if let Some((compass, region)) = h.quiet_move() {
        // the post-move report the world answered for this agent (it cannot switch)
        let region = region_from_wire(region);
        if let Some(trip) = program.step(&Input::PostMove { compass, region })?.trip {
            tracing::warn!(?trip, "a skipped post-move report switched the agent");
        }
    }
    let region = region_from_wire(h.region);
    heard.beacons.clear();
    heard.beacons.extend(f.beacons.iter().map(beacon_from_wire));
    heard.foragers.clear();
    heard
        .foragers
        .extend(f.foragers.iter().filter_map(forager_from_wire));
    let (beacons, foragers) = (&heard.beacons, &heard.foragers);
    let input = match h.phase {
        phase::FORAGER_ACT => Input::ForagerAct { region, beacons },
        phase::POST_MOVE => Input::PostMove {
            compass: h.compass,
            region,
        },
        phase::BEACON_UPDATE if h.flags & swarm_ipc::downlink_flags::PUSHED != 0 => Input::Pushed,
        phase::BEACON_UPDATE => Input::BeaconUpdate {
            foragers,
            beacons,
            own_on_air: Some(h.own_on_air),
        },
        phase::MOTOR => return Ok(motor_uplink(&program.snapshot(), robot, *command, h)),
        _ => {
            let snap = program.snapshot();
            return Ok(uplink(h.run_step, h.phase, &snap, &Output::default()));
        }
    };
    let out = program.step(&input)?;
    *command = out.command();
    Ok(uplink(h.run_step, h.phase, &program.snapshot(), &out))
}

/// The `swarm-agent` binary: parse the command line, run the robot until the world ends the
/// run (or the orchestrator is gone), and exit with its status.
pub fn main() -> std::process::ExitCode {
    swarm_ipc::process::init_logging("warn");
    match run(RobotArgs::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("swarm-agent: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// Run one robot process with these arguments: the swarm controller decides.
pub fn run(args: RobotArgs) -> Result<()> {
    run_program(args, |setup, id| Ok(Controller::new(setup, id)))
}

/// Run one robot process with these arguments and the program `make` builds from the run's
/// agent setup and the robot's index: the credential, the transport, both clocks and the
/// motor loop are the `swarm-agent`'s.
pub fn run_program<P: Program>(
    args: RobotArgs,
    make: impl FnOnce(&AgentSetup, usize) -> Result<P>,
) -> Result<()> {
    let credential = args
        .secret_fd
        .map(|fd| take_credential(fd, args.lifeline_fd))
        .transpose()?;
    let setup = load(&args.config)?;
    let mut program = make(&setup, args.id)?;
    let run = RunId::new(&args.run).context("run id")?;
    let mut opts = TransportOptions::default();
    if let Some(root) = &args.iox_root {
        opts.root_base = root.clone();
    }
    let mut link = AgentTransport::open_with(&run, args.id, opts, credential)
        .with_context(|| format!("agent {} joining run {}", args.id, args.run))?;
    if args.clock == Clock::Realtime {
        return run_realtime(&args, &setup, &mut link, &mut program);
    }
    let mut started = false;
    let mut robot = Reflex::new(setup.reflex.clone());
    let mut command = (0.0, 0.0);
    let mut frame = DownlinkFrame::default();
    let mut heard = Heard::default();
    let mut last_check = Instant::now();
    loop {
        let got = link.wait_frame_into(&mut frame, IDLE_CHECK)?;
        if last_check.elapsed() > IDLE_CHECK || !got {
            last_check = Instant::now();
            swarm_ipc::process::lifeline_check();
            if let Some(pid) = args.world_pid {
                if !alive(pid) {
                    tracing::warn!(agent = args.id, "world-server is gone; exiting");
                    return Ok(());
                }
            }
        }
        if !got {
            continue;
        }
        if frame.header.shutdown() {
            return Ok(());
        }
        if frame.header.phase == phase::CONTROL {
            continue;
        }
        // The robot is switched on by its first frame: the compass gives its heading.
        if !started {
            program.start(frame.header.compass);
            started = true;
        }
        let mut up = handle(&mut program, &mut robot, &mut command, &frame, &mut heard)?;
        if args.misbehave {
            if frame.header.run_step % 2 == 0 {
                up.velocity = [f64::NAN, 0.0];
            } else {
                up.beacon.w = [-1.0, 0.0, 0.0, 0.0];
            }
        }
        if !link.send_and_notify(&up)? {
            bail!("the world-server no longer listens");
        }
    }
}

/// Realtime mode's receive buffer: what arrived since the last step.
#[derive(Default)]
struct Inbox {
    compass: f64,
    region: u8,
    beacons: Vec<BeaconMsg>,
    foragers: Vec<ForagerMsg>,
    /// Forager messages a beacon did not take because its buffer held n_buf already.
    ignored: u64,
}

impl Inbox {
    fn take(&mut self, f: &DownlinkFrame, is_beacon: bool, n_buf: Option<u32>) {
        self.compass = f.header.compass;
        self.region = f.header.region;
        self.beacons.extend(f.beacons.iter().map(beacon_from_wire));
        if !is_beacon {
            return;
        }
        for m in f.foragers.iter().filter_map(forager_from_wire) {
            if n_buf.is_none_or(|c| self.foragers.len() < c as usize) {
                self.foragers.push(m);
            } else {
                self.ignored += 1;
            }
        }
    }
}

/// Realtime mode: the agent steps on its own timer of τ/speed wall seconds (first step one
/// period plus a per-agent phase offset within τ after its first frame, so it has listened
/// for a whole period) and drains every frame between steps. In a world with bodies the
/// robot side answers each `MOTOR` frame at once (its motor loop driving the controller's
/// last command), as in lockstep.
fn run_realtime<P: Program>(
    args: &RobotArgs,
    s: &AgentSetup,
    link: &mut AgentTransport,
    program: &mut P,
) -> Result<()> {
    let period = Duration::from_secs_f64((s.tau / args.speed.max(1e-6)).max(1e-4));
    let offset = {
        let u = swarm_controller::seeding::mix64(
            s.seed ^ (args.id as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        // a full period of listening first, then a phase within τ of its own
        period + period.mul_f64((u >> 11) as f64 / (1u64 << 53) as f64)
    };
    let mut started = false;
    let mut robot = Reflex::new(s.reflex.clone());
    let mut command = (0.0, 0.0);
    let mut inbox = Inbox::default();
    let mut frame = DownlinkFrame::default();
    let mut next: Option<Instant> = None;
    let mut k = 0u64;
    let mut last_check = Instant::now();
    loop {
        let now = Instant::now();
        let wait = next
            .map(|t| t.saturating_duration_since(now))
            .unwrap_or(IDLE_CHECK)
            .min(IDLE_CHECK);
        let got = link.wait_frame_into(&mut frame, wait)?;
        if last_check.elapsed() > IDLE_CHECK || (!got && next.is_none()) {
            last_check = Instant::now();
            swarm_ipc::process::lifeline_check();
            if let Some(pid) = args.world_pid {
                if !alive(pid) {
                    tracing::warn!(agent = args.id, "world-server is gone; exiting");
                    return Ok(());
                }
            }
        }
        if got {
            if frame.header.shutdown() {
                tracing::info!(
                    agent = args.id,
                    steps = k,
                    ignored = inbox.ignored,
                    "shutdown"
                );
                return Ok(());
            }
            if matches!(frame.header.phase, phase::ASYNC | phase::MOTOR) {
                if !started {
                    program.start(frame.header.compass);
                    started = true;
                }
                next.get_or_insert_with(|| Instant::now() + offset);
                if frame.header.phase == phase::MOTOR {
                    let up = motor_uplink(&program.snapshot(), &mut robot, command, &frame.header);
                    if !link.send_and_notify(&up)? {
                        tracing::debug!(agent = args.id, "motor answer not taken");
                    }
                } else {
                    inbox.take(&frame, program.snapshot().state.is_beacon(), s.n_buf);
                }
            }
        }
        let Some(t) = next.filter(|_| started) else {
            continue;
        };
        let now = Instant::now();
        if now < t {
            continue;
        }
        let input = Input::Async {
            compass: inbox.compass,
            region: region_from_wire(inbox.region),
            beacons: &inbox.beacons,
            foragers: &inbox.foragers,
        };
        let out = program.step(&input)?;
        command = out.command();
        let mut up = uplink(k, phase::ASYNC, &program.snapshot(), &out);
        if args.misbehave && k.is_multiple_of(2) {
            up.velocity = [f64::NAN, 0.0];
        }
        inbox.beacons.clear();
        inbox.foragers.clear();
        k += 1;
        // keep the schedule; after a stall (a pause) start again from now
        let mut n = t + period;
        if n <= now {
            n = now + period;
        }
        next = Some(n);
        if !link.send_and_notify(&up)? {
            tracing::debug!(
                agent = args.id,
                "uplink not taken (world queue full or gone)"
            );
        }
    }
}
