//! # swarm-multihost: a fleet spread over several machines
//!
//! One run keeps one world-server, on the first host; the agents of every other host talk
//! iceoryx2 shared memory with a local stand-in of the world there
//! ([`swarm_ipc::relay::RelayHost`]), and the world's host has a local stand-in of those
//! agents ([`swarm_ipc::relay::RelayTap`]). This crate carries the frames between the
//! two over [zenoh] 1.x (TCP only) and owns the run's control requests to a host daemon
//! (`orchestrator host`). It is the only crate that depends on zenoh; no transport of our own.
//!
//! ## Keys (per run id `<run>` and remote host index `<h>`)
//! | key | what | who writes |
//! |---|---|---|
//! | `swarm/hostd/ctl` | queryable: hand-shake, start a run's agents, credentials, process actions on them ([`far`]) | the daemon answers |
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
pub mod daemon;
pub mod far;
pub mod hosts;
mod pump;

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
    /// An iceoryx2 relay call failed.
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

    /// One control request to the daemon at the other end; its answer.
    pub fn call(&self, req: &Request, timeout: Duration) -> Result<Reply> {
        let body = serde_json::to_vec(req).map_err(|e| BridgeError::Config(e.to_string()))?;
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
                    let answer: std::result::Result<Reply, String> = serde_json::from_slice(&bytes)
                        .map_err(|e| {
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

/// Answers the daemon's control requests with `handle`, until `stop` returns true (looked
/// at every 100 ms).
pub fn serve_ctl(
    link: &Link,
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
        let answer: std::result::Result<Reply, String> = match query.payload() {
            Some(p) => match serde_json::from_slice::<Request>(&p.to_bytes()) {
                Ok(req) => handle(req),
                Err(e) => Err(format!(
                    "unreadable request ({e}): a different build? this host runs protocol version {}",
                    swarm_ipc::relay::PROTOCOL_VERSION
                )),
            },
            None => Err("empty request".into()),
        };
        if let Err(e) = &answer {
            tracing::warn!(error = %e, "control request refused");
        }
        let body = serde_json::to_vec(&answer).unwrap_or_default();
        if let Err(e) = query.reply(query.key_expr().clone(), body).wait() {
            tracing::warn!(error = %e, "answering a control request failed");
        }
    }
    Ok(())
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

    #[test]
    fn the_link_config_listens_only_where_told() {
        let c = link_config(None, Some("tcp/127.0.0.1:7")).unwrap();
        let text = format!("{c}");
        assert!(text.contains("127.0.0.1:7"), "{text}");
        assert!(link_config(Some("nope"), None).is_err());
    }
}
