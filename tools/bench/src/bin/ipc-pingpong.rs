//! Transport benchmarks (build with `--release`).
//!
//! * `latency`: bare iceoryx2 ping-pong of a `u64` between this process and a child process,
//!   busy-wait or event-wait; prints one-way latency (round trip / 2) median and p99.
//! * `fanout`: the world sends one downlink frame to each of N agent processes and waits for
//!   all replies, through `WorldTransport`/`AgentTransport`; prints rounds/s and agent round
//!   trips/s. `--agents 1 --wait busy` is the transport-level ping-pong.
//!
//! Child processes are this same executable with a hidden sub-command; they are killed by a
//! guard if the parent unwinds, and exit on their own after a few seconds without traffic.

use std::process::{Child, Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

use clap::{Parser, Subcommand, ValueEnum};
use iceoryx2::prelude::*;
use swarm_ipc::{
    downlink_flags, finalize_run, iceoryx_config, kind, phase, shm_leftovers, AgentTransport,
    BeaconWire, DownlinkFrame, DownlinkHeader, Role, RunId, TransportOptions, UplinkFrame,
    WorldTransport,
};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Wait {
    /// Spin on the subscriber (one core per side).
    Busy,
    /// Block on an iceoryx2 listener; the sender notifies after each send.
    Event,
}

/// iceoryx2 transport benchmarks for the swarm (run with --release).
#[derive(Debug, Parser)]
#[command(
    long_about = "iceoryx2 transport benchmarks for the swarm (run with --release).\n\n\
latency: bare iceoryx2 ping-pong of a u64 between this process and a child; prints the \
one-way latency (round trip / 2): median, p99, min, mean, max.\n\
fanout: WorldTransport sends one downlink frame (with --heard beacon messages) to each of \
--agents child processes (AgentTransport) and waits for all replies; prints rounds/s, agent \
round trips/s and the round-time distribution. `fanout --agents 1 --wait busy` is the \
transport-level ping-pong."
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Bare iceoryx2 ping-pong (u64 payload) between two processes: one-way latency.
    Latency {
        /// busy: both sides spin; event: both sides block on a listener.
        #[arg(long, value_enum, default_value_t = Wait::Busy)]
        wait: Wait,
        /// Measured round trips.
        #[arg(long, default_value_t = 100_000)]
        iters: usize,
        /// Unmeasured round trips first.
        #[arg(long, default_value_t = 5_000)]
        warmup: usize,
    },
    /// World → N agent processes → world rounds through the swarm transport.
    Fanout {
        /// Agent processes (e.g. 101 or 1000).
        #[arg(long, default_value_t = 101)]
        agents: usize,
        /// Measured rounds.
        #[arg(long, default_value_t = 200)]
        rounds: u64,
        /// Heard beacon messages in every downlink frame.
        #[arg(long, default_value_t = 8)]
        heard: usize,
        /// event (normal) or busy (spinning agents; only sensible with very few agents).
        #[arg(long, value_enum, default_value_t = Wait::Event)]
        wait: Wait,
        /// Timeout of one round (ms).
        #[arg(long, default_value_t = 10_000)]
        round_timeout_ms: u64,
        /// Parent of the per-run iceoryx2 root directory (default /dev/shm/swarm-iox2, a
        /// tmpfs; e.g. /tmp/iceoryx2 to measure iceoryx2's fsyncs of its files on ext4).
        #[arg(long)]
        root_base: Option<std::path::PathBuf>,
    },
    /// (internal) the pong side of `latency`.
    #[command(hide = true)]
    Pong {
        #[arg(long)]
        run: String,
        #[arg(long, value_enum)]
        wait: Wait,
    },
    /// (internal) an echoing agent of `fanout`.
    #[command(hide = true)]
    Agent {
        #[arg(long)]
        run: String,
        #[arg(long)]
        agent: usize,
        #[arg(long, value_enum)]
        wait: Wait,
        #[arg(long)]
        root_base: Option<std::path::PathBuf>,
    },
}

type BoxError = Box<dyn std::error::Error>;

/// Kills and reaps children on drop.
struct Children(Vec<Child>);

impl Children {
    fn spawn(args: &[String]) -> Result<Child, BoxError> {
        let exe = std::env::current_exe()?;
        Ok(Command::new(exe).args(args).stdin(Stdio::null()).spawn()?)
    }

    fn wait_all(&mut self, timeout: Duration) -> Result<(), BoxError> {
        let deadline = Instant::now() + timeout;
        for c in &mut self.0 {
            loop {
                if let Some(status) = c.try_wait()? {
                    if !status.success() {
                        eprintln!("child {} exited with {status}", c.id());
                    }
                    break;
                }
                if Instant::now() > deadline {
                    return Err("children did not exit in time".into());
                }
                std::thread::sleep(Duration::from_millis(2));
            }
        }
        self.0.clear();
        Ok(())
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let idx = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[idx.min(sorted.len() - 1)]
}

fn summary(label: &str, mut samples_us: Vec<f64>) {
    samples_us.sort_by(|a, b| a.total_cmp(b));
    let mean = samples_us.iter().sum::<f64>() / samples_us.len().max(1) as f64;
    println!(
        "{label}: n={} median={:.2} us p99={:.2} us min={:.2} us mean={:.2} us max={:.2} us",
        samples_us.len(),
        percentile(&samples_us, 0.5),
        percentile(&samples_us, 0.99),
        samples_us.first().copied().unwrap_or(f64::NAN),
        mean,
        samples_us.last().copied().unwrap_or(f64::NAN),
    );
}

const READY: u64 = u64::MAX - 1;
const STOP: u64 = u64::MAX;

struct RawPorts {
    tx: iceoryx2::port::publisher::Publisher<ipc::Service, u64, ()>,
    rx: iceoryx2::port::subscriber::Subscriber<ipc::Service, u64, ()>,
    notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
    listener: iceoryx2::port::listener::Listener<ipc::Service>,
    _node: Node<ipc::Service>,
}

/// The ping side creates the four services; the pong side opens them with roles swapped.
fn raw_ports(run: &RunId, ping: bool) -> Result<RawPorts, BoxError> {
    let opts = TransportOptions::default();
    let config = iceoryx_config(run, &opts, if ping { Role::World } else { Role::Agent })?;
    let node = NodeBuilder::new()
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()?;
    let name = |s: &str| ServiceName::new(&format!("bench/{run}/{s}"));
    let (tx_name, rx_name) = if ping {
        ("ping", "pong")
    } else {
        ("pong", "ping")
    };
    let open_ps = |n: &str| -> Result<_, BoxError> {
        let b = node
            .service_builder(&name(n)?)
            .publish_subscribe::<u64>()
            .max_publishers(1)
            .max_subscribers(1)
            .subscriber_max_buffer_size(4);
        Ok(if ping { b.create()? } else { b.open()? })
    };
    let open_ev = |n: &str| -> Result<_, BoxError> {
        let b = node.service_builder(&name(n)?).event();
        Ok(if ping { b.create()? } else { b.open()? })
    };
    let tx_service = open_ps(tx_name)?;
    let rx_service = open_ps(rx_name)?;
    let tx_event = open_ev(&format!("{tx_name}-ev"))?;
    let rx_event = open_ev(&format!("{rx_name}-ev"))?;
    Ok(RawPorts {
        tx: tx_service.publisher_builder().create()?,
        rx: rx_service.subscriber_builder().create()?,
        notifier: tx_event.notifier_builder().create()?,
        listener: rx_event.listener_builder().create()?,
        _node: node,
    })
}

/// Receives the next value, spinning or blocking; `None` after `timeout`.
fn raw_recv(p: &RawPorts, wait: Wait, timeout: Duration) -> Result<Option<u64>, BoxError> {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(s) = p.rx.receive()? {
            return Ok(Some(*s.payload()));
        }
        let now = Instant::now();
        if now >= deadline {
            return Ok(None);
        }
        match wait {
            Wait::Busy => std::hint::spin_loop(),
            Wait::Event => {
                if p.listener.timed_wait(|_| {}, deadline - now)? == 0 {
                    p.listener.try_wait(|_| {})?; // NOTES' wake workaround
                }
            }
        }
    }
}

fn raw_send(p: &RawPorts, wait: Wait, v: u64) -> Result<(), BoxError> {
    p.tx.send_copy(v)?;
    if wait == Wait::Event {
        p.notifier.notify()?;
    }
    Ok(())
}

fn cmd_latency(wait: Wait, iters: usize, warmup: usize) -> Result<(), BoxError> {
    let run = RunId::generate();
    let ports = raw_ports(&run, true)?;
    let wait_name = format!("{wait:?}").to_lowercase();
    let mut kids = Children(vec![Children::spawn(&[
        "pong".into(),
        "--run".into(),
        run.to_string(),
        "--wait".into(),
        wait_name.clone(),
    ])?]);
    match raw_recv(&ports, Wait::Event, Duration::from_secs(10))? {
        Some(READY) => {}
        other => return Err(format!("pong not ready: {other:?}").into()),
    }
    let mut samples = Vec::with_capacity(iters);
    for i in 0..(warmup + iters) as u64 {
        let t0 = Instant::now();
        raw_send(&ports, wait, i)?;
        match raw_recv(&ports, wait, Duration::from_secs(5))? {
            Some(v) if v == i => {}
            other => return Err(format!("round {i}: got {other:?}").into()),
        }
        if i as usize >= warmup {
            samples.push(t0.elapsed().as_secs_f64() * 1e6 / 2.0);
        }
    }
    raw_send(&ports, wait, STOP)?;
    kids.wait_all(Duration::from_secs(5))?;
    summary(
        &format!("bare iceoryx2 one-way latency ({wait_name}-wait)"),
        samples,
    );
    drop(ports);
    finalize_run(&run, &TransportOptions::default())?;
    report_leftovers(&run, &TransportOptions::default());
    Ok(())
}

fn cmd_pong(run: &str, wait: Wait) -> Result<(), BoxError> {
    let run = RunId::new(run)?;
    let ports = raw_ports(&run, false)?;
    raw_send(&ports, Wait::Event, READY)?;
    loop {
        match raw_recv(&ports, wait, Duration::from_secs(10))? {
            Some(STOP) | None => return Ok(()),
            Some(v) => raw_send(&ports, wait, v)?,
        }
    }
}

fn cmd_fanout(
    n: usize,
    rounds: u64,
    heard: usize,
    wait: Wait,
    round_timeout: Duration,
    root_base: Option<std::path::PathBuf>,
) -> Result<(), BoxError> {
    let run = RunId::generate();
    let mut opts = TransportOptions {
        max_heard: Some(heard.max(1)),
        ..TransportOptions::default()
    };
    if let Some(base) = &root_base {
        opts.root_base = base.clone();
    }
    let t_create = Instant::now();
    let mut world = WorldTransport::create(&run, n, opts.clone())?;
    let create_s = t_create.elapsed().as_secs_f64();
    let wait_name = format!("{wait:?}").to_lowercase();
    let t_spawn = Instant::now();
    let mut kids = Children(Vec::with_capacity(n));
    for i in 0..n {
        let mut args = vec![
            "agent".into(),
            "--run".into(),
            run.to_string(),
            "--agent".into(),
            i.to_string(),
            "--wait".into(),
            wait_name.clone(),
        ];
        if let Some(base) = &root_base {
            args.push("--root-base".into());
            args.push(base.display().to_string());
        }
        kids.0.push(Children::spawn(&args)?);
    }
    world.wait_ready(Duration::from_secs(60 + n as u64 / 10))?;
    let ready_s = t_spawn.elapsed().as_secs_f64();
    let shm_bytes: u64 = shm_leftovers(&run, &opts)?
        .iter()
        .filter(|p| p.parent() == Some(std::path::Path::new("/dev/shm")))
        .filter_map(|p| std::fs::metadata(p).ok())
        .map(|m| m.len())
        .sum();
    let fds = std::fs::read_dir("/proc/self/fd")
        .map(|d| d.count())
        .unwrap_or(0);
    println!(
        "fanout: {n} agents, heard={heard}, wait={wait_name}: world create {create_s:.2} s, \
         spawn+hello {ready_s:.2} s, run shm {:.1} MiB (apparent), world fds {fds}",
        shm_bytes as f64 / (1 << 20) as f64
    );
    let beacons: Vec<BeaconWire> = (0..heard)
        .map(|k| BeaconWire {
            w: [k as f64, 1.0, 0.0, 0.0],
            v: [[0.1, 0.0], [0.0, 0.1], [0.0; 2], [0.0; 2]],
        })
        .collect();
    let all: Vec<usize> = (0..n).collect();
    let warmup = 10.min(rounds);
    let mut per_round = Vec::with_capacity(rounds as usize);
    let mut t_measured = Instant::now();
    for step in 0..(warmup + rounds) {
        if step == warmup {
            t_measured = Instant::now();
        }
        let t0 = Instant::now();
        for &i in &all {
            let mut h = DownlinkHeader::new(step, phase::FORAGER_ACT);
            h.compass = i as f64;
            world.publish_to(i, &h, &beacons, &[])?;
            if wait == Wait::Event {
                world.notify_agent(i)?;
            }
        }
        match wait {
            Wait::Event => {
                let g = world.gather(&all, round_timeout)?;
                if !g.missing.is_empty() {
                    return Err(format!("round {step}: {} agents missing", g.missing.len()).into());
                }
            }
            Wait::Busy => spin_gather(&mut world, &all, round_timeout)?,
        }
        if step >= warmup {
            per_round.push(t0.elapsed().as_secs_f64() * 1e6);
        }
    }
    let secs = t_measured.elapsed().as_secs_f64();
    for &i in &all {
        let mut h = DownlinkHeader::new(u64::MAX, phase::CONTROL);
        h.flags = downlink_flags::SHUTDOWN;
        world.send_frame(i, &h, &[], &[])?;
    }
    kids.wait_all(Duration::from_secs(30 + n as u64 / 20))?;
    println!(
        "fanout: {rounds} rounds in {secs:.3} s = {:.1} rounds/s = {:.0} agent round trips/s",
        rounds as f64 / secs,
        (rounds as f64 * n as f64) / secs
    );
    summary("fanout round time (all agents)", per_round);
    let s = world.stats().clone();
    println!(
        "stats: sent={} undelivered={} received={} lost={} rejected={} wait_timeouts={} empty_wakeups={} late_events={}",
        s.frames_sent,
        s.frames_undelivered,
        s.uplinks_received,
        s.uplinks_lost,
        s.uplinks_rejected,
        s.wait_timeouts,
        s.empty_wakeups,
        s.late_events
    );
    let t_drop = Instant::now();
    drop(world);
    println!("world drop {:.2} s", t_drop.elapsed().as_secs_f64());
    report_leftovers(&run, &opts);
    Ok(())
}

/// Busy-wait counterpart of `WorldTransport::gather`: spins over the pending agents.
fn spin_gather(
    world: &mut WorldTransport,
    agents: &[usize],
    timeout: Duration,
) -> Result<(), BoxError> {
    let deadline = Instant::now() + timeout;
    let mut pending: Vec<usize> = agents.to_vec();
    while !pending.is_empty() {
        let mut k = 0;
        while k < pending.len() {
            if world.try_recv_from(pending[k])?.is_some() {
                pending.swap_remove(k);
            } else {
                k += 1;
            }
        }
        if Instant::now() > deadline {
            return Err(format!("{} agents missing", pending.len()).into());
        }
        std::hint::spin_loop();
    }
    Ok(())
}

fn cmd_agent(
    run: &str,
    agent: usize,
    wait: Wait,
    root_base: Option<std::path::PathBuf>,
) -> Result<(), BoxError> {
    let run = RunId::new(run)?;
    let mut opts = TransportOptions::default();
    if let Some(base) = root_base {
        opts.root_base = base;
    }
    let mut t = AgentTransport::open(&run, agent, opts)?;
    let mut frame = DownlinkFrame::default();
    let mut idle_since = Instant::now();
    loop {
        let got = match wait {
            Wait::Busy => t.try_frame_into(&mut frame)?,
            Wait::Event => t.wait_frame_into(&mut frame, Duration::from_secs(1))?,
        };
        if !got {
            if idle_since.elapsed() > Duration::from_secs(20) {
                return Err("no frame for 20 s".into());
            }
            if wait == Wait::Busy {
                std::hint::spin_loop();
            }
            continue;
        }
        idle_since = Instant::now();
        if frame.header.shutdown() {
            return Ok(());
        }
        let mut u = UplinkFrame::new(frame.header.run_step, frame.header.phase, kind::NONE);
        u.heading = frame.header.compass;
        t.send(&u)?;
        if wait == Wait::Event {
            t.notify_world()?;
        }
    }
}

fn report_leftovers(run: &RunId, opts: &TransportOptions) {
    match shm_leftovers(run, opts) {
        Ok(v) if v.is_empty() => println!("files of run {run} left: none"),
        Ok(v) => println!(
            "files of run {run} left: {} (first {:?})",
            v.len(),
            v.first()
        ),
        Err(e) => println!("cannot list files of run {run}: {e}"),
    }
}

fn main() -> ExitCode {
    swarm_ipc::process::init_logging("warn");
    let cli = Cli::parse();
    let result = match cli.cmd {
        Cmd::Latency {
            wait,
            iters,
            warmup,
        } => cmd_latency(wait, iters, warmup),
        Cmd::Fanout {
            agents,
            rounds,
            heard,
            wait,
            round_timeout_ms,
            root_base,
        } => cmd_fanout(
            agents,
            rounds,
            heard,
            wait,
            Duration::from_millis(round_timeout_ms),
            root_base,
        ),
        Cmd::Pong { run, wait } => cmd_pong(&run, wait),
        Cmd::Agent {
            run,
            agent,
            wait,
            root_base,
        } => cmd_agent(&run, agent, wait, root_base),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("ipc-pingpong: {e}");
            ExitCode::FAILURE
        }
    }
}
