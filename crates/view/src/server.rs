//! The view's HTTP server (axum, on a current-thread tokio runtime of its own thread, so the
//! run's own runtime — or the lack of one in `sim` — is untouched).
//!
//! * `GET /`, `GET /page.js`, `GET /favicon.ico` — the page (no token needed: it carries no
//!   data).
//! * `GET /api/world?token=T` — the static world (JSON).
//! * `GET /api/live?token=T` — WebSocket: the server pushes each new frame (binary message,
//!   see `swarm_engine::view_frame`), latest only: while a send is under way newer frames
//!   replace each other and only the newest goes next. The client may answer `ack` (text)
//!   after drawing each frame; from its first ack on, a frame counts as taken when acked
//!   rather than when sent (what `--view-speed page` waits for). A text message holding a
//!   JSON request (`{"rect": [x0, y0, x1, y1], "raster": [w, h], "lod": L, "inspect": I,
//!   "pick": [x, y, r], "heat": true}`, every key optional) says what the page shows; a bad one is
//!   answered with a text message `error: …`.
//! * `GET /api/frame?token=T&index=I[&req=JSON]` — replay: snapshot I (binary) for the
//!   request.
//! * `GET /api/trips?token=T&bins=B&until=S` — trips completed by B + 1 times from 0 to S
//!   seconds (JSON), the whole history of the run.
//! * `POST /api/control?token=T&cmd=C[&id=I][&value=V]` — C: `pause`, `resume`, `step`,
//!   `kill`, `freeze`, `thaw`, `respawn`, `speed`.
//!
//! Every `/api` request without the run's token is refused with 403.

use super::{Control, Hub, Mode, Pacing};
use anyhow::{Context, Result};
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State};
use axum::http::{header, StatusCode};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::{get, post};
use axum::Router;
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use swarm_engine::view_frame::ViewRequest;

const PAGE_HTML: &str = include_str!("page.html");
const PAGE_JS: &str = include_str!("page.js");
const FAVICON: &str = include_str!("favicon.svg");

type Params = Query<HashMap<String, String>>;

/// Bind `addr` and serve `hub` on a background thread; returns the bound address.
pub fn start(hub: Arc<Hub>, addr: SocketAddr) -> Result<SocketAddr> {
    let listener =
        std::net::TcpListener::bind(addr).with_context(|| format!("--view: binding {addr}"))?;
    let local = listener.local_addr()?;
    listener.set_nonblocking(true)?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the view server's runtime")?;
    std::thread::Builder::new()
        .name("view-server".into())
        .spawn(move || {
            let res = rt.block_on(async move {
                let l = tokio::net::TcpListener::from_std(listener)?;
                axum::serve(l, router(hub)).await
            });
            if let Err(e) = res {
                tracing::warn!("the view server stopped: {e}");
            }
        })
        .context("starting the view server thread")?;
    Ok(local)
}

fn router(hub: Arc<Hub>) -> Router {
    Router::new()
        .route("/", get(|| async { Html(PAGE_HTML) }))
        .route("/index.html", get(|| async { Html(PAGE_HTML) }))
        .route(
            "/page.js",
            get(|| async {
                (
                    [(header::CONTENT_TYPE, "text/javascript; charset=utf-8")],
                    PAGE_JS,
                )
            }),
        )
        .route(
            "/favicon.ico",
            get(|| async { ([(header::CONTENT_TYPE, "image/svg+xml")], FAVICON) }),
        )
        .route("/api/world", get(world))
        .route("/api/trips", get(trips))
        .route("/api/geometry", get(geometry))
        .route("/api/live", get(live))
        .route("/api/frame", get(snapshot))
        .route("/api/control", post(control))
        .with_state(hub)
}

fn text(status: StatusCode, body: impl Into<String>) -> Response {
    (status, [(header::CACHE_CONTROL, "no-store")], body.into()).into_response()
}

/// `Err(403)` unless the request carries the run's token.
fn authorize(hub: &Hub, q: &Params) -> std::result::Result<(), Response> {
    match q.get("token") {
        Some(t) if *t == hub.token => Ok(()),
        _ => Err(text(StatusCode::FORBIDDEN, "missing or wrong token")),
    }
}

async fn world(State(hub): State<Arc<Hub>>, q: Params) -> Response {
    if let Err(r) = authorize(&hub, &q) {
        return r;
    }
    (
        [
            (header::CONTENT_TYPE, "application/json"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        hub.world_json().to_string(),
    )
        .into_response()
}

/// Dynamic worlds: the regions and obstacles at `?t=SECONDS` (404 for a static world).
async fn geometry(State(hub): State<Arc<Hub>>, q: Params) -> Response {
    if let Err(r) = authorize(&hub, &q) {
        return r;
    }
    let t = match q.get("t").map(|t| t.parse::<f64>()) {
        Some(Ok(t)) if t.is_finite() && t >= 0.0 => t,
        _ => {
            return text(
                StatusCode::BAD_REQUEST,
                "t must be a time in seconds, t >= 0",
            )
        }
    };
    match hub.geometry_json(t) {
        Some(j) => (
            [
                (header::CONTENT_TYPE, "application/json"),
                (header::CACHE_CONTROL, "no-store"),
            ],
            j,
        )
            .into_response(),
        None => text(
            StatusCode::NOT_FOUND,
            "this world has no [[events]]: its geometry is /api/world's",
        ),
    }
}

async fn live(
    State(hub): State<Arc<Hub>>,
    q: Params,
    ws: std::result::Result<
        WebSocketUpgrade,
        axum::extract::ws::rejection::WebSocketUpgradeRejection,
    >,
) -> Response {
    if let Err(r) = authorize(&hub, &q) {
        return r;
    }
    if hub.mode == Mode::Replay {
        return text(
            StatusCode::CONFLICT,
            "a replay has no live frames: use /api/frame?index=I",
        );
    }
    match ws {
        Ok(ws) => ws.on_upgrade(move |s| push(s, hub)),
        Err(e) => e.into_response(),
    }
}

/// One page's connection: push the newest frame whenever the socket can take one.
async fn push(mut ws: WebSocket, hub: Arc<Hub>) {
    let mut rx = hub.subscribe();
    rx.mark_changed(); // the current frame, if any, goes at once
    let (mut acks, mut sent) = (false, 0u64);
    loop {
        tokio::select! {
            r = rx.changed() => {
                if r.is_err() {
                    break;
                }
                let frame = rx.borrow_and_update().clone();
                if let Some((seq, bytes)) = frame {
                    if ws.send(Message::Binary(bytes)).await.is_err() {
                        break;
                    }
                    sent = seq;
                    hub.frames_sent.fetch_add(1, Ordering::Relaxed);
                    if !acks {
                        hub.mark_taken(seq);
                    }
                }
            }
            m = ws.recv() => match m {
                Some(Ok(Message::Text(t))) if t.as_str() == "ack" => {
                    acks = true;
                    hub.mark_taken(sent);
                }
                Some(Ok(Message::Text(t))) => match parse_request(t.as_str()) {
                    Ok(r) => hub.set_request(r),
                    Err(e) => {
                        if ws.send(Message::Text(format!("error: {e}").into())).await.is_err() {
                            break;
                        }
                    }
                },
                Some(Ok(Message::Close(_))) | Some(Err(_)) | None => break,
                Some(Ok(_)) => {}
            },
        }
    }
}

async fn snapshot(State(hub): State<Arc<Hub>>, q: Params) -> Response {
    if let Err(r) = authorize(&hub, &q) {
        return r;
    }
    let Some(i) = q.get("index") else {
        return text(
            StatusCode::BAD_REQUEST,
            "index: expected a snapshot number (live frames come over /api/live)",
        );
    };
    let Ok(i) = i.parse::<usize>() else {
        return text(StatusCode::BAD_REQUEST, "index: expected a number");
    };
    let req = match q.get("req").map(|r| parse_request(r)) {
        None => ViewRequest::default(),
        Some(Ok(r)) => r,
        Some(Err(e)) => return text(StatusCode::BAD_REQUEST, format!("req: {e}")),
    };
    match hub.replay.as_ref().and_then(|r| r.frame(i, &req)) {
        Some(f) => (
            [
                (header::CONTENT_TYPE, "application/octet-stream"),
                (header::CACHE_CONTROL, "no-store"),
            ],
            f.clone(),
        )
            .into_response(),
        None => text(StatusCode::NOT_FOUND, "no such snapshot"),
    }
}

async fn control(State(hub): State<Arc<Hub>>, q: Params) -> Response {
    if let Err(r) = authorize(&hub, &q) {
        return r;
    }
    match parse_control(&q) {
        Err(e) => text(StatusCode::BAD_REQUEST, e),
        Ok(c) => match hub.control(c) {
            Ok(()) => text(StatusCode::OK, "ok"),
            Err(e) => text(StatusCode::CONFLICT, e),
        },
    }
}

fn parse_control(q: &Params) -> std::result::Result<Control, String> {
    let id = || -> std::result::Result<u32, String> {
        q.get("id")
            .and_then(|i| i.parse().ok())
            .ok_or_else(|| "id: expected a robot number".to_string())
    };
    match q.get("cmd").map(String::as_str).unwrap_or("") {
        "pause" => Ok(Control::Pause(true)),
        "resume" => Ok(Control::Pause(false)),
        "step" => Ok(Control::Step),
        "kill" => Ok(Control::Kill(id()?)),
        "freeze" => Ok(Control::Freeze(id()?, true)),
        "thaw" => Ok(Control::Freeze(id()?, false)),
        "respawn" => Ok(Control::Respawn(id()?)),
        "speed" => Pacing::parse(q.get("value").map(String::as_str).unwrap_or(""))
            .map(Control::Speed)
            .map_err(|e| e.to_string()),
        c => Err(format!(
            "cmd {c}: expected pause, resume, step, kill, freeze, thaw, respawn or speed"
        )),
    }
}

/// `/api/trips?bins=B&until=S`: the trips plot's points.
async fn trips(State(hub): State<Arc<Hub>>, q: Params) -> Response {
    if let Err(r) = authorize(&hub, &q) {
        return r;
    }
    let bins = match q.get("bins").map(|b| b.parse::<usize>()) {
        None => 200,
        Some(Ok(b)) if (1..=2000).contains(&b) => b,
        Some(_) => return text(StatusCode::BAD_REQUEST, "bins: expected 1 to 2000"),
    };
    let until = match q.get("until").map(|t| t.parse::<f64>()) {
        Some(Ok(t)) if t.is_finite() && t >= 0.0 => t,
        _ => {
            return text(
                StatusCode::BAD_REQUEST,
                "until: expected a time in seconds, until >= 0",
            )
        }
    };
    (
        [
            (header::CONTENT_TYPE, "application/json"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        hub.trips_json(bins, until),
    )
        .into_response()
}

/// A page's request as it sends it (every key optional).
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct RequestJson {
    rect: Option<[f32; 4]>,
    raster: Option<[u16; 2]>,
    lod: Option<u32>,
    inspect: Option<u32>,
    pick: Option<[f32; 3]>,
    heat: Option<bool>,
}

/// Parse and check a page's JSON request (see the module's documentation).
pub fn parse_request(s: &str) -> std::result::Result<ViewRequest, String> {
    let r: RequestJson = serde_json::from_str(s).map_err(|e| format!("request: {e}"))?;
    let d = ViewRequest::default();
    ViewRequest {
        rect: r.rect,
        raster: r.raster.unwrap_or(d.raster),
        lod: r.lod.unwrap_or(d.lod),
        inspect: r.inspect,
        pick: r.pick,
        heat: r.heat.unwrap_or(d.heat),
    }
    .checked()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_page_request_is_parsed_and_a_bad_one_named() {
        let r = parse_request(r#"{"rect":[-1,-1,1,1],"raster":[100,80],"lod":500,"inspect":3}"#)
            .expect("a good request");
        assert_eq!(r.rect, Some([-1.0, -1.0, 1.0, 1.0]));
        assert_eq!(
            (r.raster, r.lod, r.inspect, r.pick),
            ([100, 80], 500, Some(3), None)
        );
        assert_eq!(parse_request("{}"), Ok(ViewRequest::default()));
        for (bad, why) in [
            (r#"{"rect":[1,1,0,0]}"#, "rect"),
            (r#"{"raster":[5000,1]}"#, "raster"),
            (r#"{"zoom":2}"#, "unknown field"),
            ("view 1 2", "request"),
        ] {
            let e = parse_request(bad).expect_err(bad);
            assert!(e.contains(why), "{bad}: {e}");
        }
    }
}
