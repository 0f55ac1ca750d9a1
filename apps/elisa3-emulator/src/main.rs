//! `elisa3-emulator`: plays the Elisa-3 base station, the robots and the tracker for the
//! hardware gateway, so that the hardware path runs without a lab. It listens on a Unix
//! socket for the gateway's 64-byte OUT packets (the stand-in for the USB endpoints),
//! answers each with a 64-byte IN packet, moves rapier2d Elisa-3 bodies from the decoded
//! wheel speeds at `lab.time_scale` simulated seconds per wall second, and streams the
//! robots' poses over UDP. Ends on SIGTERM / SIGINT (or after `--max-wall-s`).

use anyhow::{Context, Result};
use clap::Parser;
use std::io::{ErrorKind, Read, Write};
use std::net::UdpSocket;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};
use swarm_engine::config::Config;
use swarm_hardware::emulator::Emulator;
use swarm_hardware::lab::LabConfig;
use swarm_hardware::packet::PACKET_SIZE;

#[derive(Parser, Debug)]
#[command(
    name = "elisa3-emulator",
    version,
    about = "Emulated Elisa-3 base station, robots and tracker for the hardware gateway"
)]
struct Args {
    /// Run configuration with a `[lab]` section (roster, time scale, `[lab.emulator]` faults).
    #[arg(long)]
    config: PathBuf,
    /// Override a key, `dotted.key=value` (repeatable), e.g. `lab.emulator.drop=0.2`.
    #[arg(long = "set")]
    sets: Vec<String>,
    /// The Unix socket to listen on (default: `lab.socket`).
    #[arg(long)]
    socket: Option<PathBuf>,
    /// Where to send the pose datagrams (default: `lab.pose_listen`).
    #[arg(long)]
    poses_to: Option<String>,
    /// Write every change of a robot's applied wheel command here (CSV: unix_s, sim_s,
    /// robot, left, right, cause = command | timeout).
    #[arg(long)]
    log: Option<PathBuf>,
    /// Write the counters (JSON) here at exit.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Created once the socket listens.
    #[arg(long)]
    ready_file: Option<PathBuf>,
    /// Exit after this many wall seconds (0 = run until a signal).
    #[arg(long, default_value_t = 0.0)]
    max_wall_s: f64,
}

fn main() -> std::process::ExitCode {
    swarm_ipc::process::init_logging("warn");
    match run(Args::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("elisa3-emulator: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn unix_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// A connection and the bytes of a partly read packet.
struct Conn {
    stream: UnixStream,
    buf: [u8; PACKET_SIZE],
    have: usize,
}

/// The gateway's connection, if one is waiting (`None`: none yet).
fn accept(listener: &UnixListener) -> std::io::Result<Option<Conn>> {
    match listener.accept() {
        Ok((stream, _)) => {
            stream.set_nonblocking(false)?;
            tracing::info!("gateway connected");
            Ok(Some(Conn {
                stream,
                buf: [0; PACKET_SIZE],
                have: 0,
            }))
        }
        Err(e) if e.kind() == ErrorKind::WouldBlock => Ok(None),
        Err(e) => Err(e),
    }
}

fn run(args: Args) -> Result<()> {
    let stop = swarm_ipc::process::stop_on_signals();
    let file = args.config.display().to_string();
    let cfg = Config::load(&args.config, &args.sets)?;
    let lab = LabConfig::of(&cfg, &file)?;
    let mut emu = Emulator::new(&cfg, &lab).context("building the emulated robots")?;
    let socket = args
        .socket
        .clone()
        .unwrap_or_else(|| PathBuf::from(&lab.socket));
    let _ = std::fs::remove_file(&socket);
    let listener = UnixListener::bind(&socket)
        .with_context(|| format!("listening on {}", socket.display()))?;
    listener.set_nonblocking(true)?;
    let udp = UdpSocket::bind("127.0.0.1:0").context("binding the pose sender")?;
    let poses_to = args
        .poses_to
        .clone()
        .unwrap_or_else(|| lab.pose_listen.clone());
    let mut log = match &args.log {
        Some(p) => Some(std::io::LineWriter::new(
            std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?,
        )),
        None => None,
    };
    if let Some(f) = &args.ready_file {
        std::fs::write(f, format!("{}\n", std::process::id()))
            .with_context(|| format!("writing {}", f.display()))?;
    }
    let dt = cfg.elisa3.physics_dt;
    let scale = lab.time_scale;
    let delay = Duration::from_secs_f64(lab.emulator.delay_ms / 1000.0);
    let t0 = Instant::now();
    let mut conn: Option<Conn> = None;
    let mut changed = Vec::new();
    let mut stopped = Vec::new();
    let mut tick: u64 = 0;
    let result = loop {
        if stop.load(Ordering::SeqCst) {
            break Ok(());
        }
        let wall = t0.elapsed().as_secs_f64();
        if args.max_wall_s > 0.0 && wall > args.max_wall_s {
            break Ok(());
        }
        // physics on schedule
        let due = (tick + 1) as f64 * dt / scale;
        if wall >= due {
            emu.step(&mut stopped);
            tick += 1;
            if let Some(l) = log.as_mut() {
                for &i in &stopped {
                    writeln!(l, "{:.6},{:.6},{i},0,0,timeout", unix_s(), emu.world.time())?;
                }
            }
            for d in emu.tracking_frame() {
                if let Err(e) = udp.send_to(&d, &poses_to) {
                    tracing::debug!(error = %e, "pose datagram not sent");
                }
            }
            continue;
        }
        if conn.is_none() {
            match accept(&listener) {
                Ok(Some(c)) => conn = Some(c),
                Ok(None) => {
                    std::thread::sleep(Duration::from_secs_f64((due - wall).clamp(1e-4, 2e-3)));
                    continue;
                }
                Err(e) => break Err(e.into()),
            }
        }
        let Some(c) = conn.as_mut() else { continue };
        let wait = (due - wall).clamp(1e-4, 0.05);
        c.stream
            .set_read_timeout(Some(Duration::from_secs_f64(wait)))?;
        match c.stream.read(&mut c.buf[c.have..]) {
            Ok(0) => {
                tracing::info!("gateway disconnected");
                conn = None;
            }
            Ok(k) => {
                c.have += k;
                if c.have == PACKET_SIZE {
                    c.have = 0;
                    let inp = emu.handle(&c.buf, &mut changed);
                    if let Some(l) = log.as_mut() {
                        let sim = emu.world.time();
                        for &(i, w) in &changed {
                            writeln!(l, "{:.6},{sim:.6},{i},{},{},command", unix_s(), w[0], w[1])?;
                        }
                    }
                    if !delay.is_zero() {
                        std::thread::sleep(delay);
                    }
                    if let Err(e) = c.stream.write_all(&inp) {
                        tracing::info!(error = %e, "gateway gone");
                        conn = None;
                    }
                }
            }
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
            Err(e) => {
                tracing::info!(error = %e, "gateway link failed");
                conn = None;
            }
        }
    };
    let _ = std::fs::remove_file(&socket);
    if let Some(mut l) = log {
        l.flush()?;
    }
    let report = emu.finish();
    if let Some(p) = &args.report {
        std::fs::write(p, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    result
}
