//! `gateway-bench`: the gateway's latency from a pose datagram to the wheel command that
//! answers it, and the per-robot command rate it achieves against the base station's
//! 250 / ⌈N/4⌉ Hz ceiling. The gateway world runs as in a run (pose thread, base-station
//! thread, motor ticks on wall time); the base station is an instant in-process stand-in that
//! timestamps every OUT packet, and the motor loop answers a wheel speed that encodes the
//! heading it was given, so each command can be traced to the datagram it answers.
//! Run with `cargo run --release -p swarm-hardware --bin gateway-bench`.

use anyhow::{Context, Result};
use clap::Parser;
use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use swarm_engine::config::Config;
use swarm_engine::world::World;
use swarm_hardware::gateway::GatewayWorld;
use swarm_hardware::lab::LabConfig;
use swarm_hardware::packet::{
    decode_out, encode_in, refresh_hz, Ack, PACKET_SIZE, ROBOTS_PER_PACKET,
};
use swarm_hardware::pose::{self, PoseRecord, MAX_RECORDS};
use swarm_hardware::transport::{BaseStation, LinkError};

#[derive(Parser, Debug)]
#[command(
    name = "gateway-bench",
    version,
    about = "Gateway latency and command-rate benchmark"
)]
struct Args {
    /// Roster sizes to measure.
    #[arg(long, value_delimiter = ',', default_value = "4,20,100")]
    n: Vec<usize>,
    /// Wall seconds per roster size.
    #[arg(long, default_value_t = 3.0)]
    seconds: f64,
    /// The motor tick (`elisa3.physics_dt`, s; must divide τ = 1 s). Default: 1/16 s, or
    /// the shortest divisor of τ the base station can refresh every robot in (250/⌈N/4⌉ Hz).
    #[arg(long)]
    physics_dt: Option<f64>,
    /// Tracking frames per second sent to the gateway.
    #[arg(long, default_value_t = 100.0)]
    tracking_hz: f64,
}

/// Heading steps that encode a datagram's sequence number (mod `CODES`).
const CODES: u64 = 100;
const HEADING_STEP: f64 = 0.01;

type Log = Arc<Mutex<Vec<(Instant, [u8; PACKET_SIZE])>>>;

/// An instant base station that records every OUT packet.
struct Recorder {
    log: Log,
}

impl BaseStation for Recorder {
    fn exchange(&mut self, out: &[u8; PACKET_SIZE]) -> Result<[u8; PACKET_SIZE], LinkError> {
        self.log
            .lock()
            .map_err(|_| LinkError::Closed)?
            .push((Instant::now(), *out));
        Ok(encode_in(
            &[Ack::Proximity {
                prox: [0; 7],
                flags: 0,
            }; ROBOTS_PER_PACKET],
        ))
    }
}

fn percentile(xs: &mut [f64], q: f64) -> f64 {
    xs.sort_by(f64::total_cmp);
    if xs.is_empty() {
        return f64::NAN;
    }
    xs[((xs.len() - 1) as f64 * q).round() as usize]
}

fn main() -> Result<()> {
    let args = Args::parse();
    println!("n,ceiling_hz,achieved_hz,ratio,latency_median_ms,latency_p99_ms,samples");
    for &n in &args.n {
        bench(&args, n)?;
    }
    Ok(())
}

fn bench(args: &Args, n: usize) -> Result<()> {
    let path = swarm_engine::config::workspace_configs_dir().join("lab-elisa3.toml");
    let port = UdpSocket::bind("127.0.0.1:0")?.local_addr()?.port();
    let addresses: Vec<String> = (0..n).map(|i| (1000 + i).to_string()).collect();
    let sets = vec![
        format!("swarm.agents={n}"),
        format!("lab.addresses=[{}]", addresses.join(",")),
        format!("lab.pose_listen=\"127.0.0.1:{port}\""),
        format!(
            "elisa3.physics_dt={}",
            args.physics_dt
                .unwrap_or_else(|| 1.0 / refresh_hz(n).min(16.0).floor())
        ),
        "world.size=[30.0, 30.0]".into(),
    ];
    let cfg = Config::load(&path, &sets)?;
    let lab = LabConfig::of(&cfg, &path.display().to_string())?;
    let log: Log = Arc::new(Mutex::new(Vec::new()));
    let interrupt = Arc::new(AtomicBool::new(false));
    let sends: Arc<Mutex<Vec<(u64, Instant)>>> = Arc::new(Mutex::new(Vec::new()));
    let done = Arc::new(AtomicBool::new(false));
    // the tracker: every robot each frame; robot 0's heading encodes the frame number
    let tracker = spawn_tracker(n, port, args.tracking_hz, sends.clone(), done.clone());
    let mut world = GatewayWorld::start(
        &cfg,
        &lab,
        Box::new(Recorder { log: log.clone() }),
        interrupt,
    )
    .context("starting the gateway world")?;
    for i in 0..n {
        world.set_active(i, true);
    }
    let full = lab.speed_full_scale;
    let mut motor = |_t: u64, reqs: &[swarm_engine::world::MotorReq], out: &mut Vec<[f64; 2]>| {
        out.clear();
        for r in reqs {
            let code = (r.compass / HEADING_STEP).round() as i16 + 1;
            let v = code as f64 / 127.0 * full;
            out.push([v, v]);
        }
    };
    let t0 = Instant::now();
    log.lock().map_err(|_| anyhow::anyhow!("poisoned"))?.clear();
    while t0.elapsed().as_secs_f64() < args.seconds {
        world.move_foragers(&[], cfg.run.tau, &mut motor);
    }
    let wall = t0.elapsed().as_secs_f64();
    let packets = std::mem::take(&mut *log.lock().map_err(|_| anyhow::anyhow!("poisoned"))?);
    drop(world);
    done.store(true, Ordering::SeqCst);
    tracker
        .join()
        .map_err(|_| anyhow::anyhow!("tracker panicked"))??;
    let sends = sends
        .lock()
        .map_err(|_| anyhow::anyhow!("poisoned"))?
        .clone();
    // per-robot command rate: slots carrying robot 0's address per second
    let mut robot0 = 0u64;
    let mut lat = Vec::new();
    let mut last_code: Option<i16> = None;
    for (t, b) in &packets {
        let Ok(p) = decode_out(b) else { continue };
        for s in p.slots.iter().flatten() {
            if s.address != 1000 {
                continue;
            }
            robot0 += 1;
            let code = s.command.left;
            if code <= 0 || Some(code) == last_code {
                continue;
            }
            last_code = Some(code);
            let want = (code - 1) as u64;
            // the latest datagram with that code sent before this packet
            if let Some((_, ts)) = sends
                .iter()
                .rev()
                .find(|(k, ts)| k % CODES == want && ts <= t)
            {
                lat.push((*t - *ts).as_secs_f64() * 1000.0);
            }
        }
    }
    let achieved = robot0 as f64 / wall;
    let ceiling = refresh_hz(n);
    let samples = lat.len();
    let med = percentile(&mut lat, 0.5);
    let p99 = percentile(&mut lat, 0.99);
    println!(
        "{n},{ceiling:.1},{achieved:.1},{:.3},{med:.2},{p99:.2},{samples}",
        achieved / ceiling
    );
    Ok(())
}

/// The tracker stand-in: sends every robot's pose each frame at `tracking_hz` (robot 0's
/// heading encodes the frame number), recording when each frame went out, until `done`.
fn spawn_tracker(
    n: usize,
    port: u16,
    tracking_hz: f64,
    sends: Arc<Mutex<Vec<(u64, Instant)>>>,
    done: Arc<AtomicBool>,
) -> std::thread::JoinHandle<Result<()>> {
    let period = Duration::from_secs_f64(1.0 / tracking_hz);
    std::thread::spawn(move || -> Result<()> {
        let udp = UdpSocket::bind("127.0.0.1:0")?;
        let mut k = 0u64;
        let t0 = Instant::now();
        while !done.load(Ordering::SeqCst) {
            let recs: Vec<PoseRecord> = (0..n)
                .map(|i| PoseRecord {
                    id: 1000 + i as u32,
                    x: i as f64 * 0.1 - 10.0,
                    y: 0.0,
                    theta: if i == 0 {
                        (k % CODES) as f64 * HEADING_STEP
                    } else {
                        0.0
                    },
                })
                .collect();
            let t = Instant::now();
            for c in recs.chunks(MAX_RECORDS) {
                udp.send_to(&pose::encode(k as f64, c), ("127.0.0.1", port))?;
            }
            sends
                .lock()
                .map_err(|_| anyhow::anyhow!("poisoned"))?
                .push((k, t));
            k += 1;
            let next = t0 + period.mul_f64(k as f64);
            let now = Instant::now();
            if next > now {
                std::thread::sleep(next - now);
            }
        }
        Ok(())
    })
}
