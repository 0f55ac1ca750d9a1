//! The view's HTTP server: a few routes over HTTP/1.1 keep-alive, one thread per
//! connection (a page opens one or two). No framework: the routes are four, and the
//! orchestrator already has every dependency it needs.
//!
//! * `GET /`, `GET /page.js` — the page (no token needed: it carries no data).
//! * `GET /api/world?token=T` — the static world (JSON).
//! * `GET /api/frame?token=T&after=SEQ` — the next frame newer than SEQ (binary, sequence
//!   number in the `x-seq` header), waiting up to `wait` ms (default 1000); 204 when none
//!   came. Replay:
//!   `&index=I` — snapshot I.
//! * `POST /api/control?token=T&cmd=C[&id=I][&value=V]` — C: `pause`, `resume`, `kill`,
//!   `freeze`, `thaw`, `respawn`, `speed`.
//!
//! Every `/api` request without the run's token is refused with 403.

use super::{Control, Hub, Pacing};
use anyhow::{Context, Result};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::Arc;
use std::time::Duration;

const PAGE_HTML: &str = include_str!("page.html");
const PAGE_JS: &str = include_str!("page.js");

/// Bind `addr` and serve `hub` on background threads; returns the bound address.
pub fn start(hub: Arc<Hub>, addr: SocketAddr) -> Result<SocketAddr> {
    let listener = TcpListener::bind(addr).with_context(|| format!("--view: binding {addr}"))?;
    let local = listener.local_addr()?;
    std::thread::Builder::new()
        .name("view-accept".into())
        .spawn(move || {
            for conn in listener.incoming().flatten() {
                let hub = hub.clone();
                let _ = std::thread::Builder::new()
                    .name("view-conn".into())
                    .spawn(move || {
                        if let Err(e) = serve_conn(&hub, conn) {
                            tracing::debug!("view connection: {e}");
                        }
                    });
            }
        })
        .context("starting the view server thread")?;
    Ok(local)
}

/// A parsed request.
struct Request {
    close: bool,
    method: String,
    path: String,
    query: Vec<(String, String)>,
}

impl Request {
    fn param(&self, key: &str) -> Option<&str> {
        self.query
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }
}

/// The response: status, content type, extra headers, body.
type Response = (u16, &'static str, Vec<(String, String)>, Arc<Vec<u8>>);

fn text(status: u16, body: &str) -> Response {
    (
        status,
        "text/plain; charset=utf-8",
        Vec::new(),
        Arc::new(body.as_bytes().to_vec()),
    )
}

fn read_request(rd: &mut BufReader<TcpStream>) -> std::io::Result<Option<Request>> {
    let mut line = String::new();
    if rd.read_line(&mut line)? == 0 {
        return Ok(None);
    }
    let mut parts = line.split_whitespace();
    let method = parts.next().unwrap_or("").to_string();
    let target = parts.next().unwrap_or("/").to_string();
    let mut content_length = 0usize;
    let mut close = false;
    loop {
        let mut h = String::new();
        if rd.read_line(&mut h)? == 0 || h == "\r\n" || h == "\n" {
            break;
        }
        if let Some((k, v)) = h.split_once(':') {
            if k.trim().eq_ignore_ascii_case("content-length") {
                content_length = v.trim().parse().unwrap_or(0).min(1 << 16);
            }
            if k.trim().eq_ignore_ascii_case("connection") && v.trim().eq_ignore_ascii_case("close")
            {
                close = true;
            }
        }
    }
    if content_length > 0 {
        let mut body = vec![0u8; content_length];
        rd.read_exact(&mut body)?;
    }
    let (path, q) = target.split_once('?').unwrap_or((&target, ""));
    let query = q
        .split('&')
        .filter(|s| !s.is_empty())
        .map(|kv| {
            let (k, v) = kv.split_once('=').unwrap_or((kv, ""));
            (k.to_string(), v.to_string())
        })
        .collect();
    Ok(Some(Request {
        close,
        method,
        path: path.to_string(),
        query,
    }))
}

fn serve_conn(hub: &Hub, conn: TcpStream) -> std::io::Result<()> {
    conn.set_read_timeout(Some(Duration::from_secs(30)))?;
    let _ = conn.set_nodelay(true);
    let mut out = conn.try_clone()?;
    let mut rd = BufReader::new(conn);
    while let Some(req) = read_request(&mut rd)? {
        let (status, ctype, headers, body) = route(hub, &req);
        let reason = match status {
            200 => "OK",
            204 => "No Content",
            400 => "Bad Request",
            403 => "Forbidden",
            404 => "Not Found",
            _ => "Conflict",
        };
        let mut head = format!(
            "HTTP/1.1 {status} {reason}\r\ncontent-type: {ctype}\r\ncontent-length: {}\r\n\
             cache-control: no-store\r\n",
            body.len()
        );
        for (k, v) in headers {
            head.push_str(&format!("{k}: {v}\r\n"));
        }
        head.push_str("\r\n");
        out.write_all(head.as_bytes())?;
        out.write_all(&body)?;
        out.flush()?;
        if req.close {
            break;
        }
    }
    Ok(())
}

fn route(hub: &Hub, req: &Request) -> Response {
    match (req.method.as_str(), req.path.as_str()) {
        ("GET", "/") | ("GET", "/index.html") => (
            200,
            "text/html; charset=utf-8",
            Vec::new(),
            Arc::new(PAGE_HTML.as_bytes().to_vec()),
        ),
        ("GET", "/page.js") => (
            200,
            "text/javascript; charset=utf-8",
            Vec::new(),
            Arc::new(PAGE_JS.as_bytes().to_vec()),
        ),
        (_, p) if p.starts_with("/api/") => {
            if req.param("token") != Some(hub.token.as_str()) {
                return text(403, "missing or wrong token");
            }
            api(hub, req)
        }
        _ => text(404, "not found"),
    }
}

fn api(hub: &Hub, req: &Request) -> Response {
    match (req.method.as_str(), req.path.as_str()) {
        ("GET", "/api/world") => (
            200,
            "application/json",
            Vec::new(),
            Arc::new(hub.world_json().as_bytes().to_vec()),
        ),
        ("GET", "/api/frame") => {
            if let Some(i) = req.param("index") {
                let Ok(i) = i.parse::<usize>() else {
                    return text(400, "index: expected a number");
                };
                return match hub.replay.get(i) {
                    Some(f) => (
                        200,
                        "application/octet-stream",
                        vec![("x-seq".into(), i.to_string())],
                        f.clone(),
                    ),
                    None => text(404, "no such snapshot"),
                };
            }
            let after = req
                .param("after")
                .and_then(|a| a.parse().ok())
                .unwrap_or(0u64);
            let wait_ms = req
                .param("wait")
                .and_then(|w| w.parse().ok())
                .unwrap_or(1000u64)
                .min(5000);
            match hub.take_frame(after, Duration::from_millis(wait_ms)) {
                Some((seq, f)) => (
                    200,
                    "application/octet-stream",
                    vec![("x-seq".into(), seq.to_string())],
                    f,
                ),
                None => (204, "text/plain", Vec::new(), Arc::new(Vec::new())),
            }
        }
        ("POST", "/api/control") => match parse_control(req) {
            Err(e) => text(400, &e),
            Ok(c) => match hub.control(c) {
                Ok(()) => text(200, "ok"),
                Err(e) => text(409, &e),
            },
        },
        _ => text(404, "not found"),
    }
}

fn parse_control(req: &Request) -> std::result::Result<Control, String> {
    let id = || -> std::result::Result<u32, String> {
        req.param("id")
            .and_then(|i| i.parse().ok())
            .ok_or_else(|| "id: expected a robot number".to_string())
    };
    match req.param("cmd").unwrap_or("") {
        "pause" => Ok(Control::Pause(true)),
        "resume" => Ok(Control::Pause(false)),
        "kill" => Ok(Control::Kill(id()?)),
        "freeze" => Ok(Control::Freeze(id()?, true)),
        "thaw" => Ok(Control::Freeze(id()?, false)),
        "respawn" => Ok(Control::Respawn(id()?)),
        "speed" => Pacing::parse(req.param("value").unwrap_or(""))
            .map(Control::Speed)
            .map_err(|e| e.to_string()),
        c => Err(format!(
            "cmd {c}: expected pause, resume, kill, freeze, thaw, respawn or speed"
        )),
    }
}
