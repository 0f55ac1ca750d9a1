//! The live view: `sim|run CONFIG --view ADDR` serve a page that draws the running swarm
//! (and takes pause / kill / respawn clicks); `orchestrator view RUN_DIR` replays a trace.
//!
//! The page is one HTML file and one script embedded in the binary (no build, no CDN), a
//! plain canvas. It pulls frames (see [`swarm_world::view_frame`]) with `GET /api/frame`;
//! the request is the page's ack, so the engine publishes a new frame only when the page has
//! taken the last one: a lagging page loses frames, never slows the run (unless asked to:
//! `--view-speed page`, the default of `sim`, steps only as fast as the page draws). With no
//! page polling, the per-step cost is one clock read.

pub mod fleet;
pub mod replay;
pub mod server;

use anyhow::{bail, Context, Result};
use clap::Args;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};
use swarm_world::config::Config;
use swarm_world::lockstep::{Counters, Lockstep};

/// `--view` flags of `sim` and `run`.
#[derive(Args, Debug, Clone, Default)]
pub struct ViewArgs {
    /// Serve a live view of the run on this address, e.g. 127.0.0.1:8080 (port 0: any free
    /// port). The URL, with the run's access token, is printed on stderr.
    #[arg(long, value_name = "ADDR")]
    pub view: Option<String>,
    /// Allow --view on a non-loopback address (anyone who can reach it and has the token can
    /// pause the run and kill robots).
    #[arg(long)]
    pub view_public: bool,
    /// `sim --view` pacing: `page` (default: one step per frame the page draws, at most
    /// --view-fps), `max` (full speed, frames dropped), or a number of simulated seconds per
    /// wall second. Without a page connected the run goes at full speed.
    #[arg(long, value_name = "SPEED", default_value = "page")]
    pub view_speed: String,
    /// Most frames per second sent to the page.
    #[arg(long, value_name = "FPS", default_value_t = 30.0)]
    pub view_fps: f64,
}

/// How fast `sim --view` steps while a page watches.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pacing {
    /// Wait for the page to take each frame.
    Page,
    /// Never wait.
    Max,
    /// Simulated seconds per wall second.
    Speed(f64),
}

impl Pacing {
    pub fn parse(s: &str) -> Result<Pacing> {
        match s {
            "page" => Ok(Pacing::Page),
            "max" => Ok(Pacing::Max),
            x => match x.parse::<f64>() {
                Ok(v) if v.is_finite() && v > 0.0 => Ok(Pacing::Speed(v)),
                _ => bail!("view speed {x}: expected `page`, `max` or a positive number"),
            },
        }
    }
}

/// A command from the page.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Control {
    /// Pause / resume the whole run.
    Pause(bool),
    /// SIGKILL robot `id` (as `--kill`).
    Kill(u32),
    /// SIGSTOP (`true`) / SIGCONT robot `id`.
    Freeze(u32, bool),
    /// Respawn robot `id` as a fresh process.
    Respawn(u32),
    /// `sim`: change the pacing.
    Speed(Pacing),
}

/// What the view serves: `sim`, `run` or a replay.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    Sim,
    Run,
    Replay,
}

impl Mode {
    fn name(self) -> &'static str {
        match self {
            Mode::Sim => "sim",
            Mode::Run => "run",
            Mode::Replay => "replay",
        }
    }
}

#[derive(Default)]
struct Slot {
    frame: Option<Arc<Vec<u8>>>,
    /// Sequence number of `frame` (0: none yet).
    seq: u64,
    /// Highest sequence number a page has taken.
    taken: u64,
    /// When `frame` was published.
    published: Option<Instant>,
}

/// The state shared by the engine and the server.
pub struct Hub {
    pub token: String,
    pub mode: Mode,
    world_json: String,
    slot: Mutex<Slot>,
    cv: Condvar,
    t0: Instant,
    /// Milliseconds since `t0` of the last frame request + 1 (0: never).
    last_poll_ms: AtomicU64,
    pub paused: AtomicBool,
    pacing: Mutex<Pacing>,
    min_interval: Duration,
    /// Frames the pages took.
    pub frames_taken: AtomicU64,
    controls: Option<tokio::sync::mpsc::UnboundedSender<Control>>,
    /// Replay: every snapshot, encoded.
    pub replay: Vec<Arc<Vec<u8>>>,
    /// `run`: liveness the supervisor knows before the world does (killed, stopped robots).
    overrides: Mutex<Vec<(u32, u8)>>,
}

/// A page counts as watching for this long after its last frame request.
const WATCH_TIMEOUT: Duration = Duration::from_secs(2);

impl Hub {
    pub fn new(
        cfg: &Config,
        mode: Mode,
        pacing: Pacing,
        max_fps: f64,
        controls: Option<tokio::sync::mpsc::UnboundedSender<Control>>,
    ) -> Result<Hub> {
        if !(max_fps.is_finite() && max_fps > 0.0) {
            bail!("--view-fps must be a positive number, got {max_fps}");
        }
        Ok(Hub {
            token: new_token()?,
            mode,
            world_json: world_json(cfg, mode),
            slot: Mutex::new(Slot::default()),
            cv: Condvar::new(),
            t0: Instant::now(),
            last_poll_ms: AtomicU64::new(0),
            paused: AtomicBool::new(false),
            pacing: Mutex::new(pacing),
            min_interval: Duration::from_secs_f64(1.0 / max_fps),
            frames_taken: AtomicU64::new(0),
            controls,
            replay: Vec::new(),
            overrides: Mutex::new(Vec::new()),
        })
    }

    pub fn world_json(&self) -> &str {
        &self.world_json
    }

    /// Has a page asked for a frame lately?
    pub fn watching(&self) -> bool {
        let last = self.last_poll_ms.load(Ordering::Relaxed);
        last > 0
            && self.t0.elapsed().as_millis() as u64 + 1 - last < WATCH_TIMEOUT.as_millis() as u64
    }

    fn mark_poll(&self) {
        self.last_poll_ms
            .store(self.t0.elapsed().as_millis() as u64 + 1, Ordering::Relaxed);
    }

    /// Would a frame published now reach a page: one watches, took the last frame, and the
    /// frame-rate limit allows it?
    pub fn wants_frame(&self) -> bool {
        if !self.watching() {
            return false;
        }
        let s = self.slot.lock().unwrap_or_else(|e| e.into_inner());
        s.taken >= s.seq && s.published.is_none_or(|t| t.elapsed() >= self.min_interval)
    }

    /// Block until [`Hub::wants_frame`] or no page watches any more.
    pub fn wait_until_wanted(&self) {
        while self.watching() && !self.wants_frame() {
            let s = self.slot.lock().unwrap_or_else(|e| e.into_inner());
            let wait = match s.published {
                Some(t) if s.taken >= s.seq => self.min_interval.saturating_sub(t.elapsed()),
                _ => Duration::from_millis(50),
            };
            let _ = self
                .cv
                .wait_timeout(s, wait.max(Duration::from_micros(100)));
        }
    }

    /// Publish a frame (replacing an untaken one).
    pub fn publish(&self, frame: Vec<u8>) {
        let mut s = self.slot.lock().unwrap_or_else(|e| e.into_inner());
        s.seq += 1;
        s.frame = Some(Arc::new(frame));
        s.published = Some(Instant::now());
        self.cv.notify_all();
    }

    /// A page asks for a frame newer than `after`: wait up to `timeout` for one.
    pub fn take_frame(&self, after: u64, timeout: Duration) -> Option<(u64, Arc<Vec<u8>>)> {
        self.mark_poll();
        let until = Instant::now() + timeout;
        let mut s = self.slot.lock().unwrap_or_else(|e| e.into_inner());
        loop {
            if s.seq > after {
                if let Some(f) = s.frame.clone() {
                    s.taken = s.taken.max(s.seq);
                    self.frames_taken.fetch_add(1, Ordering::Relaxed);
                    let seq = s.seq;
                    drop(s);
                    self.cv.notify_all();
                    return Some((seq, f));
                }
            }
            let now = Instant::now();
            if now >= until {
                return None;
            }
            s = self
                .cv
                .wait_timeout(s, until - now)
                .unwrap_or_else(|e| e.into_inner())
                .0;
            self.mark_poll();
        }
    }

    /// The sequence number of the latest frame.
    pub fn seq(&self) -> u64 {
        self.slot.lock().unwrap_or_else(|e| e.into_inner()).seq
    }

    /// Wait up to `timeout` for a frame newer than `seq`.
    pub fn wait_for_newer(&self, seq: u64, timeout: Duration) {
        let s = self.slot.lock().unwrap_or_else(|e| e.into_inner());
        let _ = self.cv.wait_timeout_while(s, timeout, |s| s.seq <= seq);
    }

    /// `run`: robot `id`'s liveness as the supervisor knows it (`LIVE_ALIVE` clears it).
    pub fn set_override(&self, id: u32, live: u8) {
        let mut o = self.overrides.lock().unwrap_or_else(|e| e.into_inner());
        o.retain(|(i, _)| *i != id);
        if live != swarm_world::view_frame::LIVE_ALIVE {
            o.push((id, live));
        }
    }

    pub fn overrides(&self) -> Vec<(u32, u8)> {
        self.overrides
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    pub fn pacing(&self) -> Pacing {
        *self.pacing.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Apply a page's command; `Err` is the reason it cannot be done here.
    pub fn control(&self, c: Control) -> std::result::Result<(), String> {
        match (c, self.mode) {
            (Control::Speed(p), Mode::Sim) => {
                *self.pacing.lock().unwrap_or_else(|e| e.into_inner()) = p;
                Ok(())
            }
            (Control::Speed(_), _) => Err("changing the speed works in sim --view only".into()),
            (Control::Pause(p), Mode::Sim) => {
                self.paused.store(p, Ordering::SeqCst);
                self.cv.notify_all();
                Ok(())
            }
            (Control::Pause(p), Mode::Run) => {
                self.paused.store(p, Ordering::SeqCst);
                match &self.controls {
                    Some(tx) => tx.send(c).map_err(|_| "the run has ended".to_string()),
                    None => Err("no control channel".into()),
                }
            }
            (_, Mode::Run) => match &self.controls {
                Some(tx) => tx.send(c).map_err(|_| "the run has ended".to_string()),
                None => Err("no control channel".into()),
            },
            (_, Mode::Sim) => Err("killing, pausing and respawning robots needs `run`".into()),
            (_, Mode::Replay) => Err("a replay takes no commands".into()),
        }
    }
}

/// `run --view`: the hub and the supervisor's end of the command queue.
pub type ViewCtl = (Arc<Hub>, tokio::sync::mpsc::UnboundedReceiver<Control>);

/// The next command from the page (never, without a view).
pub async fn next_control(view: &mut Option<ViewCtl>) -> Option<Control> {
    match view {
        Some((_, rx)) => rx.recv().await,
        None => std::future::pending().await,
    }
}

/// A per-run access token: 128 random bits from the OS, hex.
fn new_token() -> Result<String> {
    use std::io::Read;
    let mut b = [0u8; 16];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut b))
        .context("reading /dev/urandom for the view token")?;
    Ok(b.iter().map(|x| format!("{x:02x}")).collect())
}

/// The static world the page draws (arena, obstacles, nest, food) as JSON.
fn world_json(cfg: &Config, mode: Mode) -> String {
    serde_json::json!({
        "mode": mode.name(),
        "name": cfg.world.name,
        "size": cfg.world.size,
        "nest": cfg.world.nest,
        "food": cfg.world.food,
        "region_radius": cfg.world.region_radius,
        "obstacles": cfg.world.obstacles,
        "range": cfg.radio.range,
        "agents": cfg.swarm.agents,
        "tau": cfg.run.tau,
        "duration": cfg.run.duration,
    })
    .to_string()
}

/// Parse and check `--view ADDR`: loopback unless `--view-public`.
pub fn parse_addr(args: &ViewArgs) -> Result<Option<SocketAddr>> {
    let Some(a) = &args.view else {
        return Ok(None);
    };
    let addr: SocketAddr = a
        .parse()
        .with_context(|| format!("--view {a}: expected IP:PORT, e.g. 127.0.0.1:8080"))?;
    if !addr.ip().is_loopback() && !args.view_public {
        bail!("--view {a} is not a loopback address; add --view-public to serve it there");
    }
    Ok(Some(addr))
}

/// Start serving `hub` on `addr`; prints the page's URL (with the token) on stderr.
pub fn serve(hub: &Arc<Hub>, addr: SocketAddr) -> Result<SocketAddr> {
    let local = server::start(hub.clone(), addr)?;
    eprintln!("view: http://{local}/?token={}", hub.token);
    Ok(local)
}

/// The `sim --view` observer: after each step, publish a frame if a page wants one, wait
/// while paused, and pace the run as asked.
pub struct SimObserver {
    hub: Arc<Hub>,
    t0: Instant,
    /// (wall, simulated) time when pacing last changed or the run resumed.
    anchor: Option<(Instant, f64)>,
    last_pacing: Pacing,
    buf: Vec<u8>,
}

impl SimObserver {
    pub fn new(hub: Arc<Hub>) -> SimObserver {
        SimObserver {
            hub,
            t0: Instant::now(),
            anchor: None,
            last_pacing: Pacing::Page,
            buf: Vec::new(),
        }
    }

    fn publish(&mut self, ls: &Lockstep, paused: bool) {
        swarm_world::view_frame::encode_lockstep(
            ls,
            &Counters::default(),
            self.t0.elapsed().as_secs_f64(),
            &mut self.buf,
        );
        if paused {
            self.buf[52..56].copy_from_slice(&swarm_world::view_frame::FLAG_PAUSED.to_le_bytes());
        }
        self.hub.publish(self.buf.clone());
    }

    pub fn after_step(&mut self, ls: &Lockstep) {
        let hub = self.hub.clone();
        if hub.paused.load(Ordering::SeqCst) {
            if hub.watching() {
                hub.wait_until_wanted();
                self.publish(ls, true);
            }
            while hub.paused.load(Ordering::SeqCst) {
                std::thread::sleep(Duration::from_millis(20));
            }
            self.anchor = None;
        }
        if !hub.watching() {
            self.anchor = None;
            return;
        }
        let pacing = hub.pacing();
        if pacing != self.last_pacing {
            self.anchor = None;
            self.last_pacing = pacing;
        }
        match pacing {
            Pacing::Page => {
                hub.wait_until_wanted();
                if hub.watching() {
                    self.publish(ls, false);
                }
            }
            Pacing::Max => {
                if hub.wants_frame() {
                    self.publish(ls, false);
                }
            }
            Pacing::Speed(v) => {
                let (w0, s0) = *self.anchor.get_or_insert((Instant::now(), ls.time()));
                let due = w0 + Duration::from_secs_f64(((ls.time() - s0) / v).max(0.0));
                let now = Instant::now();
                if due > now {
                    std::thread::sleep(due - now);
                }
                if hub.wants_frame() {
                    self.publish(ls, false);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hub() -> Hub {
        let cfg = Config::from_toml_str(
            &std::fs::read_to_string(
                swarm_world::config::workspace_configs_dir().join("symmetric.toml"),
            )
            .expect("the symmetric config"),
            "symmetric.toml",
            &[],
        )
        .expect("a valid config");
        Hub::new(&cfg, Mode::Sim, Pacing::Max, 1000.0, None).expect("a hub")
    }

    #[test]
    fn a_page_that_lags_gets_the_latest_frame_and_the_rest_are_dropped() {
        let h = hub();
        assert!(!h.watching(), "nobody watches before a page asks");
        assert!(!h.wants_frame(), "no page: no frame is built");
        for k in 0..3u8 {
            h.publish(vec![k]);
        }
        let (seq, f) = h.take_frame(0, Duration::ZERO).expect("a frame");
        assert_eq!((seq, f.as_slice()), (3, &[2u8][..]));
        assert!(h.watching());
        std::thread::sleep(Duration::from_millis(2));
        assert!(h.wants_frame(), "the page took the last frame");
        h.publish(vec![9]);
        assert!(!h.wants_frame(), "the page has not taken the new frame yet");
        assert!(h.take_frame(3, Duration::ZERO).is_some());
        assert!(h.take_frame(4, Duration::ZERO).is_none(), "no newer frame");
    }

    #[test]
    fn the_view_binds_loopback_unless_asked_for_more() {
        let args = |a: &str, public: bool| ViewArgs {
            view: Some(a.into()),
            view_public: public,
            ..ViewArgs::default()
        };
        assert!(parse_addr(&args("127.0.0.1:0", false)).is_ok());
        assert!(parse_addr(&args("[::1]:0", false)).is_ok());
        let e = parse_addr(&args("0.0.0.0:8080", false)).expect_err("refused");
        assert!(e.to_string().contains("--view-public"), "{e}");
        assert!(parse_addr(&args("0.0.0.0:8080", true)).is_ok());
        assert!(parse_addr(&args("localhost", false)).is_err());
    }

    #[test]
    fn robot_commands_are_refused_by_the_in_process_engine() {
        let h = hub();
        assert!(h.control(Control::Kill(1)).is_err());
        assert!(h.control(Control::Pause(true)).is_ok());
        assert!(h.paused.load(Ordering::SeqCst));
        assert!(h.control(Control::Speed(Pacing::Speed(10.0))).is_ok());
        assert_eq!(h.pacing(), Pacing::Speed(10.0));
    }
}
