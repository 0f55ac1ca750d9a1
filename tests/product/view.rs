//! The live view in a real browser: headless Chromium opens the page of a running
//! `sim --view` and of `view RUN_DIR`, and the screenshot shows the robots and obstacles
//! where they are; killing a robot through the page's control call counts it dead in a
//! `run --view` fleet; requests without the token are refused.
//!
//! Chromium must be installed (`.ci/run` installs Debian's `chromium`): these tests fail,
//! they do not skip, without it.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use swarm_engine::view_frame::{
    decode, FrameHead, FrameRobot, FLAG_PAUSED, LIVE_ALIVE, LIVE_DEAD, STATE_BEACON, STATE_F1,
    STATE_F2, STATE_UNRELEASED,
};
use swarm_tests::{leftovers, orchestrator, root, Scratch};

const WINDOW: (u32, u32) = (900, 700);
const F1: [u8; 3] = [40, 170, 40];
const F2: [u8; 3] = [235, 185, 0];
const OBSTACLE: [u8; 3] = [150, 150, 150];

fn tmp(name: &str) -> Scratch {
    Scratch::created("swarm-view-test", name)
}

/// The Chromium binary, or a loud failure.
fn chromium() -> PathBuf {
    for c in ["chromium", "chromium-browser"] {
        if let Ok(o) = std::process::Command::new("sh")
            .args(["-c", &format!("command -v {c}")])
            .output()
        {
            let p = String::from_utf8_lossy(&o.stdout).trim().to_string();
            if o.status.success() && !p.is_empty() {
                return PathBuf::from(p);
            }
        }
    }
    panic!(
        "chromium is not installed: these browser tests need it \
         (`apt-get install -y chromium`; .ci/run installs it)"
    );
}

/// A child process killed and reaped on drop.
struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Spawn `orchestrator ARGS` and wait for the view's URL on its stderr.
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
            if let Some(url) = line.strip_prefix("view: ") {
                let _ = tx.send(url.to_string());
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
    fn next(&mut self) -> (FrameHead, Vec<FrameRobot>) {
        loop {
            match self.0.read().expect("a frame comes") {
                tungstenite::Message::Binary(b) => return decode(&b).expect("a well-formed frame"),
                tungstenite::Message::Close(_) => panic!("the view closed the connection"),
                _ => {}
            }
        }
    }
}

/// Run headless Chromium on `url` with `mode` (`--dump-dom` or `--screenshot=FILE`).
fn browse(url: &str, mode: &str) -> String {
    let out = std::process::Command::new(chromium())
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--hide-scrollbars",
            "--force-device-scale-factor=1",
            &format!("--window-size={},{}", WINDOW.0, WINDOW.1),
            "--virtual-time-budget=1500",
            mode,
            url,
        ])
        .output()
        .expect("chromium runs");
    assert!(
        out.status.success(),
        "chromium failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).to_string()
}

/// The text of element `id` and the value of attribute `attr` of element `attr_id`.
fn dom_text(dom: &str, id: &str) -> String {
    let at = dom
        .find(&format!("id=\"{id}\""))
        .unwrap_or_else(|| panic!("no #{id} in the page"));
    let rest = &dom[at..];
    let s = rest.find('>').expect(">") + 1;
    let e = rest[s..].find('<').expect("<");
    rest[s..s + e].to_string()
}

fn dom_attr(dom: &str, id: &str, attr: &str) -> String {
    let at = dom
        .find(&format!("id=\"{id}\""))
        .unwrap_or_else(|| panic!("no #{id} in the page"));
    let tag = &dom[dom[..at].rfind('<').expect("<")..];
    let tag = &tag[..tag.find('>').expect(">")];
    let k = tag
        .find(&format!("{attr}=\""))
        .unwrap_or_else(|| panic!("#{id} has no {attr}"))
        + attr.len()
        + 2;
    tag[k..k + tag[k..].find('"').expect("\"")].to_string()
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

/// Check the screenshot against the robots of a frame: robots drawn in their state's colour
/// where they are (at least 80 %: robots overlap), and the obstacle grey at its centre.
fn pixel_mismatch(
    img: &Image,
    scale: f64,
    size: [f64; 2],
    robots: &[FrameRobot],
    obstacle: [f64; 2],
) -> Option<String> {
    let px = |x: f64| (x + size[0] / 2.0) * scale;
    let py = |y: f64| (size[1] / 2.0 - y) * scale;
    let shown: Vec<&FrameRobot> = robots
        .iter()
        .filter(|r| r.state != STATE_UNRELEASED && r.live == LIVE_ALIVE)
        .collect();
    assert!(shown.len() > 5, "too few robots to check: {}", shown.len());
    let ok = shown
        .iter()
        .filter(|r| {
            let c = img.at(px(r.x as f64), py(r.y as f64));
            match r.state {
                STATE_BEACON => c.iter().all(|&v| v < 60),
                STATE_F1 => near(c, F1),
                STATE_F2 => near(c, F2),
                _ => false,
            }
        })
        .count();
    if ok * 10 < shown.len() * 8 {
        return Some(format!(
            "only {ok} of {} robots drawn in their colour where they are",
            shown.len()
        ));
    }
    let o = img.at(px(obstacle[0]), py(obstacle[1]));
    if !near(o, OBSTACLE) {
        return Some(format!("obstacle centre is {o:?}, not grey"));
    }
    // and the canvas is not one colour: the arena's corner is white
    let corner = img.at(px(-size[0] / 2.0) + 4.0, py(size[1] / 2.0) + 4.0);
    (!near(corner, [255, 255, 255])).then(|| format!("arena corner is {corner:?}, not white"))
}

/// Screenshot `page` into `shot` and check it with [`pixel_mismatch`]. Headless Chromium's
/// virtual time budget can end before a page on a loaded machine has drawn its first frame
/// (every robot then "missing"): such a shot is retaken, up to three shots in all; the
/// check itself is not relaxed.
fn check_screenshot(
    page: &str,
    shot: &Path,
    scale: f64,
    size: [f64; 2],
    robots: &[FrameRobot],
    obstacle: [f64; 2],
) {
    let mut last = String::new();
    for _ in 0..3 {
        browse(page, &format!("--screenshot={}", shot.display()));
        match pixel_mismatch(&Image::load(shot), scale, size, robots, obstacle) {
            None => return,
            Some(why) => last = why,
        }
    }
    panic!("{last} (in each of 3 screenshots)");
}

#[test]
fn a_running_sim_is_drawn_in_the_browser_with_every_robot() {
    let n = 41;
    let (_p, url, addr, token) = spawn_view(&[
        "sim",
        "configs/symmetric.toml",
        "--agents",
        &n.to_string(),
        "--duration",
        "100000",
        "--view",
        "127.0.0.1:0",
        "--view-speed",
        "40",
    ]);
    // no token, no data, no frames and no control
    assert_eq!(http(&addr, "GET", "/api/world").0, 403);
    assert_eq!(Live::open(&addr, "wrong").err(), Some(403));
    assert_eq!(Live::open(&addr, "").err(), Some(403));
    assert_eq!(http(&addr, "POST", "/api/control?cmd=pause").0, 403);
    // the page's speed has the range of --view-speed (1e308 was taken)
    for v in ["1e308", "1e-300", "0"] {
        let (st, body) = http(
            &addr,
            "POST",
            &format!("/api/control?token={token}&cmd=speed&value={v}"),
        );
        let body = String::from_utf8_lossy(&body);
        assert_eq!(st, 400, "speed {v}: {body}");
        assert!(body.contains("[0.001, 10000]"), "speed {v}: {body}");
    }
    // let every robot out of the nest, then pause the run where the page will draw it
    let mut live = Live::open(&addr, &token).expect("the view takes the token");
    let t0 = Instant::now();
    loop {
        let (h, _) = live.next();
        if h.time_s >= 40.0 {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the run does not advance"
        );
    }
    assert_eq!(
        http(
            &addr,
            "POST",
            &format!("/api/control?token={token}&cmd=pause")
        )
        .0,
        200
    );
    let robots = loop {
        let (h, r) = live.next();
        if h.flags & FLAG_PAUSED != 0 {
            assert_eq!(h.n, n);
            break r;
        }
    };
    drop(live);
    let page = url.clone();
    let dom = browse(&page, "--dump-dom");
    assert_eq!(
        dom_text(&dom, "robots"),
        n.to_string(),
        "robots the page reports"
    );
    let scale: f64 = dom_attr(&dom, "arena", "data-scale")
        .parse()
        .expect("scale");
    let dir = tmp("sim");
    let shot = dir.join("shot.png");
    check_screenshot(&page, &shot, scale, [3.0, 2.5], &robots, [0.0, 0.0]);
}

#[test]
fn a_finished_run_replays_in_the_browser() {
    let n = 31;
    let dir = tmp("replay");
    let st = orchestrator()
        .args(["sim", "configs/symmetric.toml", "--agents", &n.to_string()])
        .args(["--duration", "60", "--trace-every", "10", "--out"])
        .arg(&dir)
        .stdout(Stdio::null())
        .status()
        .expect("sim runs");
    assert!(st.success());
    // the last snapshot of the trace
    let text = std::fs::read_to_string(dir.join("trace.csv")).expect("trace.csv");
    let rows: Vec<Vec<String>> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    let t_last = rows.last().expect("rows")[0].clone();
    let robots: Vec<FrameRobot> = rows
        .iter()
        .filter(|r| r[0] == t_last)
        .map(|r| FrameRobot {
            x: r[3].parse().expect("x"),
            y: r[4].parse().expect("y"),
            state: match r[2].as_str() {
                "B" => STATE_BEACON,
                "F2" => STATE_F2,
                _ => STATE_F1,
            },
            live: LIVE_ALIVE,
            ..FrameRobot::default()
        })
        .collect();
    assert_eq!(robots.len(), n as usize, "every robot is out by the end");
    let d = dir.to_string_lossy().to_string();
    let (_p, url, addr, _token) = spawn_view(&["view", &d, "--view", "127.0.0.1:0"]);
    assert_eq!(http(&addr, "GET", "/api/frame?index=0").0, 403);
    assert_eq!(Live::open(&addr, "").err(), Some(403));
    let page = format!("{url}&index=last&paused=1");
    let dom = browse(&page, "--dump-dom");
    assert_eq!(
        dom_text(&dom, "robots"),
        n.to_string(),
        "robots the page reports"
    );
    assert_eq!(
        dom_text(&dom, "time"),
        format!("{:.1}", t_last.parse::<f64>().expect("t"))
    );
    let scale: f64 = dom_attr(&dom, "arena", "data-scale")
        .parse()
        .expect("scale");
    let shot = dir.join("shot.png");
    check_screenshot(&page, &shot, scale, [3.0, 2.5], &robots, [0.0, 0.0]);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Wait for a `run --json` fleet to end: it succeeded and left no process or file behind;
/// its summary (JSON).
fn finish_run(p: &mut Proc, out: &Path) -> serde_json::Value {
    let st = p.0.wait().expect("the run ends");
    assert!(st.success(), "the run failed");
    let mut json = String::new();
    p.0.stdout
        .take()
        .expect("stdout")
        .read_to_string(&mut json)
        .expect("summary");
    let run = std::fs::read_to_string(out.join("run-id")).expect("run-id");
    let (procs, files) = leftovers(run.trim());
    assert!(
        procs.is_empty() && files.is_empty(),
        "left behind: {procs:?} {files:?}"
    );
    serde_json::from_str(&json).expect("summary JSON")
}

#[test]
fn killing_a_robot_from_the_view_counts_it_dead_in_the_fleet() {
    let out = tmp("fleet");
    let o = out.to_string_lossy().to_string();
    let (mut p, _url, addr, token) = spawn_view(&[
        "run",
        "configs/symmetric.toml",
        "--agents",
        "6",
        "--duration",
        "3000",
        "--deadline-ms",
        "100",
        "--json",
        "--out",
        &o,
        "--view",
        "127.0.0.1:0",
    ]);
    // the fleet is stepping once frames come
    let mut live = Live::open(&addr, &token).expect("the view takes the token");
    assert_eq!(live.next().0.n, 6);
    // the page's calls: pause the whole run, kill robot 3, resume
    let ctl = |q: &str| http(&addr, "POST", &format!("/api/control?{q}")).0;
    assert_eq!(
        ctl("cmd=kill&id=3"),
        403,
        "a kill without the token is refused"
    );
    assert_eq!(ctl(&format!("token={token}&cmd=pause")), 200);
    assert_eq!(ctl(&format!("token={token}&cmd=kill&id=3")), 200);
    assert_eq!(ctl(&format!("token={token}&cmd=resume")), 200);
    // the page shows it dead
    let t0 = Instant::now();
    while live.next().1[3].live != LIVE_DEAD {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "robot 3 never shown dead"
        );
    }
    drop(live);
    let v = finish_run(&mut p, &out);
    assert_eq!(v[0]["counters"]["dead_agents"], 1, "summary: {v}");
    let _ = root();
    let _ = std::fs::remove_dir_all(&out);
}

/// Simulated seconds per wall second over frames reporting `speed`, `wall_s` seconds of the
/// world's clock long (first and last frame of the window).
fn rate_at(live: &mut Live, speed: f64, wall_s: f64) -> f64 {
    let t0 = Instant::now();
    let mut first: Option<FrameHead> = None;
    loop {
        let (h, _) = live.next();
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "no frames at speed {speed} (last: {h:?})"
        );
        if h.speed != speed {
            continue;
        }
        match first {
            None => first = Some(h),
            Some(f) if h.wall_s - f.wall_s >= wall_s => {
                return (h.time_s - f.time_s) / (h.wall_s - f.wall_s)
            }
            Some(_) => {}
        }
    }
}

#[test]
fn a_realtime_fleet_streams_frames_and_the_page_changes_its_speed() {
    let n = 4;
    let out = tmp("realtime");
    let o = out.to_string_lossy().to_string();
    let (mut p, _url, addr, token) = spawn_view(&[
        "run",
        "configs/symmetric.toml",
        "--agents",
        &n.to_string(),
        "--clock",
        "realtime",
        "--speed",
        "10",
        "--duration",
        "60",
        "--json",
        "--out",
        &o,
        "--view",
        "127.0.0.1:0",
    ]);
    assert_eq!(Live::open(&addr, "wrong").err(), Some(403));
    let ctl = |q: &str| http(&addr, "POST", &format!("/api/control?{q}")).0;
    assert_eq!(ctl("cmd=speed&value=2"), 403, "no token, no speed change");
    let mut live = Live::open(&addr, &token).expect("the view takes the token");
    let (h, robots) = live.next();
    assert_eq!((h.n, robots.len()), (n, n as usize), "robots in the frame");
    let fast = rate_at(&mut live, 10.0, 1.5);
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
    assert_eq!(ctl(&format!("token={token}&cmd=speed&value=2")), 200);
    // acknowledged: frames carry the new speed, and the world ticks at it (it never runs
    // ahead of its schedule; τ = 1 s steps over 3 wall s at 2× are 6 ± 1)
    let slow = rate_at(&mut live, 2.0, 3.0);
    assert!(
        slow <= 2.0 * 1.4 && fast > 2.0 * slow,
        "simulated s per wall s: {fast:.2} at 10×, {slow:.2} at 2×"
    );
    assert_eq!(ctl(&format!("token={token}&cmd=speed&value=10")), 200);
    drop(live);
    let v = finish_run(&mut p, &out);
    assert_eq!(v[0]["agents"], n, "summary: {v}");
    let fleet: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("fleet.json")).expect("fleet.json"))
            .expect("fleet JSON");
    assert_eq!(fleet["interrupted"], false, "the run went to its end");
    let _ = std::fs::remove_dir_all(&out);
}
