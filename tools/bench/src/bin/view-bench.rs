//! `view-bench`: what `--view` with a page open costs a run. Runs the same configuration
//! without and with `--view 127.0.0.1:0 --view-speed max`, the second with a page stand-in
//! that takes the frames the server pushes over the WebSocket (and acks each, as the page
//! does after drawing), and prints both engine wall times (summary `timing.wall_time_s`),
//! their ratio and the frames per second the "page" received.
//!
//! ```sh
//! cargo build --release -p orchestrator -p swarm-agent -p swarm-world --bins
//! target/release/view-bench --agents 101 --duration 20000
//! target/release/view-bench --agents 10000 --duration 200 --set swarm.start=\"uniform\"
//! target/release/view-bench --fleet --agents 101 --duration 300
//! ```

use anyhow::{bail, Context, Result};
use clap::Parser;
use std::io::{BufRead, BufReader, Read};
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

#[derive(Parser, Debug)]
#[command(
    name = "view-bench",
    about = "Wall-time cost of --view with a page open"
)]
struct Args {
    /// Configuration file.
    #[arg(long, default_value = "configs/symmetric.toml")]
    config: String,
    /// Number of agents.
    #[arg(long, default_value_t = 101)]
    agents: u32,
    /// Simulated seconds (long enough for a run of a few wall seconds).
    #[arg(long, default_value_t = 20000.0)]
    duration: f64,
    /// Benchmark `run` (the process fleet, lockstep) instead of `sim`.
    #[arg(long)]
    fleet: bool,
    /// Extra --set overrides (repeatable).
    #[arg(long = "set")]
    sets: Vec<String>,
}

/// One run: (engine wall seconds, frames received, bytes received).
fn one(args: &Args, view: bool) -> Result<(f64, u64, u64)> {
    let me = std::env::current_exe()?;
    let orch = me.with_file_name("orchestrator");
    let mut cmd = Command::new(&orch);
    cmd.arg(if args.fleet { "run" } else { "sim" })
        .arg(&args.config)
        .args(["--agents", &args.agents.to_string()])
        .args(["--duration", &args.duration.to_string(), "--json"]);
    for s in &args.sets {
        cmd.args(["--set", s]);
    }
    if view {
        cmd.args([
            "--view",
            "127.0.0.1:0",
            "--view-speed",
            "max",
            "--view-fps",
            "1000",
        ]);
    }
    let mut child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("starting {}", orch.display()))?;
    let frames = Arc::new(AtomicU64::new(0));
    let bytes = Arc::new(AtomicU64::new(0));
    let err = child.stderr.take().context("stderr")?;
    {
        let (frames, bytes) = (frames.clone(), bytes.clone());
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                if let Some(url) = line.strip_prefix("view: http://") {
                    let (addr, token) = url.split_once("/?token=").unwrap_or((url, ""));
                    let (addr, token) = (addr.to_string(), token.to_string());
                    let (frames, bytes) = (frames.clone(), bytes.clone());
                    std::thread::spawn(move || page(&addr, &token, &frames, &bytes));
                }
            }
        });
    }
    let mut out = String::new();
    child
        .stdout
        .take()
        .context("stdout")?
        .read_to_string(&mut out)?;
    let st = child.wait()?;
    if !st.success() {
        bail!("the run failed");
    }
    let v: serde_json::Value = serde_json::from_str(&out).context("summary JSON")?;
    let wall = v[0]["timing"]["wall_time_s"]
        .as_f64()
        .context("timing.wall_time_s")?;
    Ok((
        wall,
        frames.load(Ordering::Relaxed),
        bytes.load(Ordering::Relaxed),
    ))
}

/// The page stand-in: take pushed frames (acking each) until the server goes away.
fn page(addr: &str, token: &str, frames: &AtomicU64, bytes: &AtomicU64) {
    let Ok(s) = TcpStream::connect(addr) else {
        return;
    };
    let _ = s.set_nodelay(true);
    let Ok((mut ws, _)) = tungstenite::client(format!("ws://{addr}/api/live?token={token}"), s)
    else {
        return;
    };
    while let Ok(m) = ws.read() {
        if let tungstenite::Message::Binary(b) = m {
            frames.fetch_add(1, Ordering::Relaxed);
            bytes.fetch_add(b.len() as u64, Ordering::Relaxed);
            if ws.send(tungstenite::Message::text("ack")).is_err() {
                return;
            }
        }
    }
}

fn main() -> Result<()> {
    let args = Args::parse();
    let (w0, _, _) = one(&args, false)?;
    let (w1, f, b) = one(&args, true)?;
    println!(
        "{} N = {}, {} s: without view {:.3} s, with a page {:.3} s (ratio {:.3}); \
         {} frames received, {:.1} frames/s, {:.1} kB per frame",
        if args.fleet { "fleet" } else { "sim" },
        args.agents,
        args.duration,
        w0,
        w1,
        w1 / w0.max(1e-12),
        f,
        f as f64 / w1.max(1e-12),
        b as f64 / f.max(1) as f64 / 1000.0
    );
    Ok(())
}
