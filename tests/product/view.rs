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
    decode, Frame, FrameRobot, FLAG_PAUSED, LIVE_ALIVE, STATE_BEACON, STATE_F1, STATE_F2,
    STATE_UNRELEASED,
};
use swarm_tests::{leftovers, orchestrator, Scratch};

const F1: [u8; 3] = [40, 170, 40];
const F2: [u8; 3] = [235, 185, 0];
const OBSTACLE: [u8; 3] = [150, 150, 150];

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
    let mut child = orchestrator()
        .args(args)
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

/// A page stand-in: the view's WebSocket of pushed frames.
struct Live(tungstenite::WebSocket<TcpStream>);

impl Live {
    /// Open `/api/live` with `token`; `Err(status)` when the server refuses the upgrade.
    fn open(addr: &str, token: &str) -> Result<Live, u16> {
        let s = TcpStream::connect(addr).expect("connect to the view");
        s.set_read_timeout(Some(Duration::from_secs(10))).ok();
        match tungstenite::client(format!("ws://{addr}/api/live?token={token}"), s) {
            Ok((ws, _)) => Ok(Live(ws)),
            Err(tungstenite::HandshakeError::Failure(tungstenite::Error::Http(r))) => {
                Err(r.status().as_u16())
            }
            Err(e) => panic!("the WebSocket handshake failed: {e}"),
        }
    }

    /// The next frame the server pushes.
    fn next(&mut self) -> Frame {
        loop {
            match self.0.read().expect("a frame comes") {
                tungstenite::Message::Binary(b) => return decode(&b).expect("a well-formed frame"),
                tungstenite::Message::Close(_) => panic!("the view closed the connection"),
                _ => {}
            }
        }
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
        "200",
    ]);
    // no token, no data, no frames and no control
    assert_eq!(http(&addr, "GET", "/api/world").0, 403);
    assert_eq!(Live::open(&addr, "wrong").err(), Some(403));
    assert_eq!(http(&addr, "POST", "/api/control?cmd=pause").0, 403);
    assert_eq!(http(&addr, "GET", "/api/trips?until=1").0, 403);
    let (st, icon) = http(&addr, "GET", "/favicon.ico");
    assert_eq!(st, 200, "the favicon is served");
    assert!(String::from_utf8_lossy(&icon).contains("<svg"));
    // nobody watches yet: the run waits (its 400 s at 200× would take 2 s)
    std::thread::sleep(Duration::from_millis(2500));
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
    b.wait_for(
        "swarmView.state().status === 'paused'",
        10,
        "space pauses the run",
    );
    b.wait_for(
        "document.getElementById('rtf').textContent === 'paused'",
        5,
        "the real-time factor says paused",
    );
    let t_paused = shown(&mut b, "time");
    std::thread::sleep(Duration::from_millis(2000));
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
         2 s pause would be far lower)"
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
    b.wait_for("swarmView.state().status === 'paused'", 10, "paused");
    check_drawn(&mut b, &dir, "tour-drawn", [0.0, 0.0]);
    // the wheel zooms about the cursor
    let scale = |b: &mut Browser| num(&b.eval("swarmView.state().scale"));
    let s0 = scale(&mut b);
    let nest = on_screen(&mut b, -1.0, 0.0);
    b.wheel(nest.0, nest.1, -600.0);
    b.wait_for("swarmView.state().zoom > 2", 5, "the wheel zooms in");
    let s1 = scale(&mut b);
    assert!(
        (2.2..=2.7).contains(&(s1 / s0)),
        "drawn scale {s0} → {s1} px/m"
    );
    let nest1 = on_screen(&mut b, -1.0, 0.0);
    assert!(
        (nest1.0 - nest.0).abs() < 2.0 && (nest1.1 - nest.1).abs() < 2.0,
        "the point under the cursor stays: {nest:?} → {nest1:?}"
    );
    shot(&mut b, &dir, "tour-zoomed");
    // a drag pans by as much as the mouse moved
    let cx = num(&b.eval("swarmView.state().cx"));
    b.drag((400.0, 300.0), (500.0, 300.0));
    let cx1 = num(&b.eval("swarmView.state().cx"));
    assert!(
        ((cx - cx1) - 100.0 / s1).abs() < 0.02,
        "a 100 px drag moved the centre {cx} → {cx1} m at {s1} px/m"
    );
    b.key("+");
    assert!((scale(&mut b) / s1 - 1.5).abs() < 0.01, "+ zooms in");
    b.key("-");
    assert!((scale(&mut b) / s1 - 1.0).abs() < 0.01, "− zooms out");
    b.click_id("zoom-reset");
    assert_eq!(num(&b.eval("swarmView.state().zoom")), 1.0, "reset");
    assert!((scale(&mut b) - s0).abs() < 1e-6);
    // inspect: a click on a beacon
    let (beacon, at) = lone_robot(&mut b, STATE_BEACON, 16.0);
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
    let (forager, at) = lone_robot(&mut b, STATE_F1, 16.0);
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
    let mid = on_screen(&mut b, 0.0, 0.0);
    let r = b.eval(&format!("swarmView.robot({forager})"));
    let rp = on_screen(&mut b, num(&r["x"]), num(&r["y"]));
    let vw = num(&b.eval("document.getElementById('arena').clientWidth"));
    assert!(
        (rp.0 - vw / 2.0).abs() < 1.5,
        "followed robot at {rp:?} (arena centre {mid:?})"
    );
    shot(&mut b, &dir, "tour-follow");
    b.key("Escape");
    b.click_id("zoom-reset");
    b.wait_for(
        "swarmView.state().listed === 101",
        10,
        "a frame of the whole arena",
    );
    // the pheromone layer: colour around the beacons, none far from them
    let robots = page_robots(&mut b);
    let beacons: Vec<(f64, f64)> = robots
        .iter()
        .filter(|r| r.state == STATE_BEACON && r.live == LIVE_ALIVE)
        .map(|r| (r.x as f64, r.y as f64))
        .collect();
    let before = Image::load(&shot(&mut b, &dir, "tour-heat-off"));
    choose(&mut b, "heat", "both");
    std::thread::sleep(Duration::from_millis(200));
    let after = Image::load(&shot(&mut b, &dir, "tour-heat-on"));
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
            let p = on_screen(&mut b, x, y);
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
    choose(&mut b, "heat", "off");
    // record: a picture, then a video of the run going
    b.download_to(&dir);
    b.click_id("png");
    let png = downloaded(&dir, "png");
    assert!(
        png.starts_with(b"\x89PNG") && png.len() > 10_000,
        "{} bytes",
        png.len()
    );
    b.key(" ");
    b.click_id("rec");
    std::thread::sleep(Duration::from_millis(1500));
    b.click_id("rec");
    let webm = downloaded(&dir, "webm");
    assert!(
        webm.starts_with(&[0x1A, 0x45, 0xDF, 0xA3]) && webm.len() > 2_000,
        "a WebM video of {} bytes",
        webm.len()
    );
    b.key(" ");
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
    let (sh, aw, ah, _, s) = fits(&mut b, 800.0, 600.0);
    assert!(sh <= 600.0, "800×600: {sh} px tall (a scrollbar)");
    assert!(
        aw >= 480.0 && ah >= 580.0 && 3.0 * s <= aw && 2.5 * s <= ah && 3.0 * s >= 0.9 * aw,
        "800×600: the arena fills its {aw}×{ah} px at {s} px/m"
    );
    shot(&mut b, &dir, "tour-800x600");
    b.viewport(390, 844, true);
    std::thread::sleep(Duration::from_millis(300));
    let (_, aw, ah, side_top, s) = fits(&mut b, 390.0, 844.0);
    assert!(
        aw >= 389.0 && side_top >= ah - 1.0 && 3.0 * s >= 0.9 * aw,
        "phone: arena {aw}×{ah} px at {s} px/m, the panel under it at {side_top}"
    );
    shot(&mut b, &dir, "tour-phone");
    // a wrong token: only the error, no controls that cannot work
    b.viewport(1000, 700, false);
    b.open(&url.replace(&token, "wrong"));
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
    shot(&mut b, &dir, "tour-wrong-token");
    let errors = b.errors();
    assert!(errors.is_empty(), "errors in the page: {errors:?}");
}
