//! A headless Chromium driven over the DevTools protocol, as a person uses a page: real
//! mouse clicks, wheel turns, drags and key presses at screen coordinates, screenshots,
//! reloads, downloads. One browser per test; it is closed (and every process of it gone)
//! on drop.
//!
//! Chromium must be installed (`.ci/run` installs Debian's `chromium`): the tests that use
//! it fail, they do not skip, without it.

use serde_json::{json, Value};
use std::io::{BufRead, BufReader};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};
use swarm_tests::Scratch;

/// The Chromium binary, or a loud failure.
pub fn chromium() -> PathBuf {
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

/// A headless Chromium with one page, attached over the DevTools protocol.
pub struct Browser {
    child: Child,
    ws: tungstenite::WebSocket<TcpStream>,
    session: String,
    next: u64,
    /// Events that arrived while waiting for answers (`method`, `params`).
    events: Vec<(String, Value)>,
    /// The browser's profile folder (also what finds its processes).
    profile: Scratch,
}

impl Browser {
    /// Start Chromium with a `w` × `h` window and attach to its page.
    pub fn start(name: &str, w: u32, h: u32) -> Browser {
        let profile = Scratch::created("swarm-browser", name);
        let mut child = std::process::Command::new(chromium())
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--hide-scrollbars",
                "--mute-audio",
                "--no-first-run",
                "--no-default-browser-check",
                "--disable-extensions",
                "--disable-background-timer-throttling",
                "--disable-renderer-backgrounding",
                "--disable-backgrounding-occluded-windows",
                "--force-device-scale-factor=1",
                "--remote-debugging-port=0",
                &format!("--window-size={w},{h}"),
            ])
            .arg(format!("--user-data-dir={}", profile.display()))
            .arg("about:blank")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("chromium starts");
        let err = child.stderr.take().expect("stderr");
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                if let Some(url) = line.strip_prefix("DevTools listening on ") {
                    let _ = tx.send(url.trim().to_string());
                }
            }
        });
        let url = match rx.recv_timeout(Duration::from_secs(60)) {
            Ok(u) => u,
            Err(_) => {
                let _ = child.kill();
                let _ = child.wait();
                panic!("chromium did not print its DevTools address within 60 s");
            }
        };
        let hostport = url
            .strip_prefix("ws://")
            .and_then(|r| r.split('/').next())
            .expect("a ws:// DevTools address")
            .to_string();
        let s = TcpStream::connect(&hostport).expect("connect to the DevTools port");
        s.set_read_timeout(Some(Duration::from_secs(60))).ok();
        let (ws, _) = tungstenite::client(url.as_str(), s).expect("the DevTools WebSocket");
        let mut b = Browser {
            child,
            ws,
            session: String::new(),
            next: 0,
            events: Vec::new(),
            profile,
        };
        let targets = b.call_browser("Target.getTargets", json!({}));
        let page = targets["targetInfos"]
            .as_array()
            .and_then(|ts| ts.iter().find(|t| t["type"] == "page"))
            .map(|t| t["targetId"].clone())
            .expect("a page target");
        let att = b.call_browser(
            "Target.attachToTarget",
            json!({"targetId": page, "flatten": true}),
        );
        b.session = att["sessionId"].as_str().expect("a session").to_string();
        b.call("Page.enable", json!({}));
        b.call("Runtime.enable", json!({}));
        b.viewport(w, h, false);
        b
    }

    fn send(&mut self, method: &str, params: Value, session: bool) -> Value {
        self.next += 1;
        let id = self.next;
        let mut msg = json!({"id": id, "method": method, "params": params});
        if session {
            msg["sessionId"] = json!(self.session);
        }
        self.ws
            .send(tungstenite::Message::text(msg.to_string()))
            .expect("send to the browser");
        loop {
            let m = match self.ws.read() {
                Ok(tungstenite::Message::Text(t)) => t,
                Ok(_) => continue,
                Err(e) => panic!("{method}: the browser connection failed: {e}"),
            };
            let v: Value = serde_json::from_str(m.as_str()).expect("DevTools JSON");
            if v["id"] == json!(id) {
                if let Some(e) = v.get("error") {
                    panic!("{method}: {e}");
                }
                return v["result"].clone();
            }
            if let Some(ev) = v["method"].as_str() {
                self.events.push((ev.to_string(), v["params"].clone()));
            }
        }
    }

    /// A command to the browser itself.
    pub fn call_browser(&mut self, method: &str, params: Value) -> Value {
        self.send(method, params, false)
    }

    /// A command to the page.
    pub fn call(&mut self, method: &str, params: Value) -> Value {
        self.send(method, params, true)
    }

    /// Set the page's viewport (CSS pixels; `mobile`: a phone's).
    pub fn viewport(&mut self, w: u32, h: u32, mobile: bool) {
        self.call(
            "Emulation.setDeviceMetricsOverride",
            json!({"width": w, "height": h, "deviceScaleFactor": 1, "mobile": mobile}),
        );
    }

    /// Open `url` and wait for its load event.
    pub fn open(&mut self, url: &str) {
        self.call("Page.navigate", json!({"url": url}));
        self.wait_load();
    }

    /// Reload the page and wait for its load event.
    pub fn reload(&mut self) {
        self.call("Page.reload", json!({"ignoreCache": true}));
        self.wait_load();
    }

    fn wait_load(&mut self) {
        let t0 = Instant::now();
        self.events.retain(|(m, _)| m != "Page.loadEventFired");
        loop {
            if self.events.iter().any(|(m, _)| m == "Page.loadEventFired") {
                return;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(60),
                "the page did not load within 60 s"
            );
            // a cheap command lets the events in
            self.call("Runtime.evaluate", json!({"expression": "0"}));
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Evaluate `js` in the page (promises awaited) and return its value.
    pub fn eval(&mut self, js: &str) -> Value {
        let r = self.call(
            "Runtime.evaluate",
            json!({"expression": js, "awaitPromise": true, "returnByValue": true, "userGesture": true}),
        );
        if let Some(e) = r.get("exceptionDetails") {
            panic!("{js}: {e}");
        }
        r["result"]["value"].clone()
    }

    /// Evaluate `js` until it is true (every 50 ms, at most `secs` seconds); `what` names
    /// the awaited outcome in the failure, with `state` (a JS expression) evaluated then.
    pub fn wait_for(&mut self, js: &str, secs: u64, what: &str) {
        let t0 = Instant::now();
        loop {
            if self.eval(js) == json!(true) {
                return;
            }
            if t0.elapsed() > Duration::from_secs(secs) {
                let state = self.eval("JSON.stringify(window.swarmView ? swarmView.state() : document.body.innerText)");
                panic!("{what}: not within {secs} s ({js}); page: {state}");
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Text of the element `#id`.
    pub fn text(&mut self, id: &str) -> String {
        self.eval(&format!("document.getElementById('{id}').textContent"))
            .as_str()
            .unwrap_or_default()
            .to_string()
    }

    fn mouse(&mut self, kind: &str, x: f64, y: f64, buttons: u32) {
        let mut p = json!({"type": kind, "x": x, "y": y, "buttons": buttons});
        if kind != "mouseMoved" {
            p["button"] = json!("left");
            p["clickCount"] = json!(1);
        } else if buttons != 0 {
            p["button"] = json!("left");
        }
        self.call("Input.dispatchMouseEvent", p);
    }

    /// A left click at (`x`, `y`) (CSS pixels of the viewport).
    pub fn click(&mut self, x: f64, y: f64) {
        self.mouse("mouseMoved", x, y, 0);
        self.mouse("mousePressed", x, y, 1);
        self.mouse("mouseReleased", x, y, 0);
    }

    /// Click the centre of the element `#id`.
    pub fn click_id(&mut self, id: &str) {
        self.click_on(&format!("#{id}"));
    }

    /// Click the centre of the first element `selector` (CSS) names.
    pub fn click_on(&mut self, selector: &str) {
        let id = selector;
        let r = self.eval(&format!(
            "(() => {{ const e = document.querySelector({selector:?}); if (!e) return null; \
             e.scrollIntoView({{block: 'nearest'}}); const r = e.getBoundingClientRect(); \
             return [r.left + r.width / 2, r.top + r.height / 2, r.width * r.height]; }})()"
        ));
        let (x, y, area) = (
            r[0].as_f64()
                .unwrap_or_else(|| panic!("no #{id} in the page")),
            r[1].as_f64().unwrap_or(0.0),
            r[2].as_f64().unwrap_or(0.0),
        );
        assert!(area > 0.0, "{id} is not shown");
        self.click(x, y);
    }

    /// Move the mouse to (`x`, `y`) with no button pressed.
    pub fn hover(&mut self, x: f64, y: f64) {
        self.mouse("mouseMoved", x, y, 0);
    }

    /// Turn the mouse wheel at (`x`, `y`) by `dy` (negative: away from the user, zoom in).
    pub fn wheel(&mut self, x: f64, y: f64, dy: f64) {
        self.call(
            "Input.dispatchMouseEvent",
            json!({"type": "mouseWheel", "x": x, "y": y, "deltaX": 0, "deltaY": dy}),
        );
    }

    /// Drag with the left button from `a` to `b` in a few moves.
    pub fn drag(&mut self, a: (f64, f64), b: (f64, f64)) {
        self.mouse("mouseMoved", a.0, a.1, 0);
        self.mouse("mousePressed", a.0, a.1, 1);
        for k in 1..=5 {
            let f = k as f64 / 5.0;
            self.mouse(
                "mouseMoved",
                a.0 + (b.0 - a.0) * f,
                a.1 + (b.1 - a.1) * f,
                1,
            );
        }
        self.mouse("mouseReleased", b.0, b.1, 0);
    }

    /// Drag with the left button from `a` by `d` and back, `times` times, the moves sent
    /// without waiting for each answer (as fast as the page takes them, like a hand that
    /// keeps moving); returns how many moves went.
    pub fn wiggle(&mut self, a: (f64, f64), d: (f64, f64), times: usize) -> usize {
        let mut sent = Vec::new();
        let mut push = |b: &mut Browser, kind: &str, x: f64, y: f64, buttons: u32| {
            b.next += 1;
            let mut p = json!({"type": kind, "x": x, "y": y, "buttons": buttons, "button": "left"});
            if kind != "mouseMoved" {
                p["clickCount"] = json!(1);
            }
            let msg = json!({"id": b.next, "method": "Input.dispatchMouseEvent",
                "params": p, "sessionId": b.session});
            b.ws.send(tungstenite::Message::text(msg.to_string()))
                .expect("send to the browser");
            sent.push(b.next);
        };
        push(self, "mousePressed", a.0, a.1, 1);
        for k in 0..times {
            let f = if k % 2 == 0 { 1.0 } else { 0.0 };
            push(self, "mouseMoved", a.0 + d.0 * f, a.1 + d.1 * f, 1);
        }
        push(self, "mouseReleased", a.0, a.1, 0);
        let last = *sent.last().expect("moves");
        loop {
            let m = match self.ws.read() {
                Ok(tungstenite::Message::Text(t)) => t,
                Ok(_) => continue,
                Err(e) => panic!("the browser connection failed: {e}"),
            };
            let v: Value = serde_json::from_str(m.as_str()).expect("DevTools JSON");
            if let Some(ev) = v["method"].as_str() {
                self.events.push((ev.to_string(), v["params"].clone()));
            }
            if v["id"] == json!(last) {
                return times;
            }
        }
    }

    /// Press and release a key (`key` as in `KeyboardEvent.key`: " ", "ArrowRight", "+", …).
    pub fn key(&mut self, key: &str) {
        let (code, vk, text) = match key {
            " " => ("Space", 32, " "),
            "ArrowRight" => ("ArrowRight", 39, ""),
            "ArrowLeft" => ("ArrowLeft", 37, ""),
            "+" => ("Equal", 187, "+"),
            "-" => ("Minus", 189, "-"),
            "0" => ("Digit0", 48, "0"),
            "f" => ("KeyF", 70, "f"),
            "Escape" => ("Escape", 27, ""),
            k => panic!("no key code for {k:?}"),
        };
        let mut down = json!({"type": "keyDown", "key": key, "code": code,
            "windowsVirtualKeyCode": vk, "nativeVirtualKeyCode": vk});
        if !text.is_empty() {
            down["text"] = json!(text);
        }
        self.call("Input.dispatchKeyEvent", down);
        self.call(
            "Input.dispatchKeyEvent",
            json!({"type": "keyUp", "key": key, "code": code,
                "windowsVirtualKeyCode": vk, "nativeVirtualKeyCode": vk}),
        );
    }

    /// A screenshot of the viewport into `path` (PNG).
    pub fn screenshot(&mut self, path: &Path) {
        let r = self.call("Page.captureScreenshot", json!({"format": "png"}));
        let data = r["data"].as_str().expect("screenshot data");
        std::fs::write(path, base64_decode(data)).expect("write the screenshot");
    }

    /// Downloads go to `dir` from now on.
    pub fn download_to(&mut self, dir: &Path) {
        self.call_browser(
            "Browser.setDownloadBehavior",
            json!({"behavior": "allow", "downloadPath": dir.to_string_lossy(), "eventsEnabled": true}),
        );
    }

    /// Uncaught exceptions and console errors the page reported so far (their texts).
    pub fn errors(&mut self) -> Vec<String> {
        self.call("Runtime.evaluate", json!({"expression": "0"}));
        self.events
            .iter()
            .filter_map(|(m, p)| match m.as_str() {
                "Runtime.exceptionThrown" => Some(p["exceptionDetails"].to_string()),
                "Runtime.consoleAPICalled" if p["type"] == "error" => Some(p["args"].to_string()),
                _ => None,
            })
            .collect()
    }

    /// The pids of this browser's processes (its profile folder is on their command line).
    pub fn processes(&self) -> Vec<String> {
        swarm_tests::leftovers(&self.profile.to_string_lossy()).0
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        self.next += 1;
        let close = json!({"id": self.next, "method": "Browser.close", "params": {}});
        let _ = self.ws.send(tungstenite::Message::text(close.to_string()));
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(5) {
            if matches!(self.child.try_wait(), Ok(Some(_))) {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        // its helper processes follow the browser out; give them a moment
        let t0 = Instant::now();
        while !self.processes().is_empty() && t0.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

/// Standard base64 (the DevTools protocol's binary data).
pub fn base64_decode(s: &str) -> Vec<u8> {
    let val = |c: u8| -> Option<u32> {
        Some(match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            _ => return None,
        } as u32)
    };
    let mut out = Vec::with_capacity(s.len() * 3 / 4);
    let (mut acc, mut bits) = (0u32, 0u32);
    for c in s.bytes().filter_map(val) {
        acc = (acc << 6) | c;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
            acc &= (1 << bits) - 1;
        }
    }
    out
}
