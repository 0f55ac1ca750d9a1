//! `orchestrator run --hosts hosts.toml`: a fleet spread over several machines. Every
//! request to a host's daemon is signed with the host's key (`key = "FILE"`, top level or
//! per `[[host]]`, relative to the hosts file; `crate::auth`) and its answers are checked
//! against it. The
//! world-server and the first share of agents stay here; every `[[host]]` runs its share of
//! agent processes under its daemon (`orchestrator host`, `host_cmd.rs`). Per remote host
//! one thread relays that host's slots between this machine's table and the link
//! (`crate::pump_tap` around `swarm_ipc::relay::RelayTap`): the world-server
//! sees those agents as if they were local, and the run state (deadlines, dead agents)
//! treats them alike. What the run asks of those agents' processes (pause, kill, respawn)
//! goes to their daemon (`crate::far`), and their ends come back from it. A host that
//! disappears is lost: its agents count as dead and the run goes on; once it answers again
//! (its link restored, or its daemon restarted) it rejoins with fresh processes.

use crate::far::{hand_credentials, FarHandle, Job, RunInfo};
use crate::{BuildId, Key, Link, PumpStats, Reply, Request, StartRun};
use anyhow::{bail, Context, Result};
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Duration;
use swarm_fleet::far::{FarAgents, FarEvent, FarEventSender, FarEvents};
use swarm_ipc::relay::RelayTap;
use swarm_ipc::{RunId, TransportOptions};
use zenoh::Wait;

/// How long a host's side may be gone before its bye arrives (liveliness and data travel
/// separately) and it still counts as a normal end.
const BYE_GRACE: Duration = Duration::from_millis(1000);

/// How long a control request may take (spawning a host's agents included).
const CALL_TIMEOUT: Duration = Duration::from_secs(30);

/// How long closing a host's session may take at the end of the run.
const CLOSE_TIMEOUT: Duration = Duration::from_millis(500);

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

/// What the far actions' threads ([`crate::far`]) share with the [`Remote`].
pub(crate) struct Shared {
    pub hosts: Vec<Arc<HostShared>>,
    /// Where far events go (the supervisor's loop).
    pub events: FarEventSender,
    /// The run, once started.
    pub info: OnceLock<Arc<RunInfo>>,
    /// The run is over: relays, workers and rejoins stop.
    pub stop: Arc<AtomicBool>,
    /// The rejoin threads (joined at the end).
    pub rejoins: Mutex<Vec<std::thread::JoinHandle<()>>>,
}

/// One host as the far actions' threads see it.
pub(crate) struct HostShared {
    pub endpoint: String,
    pub slots: Vec<usize>,
    /// Its key file and key (none: requests go unsigned and are refused).
    pub key: Option<(PathBuf, Key)>,
    pub link: Link,
    /// Its side of the run is gone (until it rejoins): actions on its slots fail at once.
    pub lost: AtomicBool,
    /// A rejoin thread is at work.
    pub rejoining: AtomicBool,
    /// The host's worker (process actions in order); `None` once the run is over.
    pub jobs: Mutex<Option<std::sync::mpsc::Sender<Job>>>,
    /// A rejoin that succeeded, for [`Remote::poll`]: the new watch and local run id.
    pub rejoined: Mutex<Option<(crate::AliveWatch, String)>>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

struct Host {
    /// The host's local run ids (one more per rejoin).
    local_runs: Vec<String>,
    watch: Option<crate::AliveWatch>,
    /// Times it was lost, and times it rejoined.
    losses: u32,
    rejoins: u32,
    /// When its side of the run was first seen gone (a bye may still be on its way).
    gone_since: Option<std::time::Instant>,
    pump: Option<std::thread::JoinHandle<Result<()>>>,
    worker: Option<std::thread::JoinHandle<()>>,
    stats: Arc<PumpStats>,
    _token: Option<crate::AliveToken>,
    _events: Option<zenoh::pubsub::Subscriber<()>>,
}

/// The remote hosts of a run.
pub struct Remote {
    hosts: Vec<Host>,
    shared: Arc<Shared>,
    events: Option<FarEvents>,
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
        let mut shared_hosts = Vec::new();
        for (i, (endpoint, slots)) in split.remote.iter().enumerate() {
            let key = split.keys.get(i).cloned().flatten();
            let link = Link::connect(endpoint)
                .with_context(|| format!("connecting to host {endpoint}"))?;
            hello(&link, key.as_ref(), &mine, Duration::from_secs(10))?;
            tracing::info!(host = %endpoint, agents = slots.len(), "host accepted the run's build");
            shared_hosts.push(Arc::new(HostShared {
                endpoint: endpoint.clone(),
                slots: slots.clone(),
                key,
                link,
                lost: AtomicBool::new(false),
                rejoining: AtomicBool::new(false),
                jobs: Mutex::new(None),
                rejoined: Mutex::new(None),
            }));
            hosts.push(Host {
                local_runs: Vec::new(),
                watch: None,
                losses: 0,
                rejoins: 0,
                gone_since: None,
                pump: None,
                worker: None,
                stats: Arc::new(PumpStats::default()),
                _token: None,
                _events: None,
            });
        }
        let (events_tx, events) = swarm_fleet::far::channel();
        Ok(Remote {
            hosts,
            shared: Arc::new(Shared {
                hosts: shared_hosts,
                events: events_tx,
                info: OnceLock::new(),
                stop: Arc::new(AtomicBool::new(false)),
                rejoins: Mutex::new(Vec::new()),
            }),
            events: Some(events),
        })
    }

    /// What the far hosts report (their agents' ends, what came of the actions, lost
    /// hosts): the supervisor applies them to the Fleet. Once.
    pub fn take_events(&mut self) -> Option<FarEvents> {
        self.events.take()
    }

    /// The far slots' side of the Fleet ([`swarm_fleet::supervisor::Fleet::set_far`]). It
    /// keeps no host alive: once the run is over ([`Remote::finish`]) it does nothing.
    pub fn far(&self) -> Arc<dyn FarAgents> {
        Arc::new(FarHandle {
            shared: Arc::downgrade(&self.shared),
        })
    }

    /// Once the world-server has created the run's services: starts each host's relay, then
    /// its agents, and hands them their credentials (each spawn is reported as a
    /// [`FarEvent::Spawned`]).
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
        let info = Arc::new(RunInfo {
            run: run.clone(),
            secret: secret.clone(),
            n_agents,
            setup: setup_text,
            realtime,
        });
        let _ = self.shared.info.set(info.clone());
        for (h, host) in self.hosts.iter_mut().enumerate() {
            let sh = self.shared.hosts[h].clone();
            let token = crate::declare_alive(&sh.link, &crate::world_alive_key(run.as_str()))?;
            host._token = Some(token);
            // the tap: its own thread, ready before any agent
            let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<()>>();
            let link = sh.link.clone();
            let stop = self.shared.stop.clone();
            let stats = host.stats.clone();
            let slots = sh.slots.clone();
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
            // the host's agents' ends, as its daemon reaps them
            host._events = Some(subscribe_ends(
                &sh.link,
                run.as_str(),
                h,
                &self.shared.events,
            )?);
            host.watch = Some(crate::AliveWatch::new(
                &sh.link,
                &crate::host_alive_key(run.as_str(), h),
                CALL_TIMEOUT,
            )?);
            let generations = vec![0; sh.slots.len()];
            let local_run = start_agents(&sh, h, &info, &generations, "start", &self.shared.events)
                .with_context(|| format!("starting the agents on host {}", sh.endpoint))?;
            tracing::info!(host = %sh.endpoint, %local_run, agents = sh.slots.len(), "remote agents started");
            host.local_runs.push(local_run);
            host.worker = Some(start_worker(&sh, &info, &self.shared.events)?);
        }
        Ok(())
    }

    /// Notes hosts whose side of the run vanished (the daemon died or the link was cut)
    /// without saying that its agents ended normally: a [`FarEvent::Lost`] each (the Fleet
    /// counts their agents ended and asks for the host's rejoin). Takes in the hosts that
    /// rejoined.
    pub fn poll(&mut self) {
        for (h, host) in self.hosts.iter_mut().enumerate() {
            let sh = &self.shared.hosts[h];
            // lost (a rejoin clears it only once its new watch is in `rejoined`)
            if sh.lost.load(Ordering::SeqCst) || host.stats.bye.load(Ordering::SeqCst) {
                continue;
            }
            if let Some((watch, local_run)) = lock(&sh.rejoined).take() {
                host.watch = Some(watch);
                host.local_runs.push(local_run);
                host.gone_since = None;
                host.rejoins += 1;
                tracing::info!(host = %sh.endpoint, agents = sh.slots.len(), "host rejoined");
                eprintln!(
                    "host {} rejoined: its {} agents are respawned",
                    sh.endpoint,
                    sh.slots.len()
                );
                continue;
            }
            if !host.watch.as_ref().is_some_and(|w| w.gone()) {
                continue;
            }
            let since = *host.gone_since.get_or_insert_with(std::time::Instant::now);
            if since.elapsed() < BYE_GRACE {
                continue;
            }
            sh.lost.store(true, Ordering::SeqCst);
            host.losses += 1;
            host.gone_since = None;
            tracing::warn!(
                host = %sh.endpoint,
                agents = sh.slots.len(),
                "host lost: its agents count as dead; it rejoins when it answers again"
            );
            eprintln!(
                "host {} lost: its {} agents count as dead",
                sh.endpoint,
                sh.slots.len()
            );
            let _ = self.shared.events.send(FarEvent::Lost {
                host: h,
                slots: sh.slots.clone(),
            });
        }
    }

    /// Stops every relay (their ports in the table go), and writes `hosts.json` into `out`. A
    /// host whose side did not end normally by now (no bye: the world's shutdown did not
    /// reach it, or its agents did not end) counts as lost, even if its link's lease has
    /// not run out yet.
    pub fn finish(mut self, out: &Path) {
        off_runtime(|| self.finish_here(out))
    }

    fn finish_here(&mut self, out: &Path) {
        // the hosts' byes (their agents ended on the world's shutdown) may be on their way
        let t0 = std::time::Instant::now();
        let pending = |r: &Remote| {
            r.hosts.iter().enumerate().any(|(h, host)| {
                !host.stats.bye.load(Ordering::SeqCst)
                    && !r.shared.hosts[h].lost.load(Ordering::SeqCst)
            })
        };
        while pending(self) && t0.elapsed() < BYE_GRACE * 2 {
            std::thread::sleep(Duration::from_millis(20));
        }
        self.stop_threads();
        let mut report = Vec::new();
        for (h, host) in self.hosts.iter_mut().enumerate() {
            let sh = &self.shared.hosts[h];
            if !host.stats.bye.load(Ordering::SeqCst) && !sh.lost.load(Ordering::SeqCst) {
                sh.lost.store(true, Ordering::SeqCst);
                host.losses += 1;
                tracing::warn!(host = %sh.endpoint, "host lost: its side of the run did not end (no bye)");
                eprintln!(
                    "host {} lost: its side of the run did not end normally",
                    sh.endpoint
                );
            }
            report.push(serde_json::json!({
                "endpoint": sh.endpoint,
                "slots": sh.slots,
                "local_run": host.local_runs.last(),
                "local_runs": host.local_runs,
                "lost": sh.lost.load(Ordering::SeqCst),
                "losses": host.losses,
                "rejoins": host.rejoins,
                "frames_sent": host.stats.sent.load(Ordering::Relaxed),
                "uplinks_received": host.stats.received.load(Ordering::Relaxed),
                "relay_errors": host.stats.errors.load(Ordering::Relaxed),
            }));
        }
        let text = serde_json::to_string_pretty(&report).unwrap_or_default();
        if let Err(e) = std::fs::write(out.join("hosts.json"), text) {
            tracing::warn!(error = %e, "could not write hosts.json");
        }
        self.close_links();
    }

    /// Closes every host's session, waiting [`CLOSE_TIMEOUT`] at most in all: a session on
    /// a dead link whose lease has not run out yet takes zenoh's 10 s to close, which the
    /// run does not wait for (that close goes on on its own thread, holding the session,
    /// until it ends or the process does).
    fn close_links(&self) {
        let closing: Vec<_> = self
            .shared
            .hosts
            .iter()
            .map(|sh| {
                let (tx, rx) = std::sync::mpsc::channel();
                let session = sh.link.session.clone();
                let spawned =
                    std::thread::Builder::new()
                        .name("link-close".into())
                        .spawn(move || {
                            let _ = tx.send(session.close().wait().map_err(|e| e.to_string()));
                        });
                (sh.endpoint.clone(), spawned.ok().map(|_| rx))
            })
            .collect();
        let until = std::time::Instant::now() + CLOSE_TIMEOUT;
        for (endpoint, rx) in closing {
            let Some(rx) = rx else { continue };
            let left = until.saturating_duration_since(std::time::Instant::now());
            match rx.recv_timeout(left) {
                Ok(Ok(())) => {}
                Ok(Err(e)) => {
                    tracing::debug!(host = %endpoint, error = %e, "closing the link failed")
                }
                Err(_) => {
                    tracing::info!(host = %endpoint, "the link's session did not close in time (a dead link): left to close on its own")
                }
            }
        }
    }

    /// Stops and joins every thread of the hosts (relays, workers, rejoins).
    fn stop_threads(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        for sh in &self.shared.hosts {
            lock(&sh.jobs).take();
        }
        let rejoins = std::mem::take(&mut *lock(&self.shared.rejoins));
        for t in rejoins {
            if t.join().is_err() {
                tracing::warn!("a rejoin thread panicked");
            }
        }
        for (h, host) in self.hosts.iter_mut().enumerate() {
            let endpoint = &self.shared.hosts[h].endpoint;
            if let Some(w) = host.worker.take() {
                if w.join().is_err() {
                    tracing::warn!(host = %endpoint, "a worker thread panicked");
                }
            }
            if let Some(p) = host.pump.take() {
                match p.join() {
                    Ok(Ok(())) => {}
                    Ok(Err(e)) => {
                        tracing::warn!(host = %endpoint, error = %format!("{e:#}"), "relay failed")
                    }
                    Err(_) => tracing::warn!(host = %endpoint, "relay thread panicked"),
                }
            }
        }
    }
}

/// The hand-shake: `link`'s daemon runs `mine`'s build.
fn hello(
    link: &Link,
    key: Option<&(PathBuf, Key)>,
    mine: &BuildId,
    timeout: Duration,
) -> Result<()> {
    let endpoint = &link.endpoint;
    let reply = call(link, key, &Request::Hello(mine.clone()), timeout)
        .with_context(|| format!("host {endpoint} refused the hand-shake"))?;
    match reply {
        Reply::Hello(theirs) => {
            if let Err(e) = mine.check(&theirs) {
                bail!("host {endpoint}: {e}");
            }
            Ok(())
        }
        other => bail!("host {endpoint}: unexpected answer to the hand-shake: {other:?}"),
    }
}

/// Subscribes to host `h`'s reports of its agents' ends; each becomes a
/// [`FarEvent::Exited`].
fn subscribe_ends(
    link: &Link,
    run: &str,
    h: usize,
    events: &FarEventSender,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    let key = crate::events_key(run, h);
    let events = events.clone();
    let endpoint = link.endpoint.clone();
    link.session
        .declare_subscriber(&key)
        .callback(move |sample| {
            let bytes = sample.payload().to_bytes();
            match serde_json::from_slice::<crate::far::DeathReport>(&bytes) {
                Ok(e) => {
                    let _ = events.send(FarEvent::Exited {
                        slot: e.slot,
                        generation: e.generation,
                        pid: Some(e.pid),
                        status: e.status,
                        told_to_stop: e.told_to_stop,
                    });
                }
                Err(e) => tracing::warn!(host = %endpoint, error = %e, "an unreadable report of an agent's end"),
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))
}

/// Starts the run's agents on host `sh` (index `h`) with `generations` and hands them their
/// credentials; reports each as a [`FarEvent::Spawned`] by `by`. Returns the host's local
/// run id.
fn start_agents(
    sh: &HostShared,
    h: usize,
    info: &RunInfo,
    generations: &[u32],
    by: &'static str,
    events: &FarEventSender,
) -> Result<String> {
    let run = &info.run;
    let reply = call(
        &sh.link,
        sh.key.as_ref(),
        &Request::Start(StartRun {
            run: run.as_str().into(),
            host: h,
            n_agents: info.n_agents,
            slots: sh.slots.clone(),
            generations: generations.to_vec(),
            setup: info.setup.clone(),
            realtime: info.realtime,
        }),
        CALL_TIMEOUT,
    )?;
    let Reply::Started { local_run, pids } = reply else {
        bail!("unexpected answer to the start: {reply:?}");
    };
    let generation_of = |slot: usize| {
        sh.slots
            .iter()
            .position(|&s| s == slot)
            .and_then(|k| generations.get(k).copied())
            .unwrap_or(0)
    };
    let lines = pids
        .iter()
        .map(|&(slot, pid)| {
            let cred = info.secret.credential(run, slot, generation_of(slot), pid);
            (slot, cred.to_line())
        })
        .collect();
    hand_credentials(&sh.link, sh.key.as_ref(), run.as_str(), lines, CALL_TIMEOUT)
        .context("handing the credentials over")?;
    for &(slot, pid) in &pids {
        let _ = events.send(FarEvent::Spawned {
            slot,
            generation: generation_of(slot),
            pid,
            by,
        });
    }
    Ok(local_run)
}

/// The worker of host `sh`: its process actions, one after the other.
fn start_worker(
    sh: &Arc<HostShared>,
    info: &Arc<RunInfo>,
    events: &FarEventSender,
) -> Result<std::thread::JoinHandle<()>> {
    let (tx, rx) = std::sync::mpsc::channel::<Job>();
    *lock(&sh.jobs) = Some(tx);
    let (sh, info, events) = (sh.clone(), info.clone(), events.clone());
    std::thread::Builder::new()
        .name("far-actions".into())
        .spawn(move || {
            crate::far::work(
                &sh.link,
                sh.key.as_ref(),
                &info,
                rx,
                || sh.lost.load(Ordering::SeqCst),
                &events,
            );
        })
        .context("starting a host's worker thread")
}

/// How often a lost host is asked whether it answers again.
const REJOIN_EVERY: Duration = Duration::from_millis(500);

/// Once lost host `h` answers again (its link restored, or its daemon restarted), starts its
/// slots afresh with `slots`' generations (a [`FarEvent::Spawned`] by `rejoin` each), on a
/// thread of its own, until it does or the run is over.
pub(crate) fn start_rejoin(shared: &Arc<Shared>, h: usize, slots: Vec<(usize, u32)>) {
    let Some(sh) = shared.hosts.get(h).cloned() else {
        return;
    };
    let Some(info) = shared.info.get().cloned() else {
        return;
    };
    if sh.rejoining.swap(true, Ordering::SeqCst) {
        return;
    }
    let generations: Vec<u32> = sh
        .slots
        .iter()
        .map(|s| {
            slots
                .iter()
                .find(|(slot, _)| slot == s)
                .map_or(0, |&(_, g)| g)
        })
        .collect();
    let (stop, events) = (shared.stop.clone(), shared.events.clone());
    let this = sh.clone();
    let t = std::thread::Builder::new()
        .name(format!("rejoin-{h}"))
        .spawn(move || {
            let mine = BuildId::this();
            let mut last_error = String::new();
            'tries: while !stop.load(Ordering::SeqCst) {
                let t0 = std::time::Instant::now();
                while t0.elapsed() < REJOIN_EVERY {
                    if stop.load(Ordering::SeqCst) {
                        break 'tries;
                    }
                    std::thread::sleep(Duration::from_millis(20));
                }
                let tried = (|| -> Result<(crate::AliveWatch, String)> {
                    hello(&sh.link, sh.key.as_ref(), &mine, Duration::from_secs(2))?;
                    let watch = crate::AliveWatch::new(
                        &sh.link,
                        &crate::host_alive_key(info.run.as_str(), h),
                        CALL_TIMEOUT,
                    )?;
                    let local = start_agents(&sh, h, &info, &generations, "rejoin", &events)?;
                    Ok((watch, local))
                })();
                match tried {
                    Ok(rejoined) => {
                        // the new watch first: `Remote::poll` looks at it once `lost` is clear
                        *lock(&sh.rejoined) = Some(rejoined);
                        sh.lost.store(false, Ordering::SeqCst);
                        tracing::info!(host = %sh.endpoint, "lost host answers again: its agents are started afresh");
                        break;
                    }
                    Err(e) => {
                        let e = format!("{e:#}");
                        if e != last_error {
                            tracing::info!(host = %sh.endpoint, error = %e, "the lost host does not rejoin yet");
                            last_error = e;
                        }
                    }
                }
            }
            sh.rejoining.store(false, Ordering::SeqCst);
        });
    match t {
        Ok(t) => lock(&shared.rejoins).push(t),
        Err(e) => {
            this.rejoining.store(false, Ordering::SeqCst);
            tracing::warn!(error = %e, "could not start a rejoin thread");
        }
    }
}

/// One signed request to a host; a refusal names the key file this side used.
pub(crate) fn call(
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
        off_runtime(|| {
            self.stop_threads();
            self.hosts.clear();
            self.close_links();
        });
        // the links go with the last `Shared`: not on the supervisor's runtime
        let shared = std::mem::replace(
            &mut self.shared,
            Arc::new(Shared {
                hosts: Vec::new(),
                events: swarm_fleet::far::channel().0,
                info: OnceLock::new(),
                stop: Arc::new(AtomicBool::new(true)),
                rejoins: Mutex::new(Vec::new()),
            }),
        );
        off_runtime(move || drop(shared));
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
