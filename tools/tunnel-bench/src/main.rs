//! tunnel-bench: one-way latency of iceoryx2 0.10's link tunnel over zenoh (iceoryx2-link +
//! iceoryx2-link-tunnel + iceoryx2-integrations-zenoh-link-carrier), between two network
//! namespaces (tb-a 10.232.0.1/24, tb-b 10.232.0.2/24, one veth pair), each side with its own
//! iceoryx2 prefix and root path, against the local iceoryx2 floor.
//!
//! Sub-commands (the orchestrator `run` needs root; the others are its children):
//! * `run [--count N] [--sizes a,b] [--modes m1,m2] [--out DIR]`: everything, prints a table.
//! * `tunnel --side S (--listen EP|--connect EP) [--reactive] [--poll MS] [--listener NAME]..`:
//!   a tunnel driven like `iox2 link tunnel zenoh` (same library calls, same wake sources).
//! * `echo --side S --svc NAME`, `ping --side S --svc NAME --size N --count N --warmup N`.
//! * `dpub` / `dsub`: discovery of a service created on one side only (mirror on the other).
//! * `burst`: loss of a back-to-back burst through the tunnel.

use std::io::Write;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use iceoryx2::config::Config;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use iceoryx2_integrations_zenoh_link_carrier::ZenohCarrier;
use iceoryx2_link::Link;
use iceoryx2_link_backend::WakeService;
use iceoryx2_link_tunnel::Tunnel;

type Res<T> = Result<T, Box<dyn std::error::Error>>;

fn err<T>(m: impl Into<String>) -> Res<T> {
    Err(m.into().into())
}

const NS_A: &str = "tb-a";
const NS_B: &str = "tb-b";
const VETH_A: &str = "tb-va";
const VETH_B: &str = "tb-vb";
const ADDR_A: &str = "10.232.0.1";
const ADDR_B: &str = "10.232.0.2";
const ZPORT: u16 = 17550;
const ROOT_BASE: &str = "/tmp/tunnel-bench-iox";

// ---------------------------------------------------------------- args

struct Args(Vec<String>);
impl Args {
    fn get(&self, k: &str) -> Option<String> {
        let i = self.0.iter().position(|a| a == k)?;
        self.0.get(i + 1).cloned()
    }
    fn all(&self, k: &str) -> Vec<String> {
        let mut v = Vec::new();
        for (i, a) in self.0.iter().enumerate() {
            if a == k {
                if let Some(x) = self.0.get(i + 1) {
                    v.push(x.clone());
                }
            }
        }
        v
    }
    fn flag(&self, k: &str) -> bool {
        self.0.iter().any(|a| a == k)
    }
    fn num(&self, k: &str, d: u64) -> u64 {
        self.get(k).and_then(|v| v.parse().ok()).unwrap_or(d)
    }
    fn need(&self, k: &str) -> Res<String> {
        self.get(k).ok_or_else(|| format!("missing {k}").into())
    }
}

// ---------------------------------------------------------------- iceoryx2 config per side

/// Each side (a, b, or l for the local floor) gets its own file prefix and root path, so the
/// two "hosts" share no iceoryx2 resource although /dev/shm is the same file system.
fn iox_config(side: &str) -> Res<Config> {
    let mut c = Config::default();
    let prefix = format!("tb_{side}_");
    c.global.prefix = FileName::new(prefix.as_bytes()).map_err(|e| format!("prefix: {e:?}"))?;
    let root = format!("{ROOT_BASE}/{side}/");
    std::fs::create_dir_all(&root)?;
    // mirrors are created with these defaults: raise them to what the apps ask for
    if std::env::var_os("TB_DEFAULT_QOS").is_none() {
        let d = &mut c.defaults.publish_subscribe;
        d.max_publishers = 4;
        d.max_subscribers = 4;
        d.max_nodes = 8;
        d.subscriber_max_buffer_size = 16;
    }
    c.global
        .set_root_path(&Path::new(root.as_bytes()).map_err(|e| format!("root: {e:?}"))?);
    Ok(c)
}

fn mono_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid pointer to a timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn zenoh_config(listen: Option<&str>, connect: Option<&str>) -> Res<zenoh::Config> {
    // the same settings as our own relay's link_config (peer, explicit endpoints, no scouting)
    let mut c = zenoh::Config::default();
    let list = |e: Option<&str>| match e {
        Some(e) => format!("[\"{e}\"]"),
        None => "[]".to_string(),
    };
    let kv: Vec<(&str, String)> = vec![
        ("mode", "\"peer\"".into()),
        ("listen/endpoints", list(listen)),
        ("connect/endpoints", list(connect)),
        ("scouting/multicast/enabled", "false".into()),
        ("scouting/gossip/enabled", "false".into()),
        ("transport/link/tx/lease", "3000".into()),
    ];
    for (k, v) in kv {
        c.insert_json5(k, &v).map_err(|e| format!("zenoh {k}={v}: {e}"))?;
    }
    Ok(c)
}

// ---------------------------------------------------------------- tunnel

type ZTunnel = Link<ipc::Service, Tunnel<ZenohCarrier>>;

/// Time spent in discover() and propagate(), µs per call.
#[derive(Default)]
struct Prof {
    disc: Vec<f64>,
    prop: Vec<f64>,
    last_disc: Option<Instant>,
}

/// One round, as the CLI's `spin`: discover() then propagate(). With `disc_every`, discover()
/// only runs when the last one is older than that (propagate() runs on every wake).
fn spin(t: &mut ZTunnel, prof: &mut Prof, disc_every: Option<Duration>) {
    let due = match (disc_every, prof.last_disc) {
        (Some(d), Some(l)) => l.elapsed() >= d,
        _ => true,
    };
    if due {
        let t0 = Instant::now();
        if let Err(e) = t.discover() {
            eprintln!("tunnel: discovery failed: {e}");
        }
        prof.disc.push(t0.elapsed().as_secs_f64() * 1e6);
        prof.last_disc = Some(Instant::now());
    }
    let t0 = Instant::now();
    if let Err(e) = t.propagate() {
        eprintln!("tunnel: propagation failed: {e}");
    }
    prof.prop.push(t0.elapsed().as_secs_f64() * 1e6);
}

fn prof_line(v: &mut Vec<f64>) -> String {
    if v.is_empty() {
        return "n=0".into();
    }
    let n = v.len();
    format!(
        "n={n} median={:.1}us p90={:.1}us max={:.1}us",
        quant(v, 0.5),
        quant(v, 0.9),
        quant(v, 1.0)
    )
}

/// Mirrors `iox2 link tunnel zenoh` 0.10.0 (crate iceoryx2-integrations-zenoh-link-tunnel-cli):
/// a Link over Tunnel<ZenohCarrier>, driven from one WaitSet whose sources are an interval
/// (`--poll`), the link's own wake listener (`--reactive`, signalled by the carrier on every
/// zenoh arrival) and user event services (`--listener`).
fn cmd_tunnel(a: &Args) -> Res<()> {
    set_log_level(LogLevel::Warn);
    let side = a.need("--side")?;
    let cfg = iox_config(&side)?;
    let zc = zenoh_config(a.get("--listen").as_deref(), a.get("--connect").as_deref())?;
    let node = NodeBuilder::new()
        .config(&cfg)
        .create::<ipc::Service>()
        .map_err(|e| format!("tunnel node: {e:?}"))?;
    let carrier = ZenohCarrier::create(zc).map_err(|e| format!("carrier: {e:?}"))?;
    let mut tunnel: ZTunnel = Link::new(node, Tunnel::new(carrier, &cfg));
    let reactive = a.flag("--reactive");
    let user_names = a.all("--listener");
    let poll = match a.get("--poll") {
        Some(p) => Some(p.parse::<u64>()?),
        None if !reactive && user_names.is_empty() => Some(100),
        None => None,
    };
    let wake: Option<Listener<WakeService>> = if reactive {
        Some(tunnel.listener().map_err(|e| format!("wake listener: {e:?}"))?)
    } else {
        None
    };
    let mut user: Vec<Listener<ipc::Service>> = Vec::new();
    for n in &user_names {
        let svc = tunnel
            .node()
            .service_builder(&ServiceName::new(n)?)
            .event()
            .open_or_create()
            .map_err(|e| format!("--listener {n}: {e:?}"))?;
        user.push(
            svc.listener_builder()
                .create()
                .map_err(|e| format!("--listener {n}: {e:?}"))?,
        );
    }
    let ws = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| format!("waitset: {e:?}"))?;
    let _iv = match poll {
        Some(ms) => Some(
            ws.attach_interval(Duration::from_millis(ms))
                .map_err(|e| format!("interval: {e:?}"))?,
        ),
        None => None,
    };
    let mut guards = Vec::new();
    if let Some(l) = &wake {
        guards.push(
            ws.attach_notification(l)
                .map_err(|e| format!("attach: {e:?}"))?,
        );
    }
    for l in &user {
        guards.push(
            ws.attach_notification(l)
                .map_err(|e| format!("attach: {e:?}"))?,
        );
    }
    eprintln!(
        "tunnel {side}: up (reactive={reactive}, poll={poll:?} ms, listeners={user_names:?})"
    );
    let disc_every = a.get("--discover-every").map(|v| Duration::from_millis(v.parse().unwrap()));
    let mut prof = Prof::default();
    spin(&mut tunnel, &mut prof, None);
    let r = ws.wait_and_process(|_| {
        if let Some(l) = &wake {
            let _ = l.try_wait(|_| {});
        }
        for l in &user {
            let _ = l.try_wait(|_| {});
        }
        spin(&mut tunnel, &mut prof, disc_every);
        CallbackProgression::Continue
    });
    eprintln!("tunnel {side}: stopped ({r:?})");
    eprintln!(
        "tunnel {side}: discover() {} | propagate() {}",
        prof_line(&mut prof.disc),
        prof_line(&mut prof.prop)
    );
    Ok(())
}

// ---------------------------------------------------------------- ping / echo

struct Ports {
    node: Node<ipc::Service>,
    publ: iceoryx2::port::publisher::Publisher<ipc::Service, [u8], ()>,
    notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
    sub: iceoryx2::port::subscriber::Subscriber<ipc::Service, [u8], ()>,
    listener: Listener<ipc::Service>,
}

/// The app's ports: publish on `tx` (+ notify the event service of the same name), subscribe to
/// `rx` (+ listen on its event service). Services are created with explicit QoS.
fn ports(side: &str, tx: &str, rx: &str, size: usize) -> Res<Ports> {
    let cfg = iox_config(side)?;
    let node = NodeBuilder::new()
        .config(&cfg)
        .create::<ipc::Service>()
        .map_err(|e| format!("node: {e:?}"))?;
    let ps = |n: &str| -> Res<_> {
        Ok(node
            .service_builder(&ServiceName::new(n)?)
            .publish_subscribe::<[u8]>()
            .max_publishers(4)
            .max_subscribers(4)
            .max_nodes(8)
            .subscriber_max_buffer_size(16)
            .history_size(0)
            .open_or_create()
            .map_err(|e| format!("service {n}: {e:?}"))?)
    };
    let ev = |n: &str| -> Res<_> {
        Ok(node
            .service_builder(&ServiceName::new(n)?)
            .event()
            .open_or_create()
            .map_err(|e| format!("event {n}: {e:?}"))?)
    };
    let tx_s = ps(tx)?;
    let rx_s = ps(rx)?;
    let publ = tx_s
        .publisher_builder()
        .initial_max_slice_len(size.max(8))
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .map_err(|e| format!("publisher: {e:?}"))?;
    let sub = rx_s
        .subscriber_builder()
        .create()
        .map_err(|e| format!("subscriber: {e:?}"))?;
    let notifier = ev(tx)?
        .notifier_builder()
        .create()
        .map_err(|e| format!("notifier: {e:?}"))?;
    let listener = ev(rx)?
        .listener_builder()
        .create()
        .map_err(|e| format!("listener: {e:?}"))?;
    Ok(Ports {
        node,
        publ,
        notifier,
        sub,
        listener,
    })
}

fn send(p: &Ports, body: &[u8]) -> Res<()> {
    let s = p
        .publ
        .loan_slice_uninit(body.len())
        .map_err(|e| format!("loan: {e:?}"))?;
    let s = s.write_from_slice(body);
    s.send().map_err(|e| format!("send: {e:?}"))?;
    p.notifier
        .notify()
        .map_err(|e| format!("notify: {e:?}"))?;
    Ok(())
}

fn terminated(p: &Ports) -> bool {
    p.node.wait(Duration::ZERO).is_err()
}

/// Echo: every sample on `<svc>/ping` goes back on `<svc>/pong`; a zero-length one ends it.
fn cmd_echo(a: &Args) -> Res<()> {
    set_log_level(LogLevel::Warn);
    let side = a.need("--side")?;
    let svc = a.need("--svc")?;
    let p = ports(
        &side,
        &format!("{svc}/pong"),
        &format!("{svc}/ping"),
        a.num("--size", 56100) as usize,
    )?;
    eprintln!("echo {side}: up on {svc}");
    let mut idle = Instant::now();
    let fb = fallback();
    let pw = poll_wait();
    loop {
        app_wait(&p, fb, pw)?;
        while let Some(s) = p.sub.receive().map_err(|e| format!("receive: {e:?}"))? {
            idle = Instant::now();
            if s.payload().is_empty() {
                eprintln!("echo {side}: stop");
                return Ok(());
            }
            send(&p, s.payload())?;
        }
        if terminated(&p) || idle.elapsed() > Duration::from_secs(120) {
            eprintln!("echo {side}: terminated/idle");
            return Ok(());
        }
    }
}

/// How long an app waits on its listener before looking at the subscriber anyway.
fn fallback() -> Duration {
    let ms: f64 = std::env::var("TB_FALLBACK_MS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(50.0);
    Duration::from_secs_f64(ms / 1e3)
}

/// TB_WAIT=poll: the apps do not rely on notifications; they look at the subscriber every
/// TB_POLL_US µs (a short sleep with 1 ns timer slack), draining their listener each time.
fn poll_wait() -> Option<Duration> {
    if std::env::var("TB_WAIT").ok().as_deref() != Some("poll") {
        return None;
    }
    // SAFETY: plain prctl on this thread.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1u64, 0u64, 0u64, 0u64) };
    let us: u64 = std::env::var("TB_POLL_US")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10);
    Some(Duration::from_micros(us))
}

/// Waits on the listener (event mode) or sleeps a poll step (poll mode); true when a
/// notification came.
fn app_wait(p: &Ports, max: Duration, pw: Option<Duration>) -> Res<bool> {
    match pw {
        Some(step) => {
            let _ = p.listener.try_wait(|_| {});
            std::thread::sleep(step.min(max));
            Ok(false)
        }
        None => Ok(p
            .listener
            .timed_wait(|_| {}, max)
            .map_err(|e| format!("wait: {e:?}"))?
            > 0),
    }
}

/// Waits for the pong carrying sequence number `seq`; stale ones are dropped. Returns
/// (found, found only after a listener wait timed out, i.e. without a notification).
fn wait_pong(
    p: &Ports,
    seq: u64,
    timeout: Duration,
    fb: Duration,
    pw: Option<Duration>,
) -> Res<(bool, bool)> {
    let deadline = Instant::now() + timeout;
    let mut timed_out = false;
    loop {
        while let Some(s) = p.sub.receive().map_err(|e| format!("receive: {e:?}"))? {
            let b = s.payload();
            if b.len() >= 8 && u64::from_le_bytes(b[..8].try_into().unwrap()) == seq {
                return Ok((true, timed_out));
            }
        }
        let now = Instant::now();
        if now >= deadline {
            return Ok((false, timed_out));
        }
        timed_out = !app_wait(p, (deadline - now).min(fb), pw)? && pw.is_none();
    }
}

fn quant(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn cmd_ping(a: &Args) -> Res<()> {
    set_log_level(LogLevel::Warn);
    let side = a.need("--side")?;
    let svc = a.need("--svc")?;
    let size = a.num("--size", 556) as usize;
    let count = a.num("--count", 2000) as usize;
    let warmup = a.num("--warmup", 200) as usize;
    let label = a.get("--label").unwrap_or_default();
    let fb = fallback();
    let pw = poll_wait();
    let t_start = Instant::now();
    let p = ports(
        &side,
        &format!("{svc}/ping"),
        &format!("{svc}/pong"),
        size,
    )?;
    let mut body = vec![7u8; size.max(8)];
    let mut seq = 0u64;
    // first round trip: repeat until the other side answers (discovery travels first)
    let first = loop {
        seq += 1;
        body[..8].copy_from_slice(&seq.to_le_bytes());
        send(&p, &body)?;
        if wait_pong(&p, seq, Duration::from_millis(500), fb, pw)?.0 {
            break t_start.elapsed();
        }
        if t_start.elapsed() > Duration::from_secs(30) || terminated(&p) {
            return err(format!("ping {label}: no echo within 30 s"));
        }
    };
    let mut lost = 0usize;
    let mut fallbacks = 0usize;
    let mut rtts = Vec::with_capacity(count);
    for i in 0..warmup + count {
        seq += 1;
        body[..8].copy_from_slice(&seq.to_le_bytes());
        let t = Instant::now();
        send(&p, &body)?;
        let (found, late) = wait_pong(&p, seq, Duration::from_secs(3), fb, pw)?;
        if late && i >= warmup {
            fallbacks += 1;
        }
        if !found {
            lost += 1;
            if lost > 20 {
                return err(format!("ping {label}: more than 20 round trips timed out"));
            }
            continue;
        }
        if i >= warmup {
            rtts.push(t.elapsed().as_secs_f64() * 1e6 / 2.0);
        }
    }
    send(&p, &[])?; // stop the echo
    std::thread::sleep(Duration::from_millis(300)); // let the stop sample cross
    let n = rtts.len();
    let (m, p90, p99, mx) = (
        quant(&mut rtts, 0.5),
        quant(&mut rtts, 0.9),
        quant(&mut rtts, 0.99),
        quant(&mut rtts, 1.0),
    );
    println!(
        "RESULT label={label} size={size} app_wait={} n={n} timeouts={lost} fallback_ms={} pong_found_without_notification={fallbacks} median_us={m:.1} p90_us={p90:.1} p99_us={p99:.1} max_us={mx:.1} first_rt_ms={:.1}",
        match pw {
            Some(d) => format!("poll{}us", d.as_micros()),
            None => "event".into(),
        },
        fb.as_secs_f64() * 1e3,
        first.as_secs_f64() * 1e3
    );
    Ok(())
}

// ---------------------------------------------------------------- raw zenoh reference

/// The same-moment reference: raw zenoh ping-pong between the namespaces (what
/// multihost-bench's `latency` measures: express, congestion control Block, TCP).
fn cmd_zecho(a: &Args) -> Res<()> {
    use zenoh::Wait;
    let s = zenoh::open(zenoh_config(Some(&a.need("--listen")?), None)?)
        .wait()
        .map_err(|e| format!("{e}"))?;
    let publ = s
        .declare_publisher("tb/z/pong")
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(|e| format!("{e}"))?;
    let sub = s.declare_subscriber("tb/z/ping").wait().map_err(|e| format!("{e}"))?;
    while let Ok(x) = sub.recv() {
        let b = x.payload().to_bytes().into_owned();
        if b.is_empty() {
            break;
        }
        publ.put(b).wait().map_err(|e| format!("{e}"))?;
    }
    Ok(())
}

fn cmd_zping(a: &Args) -> Res<()> {
    use zenoh::Wait;
    let size = a.num("--size", 556) as usize;
    let count = a.num("--count", 2000) as usize;
    let warmup = a.num("--warmup", 200) as usize;
    let t_start = Instant::now();
    let s = zenoh::open(zenoh_config(None, Some(&a.need("--connect")?))?)
        .wait()
        .map_err(|e| format!("{e}"))?;
    let publ = s
        .declare_publisher("tb/z/ping")
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(|e| format!("{e}"))?;
    let sub = s.declare_subscriber("tb/z/pong").wait().map_err(|e| format!("{e}"))?;
    let mut body = vec![7u8; size.max(8)];
    let mut seq = 0u64;
    let wait_seq = |seq: u64, t: Duration| -> Res<bool> {
        let end = Instant::now() + t;
        loop {
            let now = Instant::now();
            if now >= end {
                return Ok(false);
            }
            match sub.recv_timeout(end - now).map_err(|e| format!("{e}"))? {
                Some(x) => {
                    let b = x.payload().to_bytes();
                    if b.len() >= 8 && u64::from_le_bytes(b[..8].try_into().unwrap()) == seq {
                        return Ok(true);
                    }
                }
                None => return Ok(false),
            }
        }
    };
    let first = loop {
        seq += 1;
        body[..8].copy_from_slice(&seq.to_le_bytes());
        publ.put(body.clone()).wait().map_err(|e| format!("{e}"))?;
        if wait_seq(seq, Duration::from_millis(200))? {
            break t_start.elapsed();
        }
        if t_start.elapsed() > Duration::from_secs(20) {
            return err("zping: no echo");
        }
    };
    let mut rtts = Vec::new();
    let mut lost = 0;
    for i in 0..warmup + count {
        seq += 1;
        body[..8].copy_from_slice(&seq.to_le_bytes());
        let t = Instant::now();
        publ.put(body.clone()).wait().map_err(|e| format!("{e}"))?;
        if !wait_seq(seq, Duration::from_secs(3))? {
            lost += 1;
            continue;
        }
        if i >= warmup {
            rtts.push(t.elapsed().as_secs_f64() * 1e6 / 2.0);
        }
    }
    let _ = publ.put(Vec::<u8>::new()).wait();
    std::thread::sleep(Duration::from_millis(200));
    let n = rtts.len();
    println!(
        "RESULT label=zenoh-raw size={size} app_wait=zenoh-recv n={n} timeouts={lost} median_us={:.1} p90_us={:.1} p99_us={:.1} max_us={:.1} first_rt_ms={:.1}",
        quant(&mut rtts, 0.5),
        quant(&mut rtts, 0.9),
        quant(&mut rtts, 0.99),
        quant(&mut rtts, 1.0),
        first.as_secs_f64() * 1e3
    );
    Ok(())
}

// ---------------------------------------------------------------- discovery of a one-sided service

fn cmd_dpub(a: &Args) -> Res<()> {
    set_log_level(LogLevel::Warn);
    let side = a.need("--side")?;
    let name = a.need("--svc")?;
    let wake = a.get("--wake"); // notify this event service after each publish (reactive tunnels)
    let cfg = iox_config(&side)?;
    let node = NodeBuilder::new()
        .config(&cfg)
        .create::<ipc::Service>()
        .map_err(|e| format!("{e:?}"))?;
    // deliberately non-default QoS: does the mirror on the other side get it?
    let svc = node
        .service_builder(&ServiceName::new(&name)?)
        .publish_subscribe::<u64>()
        .max_publishers(3)
        .max_subscribers(7)
        .max_nodes(9)
        .subscriber_max_buffer_size(5)
        .history_size(3)
        .enable_safe_overflow(false)
        .create()
        .map_err(|e| format!("{e:?}"))?;
    let publ = svc.publisher_builder().create().map_err(|e| format!("{e:?}"))?;
    let notifier = match &wake {
        Some(w) => Some(
            node.service_builder(&ServiceName::new(w)?)
                .event()
                .open_or_create()
                .map_err(|e| format!("{e:?}"))?
                .notifier_builder()
                .create()
                .map_err(|e| format!("{e:?}"))?,
        ),
        None => None,
    };
    let t0 = mono_ns();
    println!("DPUB created_ns={t0}");
    std::io::stdout().flush()?;
    let secs = a.num("--secs", 10);
    let end = Instant::now() + Duration::from_secs(secs);
    let mut i = 0u64;
    while Instant::now() < end && node.wait(Duration::from_millis(1)).is_ok() {
        i += 1;
        let _ = publ.send_copy(i);
        if let Some(n) = &notifier {
            let _ = n.notify();
        }
    }
    Ok(())
}

fn cmd_dsub(a: &Args) -> Res<()> {
    set_log_level(LogLevel::Error);
    let side = a.need("--side")?;
    let name = a.need("--svc")?;
    let cfg = iox_config(&side)?;
    let node = NodeBuilder::new()
        .config(&cfg)
        .create::<ipc::Service>()
        .map_err(|e| format!("{e:?}"))?;
    let sn = ServiceName::new(&name)?;
    let end = Instant::now() + Duration::from_secs(a.num("--secs", 10));
    let svc = loop {
        if let Ok(s) = node.service_builder(&sn).publish_subscribe::<u64>().open() {
            break s;
        }
        if Instant::now() > end || node.wait(Duration::from_millis(1)).is_err() {
            println!("DSUB opened_ns=none");
            return Ok(());
        }
    };
    let t1 = mono_ns();
    let sc = svc.static_config();
    println!(
        "DSUB opened_ns={t1} mirror_qos: max_publishers={} max_subscribers={} max_nodes={} subscriber_max_buffer_size={} history_size={} safe_overflow={}",
        sc.max_publishers(),
        sc.max_subscribers(),
        sc.max_nodes(),
        sc.subscriber_max_buffer_size(),
        sc.history_size(),
        sc.has_safe_overflow()
    );
    let sub = svc.subscriber_builder().create().map_err(|e| format!("{e:?}"))?;
    loop {
        if let Some(s) = sub.receive().map_err(|e| format!("{e:?}"))? {
            println!("DSUB first_sample_ns={} seq={}", mono_ns(), *s.payload());
            break;
        }
        if Instant::now() > end || node.wait(Duration::from_micros(200)).is_err() {
            println!("DSUB first_sample_ns=none");
            break;
        }
    }
    Ok(())
}

/// Holds `--n` extra publish-subscribe services (one publisher each) on a side until killed:
/// what discover() costs with more local services.
fn cmd_hold(a: &Args) -> Res<()> {
    set_log_level(LogLevel::Warn);
    let side = a.need("--side")?;
    let n = a.num("--n", 100);
    let cfg = iox_config(&side)?;
    let node = NodeBuilder::new()
        .config(&cfg)
        .create::<ipc::Service>()
        .map_err(|e| format!("{e:?}"))?;
    let mut keep = Vec::new();
    for i in 0..n {
        let s = node
            .service_builder(&ServiceName::new(&format!("tb/hold/{side}/{i}"))?)
            .publish_subscribe::<u64>()
            .open_or_create()
            .map_err(|e| format!("{e:?}"))?;
        let p = s.publisher_builder().create().map_err(|e| format!("{e:?}"))?;
        keep.push((s, p));
    }
    eprintln!("hold {side}: {n} services");
    while node.wait(Duration::from_millis(100)).is_ok() {}
    Ok(())
}

// ---------------------------------------------------------------- burst (loss) test

/// `--role tx`: publishes `--n` u64 samples back to back on `--svc` (+ notify `--svc` event)
/// after waiting `--delay` ms; `--role rx`: counts what arrives within `--secs`.
fn cmd_burst(a: &Args) -> Res<()> {
    set_log_level(LogLevel::Warn);
    let side = a.need("--side")?;
    let name = a.need("--svc")?;
    let n = a.num("--n", 1000);
    let cfg = iox_config(&side)?;
    let node = NodeBuilder::new()
        .config(&cfg)
        .create::<ipc::Service>()
        .map_err(|e| format!("{e:?}"))?;
    let svc = node
        .service_builder(&ServiceName::new(&name)?)
        .publish_subscribe::<[u8]>()
        .max_publishers(4)
        .max_subscribers(4)
        .max_nodes(8)
        .subscriber_max_buffer_size(1024)
        .open_or_create()
        .map_err(|e| format!("{e:?}"))?;
    let ev = node
        .service_builder(&ServiceName::new(&name)?)
        .event()
        .open_or_create()
        .map_err(|e| format!("{e:?}"))?;
    let size = a.num("--size", 556) as usize;
    if a.get("--role").as_deref() == Some("tx") {
        let publ = svc
            .publisher_builder()
            .initial_max_slice_len(size)
            .create()
            .map_err(|e| format!("{e:?}"))?;
        let notifier = ev.notifier_builder().create().map_err(|e| format!("{e:?}"))?;
        let mut body = vec![1u8; size];
        // a primer first, so that both tunnels have discovered and bridged the service
        body[..8].copy_from_slice(&u64::MAX.to_le_bytes());
        let s = publ.loan_slice_uninit(size).map_err(|e| format!("{e:?}"))?;
        s.write_from_slice(&body).send().map_err(|e| format!("{e:?}"))?;
        notifier.notify().map_err(|e| format!("{e:?}"))?;
        std::thread::sleep(Duration::from_millis(a.num("--delay", 3000)));
        for i in 0..n {
            body[..8].copy_from_slice(&i.to_le_bytes());
            let s = publ.loan_slice_uninit(size).map_err(|e| format!("{e:?}"))?;
            s.write_from_slice(&body).send().map_err(|e| format!("{e:?}"))?;
            notifier.notify().map_err(|e| format!("{e:?}"))?;
        }
        println!("BURST sent={n}");
        std::thread::sleep(Duration::from_millis(2000));
    } else {
        let sub = svc.subscriber_builder().create().map_err(|e| format!("{e:?}"))?;
        let listener = ev.listener_builder().create().map_err(|e| format!("{e:?}"))?;
        let end = Instant::now() + Duration::from_secs(a.num("--secs", 10));
        let (mut got, mut reorder, mut last) = (0u64, 0u64, None::<u64>);
        let mut primed = false;
        while Instant::now() < end {
            let _ = listener.timed_wait(|_| {}, Duration::from_millis(20));
            while let Some(s) = sub.receive().map_err(|e| format!("{e:?}"))? {
                let v = u64::from_le_bytes(s.payload()[..8].try_into().unwrap());
                if v == u64::MAX {
                    primed = true;
                    continue;
                }
                if let Some(l) = last {
                    if v <= l {
                        reorder += 1;
                    }
                }
                last = Some(v);
                got += 1;
            }
            if got >= n {
                break;
            }
        }
        println!("BURST primer_received={primed} received={got} of {n} out_of_order={reorder}");
    }
    Ok(())
}

// ---------------------------------------------------------------- orchestrator (root)

fn ip(args: &[&str]) -> Res<()> {
    let out = Command::new("ip").args(args).output()?;
    if !out.status.success() {
        return err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    Ok(())
}

struct Netns;
impl Netns {
    fn make() -> Res<Netns> {
        let n = Netns; // dropped (namespaces deleted) on any error below
        ip(&["netns", "add", NS_A])?;
        ip(&["netns", "add", NS_B])?;
        ip(&[
            "-n", NS_A, "link", "add", VETH_A, "type", "veth", "peer", "name", VETH_B, "netns",
            NS_B,
        ])?;
        ip(&["-n", NS_A, "addr", "add", &format!("{ADDR_A}/24"), "dev", VETH_A])?;
        ip(&["-n", NS_B, "addr", "add", &format!("{ADDR_B}/24"), "dev", VETH_B])?;
        for (ns, dev) in [(NS_A, VETH_A), (NS_B, VETH_B), (NS_A, "lo"), (NS_B, "lo")] {
            ip(&["-n", ns, "link", "set", dev, "up"])?;
        }
        Ok(n)
    }
}
impl Drop for Netns {
    fn drop(&mut self) {
        let _ = ip(&["netns", "del", NS_A]);
        let _ = ip(&["netns", "del", NS_B]);
    }
}

/// A child; SIGTERM then SIGKILL when dropped.
struct Kid(Child, String);
impl Drop for Kid {
    fn drop(&mut self) {
        if let Ok(Some(_)) = self.0.try_wait() {
            return;
        }
        // SAFETY: signalling our own child (ip netns exec execs the program: same pid).
        unsafe { libc::kill(self.0.id() as libc::pid_t, libc::SIGTERM) };
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(5) {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        eprintln!("run: {} ignored SIGTERM, killing", self.1);
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn exe() -> Res<PathBuf> {
    Ok(std::env::current_exe()?)
}

fn in_ns(ns: Option<&str>, args: &[String], log: &std::path::Path) -> Res<Command> {
    let mut c = match ns {
        Some(ns) => {
            let mut c = Command::new("ip");
            c.args(["netns", "exec", ns]).arg(exe()?);
            c
        }
        None => Command::new(exe()?),
    };
    c.args(args)
        .stdin(Stdio::null())
        .stderr(std::fs::OpenOptions::new().create(true).append(true).open(log)?);
    Ok(c)
}

fn spawn(ns: Option<&str>, args: &[String], log: &std::path::Path) -> Res<Kid> {
    let c = in_ns(ns, args, log)?.stdout(Stdio::null()).spawn()?;
    Ok(Kid(c, args.join(" ")))
}

fn output(ns: Option<&str>, args: &[String], log: &std::path::Path) -> Res<String> {
    let o = in_ns(ns, args, log)?.output()?;
    let s = String::from_utf8_lossy(&o.stdout).to_string();
    if !o.status.success() {
        return err(format!("{} failed: {s}", args.join(" ")));
    }
    Ok(s)
}

fn sv(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}

/// Tunnel wake modes compared.
fn mode_flags(mode: &str, wake_a: &str, wake_b: &str) -> Res<(Vec<String>, Vec<String>)> {
    let (a, b): (Vec<String>, Vec<String>) = match mode {
        // upstream's own reactive usage: --reactive --listener <event service of the data>
        "reactive" => (
            sv(&["--reactive", "--listener", wake_a]),
            sv(&["--reactive", "--listener", wake_b]),
        ),
        "reactive-only" => (sv(&["--reactive"]), sv(&["--reactive"])),
        m if m.starts_with("poll") => {
            let ms = &m[4..];
            (sv(&["--poll", ms]), sv(&["--poll", ms]))
        }
        // reactive + listener for propagation, discover() at most every 100 ms (own driver,
        // same library calls; not what the CLI does)
        "tuned" => (
            sv(&["--reactive", "--listener", wake_a, "--poll", "100", "--discover-every", "100"]),
            sv(&["--reactive", "--listener", wake_b, "--poll", "100", "--discover-every", "100"]),
        ),
        m if m.starts_with("rpoll") => {
            let ms = &m[5..];
            (
                sv(&["--reactive", "--listener", wake_a, "--poll", ms]),
                sv(&["--reactive", "--listener", wake_b, "--poll", ms]),
            )
        }
        m => return err(format!("unknown mode {m}")),
    };
    Ok((a, b))
}

struct Tunnels {
    _b: Kid,
    _a: Kid,
}

fn start_tunnels(mode: &str, wake_a: &str, wake_b: &str, log: &std::path::Path) -> Res<Tunnels> {
    let (fa, fb) = mode_flags(mode, wake_a, wake_b)?;
    let ep = format!("tcp/{ADDR_B}:{ZPORT}");
    let mut ab = sv(&["tunnel", "--side", "b", "--listen", &ep]);
    ab.extend(fb);
    let b = spawn(Some(NS_B), &ab, log)?;
    std::thread::sleep(Duration::from_millis(500));
    let mut aa = sv(&["tunnel", "--side", "a", "--connect", &ep]);
    aa.extend(fa);
    let a = spawn(Some(NS_A), &aa, log)?;
    std::thread::sleep(Duration::from_millis(1500));
    Ok(Tunnels { _b: b, _a: a })
}

fn latency_run(
    mode: &str,
    size: usize,
    count: usize,
    warmup: usize,
    log: &std::path::Path,
) -> Res<String> {
    if mode == "zenoh" {
        let ep = format!("tcp/{ADDR_B}:{}", ZPORT + 1);
        let _e = spawn(Some(NS_B), &sv(&["zecho", "--listen", &ep]), log)?;
        std::thread::sleep(Duration::from_millis(500));
        let out = output(
            Some(NS_A),
            &sv(&[
                "zping", "--connect", &ep, "--size", &size.to_string(), "--count",
                &count.to_string(), "--warmup", &warmup.to_string(),
            ]),
            log,
        )?;
        return Ok(out.trim().to_string());
    }
    let svc = format!("tb/lat/{mode}/{size}");
    let local = mode == "local";
    let _t = if local {
        None
    } else {
        Some(start_tunnels(
            mode,
            &format!("{svc}/ping"),
            &format!("{svc}/pong"),
            log,
        )?)
    };
    let (sa, sb, na, nb) = if local {
        ("l", "l", Some(NS_A), Some(NS_A))
    } else {
        ("a", "b", Some(NS_A), Some(NS_B))
    };
    let _echo = spawn(
        nb,
        &sv(&["echo", "--side", sb, "--svc", &svc, "--size", &size.to_string()]),
        log,
    )?;
    std::thread::sleep(Duration::from_millis(300));
    let out = output(
        na,
        &sv(&[
            "ping",
            "--side",
            sa,
            "--svc",
            &svc,
            "--size",
            &size.to_string(),
            "--count",
            &count.to_string(),
            "--warmup",
            &warmup.to_string(),
            "--label",
            mode,
        ]),
        log,
    )?;
    Ok(out.trim().to_string())
}

fn discovery_run(mode: &str, log: &std::path::Path) -> Res<String> {
    let svc = format!("tb/disc/{mode}");
    let wake = format!("tb/disc/{mode}/wake");
    let _t = start_tunnels(mode, &wake, &wake, log)?;
    let mut pa = sv(&["dpub", "--side", "a", "--svc", &svc, "--secs", "12"]);
    if mode.starts_with("reactive") || mode.starts_with("rpoll") {
        pa.extend(sv(&["--wake", &wake]));
    }
    let sub = in_ns(
        Some(NS_B),
        &sv(&["dsub", "--side", "b", "--svc", &svc, "--secs", "10"]),
        log,
    )?
    .stdout(Stdio::piped())
    .spawn()?;
    let sub = Kid(sub, "dsub".into());
    let publ = in_ns(Some(NS_A), &pa, log)?.stdout(Stdio::piped()).spawn()?;
    let mut publ = Kid(publ, "dpub".into());
    let mut pub_out = String::new();
    {
        use std::io::BufRead;
        let mut r = std::io::BufReader::new(publ.0.stdout.take().unwrap());
        r.read_line(&mut pub_out)?;
    }
    let mut sub = sub;
    let mut sub_out = String::new();
    {
        use std::io::Read;
        sub.0.stdout.take().unwrap().read_to_string(&mut sub_out)?;
    }
    let _ = sub.0.wait();
    drop(publ);
    let num = |s: &str, k: &str| -> Option<u64> {
        s.split_whitespace()
            .find_map(|w| w.strip_prefix(k))
            .and_then(|v| v.parse().ok())
    };
    let t0 = num(&pub_out, "created_ns=");
    let t1 = num(&sub_out, "opened_ns=");
    let t2 = num(&sub_out, "first_sample_ns=");
    let ms = |t: Option<u64>| match (t0, t) {
        (Some(a), Some(b)) => format!("{:.1}", (b as f64 - a as f64) / 1e6),
        _ => "never (10 s)".into(),
    };
    let qos = sub_out
        .lines()
        .find_map(|l| l.split_once("mirror_qos: ").map(|(_, q)| q.to_string()))
        .unwrap_or_else(|| "-".into());
    Ok(format!(
        "DISCOVERY mode={mode} mirror_visible_ms={} first_sample_ms={} | {qos}",
        ms(t1),
        ms(t2)
    ))
}

fn burst_run(mode: &str, n: u64, size: usize, log: &std::path::Path) -> Res<String> {
    let svc = format!("tb/burst/{mode}/{n}");
    let _t = start_tunnels(mode, &svc, &svc, log)?;
    let rx = in_ns(
        Some(NS_B),
        &sv(&[
            "burst", "--role", "rx", "--side", "b", "--svc", &svc, "--n", &n.to_string(),
            "--size", &size.to_string(), "--secs", "12",
        ]),
        log,
    )?
    .stdout(Stdio::piped())
    .spawn()?;
    let mut rx = Kid(rx, "burst rx".into());
    let _tx = spawn(
        Some(NS_A),
        &sv(&[
            "burst", "--role", "tx", "--side", "a", "--svc", &svc, "--n", &n.to_string(),
            "--size", &size.to_string(), "--delay", "3000",
        ]),
        log,
    )?;
    let mut out = String::new();
    {
        use std::io::Read;
        rx.0.stdout.take().unwrap().read_to_string(&mut out)?;
    }
    Ok(format!("mode={mode} size={size} {}", out.trim()))
}

fn cleanup_iox_files() {
    // only what our own prefixes/roots created
    if let Ok(d) = std::fs::read_dir("/dev/shm") {
        for e in d.flatten() {
            let n = e.file_name().to_string_lossy().to_string();
            if n.starts_with("tb_a_") || n.starts_with("tb_b_") || n.starts_with("tb_l_") {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
    let _ = std::fs::remove_dir_all(ROOT_BASE);
}

fn cmd_run(a: &Args) -> Res<()> {
    let count = a.num("--count", 2000) as usize;
    let warmup = a.num("--warmup", 200) as usize;
    let sizes: Vec<usize> = a
        .get("--sizes")
        .unwrap_or_else(|| "556,56100".into())
        .split(',')
        .map(|s| s.parse().unwrap())
        .collect();
    let modes: Vec<String> = a
        .get("--modes")
        .unwrap_or_else(|| "local,reactive,poll1".into())
        .split(',')
        .map(String::from)
        .collect();
    let disc: Vec<String> = a
        .get("--discovery")
        .map(|s| s.split(',').map(String::from).collect())
        .unwrap_or_default();
    let bursts: Vec<String> = a
        .get("--burst")
        .map(|s| s.split(',').map(String::from).collect())
        .unwrap_or_default();
    let log = PathBuf::from(a.get("--log").unwrap_or_else(|| "/tmp/tunnel-bench-run.log".into()));
    cleanup_iox_files();
    let _ns = Netns::make()?;
    let hold = a.num("--hold", 0);
    let _holders = if hold > 0 {
        let h = (
            spawn(Some(NS_A), &sv(&["hold", "--side", "a", "--n", &hold.to_string()]), &log)?,
            spawn(Some(NS_B), &sv(&["hold", "--side", "b", "--n", &hold.to_string()]), &log)?,
        );
        std::thread::sleep(Duration::from_secs(2 + hold / 100));
        Some(h)
    } else {
        None
    };
    let mut fail = None;
    for m in &modes {
        for &s in &sizes {
            // poll100 is slow (~0.2 s a round trip): fewer round trips
            let (c, w) = if m == "poll100" {
                (count.min(300), warmup.min(20))
            } else {
                (count, warmup)
            };
            match latency_run(m, s, c, w, &log) {
                Ok(r) => println!("{r}"),
                Err(e) => {
                    println!("FAILED mode={m} size={s}: {e}");
                    fail = Some(e.to_string());
                }
            }
            std::io::stdout().flush()?;
        }
    }
    for m in &disc {
        match discovery_run(m, &log) {
            Ok(r) => println!("{r}"),
            Err(e) => println!("FAILED discovery mode={m}: {e}"),
        }
        std::io::stdout().flush()?;
    }
    for b in &bursts {
        // mode:n:size
        let v: Vec<&str> = b.split(':').collect();
        let r = burst_run(v[0], v[1].parse()?, v[2].parse()?, &log);
        match r {
            Ok(r) => println!("BURST {r}"),
            Err(e) => println!("FAILED burst {b}: {e}"),
        }
        std::io::stdout().flush()?;
    }
    std::thread::sleep(Duration::from_millis(300));
    cleanup_iox_files();
    match fail {
        Some(e) => err(e),
        None => Ok(()),
    }
}

fn main() -> std::process::ExitCode {
    let argv: Vec<String> = std::env::args().skip(1).collect();
    let cmd = argv.first().cloned().unwrap_or_default();
    let a = Args(argv);
    let r = match cmd.as_str() {
        "run" => cmd_run(&a),
        "tunnel" => cmd_tunnel(&a),
        "echo" => cmd_echo(&a),
        "ping" => cmd_ping(&a),
        "dpub" => cmd_dpub(&a),
        "dsub" => cmd_dsub(&a),
        "burst" => cmd_burst(&a),
        "hold" => cmd_hold(&a),
        "zecho" => cmd_zecho(&a),
        "zping" => cmd_zping(&a),
        _ => err("usage: tunnel-bench run|tunnel|echo|ping|dpub|dsub|burst ..."),
    };
    match r {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("tunnel-bench {cmd}: error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}
