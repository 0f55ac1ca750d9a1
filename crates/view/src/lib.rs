//! The live view: `sim|run CONFIG --view ADDR` serve a page that draws the running swarm
//! (and takes pause / step / kill / respawn / speed clicks); `orchestrator view RUN_DIR`
//! replays a trace.
//!
//! The page is one HTML file and one script embedded in the binary (no build, no CDN), a
//! plain canvas. The server ([`server`], axum) pushes frames (see
//! [`swarm_engine::view_frame`]) over a WebSocket, latest only: the engine publishes into a
//! `tokio::sync::watch` slot, each connection sends whatever is newest when its socket takes
//! more, so a lagging page loses frames and never slows the run (unless asked to:
//! `--view-speed page`, the default of `sim`, steps only as fast as the page draws — the
//! page acks each frame it drew). With no page connected nothing is encoded: the per-step
//! cost is a receiver count. The page tells the server what it shows (a
//! [`ViewRequest`](swarm_engine::view_frame::ViewRequest)): a frame carries the robots in
//! view, or a density raster of them when there are more than the page draws one by one, so
//! its size follows the page, not the swarm.
//!
//! ```
//! use swarm_view::Pacing;
//! // `--view-speed`: as fast as the page draws, as fast as it goes, or × real time
//! assert!(matches!(Pacing::parse("page"), Ok(Pacing::Page)));
//! assert!(matches!(Pacing::parse("10"), Ok(Pacing::Speed(v)) if v == 10.0));
//! assert!(Pacing::parse("-1").is_err());
//! ```

pub mod fleet;
pub mod replay;
pub mod server;

use anyhow::{bail, Context, Result};
use axum::body::Bytes;
use clap::Args;
use std::net::SocketAddr;
use std::os::unix::net::UnixStream;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};
use swarm_engine::config::Config;
use swarm_engine::dynamics::GeometryReplay;
use swarm_engine::view_frame::{
    encode_lockstep, head_of, FrameEncoder, ViewRequest, FLAG_FINISHED, FLAG_PACE_MAX,
    FLAG_PACE_PAGE, FLAG_PAUSED, FLAG_STEPPABLE,
};
use swarm_engine::Counters;
use swarm_engine::Lockstep;

/// `--view` flags of `sim` and `run` (their [`Default`] is the flags' defaults).
#[derive(Args, Debug, Clone)]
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
    /// wall second in [0.001, 10000] (the page's speed menu takes the same). Without a page
    /// connected the run goes at full speed. (`run --clock realtime` is paced by --speed;
    /// the page can slow it down and back up to --speed.)
    #[arg(long, value_name = "SPEED", default_value = "page")]
    pub view_speed: String,
    /// Most frames per second sent to the page, in [0.1, 1000].
    #[arg(long, value_name = "FPS", default_value_t = 30.0)]
    pub view_fps: f64,
    /// `page` (default): the run's first step waits until a page is open, so that the page
    /// sees the run from its start; `no`: start at once (a page joins whenever it opens).
    #[arg(long, value_name = "WAIT", default_value = "page", value_parser = ["page", "no"])]
    pub view_wait: String,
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

impl Default for ViewArgs {
    fn default() -> ViewArgs {
        ViewArgs {
            view: None,
            view_public: false,
            view_speed: "page".into(),
            view_fps: 30.0,
            view_wait: "page".into(),
        }
    }
}

impl ViewArgs {
    /// `--view-wait page`: the run waits for its first page.
    pub fn waits(&self) -> bool {
        self.view_wait == "page"
    }
}

/// `--view-fps`: at least one frame per 10 s (a slower page shows nothing moving), at most
/// 1000 (one a millisecond; a page draws at its display's 60–240 Hz).
pub const VIEW_FPS_RANGE: std::ops::RangeInclusive<f64> = 0.1..=1000.0;

/// What a page is sent until it says what it shows: the whole arena, a raster when more
/// than the page's default number of robots are in it.
pub const PAGE_DEFAULT: ViewRequest = ViewRequest {
    rect: None,
    raster: [256, 256],
    lod: 6000,
    inspect: None,
    pick: None,
    heat: false,
};

/// The most of a run's wall time its frames may take to build: after a frame that took
/// `d`, the next is built no sooner than `d / VIEW_BUDGET` later (a 5 ms frame of 100 000
/// robots: at most 8 a second), unless the run is paced by the page (`--view-speed page`)
/// or paused.
pub const VIEW_BUDGET: f64 = 0.04;

/// How long a finished run waits for an open page to take its last frame (the page acks
/// it once it has fetched the run's whole trips history too; a loaded machine can take
/// seconds for that, and a page that has taken the frame ends the wait at once).
pub const LINGER: Duration = Duration::from_secs(10);

impl Pacing {
    /// Parse `--view-speed` (and the page's speed): `page`, `max`, or a number of simulated
    /// seconds per wall second in the range of
    /// [`check_speed`](swarm_engine::config::check_speed).
    pub fn parse(s: &str) -> Result<Pacing> {
        match s {
            "page" => Ok(Pacing::Page),
            "max" => Ok(Pacing::Max),
            x => match x.parse::<f64>() {
                Ok(v) => match swarm_engine::config::check_speed(v) {
                    Ok(()) => Ok(Pacing::Speed(v)),
                    Err(rule) => bail!("speed {x}: {rule} (or `page`, `max`)"),
                },
                Err(_) => bail!("speed {x}: expected `page`, `max` or a number"),
            },
        }
    }

    /// The frame header's flags and speed of this pacing.
    pub fn flags_and_speed(self) -> (u32, f64) {
        match self {
            Pacing::Page => (FLAG_PACE_PAGE, 0.0),
            Pacing::Max => (FLAG_PACE_MAX, 0.0),
            Pacing::Speed(v) => (0, v),
        }
    }
}

/// A command from the page.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Control {
    /// Pause / resume the whole run.
    Pause(bool),
    /// A paused run goes one step (`sim`, a lockstep fleet).
    Step,
    /// SIGKILL robot `id` (as `--kill`).
    Kill(u32),
    /// SIGSTOP (`true`) / SIGCONT robot `id`.
    Freeze(u32, bool),
    /// Respawn robot `id` as a fresh process.
    Respawn(u32),
    /// `sim`: change the pacing; `run --clock realtime`: the world's speed.
    Speed(Pacing),
}

/// What the view serves: `sim`, `run` or a replay.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// `orchestrator sim --view`: the in-process engine.
    Sim,
    /// `orchestrator run --view`: the process fleet.
    Run,
    /// A replay of a finished run's trace.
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

/// A published frame: its sequence number (from 1) and bytes.
pub type Frame = Option<(u64, Bytes)>;

#[derive(Default)]
struct Pace {
    /// Sequence number of the latest frame (0: none yet).
    seq: u64,
    /// Highest sequence number a page has taken.
    taken: u64,
    /// When the latest frame was published.
    published: Option<Instant>,
    /// The sequence number of the run's last frame (0: not yet published).
    last: u64,
}

/// The state shared by the engine and the server.
pub struct Hub {
    /// The run's access token (128 random bits, hex); the page's URL carries it.
    pub token: String,
    /// What it serves.
    pub mode: Mode,
    world_json: String,
    /// The latest frame; every connected page holds a receiver.
    frames: tokio::sync::watch::Sender<Frame>,
    pace: Mutex<Pace>,
    cv: Condvar,
    /// Whether the page paused the run.
    pub paused: AtomicBool,
    /// Single steps a paused run was asked for and has not made yet.
    steps: AtomicU64,
    pacing: Mutex<Pacing>,
    min_interval: Duration,
    /// Frames sent to pages.
    pub frames_sent: AtomicU64,
    controls: Option<tokio::sync::mpsc::UnboundedSender<Control>>,
    /// Replay: every snapshot and the encoder of its frames.
    pub replay: Option<replay::Snapshots>,
    /// What the page shows (the latest request of any page) and its change count.
    request: Mutex<(ViewRequest, u64)>,
    /// Every trip's time so far (s), in order: the page's trips plot.
    trips: Mutex<Vec<f32>>,
    /// `run`: liveness the supervisor knows before the world does (killed, stopped robots).
    overrides: Mutex<Vec<(u32, u8)>>,
    /// `run`: the world-server's last frame as it came (overrides are laid over a copy).
    last_raw: Mutex<Option<Vec<u8>>>,
    /// `run`: the world-server's end of the view link (frame and speed requests).
    link: Mutex<Option<UnixStream>>,
    /// `run --clock realtime`: the agents' --speed, the most the page may ask for.
    realtime: Option<f64>,
    /// Dynamic worlds: the geometry at a frame's time, for `/api/geometry` (`None`: static).
    geometry: Option<Mutex<GeometryReplay>>,
}

impl Hub {
    /// A hub for `cfg` in `mode`, pacing `pacing`, at most `max_fps` frames per wall second;
    /// `controls` takes the page's commands (`None`: none accepted).
    pub fn new(
        cfg: &Config,
        mode: Mode,
        pacing: Pacing,
        max_fps: f64,
        controls: Option<tokio::sync::mpsc::UnboundedSender<Control>>,
    ) -> Result<Hub> {
        check_fps(max_fps)?;
        Ok(Hub {
            token: new_token()?,
            mode,
            world_json: world_json(cfg, mode, None),
            frames: tokio::sync::watch::Sender::new(None),
            pace: Mutex::new(Pace::default()),
            cv: Condvar::new(),
            paused: AtomicBool::new(false),
            steps: AtomicU64::new(0),
            pacing: Mutex::new(pacing),
            min_interval: Duration::from_secs_f64(1.0 / max_fps),
            frames_sent: AtomicU64::new(0),
            controls,
            replay: None,
            request: Mutex::new((PAGE_DEFAULT, 0)),
            trips: Mutex::new(Vec::new()),
            overrides: Mutex::new(Vec::new()),
            last_raw: Mutex::new(None),
            link: Mutex::new(None),
            realtime: None,
            geometry: Some(GeometryReplay::new(cfg))
                .filter(GeometryReplay::is_dynamic)
                .map(Mutex::new),
        })
    }

    /// `run --clock realtime --speed V`: the page may change the world's speed up to `V`.
    pub fn with_realtime(mut self, cfg: &Config, speed: f64) -> Hub {
        self.realtime = Some(speed);
        self.world_json = world_json(cfg, self.mode, Some(speed));
        self
    }

    /// The world as JSON for the page (`/api/world`): mode, arena, regions, obstacles.
    pub fn world_json(&self) -> &str {
        &self.world_json
    }

    /// Whether a paused run can go one step at a time (`sim`, a lockstep fleet).
    pub fn steppable(&self) -> bool {
        match self.mode {
            Mode::Sim => true,
            Mode::Run => self.realtime.is_none(),
            Mode::Replay => false,
        }
    }

    /// Dynamic worlds: the regions and obstacles at time `t` (s) as JSON; `None` for a
    /// world whose geometry never changes (the page draws `world_json`'s).
    pub fn geometry_json(&self, t: f64) -> Option<String> {
        let mut replay = self
            .geometry
            .as_ref()?
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        let g = replay.at(t);
        let xy = |v: swarm_controller::Vec2| [v.x, v.y];
        Some(
            serde_json::json!({
                "time": t,
                "nest": xy(g.nest.centre),
                "food": xy(g.food.centre),
                "obstacles": g
                    .obstacles
                    .iter()
                    .map(|o| o.pts.iter().map(|&p| xy(p)).collect::<Vec<_>>())
                    .collect::<Vec<_>>(),
            })
            .to_string(),
        )
    }

    /// Is a page connected?
    pub fn watching(&self) -> bool {
        self.frames.receiver_count() > 0
    }

    /// A new page's receiver of frames.
    pub fn subscribe(&self) -> tokio::sync::watch::Receiver<Frame> {
        self.frames.subscribe()
    }

    fn pace(&self) -> std::sync::MutexGuard<'_, Pace> {
        self.pace.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Would a frame published now reach a page: one watches, took the last frame, and the
    /// frame-rate limit allows it?
    pub fn wants_frame(&self) -> bool {
        if !self.watching() {
            return false;
        }
        let s = self.pace();
        s.taken >= s.seq && s.published.is_none_or(|t| t.elapsed() >= self.min_interval)
    }

    /// Block until [`Hub::wants_frame`] or no page watches any more.
    pub fn wait_until_wanted(&self) {
        while self.watching() && !self.wants_frame() {
            let s = self.pace();
            let wait = match s.published {
                Some(t) if s.taken >= s.seq => self.min_interval.saturating_sub(t.elapsed()),
                _ => Duration::from_millis(50),
            };
            let _ = self
                .cv
                .wait_timeout(s, wait.max(Duration::from_micros(100)));
        }
    }

    /// Block until a page is open (`--view-wait page`), or `stop` is set.
    pub fn wait_for_page(&self, stop: &dyn Fn() -> bool) {
        while !self.watching() && !stop() {
            let s = self.pace();
            let _ = self.cv.wait_timeout(s, Duration::from_millis(50));
        }
    }

    /// Publish a frame (replacing one no page has taken yet); one with [`FLAG_FINISHED`] is
    /// the run's last.
    pub fn publish(&self, frame: Vec<u8>) {
        let last = frame
            .get(swarm_engine::view_frame::FLAGS_OFFSET..swarm_engine::view_frame::FLAGS_OFFSET + 4)
            .is_some_and(|f| u32::from_le_bytes([f[0], f[1], f[2], f[3]]) & FLAG_FINISHED != 0);
        let mut s = self.pace();
        s.seq += 1;
        if last {
            s.last = s.seq;
        }
        s.published = Some(Instant::now());
        self.frames.send_replace(Some((s.seq, Bytes::from(frame))));
        drop(s);
        self.cv.notify_all();
    }

    /// A page has taken (sent, or drawn and acked) frame `seq`.
    pub fn mark_taken(&self, seq: u64) {
        let mut s = self.pace();
        s.taken = s.taken.max(seq);
        drop(s);
        self.cv.notify_all();
    }

    /// The sequence number of the latest frame.
    pub fn seq(&self) -> u64 {
        self.pace().seq
    }

    /// Wait up to `timeout` for a frame newer than `seq`.
    pub fn wait_for_newer(&self, seq: u64, timeout: Duration) {
        let s = self.pace();
        let _ = self.cv.wait_timeout_while(s, timeout, |s| s.seq <= seq);
    }

    /// The run has ended: wait (at most [`LINGER`]) until an open page has taken the last
    /// frame, so that it shows the run's end before the server goes away (`run`: the
    /// world-server's last frame may still be on its way).
    pub fn linger(&self) {
        let t0 = Instant::now();
        let mut s = self.pace();
        while self.watching() && t0.elapsed() < LINGER && (s.last == 0 || s.taken < s.last) {
            s = self
                .cv
                .wait_timeout(s, Duration::from_millis(20))
                .map(|(g, _)| g)
                .unwrap_or_else(|e| e.into_inner().0);
        }
    }

    /// Whether the run's last frame has been published.
    pub fn finished(&self) -> bool {
        self.pace().last != 0
    }

    /// The latest [`ViewRequest`] of a page, and how many requests came so far.
    pub fn request(&self) -> (ViewRequest, u64) {
        *self.request.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A page's new request (what it shows).
    pub fn set_request(&self, r: ViewRequest) {
        let mut g = self.request.lock().unwrap_or_else(|e| e.into_inner());
        g.0 = r;
        g.1 += 1;
        drop(g);
        self.cv.notify_all();
    }

    /// Add trip times (s, in order) to the run's history.
    pub fn add_trips(&self, times: &[f32]) {
        if !times.is_empty() {
            self.trips
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .extend_from_slice(times);
        }
    }

    /// Trips recorded so far.
    pub fn trip_count(&self) -> usize {
        self.trips.lock().unwrap_or_else(|e| e.into_inner()).len()
    }

    /// The trips plot: trips completed by each of `bins + 1` times evenly spaced from 0 to
    /// `until` (s), as JSON `{"t": [...], "trips": [...], "total": N}`.
    pub fn trips_json(&self, bins: usize, until: f64) -> String {
        let trips = self.trips.lock().unwrap_or_else(|e| e.into_inner());
        let bins = bins.clamp(1, 2000);
        let until = if until.is_finite() && until > 0.0 {
            until
        } else {
            0.0
        };
        let ts: Vec<f64> = (0..=bins).map(|k| until * k as f64 / bins as f64).collect();
        let counts: Vec<usize> = ts
            .iter()
            .map(|&t| trips.partition_point(|&x| (x as f64) <= t + 1e-9))
            .collect();
        serde_json::json!({"t": ts, "trips": counts, "total": trips.len()}).to_string()
    }

    /// `run`: robot `id`'s liveness as the supervisor knows it (`LIVE_ALIVE` clears it);
    /// an open page sees it at once.
    pub fn set_override(&self, id: u32, live: u8) {
        let mut o = self.overrides.lock().unwrap_or_else(|e| e.into_inner());
        o.retain(|(i, _)| *i != id);
        if live != swarm_engine::view_frame::LIVE_ALIVE {
            o.push((id, live));
        }
        drop(o);
        if self.watching() {
            self.republish();
        }
    }

    /// `run`: the liveness overrides `(id, code)` the supervisor set.
    pub fn overrides(&self) -> Vec<(u32, u8)> {
        self.overrides
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// The current pacing.
    pub fn pacing(&self) -> Pacing {
        *self.pacing.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A single step the page asked for, if any (taken: it is made once).
    pub fn take_step(&self) -> bool {
        self.steps
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |s| s.checked_sub(1))
            .is_ok()
    }

    /// `run`: the world-server connected its end of the view link.
    pub fn set_link(&self, link: UnixStream) {
        *self.link.lock().unwrap_or_else(|e| e.into_inner()) = Some(link);
    }

    /// `run`: write a request to the world-server (see `swarm_fleet::view_link`).
    pub fn send_link(&self, msg: &[u8]) -> std::result::Result<(), String> {
        use std::io::Write;
        match &mut *self.link.lock().unwrap_or_else(|e| e.into_inner()) {
            Some(l) => l
                .write_all(msg)
                .map_err(|e| format!("the world-server is gone: {e}")),
            None => Err("the world-server has not connected its view link yet".into()),
        }
    }

    fn forward(&self, c: Control) -> std::result::Result<(), String> {
        match &self.controls {
            Some(tx) => tx.send(c).map_err(|_| "the run has ended".to_string()),
            None => Err("no control channel".into()),
        }
    }

    /// Apply a page's command; `Err` is the reason it cannot be done here.
    pub fn control(&self, c: Control) -> std::result::Result<(), String> {
        if self.finished() {
            return Err("the run has ended".into());
        }
        match (c, self.mode) {
            (_, Mode::Replay) => Err("a replay takes no commands".into()),
            (Control::Step, _) if !self.steppable() => Err(
                "a realtime fleet cannot go one step at a time: its robots keep their own time"
                    .into(),
            ),
            (Control::Step, _) if !self.paused.load(Ordering::SeqCst) => {
                Err("step: pause the run first".into())
            }
            (Control::Step, Mode::Sim) => {
                self.steps.fetch_add(1, Ordering::SeqCst);
                self.cv.notify_all();
                Ok(())
            }
            (Control::Speed(p), Mode::Sim) => {
                *self.pacing.lock().unwrap_or_else(|e| e.into_inner()) = p;
                Ok(())
            }
            (Control::Speed(p), Mode::Run) => self.realtime_speed(p),
            (Control::Pause(p), Mode::Sim) => {
                self.paused.store(p, Ordering::SeqCst);
                self.cv.notify_all();
                Ok(())
            }
            (Control::Pause(p), Mode::Run) => {
                self.paused.store(p, Ordering::SeqCst);
                self.forward(c)
            }
            (_, Mode::Run) => self.forward(c),
            (_, Mode::Sim) => Err("killing, pausing and respawning robots needs `run`".into()),
        }
    }

    fn realtime_speed(&self, p: Pacing) -> std::result::Result<(), String> {
        let Some(top) = self.realtime else {
            return Err("changing the speed of a fleet needs --clock realtime".into());
        };
        match p {
            Pacing::Speed(v) if v <= top * (1.0 + 1e-9) => {
                let mut msg = vec![swarm_ipc::view_link::SPEED];
                msg.extend_from_slice(&v.to_le_bytes());
                self.send_link(&msg)
            }
            Pacing::Speed(v) => Err(format!(
                "speed {v}: at most the run's --speed {top} (the robots' timers keep it)"
            )),
            _ => Err("a realtime fleet's speed is a number".into()),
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
fn world_json(cfg: &Config, mode: Mode, realtime_speed: Option<f64>) -> String {
    serde_json::json!({
        "realtime_speed": realtime_speed,
        // the slowest speed the page may ask for (its menu leaves out slower entries)
        "min_speed": swarm_engine::config::limits::MIN_SPEED,
        "mode": mode.name(),
        "name": cfg.world.name,
        "size": cfg.world.size,
        "nest": cfg.world.nest,
        "food": cfg.world.food,
        // a tour's further regions R_2, R_3 (the first waypoint is the food)
        "waypoints": cfg.world.waypoints.iter().skip(1).collect::<Vec<_>>(),
        "region_radius": cfg.world.region_radius,
        // the geometry changes during the run (`[[events]]`): the page asks /api/geometry
        "dynamic": !cfg.events.is_empty(),
        "obstacles": cfg.world.obstacles,
        "range": cfg.radio.range,
        "agents": cfg.swarm.agents,
        "legs": cfg.controller.legs,
        "tau": cfg.run.tau,
        "duration": cfg.run.duration,
        // a lockstep run can go one step at a time while paused
        "steppable": match mode {
            Mode::Sim => true,
            Mode::Run => realtime_speed.is_none(),
            Mode::Replay => false,
        },
    })
    .to_string()
}

/// The rule of [`VIEW_FPS_RANGE`].
fn check_fps(fps: f64) -> Result<()> {
    if !VIEW_FPS_RANGE.contains(&fps) {
        bail!(
            "--view-fps must be a number of frames per second in [{}, {}], got {fps:?}",
            VIEW_FPS_RANGE.start(),
            VIEW_FPS_RANGE.end()
        );
    }
    Ok(())
}

/// Parse and check `--view ADDR` (loopback unless `--view-public`) and `--view-fps`.
pub fn parse_addr(args: &ViewArgs) -> Result<Option<SocketAddr>> {
    let Some(a) = &args.view else {
        return Ok(None);
    };
    check_fps(args.view_fps)?;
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

/// The `sim --view` observer: at the start, wait for a page (`--view-wait page`); after
/// each step, publish a frame if a page wants one, wait while paused (stepping when asked),
/// pace the run as asked; after the last step, publish the last frame and let an open page
/// take it.
pub struct SimObserver {
    hub: Arc<Hub>,
    wait: bool,
    t0: Instant,
    /// (wall, simulated) time when pacing last changed or the run resumed.
    anchor: Option<(Instant, f64)>,
    last_pacing: Pacing,
    enc: FrameEncoder,
    /// Trips of the run state already in the hub's history.
    trips: usize,
    times: Vec<f32>,
    /// The page's request count when the last paused frame went out.
    asked_at: u64,
    /// No frame before this (the [`VIEW_BUDGET`]).
    next_frame: Option<Instant>,
    /// Frames built, and the time it took.
    built: (u64, Duration),
}

impl SimObserver {
    /// An observer publishing to `hub`; `wait`: the first step waits for a page.
    pub fn new(hub: Arc<Hub>, wait: bool) -> SimObserver {
        SimObserver {
            hub,
            wait,
            t0: Instant::now(),
            anchor: None,
            last_pacing: Pacing::Page,
            enc: FrameEncoder::default(),
            trips: 0,
            times: Vec::new(),
            asked_at: 0,
            next_frame: None,
            built: (0, Duration::ZERO),
        }
    }

    fn publish(&mut self, ls: &Lockstep, flags: u32) {
        let (pace, speed) = self.hub.pacing().flags_and_speed();
        let mut head = head_of(ls, &Counters::default(), self.t0.elapsed().as_secs_f64());
        head.flags = flags | pace | FLAG_STEPPABLE;
        head.speed = speed;
        let (req, _) = self.hub.request();
        let mut buf = Vec::new();
        let t = Instant::now();
        encode_lockstep(ls, &mut self.enc, head, &req, &[], &mut buf);
        let took = t.elapsed();
        self.next_frame = Some(t + took.div_f64(VIEW_BUDGET));
        self.built.0 += 1;
        self.built.1 += took;
        self.hub.publish(buf);
    }

    /// Within the [`VIEW_BUDGET`], may a frame be built now?
    fn in_budget(&self) -> bool {
        self.next_frame.is_none_or(|t| Instant::now() >= t)
    }

    /// The run state's new trips go into the hub's history (the page's plot).
    fn sync_trips(&mut self, ls: &Lockstep) {
        let all = &ls.rs.trips;
        if all.len() > self.trips {
            self.times.clear();
            self.times
                .extend(all[self.trips..].iter().map(|t| t.time_s as f32));
            self.hub.add_trips(&self.times);
            self.trips = all.len();
        }
    }

    /// While the page keeps the run paused: frames for it (what it shows may change) until
    /// it resumes, or asks for one step (`true`: make it, then come back paused).
    fn hold(&mut self, ls: &Lockstep) -> bool {
        let hub = self.hub.clone();
        let mut drawn = false;
        while hub.paused.load(Ordering::SeqCst) {
            if hub.take_step() {
                return true;
            }
            let (_, asked) = hub.request();
            if hub.wants_frame() && (!drawn || asked != self.asked_at) {
                self.asked_at = asked;
                self.publish(ls, FLAG_PAUSED);
                drawn = true;
            }
            let s = hub.pace();
            let _ = hub.cv.wait_timeout(s, Duration::from_millis(20));
        }
        false
    }

    /// Called at the start and after every step of the run: publish, wait while paused,
    /// pace.
    pub fn after_step(&mut self, ls: &Lockstep) {
        let hub = self.hub.clone();
        self.sync_trips(ls);
        if ls.rs.step == 0 {
            if self.wait && !hub.watching() {
                eprintln!("view: the run starts when a page opens (--view-wait no: at once)");
                hub.wait_for_page(&|| false);
                // its first frame is the one it asks for (at most a second's wait)
                let t = Instant::now();
                while hub.request().1 == 0 && hub.watching() && t.elapsed() < Duration::from_secs(1)
                {
                    std::thread::sleep(Duration::from_millis(5));
                }
            }
            self.t0 = Instant::now();
        }
        let last = ls.rs.step >= ls.rs.steps;
        if last {
            // the run's end: its last frame, whatever the pacing
            self.publish(ls, FLAG_FINISHED);
            let wall = self.t0.elapsed().as_secs_f64();
            eprintln!(
                "view: built {} frames in {:.3} s ({:.1} % of the run's {wall:.1} s)",
                self.built.0,
                self.built.1.as_secs_f64(),
                100.0 * self.built.1.as_secs_f64() / wall.max(1e-9)
            );
            hub.linger();
            return;
        }
        let paused = hub.paused.load(Ordering::SeqCst);
        if paused && !ls.records_hearing() {
            // one step more before the pause, keeping what every agent hears (the scans of
            // a running run keep only the inspected robot's): any robot a person clicks in
            // the paused run shows what it heard
            ls.record_hearing(true);
            return;
        }
        if !paused && ls.records_hearing() {
            ls.record_hearing(false);
        }
        if paused && self.hold(ls) {
            // one step, then paused again: the page sees each one
            self.anchor = None;
            return;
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
                    self.publish(ls, 0);
                }
            }
            Pacing::Max => {
                if hub.wants_frame() && self.in_budget() {
                    self.publish(ls, 0);
                }
            }
            Pacing::Speed(v) => {
                let (w0, s0) = *self.anchor.get_or_insert((Instant::now(), ls.time()));
                let due = w0 + Duration::from_secs_f64(((ls.time() - s0) / v).max(0.0));
                let now = Instant::now();
                if due > now {
                    std::thread::sleep(due - now);
                }
                if hub.wants_frame() && self.in_budget() {
                    self.publish(ls, 0);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn symmetric() -> Config {
        Config::from_toml_str(
            &std::fs::read_to_string(
                swarm_engine::config::workspace_configs_dir().join("symmetric.toml"),
            )
            .expect("the symmetric config"),
            "symmetric.toml",
            &[],
        )
        .expect("a valid config")
    }

    fn hub() -> Hub {
        Hub::new(&symmetric(), Mode::Sim, Pacing::Max, 1000.0, None).expect("a hub")
    }

    #[test]
    fn a_page_that_lags_gets_the_latest_frame_and_the_rest_are_dropped() {
        let h = hub();
        assert!(!h.watching(), "nobody watches before a page connects");
        assert!(!h.wants_frame(), "no page: no frame is built");
        let mut page = h.subscribe();
        assert!(h.watching());
        for k in 0..3u8 {
            h.publish(vec![k]);
        }
        let (seq, f) = page.borrow_and_update().clone().expect("a frame");
        assert_eq!(
            (seq, &f[..]),
            (3, &[2u8][..]),
            "only the latest frame is kept"
        );
        assert!(!h.wants_frame(), "the page has not taken the frame yet");
        h.mark_taken(seq);
        std::thread::sleep(Duration::from_millis(2));
        assert!(h.wants_frame(), "the page took the last frame");
        h.publish(vec![9]);
        assert!(!h.wants_frame(), "the page has not taken the new frame yet");
        assert!(page.has_changed().expect("the hub lives"));
        drop(page);
        assert!(!h.watching(), "the page went away");
        h.wait_until_wanted(); // returns at once: nobody to wait for
    }

    #[test]
    fn a_dynamic_world_serves_its_geometry_at_the_frames_time() {
        let mut toml = std::fs::read_to_string(
            swarm_engine::config::workspace_configs_dir().join("symmetric.toml"),
        )
        .expect("the symmetric config");
        toml.push_str("\n[[events]]\nat = 10.0\nkind = \"move_food\"\nto = [1.0, 0.8]\n");
        let cfg = Config::from_toml_str(&toml, "moving.toml", &[]).expect("a valid config");
        let h = Hub::new(&cfg, Mode::Sim, Pacing::Max, 1000.0, None).expect("a hub");
        assert!(h.world_json().contains("\"dynamic\":true"));
        let at = |t: f64| -> serde_json::Value {
            serde_json::from_str(&h.geometry_json(t).expect("dynamic")).expect("JSON")
        };
        assert_eq!(at(5.0)["food"], serde_json::json!([1.0, 0.0]));
        assert_eq!(at(12.0)["food"], serde_json::json!([1.0, 0.8]));
        assert_eq!(
            at(3.0)["food"],
            serde_json::json!([1.0, 0.0]),
            "back in time"
        );
        assert_eq!(at(12.0)["obstacles"].as_array().map(Vec::len), Some(1));
        // a static world has none: the page keeps /api/world's
        assert!(hub().geometry_json(5.0).is_none());
        assert!(hub().world_json().contains("\"dynamic\":false"));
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
        for fps in [0.0, 1e-300, 1e6, f64::NAN] {
            let a = ViewArgs {
                view_fps: fps,
                ..args("127.0.0.1:0", false)
            };
            let e = parse_addr(&a).expect_err("refused");
            assert!(e.to_string().contains("--view-fps"), "{fps}: {e}");
        }
    }

    #[test]
    fn view_speeds_outside_the_stated_range_are_refused() {
        assert_eq!(Pacing::parse("10000").ok(), Some(Pacing::Speed(1e4)));
        assert_eq!(Pacing::parse("0.001").ok(), Some(Pacing::Speed(1e-3)));
        for bad in ["1e308", "1e-300", "0", "-1", "inf", "NaN", "fast"] {
            let e = Pacing::parse(bad).expect_err(bad);
            assert!(e.to_string().starts_with(&format!("speed {bad}: ")), "{e}");
        }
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

    #[test]
    fn a_realtime_fleet_takes_speeds_up_to_its_launch_speed_only() {
        let cfg = symmetric();
        let lockstep = Hub::new(&cfg, Mode::Run, Pacing::Max, 30.0, None).expect("a hub");
        let e = lockstep
            .control(Control::Speed(Pacing::Speed(1.0)))
            .expect_err("a lockstep fleet has no speed");
        assert!(e.contains("--clock realtime"), "{e}");
        let h = Hub::new(&cfg, Mode::Run, Pacing::Max, 30.0, None)
            .expect("a hub")
            .with_realtime(&cfg, 4.0);
        assert!(h.world_json().contains("\"realtime_speed\":4.0"));
        let e = h
            .control(Control::Speed(Pacing::Speed(8.0)))
            .expect_err("faster than the robots' timers");
        assert!(e.contains("at most"), "{e}");
        assert!(h.control(Control::Speed(Pacing::Max)).is_err());
        let (a, mut b) = UnixStream::pair().expect("a socket pair");
        h.set_link(a);
        assert_eq!(h.control(Control::Speed(Pacing::Speed(2.0))), Ok(()));
        let mut msg = [0u8; 9];
        std::io::Read::read_exact(&mut b, &mut msg).expect("the request");
        assert_eq!(msg[0], swarm_ipc::view_link::SPEED);
        assert_eq!(
            f64::from_le_bytes(msg[1..].try_into().expect("8 bytes")),
            2.0
        );
    }
}
