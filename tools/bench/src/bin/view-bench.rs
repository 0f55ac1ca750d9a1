//! `view-bench`: what `--view` with a page open costs a run. Runs the same configuration
//! without and with `--view 127.0.0.1:0 --view-speed max`, the second with a page stand-in
//! that takes the frames the server pushes over the WebSocket (and acks each, as the page
//! does after drawing), and prints both engine wall times (summary `timing.wall_time_s`),
//! their ratio and the frames per second the "page" received.
//!
//! With `--browser`, the page is the real one in headless Chromium (driven over the DevTools
//! protocol, as the browser tests do) at `--window-size`: it also prints the frames per
//! second the page drew, how often it drew at all, and the CPU its processes used (the sum
//! over Chromium's processes, in cores) over `--window` seconds of the run.
//!
//! ```sh
//! cargo build --release -p orchestrator -p swarm-agent -p world-server --bins
//! target/release/view-bench --agents 101 --duration 20000
//! target/release/view-bench --agents 10000 --duration 200 --set swarm.start=\"uniform\"
//! target/release/view-bench --fleet --agents 101 --duration 300
//! target/release/view-bench --browser --config configs/large-100k.toml --agents 100000 --duration 400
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
    /// Watch with the real page in headless Chromium instead of a WebSocket stand-in.
    #[arg(long)]
    browser: bool,
    /// `--browser`: seconds of the run over which the page's frame rate and CPU are measured.
    #[arg(long, default_value_t = 20.0)]
    window: f64,
    /// `--browser`: drag the view about during the window (how often the page draws while
    /// a person pans).
    #[arg(long)]
    pan: bool,
    /// `--browser`: the browser window, WIDTHxHEIGHT.
    #[arg(long, default_value = "1200x800")]
    window_size: String,
    /// Most frames per second sent to the page (`--view-fps` of the run).
    #[arg(long, default_value_t = 30.0)]
    view_fps: f64,
    /// Runs without and with the view in alternation this many times (each pair printed).
    #[arg(long, default_value_t = 1)]
    repeat: u32,
    /// The orchestrator binary to measure (default: the one next to this binary).
    #[arg(long, value_name = "PATH")]
    orchestrator: Option<std::path::PathBuf>,
}

/// What the page did over the measurement window.
#[derive(Default, Debug)]
struct PageFigures {
    /// Run frames drawn per second.
    frames_per_s: f64,
    /// Draws per second (frames, zooms, pans).
    draws_per_s: f64,
    /// Animation-frame callbacks per second (the page's main thread keeping up).
    rafs_per_s: f64,
    /// CPU of Chromium's processes, in cores.
    cpu_cores: f64,
    /// The mean time of a draw (ms).
    draw_ms: f64,
    /// How the frames came: "list" or "raster".
    lod: String,
}

/// One run: (engine wall seconds, frames received, bytes received), and with `--browser`
/// what the page did.
fn one(args: &Args, view: bool) -> Result<(f64, u64, u64, Option<PageFigures>)> {
    let orch = match &args.orchestrator {
        Some(p) => p.clone(),
        None => std::env::current_exe()?.with_file_name("orchestrator"),
    };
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
            &args.view_fps.to_string(),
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
    let (fig_tx, fig_rx) = std::sync::mpsc::channel();
    let (built_tx, built_rx) = std::sync::mpsc::channel();
    {
        let (frames, bytes) = (frames.clone(), bytes.clone());
        let (browser, window, size, pan) = (
            args.browser,
            args.window,
            args.window_size.clone(),
            args.pan,
        );
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                if line.starts_with("view: built ") {
                    let _ = built_tx.send(line.trim_start_matches("view: ").to_string());
                }
                if let Some(url) = line.strip_prefix("view: http://") {
                    let (addr, token) = url.split_once("/?token=").unwrap_or((url, ""));
                    let (addr, token) = (addr.to_string(), token.to_string());
                    let (frames, bytes) = (frames.clone(), bytes.clone());
                    if browser {
                        let (tx, size) = (fig_tx.clone(), size.clone());
                        std::thread::spawn(move || {
                            let url = format!("http://{addr}/?token={token}");
                            let _ = tx.send(cdp::watch(&url, window, &size, pan));
                        });
                    } else {
                        std::thread::spawn(move || page(&addr, &token, &frames, &bytes));
                    }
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
    if let Ok(b) = built_rx.recv_timeout(std::time::Duration::from_secs(2)) {
        println!("{b}");
    }
    let figures = if view && args.browser {
        Some(
            fig_rx
                .recv_timeout(std::time::Duration::from_secs(30))
                .context("the page's figures")??,
        )
    } else {
        None
    };
    Ok((
        wall,
        frames.load(Ordering::Relaxed),
        bytes.load(Ordering::Relaxed),
        figures,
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
    for _ in 1..args.repeat {
        // the earlier rounds of an alternation (printed as they come), then the last
        let (w0, _, _, _) = one(&args, false)?;
        let (w1, _, _, _) = one(&args, true)?;
        println!(
            "round: without view {w0:.3} s, with {w1:.3} s (ratio {:.3})",
            w1 / w0
        );
    }
    let (w0, _, _, _) = one(&args, false)?;
    let (w1, f, b, page) = one(&args, true)?;
    if let Some(p) = page {
        println!(
            "{} N = {}, {} s: without view {:.3} s, with the page in Chromium {:.3} s \
             (ratio {:.3}); over {} s the page drew {:.1} run frames/s ({}), {:.1} draws/s \
             of {:.1} ms, {:.1} animation frames/s, Chromium CPU {:.2} cores",
            if args.fleet { "fleet" } else { "sim" },
            args.agents,
            args.duration,
            w0,
            w1,
            w1 / w0.max(1e-12),
            args.window,
            p.frames_per_s,
            p.lod,
            p.draws_per_s,
            p.draw_ms,
            p.rafs_per_s,
            p.cpu_cores
        );
        return Ok(());
    }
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

/// A headless Chromium on the page, over the DevTools protocol.
mod cdp {
    use super::PageFigures;
    use anyhow::{bail, Context, Result};
    use serde_json::{json, Value};
    use std::io::{BufRead, BufReader};
    use std::net::TcpStream;
    use std::process::{Command, Stdio};
    use std::time::{Duration, Instant};

    struct Session {
        ws: tungstenite::WebSocket<TcpStream>,
        session: String,
        next: u64,
    }

    impl Session {
        fn call(&mut self, method: &str, params: Value, page: bool) -> Result<Value> {
            self.next += 1;
            let mut m = json!({"id": self.next, "method": method, "params": params});
            if page {
                m["sessionId"] = json!(self.session);
            }
            self.ws.send(tungstenite::Message::text(m.to_string()))?;
            loop {
                if let tungstenite::Message::Text(t) = self.ws.read()? {
                    let v: Value = serde_json::from_str(t.as_str())?;
                    if v["id"] == json!(self.next) {
                        if let Some(e) = v.get("error") {
                            bail!("{method}: {e}");
                        }
                        return Ok(v["result"].clone());
                    }
                }
            }
        }
        fn eval(&mut self, js: &str) -> Result<Value> {
            let r = self.call(
                "Runtime.evaluate",
                json!({"expression": js, "returnByValue": true}),
                true,
            )?;
            Ok(r["result"]["value"].clone())
        }
    }

    /// CPU seconds of process `root` and all its descendants (Chromium's renderer, GPU
    /// and utility processes).
    fn cpu_s(root: u32) -> f64 {
        let tick = 100.0; // USER_HZ on Linux
                          // (pid, parent, cpu seconds) of every process
        let mut procs = Vec::new();
        for e in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
            let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
                continue;
            };
            if let Ok(stat) = std::fs::read_to_string(e.path().join("stat")) {
                // after the command's closing parenthesis: the parent is the 2nd field,
                // utime the 12th, stime the 13th
                let rest = stat.rsplit_once(')').map(|(_, r)| r).unwrap_or("");
                let f: Vec<&str> = rest.split_whitespace().collect();
                let t = |k: usize| f.get(k).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
                procs.push((pid, t(1) as u32, (t(11) + t(12)) / tick));
            }
        }
        let mut tree = vec![root];
        let mut total = 0.0;
        let mut k = 0;
        while k < tree.len() {
            let p = tree[k];
            for &(pid, parent, cpu) in &procs {
                if pid == p {
                    total += cpu;
                }
                if parent == p && !tree.contains(&pid) {
                    tree.push(pid);
                }
            }
            k += 1;
        }
        total
    }

    /// Open `url` in a headless Chromium of `size` (WxH) and measure the page over
    /// `window` seconds once it draws frames.
    pub fn watch(url: &str, window: f64, size: &str, pan: bool) -> Result<PageFigures> {
        let profile = std::env::temp_dir().join(format!("view-bench-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&profile);
        let (w, h) = size.split_once('x').context("--window-size WxH")?;
        let mut child = Command::new("chromium")
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--hide-scrollbars",
                "--mute-audio",
                "--no-first-run",
                "--disable-background-timer-throttling",
                "--disable-renderer-backgrounding",
                "--force-device-scale-factor=1",
                "--remote-debugging-port=0",
                &format!("--window-size={w},{h}"),
            ])
            .arg(format!("--user-data-dir={}", profile.display()))
            .arg("about:blank")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .context("starting chromium")?;
        let err = child.stderr.take().context("stderr")?;
        let mut dev = None;
        for line in BufReader::new(err).lines().map_while(Result::ok) {
            if let Some(u) = line.strip_prefix("DevTools listening on ") {
                dev = Some(u.trim().to_string());
                break;
            }
        }
        let result = (|| {
            let dev = dev.context("chromium printed no DevTools address")?;
            let host = dev
                .strip_prefix("ws://")
                .and_then(|r| r.split('/').next())
                .context("a ws:// address")?;
            let (ws, _) = tungstenite::client(dev.as_str(), TcpStream::connect(host)?)?;
            let mut s = Session {
                ws,
                session: String::new(),
                next: 0,
            };
            let t = s.call("Target.getTargets", json!({}), false)?;
            let page = t["targetInfos"]
                .as_array()
                .and_then(|v| v.iter().find(|t| t["type"] == "page"))
                .map(|t| t["targetId"].clone())
                .context("a page")?;
            let a = s.call(
                "Target.attachToTarget",
                json!({"targetId": page, "flatten": true}),
                false,
            )?;
            s.session = a["sessionId"].as_str().context("a session")?.to_string();
            s.call("Page.navigate", json!({"url": url}), true)?;
            let t0 = Instant::now();
            while s
                .eval("window.swarmView ? swarmView.state().frames : 0")?
                .as_f64()
                < Some(3.0)
            {
                if t0.elapsed() > Duration::from_secs(120) {
                    bail!("the page drew no frames within 120 s");
                }
                std::thread::sleep(Duration::from_millis(100));
            }
            let pid = child.id();
            let (a, c0, w0) = (s.eval("swarmView.state()")?, cpu_s(pid), Instant::now());
            if pan {
                let mouse = |s: &mut Session, kind: &str, x: f64, b: u32| {
                    s.call(
                        "Input.dispatchMouseEvent",
                        json!({"type": kind, "x": x, "y": 400, "button": "left",
                            "buttons": b, "clickCount": 1}),
                        true,
                    )
                };
                mouse(&mut s, "mousePressed", 400.0, 1)?;
                let mut k = 0;
                while w0.elapsed().as_secs_f64() < window {
                    mouse(&mut s, "mouseMoved", 400.0 + 20.0 * (k % 2) as f64, 1)?;
                    k += 1;
                }
                mouse(&mut s, "mouseReleased", 400.0, 0)?;
            } else {
                std::thread::sleep(Duration::from_secs_f64(window));
            }
            let (b, c1, wall) = (
                s.eval("swarmView.state()")?,
                cpu_s(pid),
                w0.elapsed().as_secs_f64(),
            );
            let d = |k: &str| (b[k].as_f64().unwrap_or(0.0) - a[k].as_f64().unwrap_or(0.0)) / wall;
            let _ = s.call("Browser.close", json!({}), false);
            Ok(PageFigures {
                frames_per_s: d("frames"),
                draws_per_s: d("draws"),
                rafs_per_s: d("rafs"),
                cpu_cores: (c1 - c0) / wall,
                draw_ms: b["drawMs"].as_f64().unwrap_or(0.0),
                lod: b["lod"].as_str().unwrap_or("").to_string(),
            })
        })();
        std::thread::sleep(Duration::from_millis(500));
        let _ = child.kill();
        let _ = child.wait();
        let _ = std::fs::remove_dir_all(&profile);
        result
    }
}
