//! `orchestrator run --hosts hosts.toml`: a fleet spread over several machines. Every
//! request to a host's daemon is signed with the host's key (`key = "FILE"`, top level or
//! per `[[host]]`, relative to the hosts file; `crate::auth`) and its answers are checked
//! against it. The
//! world-server and the first share of agents stay here; every `[[host]]` runs its share of
//! agent processes under its daemon (`orchestrator host`, `host_cmd.rs`). Per remote host
//! one thread relays that host's slots between this machine's iceoryx2 services and the link
//! (`crate::pump_tap` around `swarm_ipc::relay::RelayTap`): the world-server
//! sees those agents as if they were local, and the run state (deadlines, dead agents)
//! treats them alike. A host that disappears stops answering, so its agents miss their
//! deadlines and count as dead; the run goes on.

use crate::{BuildId, Key, Link, PumpStats, Reply, Request, StartRun};
use anyhow::{bail, Context, Result};
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use swarm_ipc::relay::RelayTap;
use swarm_ipc::{RunId, TransportOptions};

/// How long a host's side may be gone before its bye arrives (liveliness and data travel
/// separately) and it still counts as a normal end.
const BYE_GRACE: Duration = Duration::from_millis(1000);

/// How long a control request may take (spawning a host's agents included).
const CALL_TIMEOUT: Duration = Duration::from_secs(30);

/// One `[[host]]` of hosts.toml.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HostEntry {
    /// The daemon's endpoint, `tcp/ADDR:PORT` (what it was started with as `--listen`).
    pub connect: String,
    /// Its key file (the same file as its daemon's `--key`), relative to the hosts file;
    /// overrides the top-level `key`.
    pub key: Option<String>,
    /// Number of agents it runs ...
    pub agents: Option<usize>,
    /// ... or its share of the fleet in (0, 1] (rounded down).
    pub share: Option<f64>,
}

/// hosts.toml.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HostsFile {
    /// The key file of every host without a `key` of its own, relative to the hosts file.
    pub key: Option<String>,
    /// The `[[host]]` entries.
    #[serde(rename = "host")]
    pub hosts: Vec<HostEntry>,
}

/// The slots of each remote host (contiguous ranges after this machine's).
#[derive(Debug, Clone)]
pub struct Split {
    /// The slots whose agents run on this machine.
    pub local: Vec<usize>,
    /// Per remote host: its daemon's endpoint and its slots.
    pub remote: Vec<(String, Vec<usize>)>,
    /// Per remote host: its key file and key (none: its requests go unsigned, and its
    /// daemon refuses them).
    pub keys: Vec<Option<(PathBuf, Key)>>,
}

/// Reads and checks hosts.toml against a fleet of `n` agents, and reads its key files.
pub fn plan(path: &Path, n: usize) -> Result<Split> {
    let text = swarm_engine::config::read_input(path)?;
    let file: HostsFile =
        toml::from_str(&text).with_context(|| format!("{}: not a hosts file", path.display()))?;
    let mut split = split(&file, n).with_context(|| format!("{}", path.display()))?;
    split.keys = keys(&file, path)?;
    Ok(split)
}

/// Each host's key: its own `key`, else the top-level one; paths relative to the hosts
/// file's folder.
fn keys(file: &HostsFile, path: &Path) -> Result<Vec<Option<(PathBuf, Key)>>> {
    let base = path.parent().unwrap_or(Path::new("."));
    let mut loaded: Vec<(PathBuf, Key)> = Vec::new();
    let mut out = Vec::new();
    for (i, h) in file.hosts.iter().enumerate() {
        let Some(name) = h.key.as_ref().or(file.key.as_ref()) else {
            out.push(None);
            continue;
        };
        let which = if h.key.is_some() {
            format!("host {i} ({})", h.connect)
        } else {
            "the top level".into()
        };
        if name.trim().is_empty() {
            bail!("{}: key of {which} is empty", path.display());
        }
        let p = base.join(name);
        let key = match loaded.iter().find(|(q, _)| *q == p) {
            Some((_, k)) => k.clone(),
            None => {
                let k =
                    Key::load(&p).with_context(|| format!("{}: key of {which}", path.display()))?;
                loaded.push((p.clone(), k.clone()));
                k
            }
        };
        out.push(Some((p, key)));
    }
    Ok(out)
}

fn split(file: &HostsFile, n: usize) -> Result<Split> {
    if file.hosts.is_empty() {
        bail!("no [[host]]: list at least one remote host");
    }
    let mut counts = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for (i, h) in file.hosts.iter().enumerate() {
        crate::check_endpoint(&h.connect).with_context(|| format!("host {i}: connect"))?;
        if !seen.insert(h.connect.clone()) {
            bail!("host {i}: {} is listed twice", h.connect);
        }
        let c = match (h.agents, h.share) {
            (Some(a), None) => a,
            (None, Some(s)) if s.is_finite() && s > 0.0 && s <= 1.0 => {
                (s * n as f64).floor() as usize
            }
            (None, Some(s)) => bail!("host {i}: share must be in (0, 1], got {s}"),
            _ => bail!("host {i}: give exactly one of `agents` or `share`"),
        };
        if c == 0 {
            bail!("host {i} ({}) would run no agent", h.connect);
        }
        counts.push(c);
    }
    let remote: usize = counts.iter().sum();
    if remote > n {
        bail!("the hosts take {remote} agents, the fleet has {n}");
    }
    let n_local = n - remote;
    let mut next = n_local;
    let remote = file
        .hosts
        .iter()
        .zip(counts)
        .map(|(h, c)| {
            let slots = (next..next + c).collect();
            next += c;
            (h.connect.clone(), slots)
        })
        .collect();
    Ok(Split {
        local: (0..n_local).collect(),
        keys: vec![None; file.hosts.len()],
        remote,
    })
}

struct Host {
    endpoint: String,
    slots: Vec<usize>,
    /// Its key file and key (none: requests go unsigned and are refused).
    key: Option<(PathBuf, Key)>,
    link: Link,
    local_run: Option<String>,
    watch: Option<crate::AliveWatch>,
    lost: bool,
    /// When its side of the run was first seen gone (a bye may still be on its way).
    gone_since: Option<std::time::Instant>,
    pump: Option<std::thread::JoinHandle<Result<()>>>,
    stats: Arc<PumpStats>,
    _token: Option<crate::AliveToken>,
}

/// The remote hosts of a run.
pub struct Remote {
    hosts: Vec<Host>,
    stop: Arc<AtomicBool>,
}

impl Remote {
    /// Connects to every host and checks its build. Nothing is started anywhere yet; a host
    /// that cannot be reached or runs another build is refused with an error naming it.
    pub fn connect(split: &Split) -> Result<Remote> {
        off_runtime(|| Self::connect_here(split))
    }

    fn connect_here(split: &Split) -> Result<Remote> {
        let mine = BuildId::this();
        let mut hosts = Vec::new();
        for (i, (endpoint, slots)) in split.remote.iter().enumerate() {
            let key = split.keys.get(i).cloned().flatten();
            let link = Link::connect(endpoint)
                .with_context(|| format!("connecting to host {endpoint}"))?;
            let reply = call(
                &link,
                key.as_ref(),
                &Request::Hello(mine.clone()),
                Duration::from_secs(10),
            )?;
            match reply {
                Reply::Hello(theirs) => {
                    if let Err(e) = mine.check(&theirs) {
                        bail!("host {endpoint}: {e}");
                    }
                }
                other => bail!("host {endpoint}: unexpected answer to the hand-shake: {other:?}"),
            }
            tracing::info!(host = %endpoint, agents = slots.len(), "host accepted the run's build");
            hosts.push(Host {
                endpoint: endpoint.clone(),
                slots: slots.clone(),
                key,
                link,
                local_run: None,
                watch: None,
                lost: false,
                gone_since: None,
                pump: None,
                stats: Arc::new(PumpStats::default()),
                _token: None,
            });
        }
        Ok(Remote {
            hosts,
            stop: Arc::new(AtomicBool::new(false)),
        })
    }

    /// Once the world-server has created the run's services: starts each host's relay, then
    /// its agents, and hands them their credentials.
    pub fn start(
        &mut self,
        run: &RunId,
        n_agents: usize,
        setup: &Path,
        realtime: Option<f64>,
        fleet: &swarm_fleet::supervisor::Fleet,
    ) -> Result<()> {
        let secret = fleet.secret().clone();
        off_runtime(|| self.start_here(run, n_agents, setup, realtime, &secret))
    }

    fn start_here(
        &mut self,
        run: &RunId,
        n_agents: usize,
        setup: &Path,
        realtime: Option<f64>,
        secret: &swarm_ipc::RunSecret,
    ) -> Result<()> {
        let setup_text = std::fs::read_to_string(setup)
            .with_context(|| format!("reading {}", setup.display()))?;
        for (h, host) in self.hosts.iter_mut().enumerate() {
            let token = crate::declare_alive(&host.link, &crate::world_alive_key(run.as_str()))?;
            host._token = Some(token);
            // the tap: its own thread (iceoryx2 ports are not Send), ready before any agent
            let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<()>>();
            let link = host.link.clone();
            let stop = self.stop.clone();
            let stats = host.stats.clone();
            let slots = host.slots.clone();
            let run_id = run.clone();
            let pump = std::thread::Builder::new()
                .name(format!("relay-{h}"))
                .spawn(move || -> Result<()> {
                    let tap = match RelayTap::open(
                        &run_id,
                        n_agents,
                        &slots,
                        &TransportOptions::default(),
                    ) {
                        Ok(t) => t,
                        Err(e) => {
                            let _ =
                                ready_tx.send(Err(anyhow::anyhow!("opening the relay tap: {e}")));
                            return Ok(());
                        }
                    };
                    let _ = ready_tx.send(Ok(()));
                    crate::pump_tap(
                        &link,
                        tap,
                        &crate::down_key(run_id.as_str(), h),
                        &crate::up_key(run_id.as_str(), h),
                        &stop,
                        &stats,
                    )
                    .context("relaying")
                })
                .context("starting a relay thread")?;
            host.pump = Some(pump);
            ready_rx
                .recv()
                .context("the relay thread ended before it was ready")??;
            host.watch = Some(crate::AliveWatch::new(
                &host.link,
                &crate::host_alive_key(run.as_str(), h),
                CALL_TIMEOUT,
            )?);
            let reply = call(
                &host.link,
                host.key.as_ref(),
                &Request::Start(StartRun {
                    run: run.as_str().into(),
                    host: h,
                    n_agents,
                    slots: host.slots.clone(),
                    setup: setup_text.clone(),
                    realtime,
                }),
                CALL_TIMEOUT,
            )
            .with_context(|| format!("starting the agents on host {}", host.endpoint))?;
            let Reply::Started { local_run, pids } = reply else {
                bail!(
                    "host {}: unexpected answer to the start: {reply:?}",
                    host.endpoint
                );
            };
            let lines = pids
                .iter()
                .map(|&(slot, pid)| (slot, secret.credential(run, slot, 0, pid).to_line()))
                .collect();
            call(
                &host.link,
                host.key.as_ref(),
                &Request::Credentials {
                    run: run.as_str().into(),
                    lines,
                },
                CALL_TIMEOUT,
            )
            .with_context(|| format!("handing the credentials to host {}", host.endpoint))?;
            tracing::info!(host = %host.endpoint, %local_run, agents = pids.len(), "remote agents started");
            host.local_run = Some(local_run);
        }
        Ok(())
    }

    /// Notes hosts whose side of the run vanished (the daemon died or the link was cut)
    /// without saying that its agents ended normally.
    pub fn poll(&mut self) {
        for host in &mut self.hosts {
            if host.lost || host.stats.bye.load(Ordering::SeqCst) {
                continue;
            }
            if !host.watch.as_ref().is_some_and(|w| w.gone()) {
                continue;
            }
            let since = *host.gone_since.get_or_insert_with(std::time::Instant::now);
            if since.elapsed() < BYE_GRACE {
                continue;
            }
            host.lost = true;
            tracing::warn!(
                host = %host.endpoint,
                agents = host.slots.len(),
                "host lost: its agents count as dead once they miss their deadlines"
            );
            eprintln!(
                "host {} lost: its {} agents count as dead",
                host.endpoint,
                host.slots.len()
            );
        }
    }

    /// Stops every relay (their iceoryx2 ports go), and writes `hosts.json` into `out`.
    pub fn finish(mut self, out: &Path) {
        off_runtime(|| self.finish_here(out))
    }

    fn finish_here(&mut self, out: &Path) {
        // a host that went just now: give its bye the time to arrive
        let t0 = std::time::Instant::now();
        while self
            .hosts
            .iter()
            .any(|h| h.gone_since.is_some() && !h.lost && !h.stats.bye.load(Ordering::SeqCst))
            && t0.elapsed() < BYE_GRACE * 2
        {
            self.poll();
            std::thread::sleep(Duration::from_millis(20));
        }
        self.stop.store(true, Ordering::SeqCst);
        let mut report = Vec::new();
        for host in &mut self.hosts {
            if let Some(p) = host.pump.take() {
                match p.join() {
                    Ok(Ok(())) => {}
                    Ok(Err(e)) => {
                        tracing::warn!(host = %host.endpoint, error = %format!("{e:#}"), "relay failed")
                    }
                    Err(_) => tracing::warn!(host = %host.endpoint, "relay thread panicked"),
                }
            }
            report.push(serde_json::json!({
                "endpoint": host.endpoint,
                "slots": host.slots,
                "local_run": host.local_run,
                "lost": host.lost,
                "frames_sent": host.stats.sent.load(Ordering::Relaxed),
                "uplinks_received": host.stats.received.load(Ordering::Relaxed),
                "relay_errors": host.stats.errors.load(Ordering::Relaxed),
            }));
        }
        let text = serde_json::to_string_pretty(&report).unwrap_or_default();
        if let Err(e) = std::fs::write(out.join("hosts.json"), text) {
            tracing::warn!(error = %e, "could not write hosts.json");
        }
    }
}

/// One signed request to a host; a refusal names the key file this side used.
fn call(
    link: &Link,
    key: Option<&(PathBuf, Key)>,
    req: &Request,
    timeout: Duration,
) -> Result<Reply> {
    link.call(key.map(|(_, k)| k), req, timeout)
        .map_err(|e| match (&e, key) {
            (crate::BridgeError::Refused { message, .. }, Some((path, _)))
                if message.starts_with(crate::REFUSED) =>
            {
                anyhow::anyhow!(
                    "{e} (this side's key: {}; use the same key file on both sides)",
                    path.display()
                )
            }
            _ => anyhow::Error::from(e),
        })
}

/// Runs `f` on a thread of its own: zenoh's blocking calls (and a session's drop) refuse to
/// run inside tokio's current-thread runtime, which the supervisor uses.
fn off_runtime<T: Send>(f: impl FnOnce() -> T + Send) -> T {
    std::thread::scope(|s| match s.spawn(f).join() {
        Ok(v) => v,
        Err(p) => std::panic::resume_unwind(p),
    })
}

impl Drop for Remote {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        let hosts = std::mem::take(&mut self.hosts);
        off_runtime(move || {
            for mut h in hosts {
                if let Some(p) = h.pump.take() {
                    let _ = p.join();
                }
                drop(h);
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(text: &str) -> Result<HostsFile> {
        Ok(toml::from_str(text)?)
    }

    #[test]
    fn hosts_take_contiguous_slots_after_the_local_ones() {
        let f = file("[[host]]\nconnect = \"tcp/10.231.0.2:7447\"\nagents = 15\n").unwrap();
        let s = split(&f, 30).unwrap();
        assert_eq!(s.local, (0..15).collect::<Vec<_>>());
        assert_eq!(s.remote[0].1, (15..30).collect::<Vec<_>>());
        let f = file("[[host]]\nconnect = \"tcp/a:1\"\nshare = 0.25\n[[host]]\nconnect = \"tcp/b:1\"\nagents = 2\n").unwrap();
        let s = split(&f, 10).unwrap();
        assert_eq!(s.local.len(), 6);
        assert_eq!(s.remote[0].1, vec![6, 7]);
        assert_eq!(s.remote[1].1, vec![8, 9]);
    }

    #[test]
    fn bad_host_lists_are_refused() {
        for (text, want) in [
            ("[[host]]\nconnect = \"tcp/a:1\"\nagents = 31\n", "fleet has 30"),
            ("[[host]]\nconnect = \"tcp/a:1\"\n", "exactly one"),
            ("[[host]]\nconnect = \"tcp/a:1\"\nagents = 1\nshare = 0.5\n", "exactly one"),
            ("[[host]]\nconnect = \"tcp/a:1\"\nshare = 1.5\n", "share"),
            ("[[host]]\nconnect = \"udp/a:1\"\nagents = 1\n", "tcp/"),
            ("[[host]]\nconnect = \"tcp/a:1\"\nagents = 0\n", "no agent"),
            ("[[host]]\nconnect = \"tcp/a:1\"\nagents = 1\n[[host]]\nconnect = \"tcp/a:1\"\nagents = 1\n", "twice"),
        ] {
            let e = format!("{:#}", split(&file(text).unwrap(), 30).unwrap_err());
            assert!(e.contains(want), "{text}: {e}");
        }
        assert!(file("[[host]]\nconnect = \"tcp/a:1\"\nagents = 1\nport = 3\n").is_err());
    }

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("swarm-hosts-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(d.join("keys")).unwrap();
        d
    }

    fn write_key(path: &Path, byte: u8, mode: u32) {
        use std::os::unix::fs::PermissionsExt;
        std::fs::write(path, format!("{}\n", format!("{byte:02x}").repeat(32))).unwrap();
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode)).unwrap();
    }

    #[test]
    fn keys_are_per_host_or_top_level_relative_to_the_hosts_file() {
        let d = scratch("keys");
        write_key(&d.join("keys/all.key"), 1, 0o600);
        write_key(&d.join("b.key"), 2, 0o600);
        let hosts = d.join("hosts.toml");
        std::fs::write(
            &hosts,
            "key = \"keys/all.key\"\n\
             [[host]]\nconnect = \"tcp/a:1\"\nagents = 1\n\
             [[host]]\nconnect = \"tcp/b:1\"\nagents = 1\nkey = \"b.key\"\n",
        )
        .unwrap();
        let s = plan(&hosts, 4).unwrap();
        let (pa, ka) = s.keys[0].clone().unwrap();
        let (pb, kb) = s.keys[1].clone().unwrap();
        assert_eq!(pa, d.join("keys/all.key"));
        assert_eq!(pb, d.join("b.key"));
        assert_eq!(ka.to_hex(), "01".repeat(32));
        assert_eq!(kb.to_hex(), "02".repeat(32));
        // no key anywhere: the requests go unsigned (and the daemon refuses them)
        std::fs::write(&hosts, "[[host]]\nconnect = \"tcp/a:1\"\nagents = 1\n").unwrap();
        assert!(plan(&hosts, 4).unwrap().keys[0].is_none());
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_key_file_others_can_read_is_refused_naming_the_hosts_file_and_the_fix() {
        let d = scratch("mode");
        write_key(&d.join("swarm.key"), 1, 0o644);
        let hosts = d.join("hosts.toml");
        std::fs::write(
            &hosts,
            "[[host]]\nconnect = \"tcp/a:1\"\nagents = 1\nkey = \"swarm.key\"\n",
        )
        .unwrap();
        let e = format!("{:#}", plan(&hosts, 4).unwrap_err());
        let key = d.join("swarm.key").display().to_string();
        assert!(e.contains(&hosts.display().to_string()), "{e}");
        assert!(e.contains("host 0 (tcp/a:1)"), "{e}");
        assert!(e.contains("mode 0644"), "{e}");
        assert!(e.contains(&format!("chmod 600 {key}")), "{e}");
        std::fs::write(
            &hosts,
            "key = \"missing.key\"\n[[host]]\nconnect = \"tcp/a:1\"\nagents = 1\n",
        )
        .unwrap();
        let e = format!("{:#}", plan(&hosts, 4).unwrap_err());
        assert!(e.contains("missing.key") && e.contains("top level"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }
}
