//! The live view in a real browser, used as a person uses it: headless Chromium driven over
//! the DevTools protocol (`browser.rs`) opens the page of a running `sim --view`, `run
//! --view` or `view RUN_DIR` and clicks, turns the wheel, drags, presses keys, reloads and
//! takes screenshots; the tests check what the page then shows and what the run did.
//! Requests without the token are refused; nothing of the run or of the browser is left
//! behind.
//!
//! Each test runs one swarm and one browser and walks through what a person would do with
//! it (the runs and browsers are the expensive part; CI time is precious).

use crate::browser::Browser;
use serde_json::Value;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Child, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use swarm_engine::view_frame::{
    FrameRobot, LIVE_ALIVE, STATE_BEACON, STATE_F1, STATE_F2, STATE_UNRELEASED,
};
use swarm_tests::{leftovers, orchestrator, Scratch};

const F1: [u8; 3] = [40, 170, 40];
const F2: [u8; 3] = [235, 185, 0];
const OBSTACLE: [u8; 3] = [150, 150, 150];

/// The tests that measure a pace or a frame rate take turns (each runs a swarm and a
/// browser on the machine's two cores).
static TIMED: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn timed() -> std::sync::MutexGuard<'static, ()> {
    TIMED.lock().unwrap_or_else(|e| e.into_inner())
}

fn tmp(name: &str) -> Scratch {
    Scratch::created("swarm-view-test", name)
}

/// A child process killed and reaped on drop.
struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Proc {
    /// SIGINT, as Ctrl-C: the run stops and cleans up.
    fn interrupt(&mut self) {
        unsafe {
            libc::kill(self.0.id() as i32, libc::SIGINT);
        }
    }
    fn alive(&mut self) -> bool {
        matches!(self.0.try_wait(), Ok(None))
    }
}

/// Spawn `orchestrator ARGS` and wait for the view's URL on its stderr: the process, the
/// URL, its address and token.
fn spawn_view(args: &[&str]) -> (Proc, String, String, String) {
    spawn_view_with(args, &[])
}

/// [`spawn_view`] with environment variables `envs`.
fn spawn_view_with(args: &[&str], envs: &[(&str, &str)]) -> (Proc, String, String, String) {
    let mut child = orchestrator()
        .args(args)
        .envs(envs.iter().copied())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("orchestrator starts");
    let err = child.stderr.take().expect("stderr");
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(err).lines().map_while(Result::ok) {
            if let Some(url) = line.strip_prefix("view: http") {
                let _ = tx.send(format!("http{url}"));
            }
        }
    });
    let p = Proc(child);
    let url = rx
        .recv_timeout(Duration::from_secs(120))
        .expect("the orchestrator prints the view's URL");
    let rest = url.strip_prefix("http://").expect("an http URL");
    let (addr, q) = rest.split_once("/?token=").expect("URL with a token");
    (p, url.clone(), addr.to_string(), q.to_string())
}

/// One HTTP request: (status, body).
fn http(addr: &str, method: &str, path: &str) -> (u16, Vec<u8>) {
    let mut s = TcpStream::connect(addr).expect("connect to the view");
    s.set_read_timeout(Some(Duration::from_secs(10))).ok();
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Length: 0\r\n\r\n"
    )
    .expect("send");
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).expect("read the response");
    let end = buf
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("headers end");
    let head = String::from_utf8_lossy(&buf[..end]).to_string();
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .expect("status");
    (status, buf[end + 4..].to_vec())
}

/// Open the view's WebSocket (`/api/live`) with `token`: `Ok` when the server takes it,
/// `Err(status)` when it refuses the upgrade.
fn live_socket(addr: &str, token: &str) -> Result<(), u16> {
    let s = TcpStream::connect(addr).expect("connect to the view");
    s.set_read_timeout(Some(Duration::from_secs(10))).ok();
    match tungstenite::client(format!("ws://{addr}/api/live?token={token}"), s) {
        Ok(_) => Ok(()),
        Err(tungstenite::HandshakeError::Failure(tungstenite::Error::Http(r))) => {
            Err(r.status().as_u16())
        }
        Err(e) => panic!("the WebSocket handshake failed: {e}"),
    }
}

/// A decoded screenshot.
struct Image {
    w: u32,
    h: u32,
    rgb: Vec<[u8; 3]>,
}

impl Image {
    fn load(p: &Path) -> Image {
        let dec = png::Decoder::new(std::io::BufReader::new(
            std::fs::File::open(p).expect("the screenshot exists"),
        ));
        let mut rd = dec.read_info().expect("a PNG");
        let mut buf = vec![0; rd.output_buffer_size()];
        let info = rd.next_frame(&mut buf).expect("a frame");
        let ch = info.color_type.samples();
        let rgb = buf[..info.buffer_size()]
            .chunks(ch)
            .map(|c| [c[0], c[1], c[2]])
            .collect();
        Image {
            w: info.width,
            h: info.height,
            rgb,
        }
    }
    fn at(&self, x: f64, y: f64) -> [u8; 3] {
        let (x, y) = (x.floor() as u32, y.floor() as u32);
        assert!(
            x < self.w && y < self.h,
            "pixel {x},{y} outside the screenshot"
        );
        self.rgb[(y * self.w + x) as usize]
    }
}

fn near(a: [u8; 3], b: [u8; 3]) -> bool {
    a.iter()
        .zip(b)
        .all(|(x, y)| (*x as i32 - y as i32).abs() <= 24)
}

/// The page's robots `[id, x, y, state, live, Σω, |v|]` of the frame it shows.
fn page_robots(b: &mut Browser) -> Vec<FrameRobot> {
    let v = b.eval("swarmView.robots()");
    v.as_array()
        .expect("robots")
        .iter()
        .map(|r| FrameRobot {
            id: r[0].as_u64().unwrap_or(0) as u32,
            x: r[1].as_f64().unwrap_or(0.0) as f32,
            y: r[2].as_f64().unwrap_or(0.0) as f32,
            state: r[3].as_u64().unwrap_or(0) as u8,
            live: r[4].as_u64().unwrap_or(0) as u8,
            w_sum: r[5].as_f64().unwrap_or(0.0) as f32,
            ..FrameRobot::default()
        })
        .collect()
}

/// Where the page draws world point (`x`, `y`), in viewport pixels.
fn on_screen(b: &mut Browser, x: f64, y: f64) -> (f64, f64) {
    let p = b.eval(&format!("swarmView.toScreen({x}, {y})"));
    (p[0].as_f64().expect("x"), p[1].as_f64().expect("y"))
}

/// The screenshot shows the page's robots in their state's colour where they are (at least
/// 80 %: robots overlap), the obstacle grey at `obstacle`, and the arena white.
fn check_drawn(b: &mut Browser, dir: &Path, name: &str, obstacle: [f64; 2]) {
    let robots = page_robots(b);
    let shown: Vec<(FrameRobot, (f64, f64))> = robots
        .into_iter()
        .filter(|r| r.state != STATE_UNRELEASED && r.live == LIVE_ALIVE)
        .map(|r| {
            let p = on_screen(b, r.x as f64, r.y as f64);
            (r, p)
        })
        .collect();
    let o = on_screen(b, obstacle[0], obstacle[1]);
    let shot = shot(b, dir, name);
    let img = Image::load(&shot);
    assert!(shown.len() > 5, "too few robots to check: {}", shown.len());
    let ok = shown
        .iter()
        .filter(|(r, (x, y))| {
            let c = img.at(*x, *y);
            match r.state {
                STATE_BEACON => c.iter().all(|&v| v < 60),
                STATE_F1 => near(c, F1),
                STATE_F2 => near(c, F2),
                _ => false,
            }
        })
        .count();
    assert!(
        ok * 10 >= shown.len() * 8,
        "only {ok} of {} robots drawn in their colour where they are ({})",
        shown.len(),
        shot.display()
    );
    let c = img.at(o.0, o.1);
    assert!(near(c, OBSTACLE), "obstacle centre is {c:?}, not grey");
}

/// Wait until the process ends on its own (at most `secs`).
fn wait_exit(p: &mut Proc, secs: u64) -> std::process::ExitStatus {
    let t0 = Instant::now();
    loop {
        if let Ok(Some(st)) = p.0.try_wait() {
            return st;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(secs),
            "the run did not end within {secs} s"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A screenshot of the page into `dir/name.png`, also copied into `$SWARM_VIEW_SHOTS` when
/// that is set (to look at what the tests saw).
fn shot(b: &mut Browser, dir: &Path, name: &str) -> std::path::PathBuf {
    let p = dir.join(format!("{name}.png"));
    b.screenshot(&p);
    if let Some(keep) = std::env::var_os("SWARM_VIEW_SHOTS") {
        let keep = Path::new(&keep);
        let _ = std::fs::create_dir_all(keep);
        let _ = std::fs::copy(&p, keep.join(format!("{name}.png")));
    }
    p
}

fn num(v: &Value) -> f64 {
    v.as_f64()
        .or_else(|| v.as_str().and_then(|s| s.parse().ok()))
        .unwrap_or(f64::NAN)
}

/// `sim --view` waits for its first page, so the page sees the run from its start; at its
/// end the page shows the last frame (the run's full duration), says the run finished and
/// turns its controls off; a click or key after the end raises no error in the page; the
/// favicon is served; no page data without the token.
#[test]
fn sim_view_waits_for_its_first_page_and_shows_the_end_with_its_controls_off() {
    let (mut p, url, addr, token) = spawn_view(&[
        "sim",
        "configs/symmetric.toml",
        "--agents",
        "21",
        "--duration",
        "400",
        "--view",
        "127.0.0.1:0",
        "--view-speed",
        "400",
    ]);
    // no token, no data, no frames and no control
    assert_eq!(http(&addr, "GET", "/api/world").0, 403);
    assert_eq!(live_socket(&addr, "wrong").err(), Some(403));
    assert_eq!(http(&addr, "POST", "/api/control?cmd=pause").0, 403);
    assert_eq!(http(&addr, "GET", "/api/trips?until=1").0, 403);
    let (st, icon) = http(&addr, "GET", "/favicon.ico");
    assert_eq!(st, 200, "the favicon is served");
    assert!(String::from_utf8_lossy(&icon).contains("<svg"));
    // nobody watches yet: the run waits (without a page it would go at full speed, done
    // in well under 0.1 s)
    std::thread::sleep(Duration::from_millis(700));
    assert!(p.alive(), "the run did not wait for a page");
    let t0 = Instant::now();
    let mut b = Browser::start("sim-end", 1000, 700);
    eprintln!("browser up in {:?}", t0.elapsed());
    b.open(&url);
    b.wait_for(
        "swarmView.state().firstTime !== null",
        30,
        "the page gets frames",
    );
    let first = num(&b.eval("swarmView.state().firstTime"));
    assert_eq!(first, 0.0, "the page saw the run from its start");
    b.wait_for(
        "swarmView.state().status === 'finished'",
        60,
        "the page says the run finished",
    );
    assert_eq!(b.text("time"), "400.0", "the last frame is shown");
    let banner = b.text("banner");
    assert!(banner.contains("run finished at 400.0 s"), "{banner}");
    for id in ["pause", "step", "speed"] {
        assert_eq!(
            b.eval(&format!("document.getElementById('{id}').disabled")),
            Value::Bool(true),
            "#{id} is off after the end"
        );
    }
    // the trips plot holds the run's whole history up to its end
    b.wait_for(
        "Number(document.getElementById('plot').dataset.until) === 400",
        10,
        "the trips plot reaches the end",
    );
    let total = num(&b.eval("document.getElementById('plot').dataset.total"));
    assert_eq!(
        total.to_string(),
        b.text("trips"),
        "the plot's trips are the run's"
    );
    let st = wait_exit(&mut p, 30);
    assert!(st.success(), "the run failed: {st}");
    // the server is gone: a click and a key do nothing wrong
    b.click_id("pause");
    b.key(" ");
    b.key("ArrowRight");
    std::thread::sleep(Duration::from_millis(300));
    let errors = b.errors();
    assert!(errors.is_empty(), "errors in the page: {errors:?}");
    assert_eq!(b.eval("document.body.dataset.state"), "finished");
    shot(&mut b, &tmp("sim-end"), "sim-end");
    let _ = token;
}

/// The page's number in `#id` ("123.4×" → 123.4; NaN when it shows no number).
fn shown(b: &mut Browser, id: &str) -> f64 {
    b.text(id)
        .trim_end_matches('×')
        .trim()
        .parse()
        .unwrap_or(f64::NAN)
}

/// Choose `value` in the page's `<select id>` as a person does (the change event).
fn choose(b: &mut Browser, id: &str, value: &str) {
    b.eval(&format!(
        "(() => {{ const s = document.getElementById('{id}'); s.value = '{value}'; \
         s.dispatchEvent(new Event('change')); }})()"
    ));
}

/// A sim paced at 100×: space pauses it (the real-time factor says so, time stands
/// still), → and the step button each make exactly one step, space resumes; after a reload
/// the real-time factor is the current pace, not an average over the pause, and the trips
/// plot shows the run's whole history; the speed row follows the menu (full speed, 10×).
#[test]
fn a_sim_pauses_steps_and_resumes_from_keys_and_buttons_and_its_figures_follow() {
    let (_p, url, _addr, _token) = spawn_view(&[
        "sim",
        "configs/symmetric.toml",
        "--duration",
        "100000",
        "--view",
        "127.0.0.1:0",
        "--view-speed",
        "100",
    ]);
    let mut b = Browser::start("sim-keys", 1000, 700);
    b.open(&url);
    b.wait_for(
        "Number(document.body.dataset.time) >= 150",
        60,
        "the run goes (trips start at ~116 s)",
    );
    b.wait_for(
        "Number.isFinite(parseFloat(document.getElementById('rtf').textContent))",
        10,
        "a real-time factor",
    );
    let rtf = shown(&mut b, "rtf");
    assert!(
        (70.0..=130.0).contains(&rtf),
        "real-time factor {rtf} at 100×"
    );
    assert_eq!(b.text("speed-now"), "100×");
    b.key(" ");
    b.wait_for(PAUSED_SHOWN, 10, "space pauses the run");
    b.wait_for(
        "document.getElementById('rtf').textContent === 'paused'",
        5,
        "the real-time factor says paused",
    );
    let t_paused = shown(&mut b, "time");
    std::thread::sleep(Duration::from_millis(1200));
    assert_eq!(shown(&mut b, "time"), t_paused, "time stands still");
    b.key("ArrowRight");
    b.wait_for(
        &format!("Number(document.body.dataset.time) === {}", t_paused + 1.0),
        10,
        "→ makes one step",
    );
    b.click_id("step");
    b.wait_for(
        &format!("Number(document.body.dataset.time) === {}", t_paused + 2.0),
        10,
        "the step button makes one step",
    );
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(
        shown(&mut b, "time"),
        t_paused + 2.0,
        "one step each, no more"
    );
    b.key(" ");
    b.wait_for(
        "swarmView.state().status === 'running'",
        10,
        "space resumes",
    );
    // a reload: the page's figures come from the run, not from what the page saw
    b.reload();
    b.wait_for(
        "Number.isFinite(parseFloat(document.getElementById('rtf').textContent))",
        10,
        "a real-time factor after the reload",
    );
    let rtf = shown(&mut b, "rtf");
    assert!(
        (70.0..=130.0).contains(&rtf),
        "real-time factor {rtf} after a reload (the pace is 100×; an average over the \
         1.2 s pause would be far lower)"
    );
    b.wait_for(
        "Number(document.getElementById('plot').dataset.points) > 1",
        10,
        "the trips plot after the reload",
    );
    let (total, last, until) = (
        num(&b.eval("document.getElementById('plot').dataset.total")),
        num(&b.eval("document.getElementById('plot').dataset.last")),
        num(&b.eval("document.getElementById('plot').dataset.until")),
    );
    assert!(
        total > 0.0 && last > 0.0 && until > t_paused,
        "the plot holds the trips from the start: {total} trips, {last} by {until} s"
    );
    // the speed row follows the menu
    choose(&mut b, "speed", "max");
    b.wait_for(
        "document.getElementById('speed-now').textContent === 'full speed'",
        10,
        "the speed row says full speed",
    );
    choose(&mut b, "speed", "10");
    b.wait_for(
        "document.getElementById('speed-now').textContent === '10×'",
        10,
        "the speed row says 10×",
    );
    let errors = b.errors();
    assert!(errors.is_empty(), "errors in the page: {errors:?}");
}

/// A robot of the page's frame with no other within `clear` px on screen, of `state`;
/// its id and screen position.
fn lone_robot(b: &mut Browser, state: u8, clear: f64) -> (u32, (f64, f64)) {
    let robots = page_robots(b);
    let pos: Vec<(f64, f64)> = robots
        .iter()
        .map(|r| on_screen(b, r.x as f64, r.y as f64))
        .collect();
    let (vw, vh) = (
        num(&b.eval("innerWidth")) - 300.0,
        num(&b.eval("innerHeight")) - 60.0,
    );
    for (k, r) in robots.iter().enumerate() {
        let (x, y) = pos[k];
        if r.state != state || r.live != LIVE_ALIVE || x < 60.0 || y < 60.0 || x > vw || y > vh {
            continue;
        }
        let alone = pos
            .iter()
            .enumerate()
            .all(|(j, p)| j == k || ((p.0 - x).powi(2) + (p.1 - y).powi(2)).sqrt() > clear);
        if alone {
            return (r.id, (x, y));
        }
    }
    panic!("no robot in state {state} stands alone on the screen");
}

/// Files in `dir` ending in `ext` once the browser has finished writing one (at most 20 s).
fn downloaded(dir: &Path, ext: &str) -> Vec<u8> {
    let t0 = Instant::now();
    loop {
        let done = std::fs::read_dir(dir).ok().and_then(|rd| {
            rd.flatten()
                .map(|e| e.path())
                .find(|p| p.extension().is_some_and(|x| x == ext))
        });
        if let Some(p) = done {
            let bytes = std::fs::read(&p).unwrap_or_default();
            if !bytes.is_empty() {
                return bytes;
            }
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "no .{ext} file was saved"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Pixels of two same-size screenshots that differ, among `pts`.
fn changed(a: &Image, b: &Image, pts: &[(f64, f64)]) -> usize {
    pts.iter()
        .filter(|&&(x, y)| {
            let (p, q) = (a.at(x, y), b.at(x, y));
            p.iter()
                .zip(q)
                .any(|(u, v)| (*u as i32 - v as i32).abs() > 12)
        })
        .count()
}

/// A person's tour of a paused sim: the robots are drawn where they are; the wheel zooms
/// about the cursor (the drawn scale grows), a drag pans, + and − zoom, the reset button
/// shows the whole arena again; a click on a beacon inspects it (id, role, what it heard),
/// hovering a forager names it, follow keeps the robot in the middle; the pheromone layer
/// colours the arena around the beacons and nowhere far from them; a PNG and a WebM video
/// are saved; the page fits 800 × 600 and a phone's width; a wrong token shows only an
/// error.
#[test]
fn a_person_zooms_pans_inspects_follows_layers_and_records_a_sim() {
    let (_p, url, _addr, token) = spawn_view(&[
        "sim",
        "configs/symmetric.toml",
        "--duration",
        "100000",
        "--view",
        "127.0.0.1:0",
        "--view-speed",
        "100",
    ]);
    let dir = tmp("tour");
    let mut b = Browser::start("sim-tour", 1000, 700);
    b.open(&url);
    b.wait_for(
        "Number(document.body.dataset.time) >= 150",
        60,
        "the run goes",
    );
    b.key(" ");
    b.wait_for(PAUSED_SHOWN, 10, "paused");
    // the trips plot of a paused run reaches the paused frame's time
    b.wait_for(
        "Math.abs(Number(document.getElementById('plot').dataset.until) - swarmView.state().time) < 1e-6",
        10,
        "the trips plot reaches the paused time",
    );
    check_drawn(&mut b, &dir, "tour-drawn", [0.0, 0.0]);
    tour_zoom_and_pan(&mut b, &dir);
    tour_inspect_and_follow(&mut b, &dir);
    tour_heat(&mut b, &dir);
    tour_record(&mut b, &dir);
    tour_layouts(&mut b, &dir);
    tour_wrong_token(&mut b, &dir, &url, &token);
    let errors = b.errors();
    assert!(errors.is_empty(), "errors in the page: {errors:?}");
}

/// Zoom with the wheel about the cursor, pan with a drag, + and −, and the reset button.
fn tour_zoom_and_pan(b: &mut Browser, dir: &Path) {
    // the wheel zooms about the cursor
    let scale = |b: &mut Browser| num(&b.eval("swarmView.state().scale"));
    let s0 = scale(b);
    let nest = on_screen(b, -1.0, 0.0);
    b.wheel(nest.0, nest.1, -600.0);
    b.wait_for("swarmView.state().zoom > 2", 5, "the wheel zooms in");
    let s1 = scale(b);
    assert!(
        (2.2..=2.7).contains(&(s1 / s0)),
        "drawn scale {s0} → {s1} px/m"
    );
    let nest1 = on_screen(b, -1.0, 0.0);
    assert!(
        (nest1.0 - nest.0).abs() < 2.0 && (nest1.1 - nest.1).abs() < 2.0,
        "the point under the cursor stays: {nest:?} → {nest1:?}"
    );
    shot(b, dir, "tour-zoomed");
    // a drag pans by as much as the mouse moved
    let cx = num(&b.eval("swarmView.state().cx"));
    b.drag((400.0, 300.0), (500.0, 300.0));
    let cx1 = num(&b.eval("swarmView.state().cx"));
    assert!(
        ((cx - cx1) - 100.0 / s1).abs() < 0.02,
        "a 100 px drag moved the centre {cx} → {cx1} m at {s1} px/m"
    );
    b.key("+");
    assert!((scale(b) / s1 - 1.5).abs() < 0.01, "+ zooms in");
    b.key("-");
    assert!((scale(b) / s1 - 1.0).abs() < 0.01, "− zooms out");
    b.click_id("zoom-reset");
    assert_eq!(num(&b.eval("swarmView.state().zoom")), 1.0, "reset");
    assert!((scale(b) - s0).abs() < 1e-6);
}

/// Inspect a beacon with a click, name a forager by hovering it, follow the forager.
fn tour_inspect_and_follow(b: &mut Browser, dir: &Path) {
    // inspect: a click on a beacon
    let (beacon, at) = lone_robot(b, STATE_BEACON, 16.0);
    b.click(at.0, at.1);
    b.wait_for(
        &format!(
            "document.getElementById('inspect').dataset.id === '{beacon}' && \
             document.getElementById('inspect-body').textContent.includes('heard last step')"
        ),
        10,
        "the inspector shows the clicked beacon",
    );
    assert_eq!(b.text("inspect-title"), format!("robot {beacon}"));
    let body = b.text("inspect-body");
    assert!(
        body.starts_with("role beacon, state B")
            && body.contains("ω^F1")
            && body.contains("forager message(s)"),
        "{body}"
    );
    // hover: a forager is named
    let (forager, at) = lone_robot(b, STATE_F1, 16.0);
    b.hover(at.0, at.1);
    b.wait_for(
        "document.getElementById('tip').style.display === 'block'",
        5,
        "a tooltip",
    );
    let tip = b.text("tip");
    assert!(
        tip.starts_with(&format!("robot {forager}: forager F1")),
        "{tip}"
    );
    // follow the forager while the run goes: it stays in the middle
    b.click(at.0, at.1);
    b.wait_for(
        &format!(
            "document.getElementById('inspect').dataset.id === '{forager}' && \
             document.getElementById('inspect-body').textContent.includes('heard last step')"
        ),
        10,
        "the inspector shows the forager",
    );
    b.click_id("follow");
    b.key("+");
    b.key("+");
    for _ in 0..3 {
        b.key("ArrowRight");
        std::thread::sleep(Duration::from_millis(150));
    }
    b.wait_for(
        &format!(
            "(() => {{ const r = swarmView.robot({forager}), s = swarmView.state(); \
             return !!r && Math.abs(r.x - s.cx) < 1e-3 && Math.abs(r.y - s.cy) < 1e-3; }})()"
        ),
        10,
        "the followed robot is in the middle",
    );
    let mid = on_screen(b, 0.0, 0.0);
    let r = b.eval(&format!("swarmView.robot({forager})"));
    let rp = on_screen(b, num(&r["x"]), num(&r["y"]));
    let vw = num(&b.eval("document.getElementById('arena').clientWidth"));
    assert!(
        (rp.0 - vw / 2.0).abs() < 1.5,
        "followed robot at {rp:?} (arena centre {mid:?})"
    );
    shot(b, dir, "tour-follow");
    b.key("Escape");
    b.click_id("zoom-reset");
    b.wait_for(
        "swarmView.state().listed === 101",
        10,
        "a frame of the whole arena",
    );
}

/// The pheromone layer colours the arena around the beacons and nowhere far from them.
fn tour_heat(b: &mut Browser, dir: &Path) {
    // the pheromone layer: colour around the beacons, none far from them
    let robots = page_robots(b);
    let beacons: Vec<(f64, f64)> = robots
        .iter()
        .filter(|r| r.state == STATE_BEACON && r.live == LIVE_ALIVE)
        .map(|r| (r.x as f64, r.y as f64))
        .collect();
    let before = Image::load(&shot(b, dir, "tour-heat-off"));
    choose(b, "heat", "both");
    std::thread::sleep(Duration::from_millis(200));
    let after = Image::load(&shot(b, dir, "tour-heat-on"));
    let (mut close, mut far) = (Vec::new(), Vec::new());
    for k in 0..60 {
        for j in 0..50 {
            let (x, y) = (-1.45 + 2.9 * k as f64 / 59.0, -1.2 + 2.4 * j as f64 / 49.0);
            let d = beacons
                .iter()
                .map(|&(bx, by)| ((bx - x).powi(2) + (by - y).powi(2)).sqrt())
                .fold(f64::INFINITY, f64::min);
            let on_robot = robots
                .iter()
                .any(|r| ((r.x as f64 - x).powi(2) + (r.y as f64 - y).powi(2)).sqrt() < 0.04);
            if on_robot {
                continue;
            }
            let p = on_screen(b, x, y);
            if (0.08..0.2).contains(&d) {
                close.push(p);
            } else if d > 0.65 {
                far.push(p);
            }
        }
    }
    let (nc, nf) = (
        changed(&before, &after, &close),
        changed(&before, &after, &far),
    );
    assert!(
        nc * 10 >= close.len() * 7 && nf * 50 <= far.len().max(1),
        "heat layer changed {nc} of {} points near beacons, {nf} of {} far from them",
        close.len(),
        far.len()
    );
    choose(b, "heat", "off");
}

/// Save a PNG of the paused run, then record a WebM video of it going.
fn tour_record(b: &mut Browser, dir: &Path) {
    // record: a picture, then a video of the run going
    b.download_to(dir);
    b.click_id("png");
    let png = downloaded(dir, "png");
    assert!(
        png.starts_with(b"\x89PNG") && png.len() > 10_000,
        "{} bytes",
        png.len()
    );
    b.key(" ");
    // as a person would: the run goes again (the layout settles) before the next click
    b.wait_for(
        "swarmView.state().status === 'running'",
        10,
        "the run goes on",
    );
    b.click_id("rec");
    b.wait_for("swarmView.state().recording", 10, "the recording starts");
    // record until the page has drawn a second and a half of video (the recording's own
    // tick draws ten times a second) and the encoder has handed over some of it, however
    // slow the machine
    let d0 = num(&b.eval("swarmView.state().draws"));
    b.wait_for(
        &format!(
            "swarmView.state().draws >= {} && swarmView.state().recorded > 0",
            d0 + 15.0
        ),
        60,
        "the recording draws and encodes",
    );
    b.click_id("rec");
    b.wait_for(
        "!swarmView.state().recording && swarmView.state().videosSaved === 1",
        20,
        "the video is saved",
    );
    let webm = downloaded(dir, "webm");
    assert!(
        webm.starts_with(&[0x1A, 0x45, 0xDF, 0xA3]) && webm.len() > 2_000,
        "a WebM video of {} bytes",
        webm.len()
    );
    b.key(" ");
}

/// The page at 800 × 600 and at a phone's width: no scrollbar, the arena filling its place.
fn tour_layouts(b: &mut Browser, dir: &Path) {
    // the layout at 800 × 600 and at a phone's width
    let fits = |b: &mut Browser, w: f64, h: f64| {
        let v = b.eval(
            "[document.documentElement.scrollWidth, document.documentElement.scrollHeight, \
             document.getElementById('arena').getBoundingClientRect().width, \
             document.getElementById('arena').getBoundingClientRect().height, \
             document.getElementById('side').getBoundingClientRect().top, swarmView.state().scale]",
        );
        let [sw, sh, aw, ah, side_top, s] = [0, 1, 2, 3, 4, 5].map(|k| num(&v[k]));
        assert!(sw <= w, "{w}×{h}: the page is {sw} px wide");
        (sh, aw, ah, side_top, s)
    };
    b.viewport(800, 600, false);
    std::thread::sleep(Duration::from_millis(300));
    let (sh, aw, ah, _, s) = fits(b, 800.0, 600.0);
    assert!(sh <= 600.0, "800×600: {sh} px tall (a scrollbar)");
    assert!(
        aw >= 480.0 && ah >= 580.0 && 3.0 * s <= aw && 2.5 * s <= ah && 3.0 * s >= 0.9 * aw,
        "800×600: the arena fills its {aw}×{ah} px at {s} px/m"
    );
    shot(b, dir, "tour-800x600");
    b.viewport(390, 844, true);
    std::thread::sleep(Duration::from_millis(300));
    let (_, aw, ah, side_top, s) = fits(b, 390.0, 844.0);
    assert!(
        aw >= 389.0 && side_top >= ah - 1.0 && 3.0 * s >= 0.9 * aw,
        "phone: arena {aw}×{ah} px at {s} px/m, the panel under it at {side_top}"
    );
    shot(b, dir, "tour-phone");
}

/// A wrong token: only the error, no controls that cannot work.
fn tour_wrong_token(b: &mut Browser, dir: &Path, url: &str, token: &str) {
    // a wrong token: only the error, no controls that cannot work
    b.viewport(1000, 700, false);
    b.open(&url.replace(token, "wrong"));
    b.wait_for(
        "document.body.classList.contains('failed')",
        10,
        "the page shows the error",
    );
    assert!(
        b.text("error-title").contains("403"),
        "{}",
        b.text("error-title")
    );
    assert_eq!(
        b.eval("document.getElementById('pause').offsetParent === null && document.getElementById('arena').offsetParent === null"),
        Value::Bool(true),
        "no controls, no arena"
    );
    let (sw, sh) = (
        num(&b.eval("document.documentElement.scrollWidth")),
        num(&b.eval("document.documentElement.scrollHeight")),
    );
    assert!(sw <= 1000.0 && sh <= 700.0, "the error page is {sw}×{sh}");
    shot(b, dir, "tour-wrong-token");
}

/// Simulated seconds per wall second the page shows over `wall`.
fn pace(b: &mut Browser, wall: Duration) -> f64 {
    let t0 = num(&b.eval("Number(document.body.dataset.time)"));
    let w0 = Instant::now();
    std::thread::sleep(wall);
    let t1 = num(&b.eval("Number(document.body.dataset.time)"));
    (t1 - t0) / w0.elapsed().as_secs_f64()
}

/// The page says paused and shows the run's own paused frame, drawn.
const PAUSED_SHOWN: &str = "swarmView.state().status === 'paused' && \
     (swarmView.state().flags & 1) === 1 && swarmView.state().drawn";

/// Pause the run from the page (space) and wait until it shows paused.
fn pause(b: &mut Browser) {
    b.key(" ");
    b.wait_for(PAUSED_SHOWN, 10, "paused");
}

/// Resume the run from the page (space) and wait until it shows it running.
fn resume(b: &mut Browser) {
    b.key(" ");
    b.wait_for("swarmView.state().status === 'running'", 10, "running");
}

/// Click robot `id` of the paused page and wait for its inspector.
fn inspect(b: &mut Browser, id: u32) {
    let r = b.eval(&format!("swarmView.robot({id})"));
    let at = on_screen(b, num(&r["x"]), num(&r["y"]));
    b.click(at.0, at.1);
    b.wait_for(
        &format!(
            "document.getElementById('inspect').dataset.id === '{id}' && \
             document.getElementById('inspect-body').textContent.includes('heard last step')"
        ),
        10,
        "the inspector shows the clicked robot",
    );
}

/// A lockstep fleet in the page: a robot paused from its inspector is drawn paused and the
/// run goes on at its pace without it (nobody is counted dead); resumed, it is alive
/// again; a beacon killed from its inspector is drawn dead at once, together with the dead
/// counter, and without its arrows; the paused run makes one step per → or step click;
/// Ctrl-C ends it, the page says so, and nothing of the run is left behind.
#[test]
fn a_fleet_shows_a_kill_at_once_goes_on_without_a_paused_robot_and_steps_when_paused() {
    let _turn = timed();
    let out = tmp("fleet");
    let o = out.to_string_lossy().to_string();
    let (mut p, url, _addr, _token) = spawn_view(&[
        "run",
        "configs/symmetric.toml",
        "--agents",
        "12",
        "--duration",
        "100000",
        "--deadline-ms",
        "200",
        "--out",
        &o,
        "--view",
        "127.0.0.1:0",
    ]);
    let run = std::fs::read_to_string(out.join("run-id")).expect("run-id");
    let mut b = Browser::start("fleet", 1000, 700);
    b.open(&url);
    b.wait_for(
        "Number(document.body.dataset.time) >= 30",
        60,
        "the fleet steps",
    );
    let before = pace(&mut b, Duration::from_millis(1000));
    fleet_pause_one_robot(&mut b, before);
    let shots = tmp("fleet-shots");
    fleet_kill_a_beacon(&mut b, &shots);
    steps_one_at_a_time(&mut b);
    // Ctrl-C: the run ends, the page says so, nothing is left
    p.interrupt();
    wait_exit(&mut p, 60);
    b.wait_for(
        "['finished', 'lost'].includes(swarmView.state().status)",
        10,
        "the page says the run ended",
    );
    let (procs, files) = leftovers(run.trim());
    assert!(
        procs.is_empty() && files.is_empty(),
        "left behind: {procs:?} {files:?}"
    );
    // the run's own record: the killed beacon is its one death (the paused robot is none)
    let summary: Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("summary.json")).expect("summary.json"),
    )
    .expect("summary JSON");
    assert_eq!(summary[0]["counters"]["dead_agents"], 1, "{summary}");
    let errors = b.errors();
    assert!(errors.is_empty(), "errors in the page: {errors:?}");
}

/// Pause robot 3 from its inspector: drawn paused, the run goes on at its pace (`before`,
/// simulated s per wall s) without it, nobody counted dead; resume it: alive again.
fn fleet_pause_one_robot(b: &mut Browser, before: f64) {
    // pause robot 3 from its inspector
    pause(b);
    inspect(b, 3);
    b.click_on("#robot-controls button[data-cmd=freeze]");
    resume(b);
    b.wait_for(
        "swarmView.robot(3) && swarmView.robot(3).live === 1",
        10,
        "robot 3 drawn paused",
    );
    let during = pace(b, Duration::from_millis(1000));
    assert!(
        during >= 0.3 * before,
        "the run went {before:.0}× with robot 3, {during:.0}× with it paused"
    );
    assert!(
        b.text("dead").starts_with("0 /"),
        "dead: {}",
        b.text("dead")
    );
    assert!(
        b.text("inspect-body")
            .contains("paused: the run goes on without it"),
        "{}",
        b.text("inspect-body")
    );
    b.click_on("#robot-controls button[data-cmd=thaw]");
    b.wait_for(
        "swarmView.robot(3) && swarmView.robot(3).live === 0",
        10,
        "robot 3 alive again",
    );
}

/// Kill the beacon with the longest arrow from its inspector: drawn dead at once, with the
/// dead counter, and without its arrows.
fn fleet_kill_a_beacon(b: &mut Browser, dir: &Path) {
    // kill the beacon with the longest arrow: dead at once, counted, no arrows
    pause(b);
    let beacon = b.eval(
        "(() => { let best = -1, m = 0; for (const r of swarmView.robots()) \
         if (r[3] === 0 && r[4] === 0 && r[6] > m) { m = r[6]; best = r[0]; } return best; })()",
    );
    let beacon = beacon
        .as_i64()
        .filter(|&i| i >= 0)
        .expect("a beacon with arrows") as u32;
    inspect(b, beacon);
    resume(b);
    b.click_on("#robot-controls button[data-cmd=kill]");
    let t0 = Instant::now();
    loop {
        let v = b.eval(&format!(
            "[swarmView.robot({beacon}) ? swarmView.robot({beacon}).live : -1, \
             document.getElementById('dead').textContent]"
        ));
        let (live, dead) = (num(&v[0]), v[1].as_str().unwrap_or("").to_string());
        if live == 2.0 {
            assert!(
                dead.starts_with("1 /"),
                "drawn dead while the counter reads {dead}"
            );
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_millis(1500),
            "robot {beacon} not drawn dead 1.5 s after the kill (counter {dead})"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    pause(b);
    let r = b.eval(&format!("swarmView.robot({beacon})"));
    let (x, y) = (num(&r["x"]), num(&r["y"]));
    let v = [num(&r["v1"][0]), num(&r["v1"][1])];
    let from = on_screen(b, x, y);
    let img = Image::load(&shot(b, dir, "fleet-killed"));
    let m = v[0].hypot(v[1]);
    let dark = (8..24)
        .filter(|&k| {
            let (px, py) = (from.0 + v[0] / m * k as f64, from.1 - v[1] / m * k as f64);
            img.at(px, py).iter().all(|&c| c < 90)
        })
        .count();
    assert!(
        m > 0.0 && dark <= 4,
        "{dark} of 16 pixels along the dead beacon's v^F1 are dark: its arrow is drawn"
    );
}

/// A paused lockstep run makes one step per → and per click of the step button.
fn steps_one_at_a_time(b: &mut Browser) {
    // one step per → and per click of step
    let t = num(&b.eval("Number(document.body.dataset.time)"));
    b.key("ArrowRight");
    b.wait_for(
        &format!("Number(document.body.dataset.time) === {}", t + 1.0),
        10,
        "→ makes one step",
    );
    b.click_id("step");
    b.wait_for(
        &format!("Number(document.body.dataset.time) === {}", t + 2.0),
        10,
        "step makes one step",
    );
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(num(&b.eval("Number(document.body.dataset.time)")), t + 2.0);
}

/// A realtime fleet at 10× in the page: the real-time factor stays near 10× (it does not
/// flicker between the steps' ticks); a pause stops the world's clock (simulated time holds,
/// and after the resume it goes on from there instead of catching up the paused wall time);
/// the speed menu slows the world to 5× and the pace follows; faster than --speed or slower
/// than the speeds' range is refused.
#[test]
fn a_realtime_fleet_holds_its_clock_while_paused_and_follows_the_speed_menu() {
    let _turn = timed();
    let out = tmp("realtime");
    let o = out.to_string_lossy().to_string();
    let (mut p, url, addr, token) = spawn_view(&[
        "run",
        "configs/symmetric.toml",
        "--agents",
        "6",
        "--clock",
        "realtime",
        "--speed",
        "10",
        "--duration",
        "100000",
        "--out",
        &o,
        "--view",
        "127.0.0.1:0",
    ]);
    let run = std::fs::read_to_string(out.join("run-id")).expect("run-id");
    let ctl = |q: &str| http(&addr, "POST", &format!("/api/control?{q}")).0;
    assert_eq!(ctl("cmd=speed&value=2"), 403, "no token, no speed change");
    let mut b = Browser::start("realtime", 1000, 700);
    b.open(&url);
    b.wait_for(
        "Number.isFinite(parseFloat(document.getElementById('rtf').textContent))",
        60,
        "a real-time factor",
    );
    let mut seen = Vec::new();
    for _ in 0..6 {
        seen.push(shown(&mut b, "rtf"));
        std::thread::sleep(Duration::from_millis(200));
    }
    assert!(
        seen.iter().all(|r| (7.0..=13.0).contains(r)),
        "real-time factors shown at 10×: {seen:?}"
    );
    assert_eq!(b.text("speed-now"), "10×");
    pause(&mut b);
    let held = num(&b.eval("Number(document.body.dataset.time)"));
    std::thread::sleep(Duration::from_millis(1500));
    let still = num(&b.eval("Number(document.body.dataset.time)"));
    assert!(still - held <= 1.0, "paused, time went {held} → {still} s");
    resume(&mut b);
    let w = Instant::now();
    std::thread::sleep(Duration::from_millis(500));
    let after = num(&b.eval("Number(document.body.dataset.time)"));
    let due = 10.0 * w.elapsed().as_secs_f64() + 2.0;
    assert!(
        after - still <= due,
        "resumed after 1.5 s paused, time went {still} → {after} s in {:?} (a 10× clock \
         that kept going while paused would be 15 s ahead)",
        w.elapsed()
    );
    assert_eq!(
        ctl(&format!("token={token}&cmd=speed&value=20")),
        409,
        "faster than the robots' timers is refused"
    );
    assert_eq!(
        ctl(&format!("token={token}&cmd=speed&value=1e-300")),
        400,
        "slower than the speeds' range is refused"
    );
    choose(&mut b, "speed", "5");
    b.wait_for(
        "document.getElementById('speed-now').textContent === '5×'",
        10,
        "the speed row says 5×",
    );
    let slow = pace(&mut b, Duration::from_millis(1500));
    assert!(
        (3.0..=7.0).contains(&slow),
        "simulated s per wall s at 5×: {slow:.2}"
    );
    p.interrupt();
    wait_exit(&mut p, 60);
    let (procs, files) = leftovers(run.trim());
    assert!(
        procs.is_empty() && files.is_empty(),
        "left behind: {procs:?} {files:?}"
    );
    let errors = b.errors();
    assert!(errors.is_empty(), "errors in the page: {errors:?}");
}

/// The trace's rows of its last snapshot: (time, robots).
fn last_snapshot(trace: &Path) -> (String, Vec<(u32, f64, f64)>) {
    let text = std::fs::read_to_string(trace).expect("trace.csv");
    let rows: Vec<Vec<String>> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    let t_last = rows.last().expect("rows")[0].clone();
    let robots = rows
        .iter()
        .filter(|r| r[0] == t_last)
        .map(|r| {
            (
                r[1].parse().expect("agent"),
                r[3].parse().expect("x"),
                r[4].parse().expect("y"),
            )
        })
        .collect();
    (t_last, robots)
}

/// A replay of a finished run: it opens at its last snapshot, the run's end, with every
/// robot where the trace has it; play at the end starts again from the beginning; a jump
/// of the slider shows the trips plot of the whole history up to that snapshot; ← and →
/// step through the snapshots; a click on a robot inspects it from the trace.
#[test]
fn a_replay_restarts_from_its_end_and_plots_the_history_up_to_any_snapshot() {
    let dir = tmp("replay");
    let st = orchestrator()
        .args(["sim", "configs/symmetric.toml", "--duration", "200"])
        .args(["--trace-every", "20", "--out"])
        .arg(&*dir)
        .stdout(Stdio::null())
        .status()
        .expect("sim runs");
    assert!(st.success());
    let (t_last, rows) = last_snapshot(&dir.join("trace.csv"));
    assert_eq!(t_last, "200", "the trace's last snapshot is the run's end");
    let trips: Vec<f64> = std::fs::read_to_string(dir.join("trips.csv"))
        .expect("trips.csv")
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).expect("time").parse().expect("a time"))
        .collect();
    assert!(!trips.is_empty(), "the run made trips");
    let d = dir.to_string_lossy().to_string();
    let (_p, url, addr, _token) = spawn_view(&["view", &d, "--view", "127.0.0.1:0"]);
    assert_eq!(http(&addr, "GET", "/api/frame?index=0").0, 403);
    assert_eq!(live_socket(&addr, "").err(), Some(403));
    let mut b = Browser::start("replay", 1000, 700);
    b.open(&format!("{url}&index=last&paused=1"));
    b.wait_for(
        "document.getElementById('time').textContent === '200.0'",
        20,
        "the last snapshot",
    );
    let shown_robots = page_robots(&mut b);
    assert_eq!(shown_robots.len(), rows.len(), "every robot of the trace");
    for &(id, x, y) in &rows {
        let r = shown_robots
            .iter()
            .find(|r| r.id == id)
            .unwrap_or_else(|| panic!("robot {id} is not shown"));
        assert!(
            (r.x as f64 - x).abs() < 1e-3 && (r.y as f64 - y).abs() < 1e-3,
            "robot {id} at ({}, {}), the trace says ({x}, {y})",
            r.x,
            r.y
        );
    }
    check_drawn(&mut b, &dir, "replay-last", [0.0, 0.0]);
    b.wait_for(
        "Number(document.getElementById('plot').dataset.until) === 200",
        10,
        "the plot up to the end",
    );
    assert_eq!(
        num(&b.eval("document.getElementById('plot').dataset.last")),
        trips.len() as f64
    );
    // play at the end: from the beginning again
    b.click_id("play");
    b.wait_for(
        "document.body.dataset.playing === '1' && Number(document.body.dataset.time) < 100",
        10,
        "play at the end starts again from the beginning",
    );
    b.click_id("play");
    // a jump: the plot holds the history up to the snapshot, whatever was played before
    b.eval(
        "(() => { const s = document.getElementById('slider'); s.value = 8; \
         s.dispatchEvent(new Event('input')); })()",
    );
    b.wait_for(
        "document.getElementById('time').textContent === '160.0' && \
         Number(document.getElementById('plot').dataset.until) === 160",
        10,
        "the slider's snapshot and its plot",
    );
    let by_160 = trips.iter().filter(|&&t| t <= 160.0).count();
    assert_eq!(
        num(&b.eval("document.getElementById('plot').dataset.last")),
        by_160 as f64,
        "trips by 160 s"
    );
    assert!(num(&b.eval("document.getElementById('plot').dataset.points")) > 20.0);
    b.key("ArrowRight");
    b.wait_for(
        "document.getElementById('time').textContent === '180.0'",
        10,
        "→: the next snapshot",
    );
    b.key("ArrowLeft");
    b.key("ArrowLeft");
    b.wait_for(
        "document.getElementById('time').textContent === '140.0'",
        10,
        "←: the snapshots before",
    );
    let (id, at) = lone_robot(&mut b, STATE_F1, 16.0);
    b.click(at.0, at.1);
    b.wait_for(
        &format!(
            "document.getElementById('inspect').dataset.id === '{id}' && \
             document.getElementById('inspect-body').textContent.includes('trace keeps no radio')"
        ),
        10,
        "the inspector shows the robot from the trace",
    );
    assert!(b.text("inspect-body").starts_with("role forager, state F1"));
    shot(&mut b, &dir, "replay-inspect");
    let errors = b.errors();
    assert!(errors.is_empty(), "errors in the page: {errors:?}");
}

/// 100 000 agents (`configs/large-100k.toml`) in the page: a frame is a density raster
/// sized to the page, not 100 000 robots; the arena fits the window with the nest and the
/// food drawn large enough to see; while a person drags the view about, the page answers a
/// script within 100 ms (the median; none over 0.5 s: a loaded two-core machine
/// deschedules the browser now and then) and makes at least 20 animation frames a
/// second, drawing the drag's moves as they come (the test's mouse sends them more slowly
/// than a hand: at least 10 a second), and the run's frames keep being drawn; zoomed in on the nest, the robots there are drawn one by
/// one. The window is 3 s, not 20: what a frame costs the page depends on the raster (the
/// page's size), not on how long the run has gone, so 3 s of frames and drags show the
/// steady state (`view-bench --browser` measures 20 s). The engine runs on one core at 3×
/// real time, leaving the browser the other.
#[test]
fn a_100k_swarm_stays_responsive_in_the_page() {
    let _turn = timed();
    // the engine on one of the two cores, the browser on the other (a researcher's machine
    // has more than two)
    let (_p, url, _addr, _token) = spawn_view_with(
        &[
            "sim",
            "configs/large-100k.toml",
            "--duration",
            "100000",
            "--view",
            "127.0.0.1:0",
            "--view-speed",
            "3",
        ],
        &[("RAYON_NUM_THREADS", "1")],
    );
    let dir = tmp("large");
    let mut b = Browser::start("large", 1200, 800);
    b.open(&url);
    b.wait_for(
        "swarmView.state().frames >= 2",
        120,
        "frames of 100 000 robots",
    );
    let st = b.eval("swarmView.state()");
    assert_eq!(st["lod"], "raster", "{st}");
    let cells = num(&st["raster"][0]) * num(&st["raster"][1]);
    assert!(cells <= 400.0 * 300.0, "a raster of {cells} cells");
    let fit = b.eval(
        "(() => { const r = document.getElementById('arena').getBoundingClientRect(); \
         return [r.bottom, innerHeight, r.right, innerWidth, document.documentElement.scrollHeight]; })()",
    );
    assert!(
        num(&fit[0]) <= num(&fit[1]) && num(&fit[4]) <= num(&fit[1]),
        "the canvas fits the window: {fit}"
    );
    let world: Value = serde_json::from_str(
        b.eval("JSON.stringify({nest: world.nest, food: world.food, r: world.region_radius})")
            .as_str()
            .expect("JSON"),
    )
    .expect("the world");
    let img = Image::load(&shot(&mut b, &dir, "large-whole"));
    for (name, c, col) in [
        ("nest", &world["nest"], [220, 40, 40]),
        ("food", &world["food"], [40, 170, 40]),
    ] {
        let (x, y) = on_screen(&mut b, num(&c[0]), num(&c[1]));
        // the region's ring is at least 6 px out
        let ring = (5..=9).any(|d| {
            let p = img.at(x + d as f64, y);
            near(p, col)
        });
        assert!(ring, "the {name} is not drawn at a visible size");
    }
    // a person drags the view about for 3 s
    let s0 = b.eval("swarmView.state()");
    let t0 = Instant::now();
    let mut calls = Vec::new();
    let mut d = (30.0, 20.0);
    while t0.elapsed() < Duration::from_secs(3) {
        b.wiggle((500.0, 400.0), d, 121);
        d = (-d.0, -d.1);
        let e = Instant::now();
        b.eval("1");
        calls.push(e.elapsed());
    }
    calls.sort();
    let (median, worst) = (calls[calls.len() / 2], calls[calls.len() - 1]);
    let wall = t0.elapsed().as_secs_f64();
    let s1 = b.eval("swarmView.state()");
    let draws = (num(&s1["draws"]) - num(&s0["draws"])) / wall;
    let rafs = (num(&s1["rafs"]) - num(&s0["rafs"])) / wall;
    let frames = num(&s1["frames"]) - num(&s0["frames"]);
    eprintln!(
        "100k: {rafs:.1} animation frames/s, {draws:.1} draws/s, {frames} run frames in \
         {wall:.1} s, script calls {median:?} (median) to {worst:?}; page: {s1}"
    );
    assert!(
        median < Duration::from_millis(100) && worst < Duration::from_millis(500),
        "script calls took {median:?} (median) to {worst:?}"
    );
    assert!(
        rafs >= 20.0 && draws >= 10.0,
        "the page made {rafs:.1} animation frames a second and drew {draws:.1} of them"
    );
    assert!(
        frames >= 2.0,
        "{frames} of the run's frames drawn in {wall:.1} s"
    );
    shot(&mut b, &dir, "large-dragged");
    // zoomed in on the nest: robots one by one
    b.click_id("zoom-reset");
    let (x, y) = on_screen(&mut b, num(&world["nest"][0]), num(&world["nest"][1]));
    for _ in 0..3 {
        b.wheel(x, y, -800.0);
    }
    b.wait_for(
        "swarmView.state().lod === 'list' && swarmView.state().listed > 10",
        30,
        "the robots near the nest, one by one",
    );
    shot(&mut b, &dir, "large-nest");
    let errors = b.errors();
    assert!(errors.is_empty(), "errors in the page: {errors:?}");
}
