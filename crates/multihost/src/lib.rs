//! # swarm-multihost: a fleet spread over several machines
//!
//! One run keeps one world-server, on the first host; the agents of every other host talk
//! shared memory with a local stand-in of the world there
//! ([`swarm_ipc::relay::RelayHost`]), and the world's host has a local stand-in of those
//! agents ([`swarm_ipc::relay::RelayTap`]). This crate carries the frames between the
//! two over [zenoh] 1.x (TCP only) and owns the run's control requests to a host daemon
//! (`orchestrator host`). It is the only crate that depends on zenoh; no transport of our own.
//!
//! ## Keys (per run id `<run>` and remote host index `<h>`)
//! | key | what | who writes |
//! |---|---|---|
//! | `swarm/hostd/ctl` | queryable: challenges, hand-shake, start a run's agents, credentials, process actions on them ([`far`]) | the daemon answers |
//! | `swarm/<run>/<h>/down` | downlink frames of host h's slots | the world's host |
//! | `swarm/<run>/<h>/up` | uplinks of host h's slots | host h |
//! | `swarm/<run>/<h>/events` | the ends of host h's agent processes ([`far::DeathReport`]) | host h |
//! | `swarm/<run>/alive/world` | liveliness token of the world's side | the world's host |
//! | `swarm/<run>/alive/<h>` | liveliness token of host h's side of the run | host h |
//!
//! Frames go out reliable, `CongestionControl::Block`, `express` (no batching: a lockstep
//! phase is one frame per agent and waits for the answers). zenoh delivers a publisher's
//! samples in order and does not lose them while the session lives, so the relay keeps the
//! transport's sequence numbers intact; a lost link ends the session after the lease
//! ([`LEASE_MS`]) and the liveliness tokens of the other side vanish. The orchestrator's
//! session reconnects by itself once the daemon's endpoint answers again (the link
//! restored, or the daemon restarted), and the lost host rejoins the run ([`hosts`]).
//!
//! ## Who may ask the daemon
//! Every control request is signed with the key both sides hold (`--key FILE` on the
//! daemon, `key = "FILE"` in the hosts file) against a challenge the daemon issued for it
//! and takes back at once ([`auth`]); the daemon refuses, logs and counts any other, and
//! spawns nothing for it. The data keys of a running run (frames, liveliness, the agents'
//! death reports) are not signed: the world's admission checks the uplinks' slot
//! credentials (a forged death report makes a slot's agent count as ended until it is
//! respawned).
//!
//! ## Where the link listens
//! Only the daemon listens, on exactly the endpoint it is given (`--listen tcp/ADDR:PORT`);
//! the orchestrator connects to each host's endpoint and listens nowhere. Multicast
//! scouting and gossip are off: nothing is discovered, nothing is announced.
//!
//! ```
//! // the daemon listens on exactly one TCP endpoint
//! assert!(swarm_multihost::check_endpoint("tcp/192.168.1.20:7447").is_ok());
//! assert!(swarm_multihost::check_endpoint("udp/192.168.1.20:7447").is_err());
//! ```

// an IPC/process crate: raw file descriptors, signals, shared-memory records
#![allow(unsafe_code)]

mod agents;
pub mod auth;
pub mod daemon;
pub mod far;
pub mod hosts;
mod pump;

pub use auth::Key;
pub use pump::{pump_host, pump_tap, Next, PumpStats};
/// A side's liveliness token ([`declare_alive`]).
pub use zenoh::liveliness::LivelinessToken as AliveToken;

use serde::{Deserialize, Serialize};
use std::time::Duration;
use zenoh::Wait;

/// The link's zenoh session lease (ms): a peer silent this long is gone (keep-alives go 4
/// times per lease). zenoh's default is 10 s.
pub const LEASE_MS: u64 = 3000;

/// The daemon's control key.
pub const CTL_KEY: &str = "swarm/hostd/ctl";

/// Errors of the link.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// A zenoh call failed.
    #[error("{what}: {detail}")]
    Zenoh {
        /// What was being done.
        what: String,
        /// zenoh's error message.
        detail: String,
    },
    /// A relay call on the run's table failed.
    #[error("{what}")]
    Relay {
        /// What was being done.
        what: String,
        /// The relay's error.
        #[source]
        source: swarm_ipc::TransportError,
    },
    /// The daemon refused a request, or answered nonsense.
    #[error("host {endpoint}: {message}")]
    Refused {
        /// The daemon's endpoint.
        endpoint: String,
        /// Why it refused (or what was wrong with its answer).
        message: String,
    },
    /// Bad configuration (an endpoint, a key).
    #[error("{0}")]
    Config(String),
    /// An operating-system call failed.
    #[error("{what}")]
    Io {
        /// What was being done.
        what: String,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
}

/// A result with a [`BridgeError`].
pub type Result<T> = std::result::Result<T, BridgeError>;

pub(crate) fn zerr(what: impl Into<String>, e: impl std::fmt::Display) -> BridgeError {
    BridgeError::Zenoh {
        what: what.into(),
        detail: e.to_string(),
    }
}

/// `tcp/HOST:PORT` with a numeric port: the only transport built in.
pub fn check_endpoint(ep: &str) -> Result<()> {
    let rest = ep.strip_prefix("tcp/").ok_or_else(|| {
        BridgeError::Config(format!("endpoint {ep:?}: only tcp/HOST:PORT is supported"))
    })?;
    let (host, port) = rest
        .rsplit_once(':')
        .ok_or_else(|| BridgeError::Config(format!("endpoint {ep:?}: no :PORT")))?;
    if host.is_empty() || port.parse::<u16>().is_err() {
        return Err(BridgeError::Config(format!(
            "endpoint {ep:?}: want tcp/HOST:PORT with a port in 0..=65535"
        )));
    }
    Ok(())
}

/// The zenoh configuration of one side: peer mode, listening on `listen` only (none: not at
/// all), connecting to `connect` only, no scouting, no gossip, the link's lease.
pub fn link_config(listen: Option<&str>, connect: Option<&str>) -> Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    let list = |ep: Option<&str>| -> Result<String> {
        match ep {
            Some(e) => {
                check_endpoint(e)?;
                Ok(serde_json::to_string(&[e]).unwrap_or_default())
            }
            None => Ok("[]".into()),
        }
    };
    let set = |c: &mut zenoh::Config, k: &str, v: &str| {
        c.insert_json5(k, v)
            .map_err(|e| zerr(format!("zenoh config {k} = {v}"), e))
    };
    set(&mut c, "mode", "\"peer\"")?;
    set(&mut c, "listen/endpoints", &list(listen)?)?;
    set(&mut c, "connect/endpoints", &list(connect)?)?;
    set(&mut c, "scouting/multicast/enabled", "false")?;
    set(&mut c, "scouting/gossip/enabled", "false")?;
    set(&mut c, "transport/link/tx/lease", &LEASE_MS.to_string())?;
    // a daemon whose orchestrator is not up yet retries; the orchestrator must not wait long
    set(&mut c, "connect/timeout_ms", "5000")?;
    set(&mut c, "connect/exit_on_failure", "true")?;
    // once connected, a lost session is retried for good (zenoh does it): every 0.25 s at
    // first, then every second, so that a host whose link comes back rejoins within ~1 s
    set(
        &mut c,
        "connect/retry",
        r#"{"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}"#,
    )?;
    Ok(c)
}

/// An open zenoh session of the link (a clone shares the session).
#[derive(Clone)]
pub struct Link {
    /// The zenoh session.
    pub session: zenoh::Session,
    /// What it listens on or connects to (for messages).
    pub endpoint: String,
}

impl Link {
    /// The daemon's side: listens on `endpoint` only.
    pub fn listen(endpoint: &str) -> Result<Link> {
        let session = zenoh::open(link_config(Some(endpoint), None)?)
            .wait()
            .map_err(|e| zerr(format!("listening on {endpoint}"), e))?;
        Ok(Link {
            session,
            endpoint: endpoint.into(),
        })
    }

    /// The orchestrator's side: connects to `endpoint` only, listens nowhere.
    pub fn connect(endpoint: &str) -> Result<Link> {
        let session = zenoh::open(link_config(None, Some(endpoint))?)
            .wait()
            .map_err(|e| zerr(format!("connecting to host {endpoint}"), e))?;
        Ok(Link {
            session,
            endpoint: endpoint.into(),
        })
    }

    /// One control request to the daemon at the other end, signed with `key` against a
    /// challenge the daemon issues for it; its answer, whose MAC is checked against `key`.
    /// Without a key the request goes unsigned, and the daemon refuses it (naming what is
    /// missing).
    pub fn call(&self, key: Option<&Key>, req: &Request, timeout: Duration) -> Result<Reply> {
        let refused = |message: String| BridgeError::Refused {
            endpoint: self.endpoint.clone(),
            message,
        };
        let from = whoami();
        let Some(key) = key else {
            let ask = Ask::Unsigned {
                from,
                request: req.clone(),
            };
            self.ask(&ask, timeout)?;
            return Err(refused(
                "it accepted a request without a key: not a daemon of this build".into(),
            ));
        };
        let body = serde_json::to_string(req).map_err(|e| BridgeError::Config(e.to_string()))?;
        let Answer::Challenge { nonce } = self.ask(&Ask::Challenge, timeout)? else {
            return Err(refused(
                "it answered a challenge request with something else".into(),
            ));
        };
        let nonce = auth::parse_nonce(&nonce)
            .ok_or_else(|| refused("its challenge is not 32 bytes of hex".into()))?;
        let mac = key.sign_request(&nonce, &from, &body);
        let ask = Ask::Signed {
            from,
            nonce: auth::hex(&nonce),
            body,
            mac,
        };
        let Answer::Signed { body, mac } = self.ask(&ask, timeout)? else {
            return Err(refused(
                "it answered a signed request with a challenge".into(),
            ));
        };
        if !key.verify_reply(&nonce, &body, &mac) {
            return Err(refused(format!(
                "{REFUSED}its answer is not signed with this side's key: another key there, or \
                 not the daemon it should be"
            )));
        }
        serde_json::from_str(&body)
            .map_err(|e| refused(format!("unreadable answer ({e}): a different build?")))
    }

    /// One message to the daemon; its answer (an error answer is a [`BridgeError::Refused`]).
    fn ask(&self, ask: &Ask, timeout: Duration) -> Result<Answer> {
        let body = serde_json::to_vec(ask).map_err(|e| BridgeError::Config(e.to_string()))?;
        let replies = self
            .session
            .get(CTL_KEY)
            .payload(body)
            .timeout(timeout)
            .wait()
            .map_err(|e| zerr(format!("asking host {}", self.endpoint), e))?;
        let refused = |message: String| BridgeError::Refused {
            endpoint: self.endpoint.clone(),
            message,
        };
        match replies.recv() {
            Ok(reply) => match reply.into_result() {
                Ok(sample) => {
                    let bytes = sample.payload().to_bytes();
                    let answer: std::result::Result<Answer, String> =
                        serde_json::from_slice(&bytes).map_err(|e| {
                            refused(format!("unreadable answer ({e}): a different build?"))
                        })?;
                    answer.map_err(refused)
                }
                Err(e) => Err(refused(format!(
                    "error reply: {}",
                    String::from_utf8_lossy(&e.payload().to_bytes())
                ))),
            },
            Err(_) => Err(refused(format!(
                "no answer within {} s (is `orchestrator host --listen {}` running there?)",
                timeout.as_secs_f64(),
                self.endpoint
            ))),
        }
    }
}

/// Who this process claims to be in its requests (logged by the daemon, not trusted).
fn whoami() -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
    format!("orchestrator pid {} on {}", std::process::id(), host.trim())
}

/// Downlink frames of remote host `host` of run `run`.
pub fn down_key(run: &str, host: usize) -> String {
    format!("swarm/{run}/{host}/down")
}

/// Uplinks of remote host `host` of run `run`.
pub fn up_key(run: &str, host: usize) -> String {
    format!("swarm/{run}/{host}/up")
}

/// The ends of remote host `host`'s agent processes in run `run` ([`far::DeathReport`]).
pub fn events_key(run: &str, host: usize) -> String {
    format!("swarm/{run}/{host}/events")
}

/// Liveliness of the world's side of run `run`.
pub fn world_alive_key(run: &str) -> String {
    format!("swarm/{run}/alive/world")
}

/// Liveliness of remote host `host`'s side of run `run`.
pub fn host_alive_key(run: &str, host: usize) -> String {
    format!("swarm/{run}/alive/{host}")
}

/// What this build speaks: compared in the hand-shake, before anything is started.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct BuildId {
    /// [`swarm_ipc::relay::PROTOCOL_VERSION`].
    pub protocol: u32,
    /// [`swarm_ipc::relay::WIRE_FINGERPRINT`].
    pub wire: u64,
    /// The crate version.
    pub version: String,
}

impl BuildId {
    /// This build's.
    pub fn this() -> BuildId {
        BuildId {
            protocol: swarm_ipc::relay::PROTOCOL_VERSION,
            wire: swarm_ipc::relay::WIRE_FINGERPRINT,
            version: env!("CARGO_PKG_VERSION").into(),
        }
    }

    /// `Err(reason)` when `other` cannot take part in a run with this build.
    pub fn check(&self, other: &BuildId) -> std::result::Result<(), String> {
        if self == other {
            return Ok(());
        }
        Err(format!(
            "different build: protocol version {} (wire {:#x}, version {}) here, protocol version {} (wire {:#x}, version {}) there; run the same build on every host",
            self.protocol, self.wire, self.version, other.protocol, other.wire, other.version
        ))
    }
}

/// Starting the agents of a run's slots on a host.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StartRun {
    /// The world's run id (names the zenoh keys).
    pub run: String,
    /// This host's index among the run's remote hosts.
    pub host: usize,
    /// Fleet size (QoS and heard capacity are sized for it).
    pub n_agents: usize,
    /// The slots whose agents this host runs.
    pub slots: Vec<usize>,
    /// Per slot (as `slots`), the generation of the process to spawn there; empty: all 0
    /// (the run's start). A host that rejoins the run starts the slots' next generations.
    #[serde(default)]
    pub generations: Vec<u32>,
    /// The agent setup (JSON) every agent reads.
    pub setup: String,
    /// `Some(speed)`: agents run `--clock realtime --speed speed`.
    pub realtime: Option<f64>,
}

/// A control request to the daemon.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub enum Request {
    /// The hand-shake: the orchestrator's build.
    Hello(BuildId),
    /// Create the run's local services and spawn its agents (credentials follow).
    Start(StartRun),
    /// The slot credentials (`Credential::to_line`) of the spawned processes, per slot.
    Credentials {
        /// The world's run id (as in [`StartRun::run`]).
        run: String,
        /// `(slot, credential line)` per spawned agent.
        lines: Vec<(usize, String)>,
    },
    /// Process actions on a run's slots, in order ([`far`]).
    Agents(far::AgentRequest),
}

/// The daemon's answer.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub enum Reply {
    /// The daemon's build (it accepted the hand-shake).
    Hello(BuildId),
    /// The agents were spawned: the host's local run id and `(slot, pid)` per agent.
    Started {
        /// The host's local run id.
        local_run: String,
        /// `(slot, pid)` per spawned agent.
        pids: Vec<(usize, u32)>,
    },
    /// What came of each action of a [`Request::Agents`], in order.
    Agents(Vec<far::ActAnswer>),
    /// Done.
    Ok,
}

impl Request {
    /// What it asks for, in a few words (for the daemon's log).
    pub fn claim(&self) -> String {
        match self {
            Request::Hello(b) => format!(
                "a hand-shake (protocol version {}, version {:?})",
                b.protocol, b.version
            ),
            Request::Start(s) => format!("the start of run {:?} ({} agents)", s.run, s.slots.len()),
            Request::Credentials { run, lines } => {
                format!("the credentials of run {run:?} ({} agents)", lines.len())
            }
            Request::Agents(a) => {
                format!("{} process actions in run {:?}", a.acts.len(), a.run)
            }
        }
    }
}

/// What goes to the daemon's control key ([`auth`] has the protocol).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub enum Ask {
    /// A fresh challenge, for one signed request.
    Challenge,
    /// A request with its answer to a challenge.
    Signed {
        /// Who asks (a claim: logged, covered by the MAC, not otherwise trusted).
        from: String,
        /// The challenge (hex), as the daemon issued it.
        nonce: String,
        /// The request's JSON text ([`Request`]), exactly the bytes the MAC covers.
        body: String,
        /// [`Key::sign_request`] of `nonce`, `from` and `body` (hex).
        mac: String,
    },
    /// A request without a key (refused: the daemon says what is missing).
    Unsigned {
        /// Who asks.
        from: String,
        /// What it asks for.
        request: Request,
    },
}

/// The daemon's answer (inside `Ok` of a `Result<Answer, String>`; `Err` is a refusal).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub enum Answer {
    /// A fresh challenge (hex).
    Challenge {
        /// The nonce.
        nonce: String,
    },
    /// The answer to a signed request.
    Signed {
        /// The [`Reply`]'s JSON text.
        body: String,
        /// [`Key::sign_reply`] of the challenge and `body` (hex).
        mac: String,
    },
}

/// Answers the daemon's control requests until `stop` returns true (looked at every
/// 100 ms): challenges from `gate`, and the requests it admits with `handle`. A request
/// that does not prove the key is refused, logged with what it claimed and counted by
/// `gate`; `handle` never sees it.
pub fn serve_ctl(
    link: &Link,
    gate: &mut auth::Gate,
    mut handle: impl FnMut(Request) -> std::result::Result<Reply, String>,
    stop: impl Fn() -> bool,
) -> Result<()> {
    let q = link
        .session
        .declare_queryable(CTL_KEY)
        .wait()
        .map_err(|e| zerr("declaring the control queryable", e))?;
    while !stop() {
        let query = match q.recv_timeout(Duration::from_millis(100)) {
            Ok(Some(q)) => q,
            Ok(None) => continue,
            Err(e) => return Err(zerr("receiving a control request", e)),
        };
        let bytes = query.payload().map(|p| p.to_bytes().to_vec());
        let answer = answer_ask(gate, bytes.as_deref().unwrap_or_default(), &mut handle);
        match &answer {
            // logged with the peer's claim already
            Err(e) if e.starts_with(REFUSED) => {}
            Err(e) => tracing::warn!(error = %e, "control request refused"),
            Ok(_) => {}
        }
        let body = serde_json::to_vec(&answer).unwrap_or_default();
        if let Err(e) = query.reply(query.key_expr().clone(), body).wait() {
            tracing::warn!(error = %e, "answering a control request failed");
        }
    }
    Ok(())
}

/// How the daemon's answer to a request that did not prove the key begins.
pub const REFUSED: &str = "refused: ";

/// At most this many characters of a peer's claims go into the log.
const CLAIM_CHARS: usize = 160;

/// Logs a refusal of a request that did not prove the key (already counted by `gate`);
/// what to answer.
fn refusal(gate: &auth::Gate, from: &str, claim: &str, why: &auth::Refusal) -> String {
    let cut = |s: &str| -> String { s.chars().take(CLAIM_CHARS).collect() };
    let (from, claim) = (cut(from), cut(claim));
    let n = gate.refused();
    eprintln!("host: refused {claim} from {from:?}: {why} ({n} refused so far)");
    tracing::info!(%from, %claim, reason = %why, refused = n, "request refused: it did not prove the key");
    format!("{REFUSED}{why}")
}

fn answer_ask(
    gate: &mut auth::Gate,
    bytes: &[u8],
    handle: &mut impl FnMut(Request) -> std::result::Result<Reply, String>,
) -> std::result::Result<Answer, String> {
    let ask = match serde_json::from_slice::<Ask>(bytes) {
        Ok(a) => a,
        Err(e) => {
            gate.count_refusal();
            let why = auth::Refusal::Unreadable(format!(
                "{e}: a different build? this host runs protocol version {}",
                swarm_ipc::relay::PROTOCOL_VERSION
            ));
            return Err(refusal(gate, "?", "an unreadable request", &why));
        }
    };
    match ask {
        Ask::Challenge => gate
            .challenge(std::time::Instant::now())
            .map(|n| Answer::Challenge {
                nonce: auth::hex(&n),
            })
            .map_err(|e| format!("{e}")),
        Ask::Unsigned { from, request } => {
            gate.count_refusal();
            Err(refusal(
                gate,
                &from,
                &request.claim(),
                &auth::Refusal::NoKey,
            ))
        }
        Ask::Signed {
            from,
            nonce,
            body,
            mac,
        } => {
            let request = serde_json::from_str::<Request>(&body);
            let claim = match &request {
                Ok(r) => r.claim(),
                Err(_) => "an unreadable request".into(),
            };
            let nonce = match gate.admit(&nonce, &from, &body, &mac, std::time::Instant::now()) {
                Ok(n) => n,
                Err(why) => return Err(refusal(gate, &from, &claim, &why)),
            };
            let request = request.map_err(|e| {
                format!(
                    "unreadable request ({e}): a different build? this host runs protocol \
                     version {}",
                    swarm_ipc::relay::PROTOCOL_VERSION
                )
            })?;
            let reply = handle(request)?;
            let body =
                serde_json::to_string(&reply).map_err(|e| format!("writing the answer: {e}"))?;
            let mac = gate.sign_reply(&nonce, &body);
            Ok(Answer::Signed { body, mac })
        }
    }
}

/// A liveliness watch: true once the token at `key` was seen and then vanished (or never
/// appears within `appear_within`).
pub struct AliveWatch {
    seen: std::sync::Arc<std::sync::atomic::AtomicBool>,
    gone: std::sync::Arc<std::sync::atomic::AtomicBool>,
    since: std::time::Instant,
    appear_within: Duration,
    _sub: zenoh::pubsub::Subscriber<()>,
}

impl AliveWatch {
    /// Watches `key` on `link`.
    pub fn new(link: &Link, key: &str, appear_within: Duration) -> Result<AliveWatch> {
        use std::sync::atomic::{AtomicBool, Ordering};
        use std::sync::Arc;
        let seen = Arc::new(AtomicBool::new(false));
        let gone = Arc::new(AtomicBool::new(false));
        let (s, g) = (seen.clone(), gone.clone());
        let sub = link
            .session
            .liveliness()
            .declare_subscriber(key)
            .history(true)
            .callback(move |sample| match sample.kind() {
                zenoh::sample::SampleKind::Put => s.store(true, Ordering::SeqCst),
                zenoh::sample::SampleKind::Delete => g.store(true, Ordering::SeqCst),
            })
            .wait()
            .map_err(|e| zerr(format!("watching {key}"), e))?;
        Ok(AliveWatch {
            seen,
            gone,
            since: std::time::Instant::now(),
            appear_within,
            _sub: sub,
        })
    }

    /// Whether the other side is gone.
    pub fn gone(&self) -> bool {
        use std::sync::atomic::Ordering;
        self.gone.load(Ordering::SeqCst)
            || (!self.seen.load(Ordering::SeqCst) && self.since.elapsed() > self.appear_within)
    }
}

/// Declares this side's liveliness token at `key` (it vanishes with the session or the link).
pub fn declare_alive(link: &Link, key: &str) -> Result<zenoh::liveliness::LivelinessToken> {
    link.session
        .liveliness()
        .declare_token(key)
        .wait()
        .map_err(|e| zerr(format!("declaring {key}"), e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_are_tcp_host_port_only() {
        assert!(check_endpoint("tcp/10.231.0.2:7447").is_ok());
        assert!(check_endpoint("tcp/[::1]:7447").is_ok());
        assert!(check_endpoint("udp/10.0.0.1:7447").is_err());
        assert!(check_endpoint("tcp/10.0.0.1").is_err());
        assert!(check_endpoint("tcp/:7447").is_err());
        assert!(check_endpoint("tcp/h:99999").is_err());
    }

    #[test]
    fn a_different_build_is_named_in_the_refusal() {
        let a = BuildId::this();
        assert!(a.check(&a.clone()).is_ok());
        let mut b = a.clone();
        b.protocol += 1;
        let e = a.check(&b).unwrap_err();
        assert!(e.contains("different build"), "{e}");
        assert!(
            e.contains(&format!("protocol version {}", b.protocol)),
            "{e}"
        );
    }

    /// One request through the daemon's answering (no zenoh): the answer, and whether
    /// `handle` was reached.
    fn through_the_gate(gate: &mut auth::Gate, ask: &Ask) -> (Result<Answer>, bool) {
        let mut reached = false;
        let bytes = serde_json::to_vec(ask).unwrap();
        let answer = answer_ask(gate, &bytes, &mut |_req| {
            reached = true;
            Ok(Reply::Ok)
        })
        .map_err(|message| BridgeError::Refused {
            endpoint: "test".into(),
            message,
        });
        (answer, reached)
    }

    fn signed(gate: &mut auth::Gate, key: &Key, req: &Request) -> (Ask, auth::Nonce) {
        let (Ok(Answer::Challenge { nonce }), false) = through_the_gate(gate, &Ask::Challenge)
        else {
            panic!("no challenge")
        };
        let nonce = auth::parse_nonce(&nonce).unwrap();
        let body = serde_json::to_string(req).unwrap();
        let mac = key.sign_request(&nonce, "test", &body);
        let ask = Ask::Signed {
            from: "test".into(),
            nonce: auth::hex(&nonce),
            body,
            mac,
        };
        (ask, nonce)
    }

    #[test]
    fn only_requests_signed_with_the_key_reach_the_daemon() {
        let key = Key::from_hex(&"11".repeat(32)).unwrap();
        let wrong = Key::from_hex(&"22".repeat(32)).unwrap();
        let mut gate = auth::Gate::new(key.clone());
        let hello = Request::Hello(BuildId::this());
        // the right key: handled, and the answer is signed for this challenge
        let (ask, nonce) = signed(&mut gate, &key, &hello);
        let (answer, reached) = through_the_gate(&mut gate, &ask);
        let Ok(Answer::Signed { body, mac }) = answer else {
            panic!("{answer:?}")
        };
        assert!(reached);
        assert!(key.verify_reply(&nonce, &body, &mac));
        // the same answer again, a wrong key, no key, nonsense: refused, counted, not handled
        let (again, reached) = through_the_gate(&mut gate, &ask);
        assert!(!reached && format!("{}", again.unwrap_err()).contains("replayed"));
        let (ask, _) = signed(&mut gate, &wrong, &hello);
        let (e, reached) = through_the_gate(&mut gate, &ask);
        let e = e.unwrap_err().to_string();
        assert!(
            !reached && e.contains("refused: the key does not match"),
            "{e}"
        );
        let unsigned = Ask::Unsigned {
            from: "test".into(),
            request: hello,
        };
        let (e, reached) = through_the_gate(&mut gate, &unsigned);
        let e = e.unwrap_err().to_string();
        assert!(!reached && e.contains("refused: no key"), "{e}");
        let mut reached = false;
        let e = answer_ask(&mut gate, b"{\"Hello\":{}}", &mut |_| {
            reached = true;
            Ok(Reply::Ok)
        })
        .unwrap_err();
        assert!(!reached && e.contains("unreadable"), "{e}");
        assert_eq!((gate.admitted(), gate.refused()), (1, 4));
    }

    #[test]
    fn the_link_config_listens_only_where_told() {
        let c = link_config(None, Some("tcp/127.0.0.1:7")).unwrap();
        let text = format!("{c}");
        assert!(text.contains("127.0.0.1:7"), "{text}");
        assert!(link_config(Some("nope"), None).is_err());
    }
}
