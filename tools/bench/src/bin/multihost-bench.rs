//! `multihost-bench`: what spreading a fleet over two hosts costs, on one machine with two
//! network namespaces joined by a veth pair (made here, 10.231.0.1/24 and 10.231.0.2/24
//! inside them only; removed at the end, also on failure). Needs root.
//!
//! * `rtf`: real-time factor of `orchestrator run` (lockstep) for each `--agents` value, all
//!   agents local against half of them on the second namespace (`orchestrator host` there,
//!   `--hosts`), from each run's `fleet.json`.
//! * `latency`: one-way latency of a downlink-sized frame over the link (zenoh, TCP over the
//!   veth pair): half the round trip of a ping to an echo in the other namespace; compare it
//!   with the local iceoryx2 floor (`ipc-pingpong latency --wait event`).
//!
//! Build everything in release first (`cargo build --release --workspace --bins --features orchestrator/multihost`); the
//! binaries are taken from this executable's folder.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use clap::{Parser, Subcommand};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

#[derive(Parser, Debug)]
#[command(
    name = "multihost-bench",
    about = "The cost of a fleet spread over two hosts (two network namespaces; needs root)"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Real-time factor, all local against split over the two namespaces.
    Rtf {
        /// Fleet sizes (comma-separated).
        #[arg(long, value_delimiter = ',', default_value = "101,1000")]
        agents: Vec<usize>,
        /// Simulated seconds per run.
        #[arg(long, default_value_t = 60.0)]
        duration: f64,
        /// The world (a configs/ file).
        #[arg(long, default_value = "configs/symmetric.toml")]
        config: PathBuf,
        /// Run the realtime clock at this speed (× real time) instead of lockstep, and
        /// report its late world ticks and downlink overflow, all local against split.
        #[arg(long, value_name = "SPEED")]
        realtime: Option<f64>,
    },
    /// One-way frame latency over the link.
    Latency {
        /// Round trips to time.
        #[arg(long, default_value_t = 2000)]
        count: usize,
        /// Payload bytes (a downlink frame with 8 heard records is 556 bytes).
        #[arg(long, default_value_t = 556)]
        size: usize,
    },
    /// Internal: the echo end of `latency` (run inside the second namespace).
    #[command(hide = true)]
    Echo { listen: String },
    /// Internal: the ping end of `latency` (run inside the first namespace).
    #[command(hide = true)]
    Ping {
        connect: String,
        count: usize,
        size: usize,
    },
}

fn ip(args: &[&str]) -> anyhow::Result<()> {
    let out = Command::new("ip").args(args).output()?;
    if !out.status.success() {
        anyhow::bail!(
            "`ip {}`: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(())
}

struct Netns {
    a: String,
    b: String,
}

impl Netns {
    fn make() -> anyhow::Result<Netns> {
        let pid = std::process::id();
        let n = Netns {
            a: format!("swbench-{pid}-a"),
            b: format!("swbench-{pid}-b"),
        };
        let (va, vb) = (
            format!("swb{}", pid % 100_000),
            format!("swb{}p", pid % 100_000),
        );
        ip(&["netns", "add", &n.a])?;
        ip(&["netns", "add", &n.b])?;
        ip(&[
            "-n", &n.a, "link", "add", &va, "type", "veth", "peer", "name", &vb, "netns", &n.b,
        ])?;
        ip(&["-n", &n.a, "addr", "add", "10.231.0.1/24", "dev", &va])?;
        ip(&["-n", &n.b, "addr", "add", "10.231.0.2/24", "dev", &vb])?;
        for (ns, dev) in [
            (&n.a, &va),
            (&n.b, &vb),
            (&n.a, &"lo".to_string()),
            (&n.b, &"lo".to_string()),
        ] {
            ip(&["-n", ns, "link", "set", dev, "up"])?;
        }
        Ok(n)
    }

    fn exec(ns: &str, program: &Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", ns]).arg(program);
        c
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        let _ = ip(&["netns", "del", &self.a]);
        let _ = ip(&["netns", "del", &self.b]);
    }
}

struct Killer(Child);
impl Drop for Killer {
    fn drop(&mut self) {
        // our own child (ip netns exec execs the program: same pid)
        swarm_ipc::process::send_signal(self.0.id(), libc::SIGTERM);
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(5) {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn sibling(name: &str) -> anyhow::Result<PathBuf> {
    let p = std::env::current_exe()?.with_file_name(name);
    anyhow::ensure!(
        p.exists(),
        "{} is missing: cargo build --release --workspace --bins --features orchestrator/multihost",
        p.display()
    );
    Ok(p)
}

fn rtf(
    agents: &[usize],
    duration: f64,
    config: &Path,
    realtime: Option<f64>,
) -> anyhow::Result<()> {
    if let Some(v) = realtime {
        anyhow::ensure!(v.is_finite() && v > 0.0, "--realtime {v}: a speed > 0");
    }
    let orch = sibling("orchestrator")?;
    let ns = Netns::make()?;
    let dir = std::env::temp_dir().join(format!("multihost-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let _daemon = Killer(
        Netns::exec(&ns.b, &orch)
            .args(["host", "--listen", "tcp/10.231.0.2:17448"])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()?,
    );
    std::thread::sleep(Duration::from_secs(2));
    if realtime.is_some() {
        println!("| N | all local: rtf, late world ticks, downlink overflow / frames | split 50/50: rtf, late ticks, overflow / frames |");
        println!("|---|---|---|");
    } else {
        println!("| N | all local: rtf, wall s | split 50/50 over two namespaces: rtf, wall s | split / local |");
        println!("|---|---|---|---|");
    }
    for &n in agents {
        let hosts = dir.join("hosts.toml");
        std::fs::write(
            &hosts,
            format!(
                "[[host]]\nconnect = \"tcp/10.231.0.2:17448\"\nagents = {}\n",
                n / 2
            ),
        )?;
        let mut res = Vec::new();
        let mut cells = Vec::new();
        for split in [false, true] {
            let out = dir.join(format!("n{n}-{split}"));
            let _ = std::fs::remove_dir_all(&out);
            let mut c = Netns::exec(&ns.a, &orch);
            c.arg("run")
                .arg(config)
                .args([
                    "--agents",
                    &n.to_string(),
                    "--duration",
                    &duration.to_string(),
                ])
                .args(["--set", "swarm.release_per_step=1000", "--out"])
                .arg(&out)
                .stdout(Stdio::null());
            if let Some(v) = realtime {
                c.args(["--clock", "realtime", "--speed", &v.to_string()]);
            }
            if split {
                c.arg("--hosts").arg(&hosts);
            }
            let st = c.status()?;
            anyhow::ensure!(st.success(), "run N = {n} split = {split} failed");
            let f: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(out.join("fleet.json"))?)?;
            let s: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(out.join("summary.json"))?)?;
            let r = f["realtime_factor"].as_f64().unwrap_or(f64::NAN);
            let wall = s[0]["timing"]["wall_time_s"].as_f64().unwrap_or(f64::NAN);
            let dead = s[0]["counters"]["dead_agents"].as_u64().unwrap_or(0);
            let missed = s[0]["counters"]["missed_deadlines"].as_u64().unwrap_or(0);
            anyhow::ensure!(
                dead == 0,
                "N = {n} split = {split}: {dead} dead agents, {missed} missed deadlines"
            );
            res.push((r, wall));
            let rt = &f["realtime"];
            cells.push(format!(
                "{r:.1}×, {} of {} late, {} of {}",
                rt["late_ticks"], rt["world_ticks"], rt["downlink_overflow"], rt["frames_sent"]
            ));
        }
        if realtime.is_some() {
            println!("| {n} | {} | {} |", cells[0], cells[1]);
            continue;
        }
        println!(
            "| {n} | {:.1}×, {:.2} s | {:.1}×, {:.2} s | {:.2} |",
            res[0].0,
            res[0].1,
            res[1].0,
            res[1].1,
            res[1].0 / res[0].0
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

fn session(listen: Option<&str>, connect: Option<&str>) -> anyhow::Result<zenoh::Session> {
    let c = swarm_multihost::link_config(listen, connect)?;
    zenoh::open(c)
        .wait()
        .map_err(|e| anyhow::anyhow!("opening zenoh: {e}"))
}

fn echo(listen: &str) -> anyhow::Result<()> {
    let s = session(Some(listen), None)?;
    let publ = s
        .declare_publisher("bench/pong")
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let sub = s
        .declare_subscriber("bench/ping")
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    while let Ok(sample) = sub.recv() {
        let payload = sample.payload().to_bytes().into_owned();
        if payload.is_empty() {
            break;
        }
        publ.put(payload)
            .wait()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    Ok(())
}

fn ping(connect: &str, count: usize, size: usize) -> anyhow::Result<()> {
    let s = session(None, Some(connect))?;
    let publ = s
        .declare_publisher("bench/ping")
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let sub = s
        .declare_subscriber("bench/pong")
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let body = vec![7u8; size.max(1)];
    // warm up until the echo answers (declarations travel first)
    let t0 = Instant::now();
    loop {
        publ.put(body.clone())
            .wait()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        if sub
            .recv_timeout(Duration::from_millis(200))
            .map_err(|e| anyhow::anyhow!("{e}"))?
            .is_some()
        {
            break;
        }
        anyhow::ensure!(
            t0.elapsed() < Duration::from_secs(20),
            "no echo from {connect}"
        );
    }
    while sub.try_recv().ok().flatten().is_some() {}
    let mut rtts = Vec::with_capacity(count);
    for _ in 0..count {
        let t = Instant::now();
        publ.put(body.clone())
            .wait()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        sub.recv().map_err(|e| anyhow::anyhow!("{e}"))?;
        rtts.push(t.elapsed().as_secs_f64() * 1e6);
    }
    let _ = publ.put(Vec::<u8>::new()).wait();
    rtts.sort_by(f64::total_cmp);
    let q = |p: f64| rtts[((rtts.len() - 1) as f64 * p) as usize] / 2.0;
    println!(
        "one-way over the link (zenoh TCP, veth), {size} B, {count} round trips: median {:.1} µs, p90 {:.1} µs, p99 {:.1} µs",
        q(0.5),
        q(0.9),
        q(0.99)
    );
    Ok(())
}

fn latency(count: usize, size: usize) -> anyhow::Result<()> {
    let me = std::env::current_exe()?;
    let ns = Netns::make()?;
    let ep = "tcp/10.231.0.2:17449";
    let _echo = Killer(
        Netns::exec(&ns.b, &me)
            .args(["echo", ep])
            .stdin(Stdio::null())
            .spawn()?,
    );
    std::thread::sleep(Duration::from_millis(500));
    let st = Netns::exec(&ns.a, &me)
        .args(["ping", ep, &count.to_string(), &size.to_string()])
        .status()?;
    anyhow::ensure!(st.success(), "the ping failed");
    Ok(())
}

fn main() -> std::process::ExitCode {
    swarm_ipc::process::init_logging("warn,zenoh=error");
    let r = match Cli::parse().cmd {
        Cmd::Rtf {
            agents,
            duration,
            config,
            realtime,
        } => rtf(&agents, duration, &config, realtime),
        Cmd::Latency { count, size } => latency(count, size),
        Cmd::Echo { listen } => echo(&listen),
        Cmd::Ping {
            connect,
            count,
            size,
        } => ping(&connect, count, size),
    };
    match r {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("multihost-bench: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
