//! `orchestrator host --listen tcp/ADDR:PORT --key FILE`: the daemon of a machine that runs
//! part of a fleet (`orchestrator run --hosts`). It listens only on the endpoint it is given,
//! acts only on requests signed with the key against a challenge of its own (`crate::auth`;
//! it refuses, logs and counts the others), checks the orchestrator's build in the
//! hand-shake, and per run: creates that run's services in a domain of its own (a fresh
//! local run id under `--iox-root`, so nothing of the world's host's shared memory is shared
//! even on one machine), spawns the agent processes (the same `swarm-agent` binary, handed
//! its slot credential over its stdin pipe as `run` does), relays their frames over the link
//! (`crate::pump_host`), does the process actions the orchestrator asks for (`crate::far`:
//! signal, kill, respawn), reports every agent that ends as soon as it is reaped, and cleans
//! up when the run ends (the world's shutdown frames reached every slot), the world's side
//! of the link vanishes (orchestrator gone, link cut), the orchestrator starts the run here
//! again (a host that rejoins) or the daemon is stopped: agents stopped and reaped, the
//! local run's files removed.

use crate::agents::{handover_pipe, Agents, ChildBell, Launch};
use crate::far::{ActAnswer, AgentAct};
use crate::{BuildId, Link, PumpStats, Reply, Request, StartRun};
use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use std::collections::HashMap;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::Arc;
use std::time::{Duration, Instant};
use swarm_fleet::run_dir::RunDir;
use swarm_ipc::relay::RelayHost;
use swarm_ipc::{RunId, TransportOptions};
use zenoh::Wait;

/// Default parent of this daemon's per-run folders (their tables; not the world-server's).
pub const DEFAULT_HOST_ROOT: &str = "/dev/shm/swarm-host";

/// The arguments of `orchestrator host`, the per-machine daemon.
#[derive(Args, Debug)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct HostArgs {
    /// `keygen FILE`: write a new key instead of running the daemon.
    #[command(subcommand)]
    pub cmd: Option<HostCmd>,
    /// The one endpoint the link listens on, `tcp/ADDR:PORT` (e.g. tcp/10.231.0.2:7447).
    /// Nothing else is opened to the network.
    #[arg(long, value_name = "ENDPOINT", required = true)]
    pub listen: Option<String>,
    /// The link's key file (one line of hex, mode 0600; `orchestrator host keygen FILE`
    /// makes one). The orchestrator's hosts file names the same key (`key = "FILE"`); the
    /// daemon refuses, logs and counts every request not signed with it, and spawns nothing
    /// for it.
    #[arg(long, value_name = "FILE", required = true)]
    pub key: Option<PathBuf>,
    /// Parent of the per-run folders (their tables) of this host's agents.
    #[arg(long, value_name = "DIR", default_value = DEFAULT_HOST_ROOT)]
    pub iox_root: PathBuf,
    /// Testing: claim this protocol version in the hand-shake (a host with another build).
    #[arg(long, hide = true)]
    pub pretend_protocol: Option<u32>,
    /// Internal: the daemon's reaper (waits for end of file on stdin, then removes what the
    /// daemon's runs left if it died without cleaning up).
    #[arg(long, hide = true)]
    pub reaper: bool,
}

/// `orchestrator host`'s subcommands.
#[derive(Subcommand, Debug)]
pub enum HostCmd {
    /// Write a new random key (32 bytes, one line of hex) to FILE with mode 0600, for
    /// `--key FILE` on every host and `key = "FILE"` in the hosts file. FILE must not exist.
    Keygen {
        /// Where to write the key.
        #[arg(value_name = "FILE")]
        file: PathBuf,
    },
}

/// The daemon's stop flag: set by SIGINT / SIGTERM, or by the daemon itself when it stops.
fn stop_flag() -> &'static AtomicBool {
    swarm_ipc::process::stop_on_signals()
}

/// Process actions for a run's thread (in order), and where their answers go.
type ActJob = (Vec<(usize, AgentAct)>, Sender<Vec<ActAnswer>>);

/// What the control loop keeps of a run.
struct RunHandle {
    creds: Sender<Vec<(usize, String)>>,
    acts: Sender<ActJob>,
    /// Ends the run here (it is started again: its host rejoins).
    stop: Arc<AtomicBool>,
    /// Wakes the run's thread for the work sent it.
    bell: ChildBell,
    thread: std::thread::JoinHandle<()>,
}

impl RunHandle {
    /// Stops the run's thread and waits for it (its agents stopped, its files removed).
    fn end(self, run: &str) {
        self.stop.store(true, Ordering::SeqCst);
        self.bell.ring();
        if self.thread.join().is_err() {
            tracing::warn!(%run, "a run thread panicked");
        }
    }
}

/// Run the host daemon: listen on `args.listen` and start the agents of the runs the
/// orchestrator asks for, until stopped (SIGINT / SIGTERM).
pub fn run(args: HostArgs) -> Result<()> {
    if let Some(HostCmd::Keygen { file }) = &args.cmd {
        crate::auth::write_new_key(file).context("host keygen")?;
        eprintln!(
            "host keygen: wrote a new key to {0} (mode 0600); copy it to every host and to the \
             orchestrator's machine (e.g. scp -p {0} HOST:{0}), and name it with --key and in \
             the hosts file (key = \"{0}\")",
            file.display()
        );
        return Ok(());
    }
    let (Some(listen), Some(key_path)) = (args.listen.as_deref(), args.key.as_deref()) else {
        bail!("--listen and --key are required (see `orchestrator host --help`)");
    };
    crate::check_endpoint(listen).context("--listen")?;
    if args.iox_root.as_os_str().is_empty() || args.iox_root.to_str().is_none() {
        bail!("--iox-root must be a UTF-8 path");
    }
    let stop = stop_flag();
    let agent_bin = std::env::current_exe()
        .context("locating the orchestrator executable")?
        .with_file_name("swarm-agent");
    if !agent_bin.exists() {
        bail!(
            "{} is missing; build it with `cargo build --workspace`",
            agent_bin.display()
        );
    }
    let opts = TransportOptions {
        root_base: args.iox_root.clone(),
        ..Default::default()
    };
    if args.reaper {
        return reap(&opts);
    }
    // the key first: a daemon that cannot check its peers never listens
    let key = crate::Key::load(key_path).context("--key")?;
    let mut gate = crate::auth::Gate::new(key);
    sweep_stale(&opts);
    let _reaper =
        spawn_reaper(listen, key_path, &args.iox_root).context("starting the daemon's reaper")?;
    let mut mine = BuildId::this();
    if let Some(p) = args.pretend_protocol {
        mine.protocol = p;
    }
    let link = Link::listen(listen)?;
    eprintln!(
        "host: listening on {listen} (protocol version {}, key {})",
        mine.protocol,
        key_path.display()
    );
    tracing::info!(%listen, "host daemon up");
    let mut runs: HashMap<String, RunHandle> = HashMap::new();
    let handle = |req: Request,
                  runs: &mut HashMap<String, RunHandle>|
     -> std::result::Result<Reply, String> {
        runs.retain(|_, r| !r.thread.is_finished());
        match req {
            Request::Hello(theirs) => {
                mine.check(&theirs)?;
                Ok(Reply::Hello(mine.clone()))
            }
            Request::Start(start) => {
                // the run is started again: its orchestrator lost this host and sees it
                // again before this side noticed (run ids are never reused otherwise)
                if let Some(old) = runs.remove(&start.run) {
                    eprintln!("host: run {} is started again: ending it first", start.run);
                    old.end(&start.run);
                }
                let run = start.run.clone();
                let (handle, started) =
                    start_run(&link, start, &agent_bin, &opts).map_err(|e| format!("{e:#}"))?;
                runs.insert(run, handle);
                Ok(started)
            }
            Request::Credentials { run, lines } => match runs.get(&run) {
                Some(r) => {
                    let sent = r.creds.send(lines);
                    r.bell.ring();
                    sent.map(|()| Reply::Ok)
                        .map_err(|_| format!("run {run} has ended here"))
                }
                None => Err(format!("no run {run} here")),
            },
            Request::Agents(req) => agent_request(runs, req),
        }
    };
    let served = crate::serve_ctl(
        &link,
        &mut gate,
        |req| handle(req, &mut runs),
        || stop.load(Ordering::SeqCst),
    );
    // stopping: every run's thread sees the flag, stops its agents and removes its files
    stop.store(true, Ordering::SeqCst);
    for (run, r) in runs.drain() {
        r.end(&run);
    }
    swarm_ipc::domain::remove_root_base_if_empty(&opts);
    served?;
    eprintln!(
        "host: stopped ({} requests admitted, {} refused)",
        gate.admitted(),
        gate.refused()
    );
    Ok(())
}

/// A process that outlives the daemon: when the daemon ends, however (even SIGKILL), its
/// stdin pipe reaches end of file; it then waits for the daemon's agents to end (they watch
/// the daemon and end within 2 s) and removes the files the daemon's runs left.
fn spawn_reaper(
    listen: &str,
    key: &std::path::Path,
    iox_root: &std::path::Path,
) -> Result<std::fs::File> {
    let (r, w) = handover_pipe()?;
    // the key file's name only (the reaper never reads it)
    Command::new(std::env::current_exe().context("locating the orchestrator executable")?)
        .args(["host", "--reaper", "--listen", listen])
        .arg("--key")
        .arg(key)
        .arg("--iox-root")
        .arg(iox_root)
        .stdin(Stdio::from(r))
        .stdout(Stdio::null())
        .spawn()
        .context("spawning the reaper")?;
    Ok(w)
}

/// The reaper's life (see [`spawn_reaper`]).
fn reap(opts: &TransportOptions) -> Result<()> {
    let mut sink = Vec::new();
    let _ = std::io::Read::read_to_end(&mut std::io::stdin(), &mut sink);
    // the agents end within 2 s of the daemon; their nodes must be gone before a purge
    let t0 = Instant::now();
    loop {
        sweep_stale(opts);
        let left = std::fs::read_dir(&opts.root_base)
            .map(|d| d.count())
            .unwrap_or(0);
        if left == 0 || t0.elapsed() > Duration::from_secs(10) {
            break;
        }
        std::thread::sleep(Duration::from_millis(250));
    }
    swarm_ipc::domain::remove_root_base_if_empty(opts);
    Ok(())
}

/// Removes what runs of an earlier daemon left under this daemon's root (a daemon that was
/// SIGKILLed cannot clean up): runs with no live node and no owner.
fn sweep_stale(opts: &TransportOptions) {
    let Ok(entries) = std::fs::read_dir(&opts.root_base) else {
        return;
    };
    for e in entries.flatten() {
        let Ok(run) = RunId::new(&e.file_name().to_string_lossy()) else {
            continue;
        };
        // a live daemon holds the run's folder lock
        if RunDir::create(&run).is_err() {
            continue;
        }
        if matches!(swarm_ipc::domain::alive_nodes(&run, opts), Ok(0)) {
            match swarm_ipc::purge_run(&run, opts) {
                Ok(r) => {
                    tracing::info!(%run, files = r.removed_files, "removed a stale run's files")
                }
                Err(e) => tracing::warn!(%run, error = %e, "could not purge a stale run"),
            }
        }
        // the folder (RunDir) goes with its drop here
    }
}

/// Process actions on slots of a run here (`crate::far`): done by the run's thread, which
/// holds the processes, in order; their answers.
fn agent_request(
    runs: &HashMap<String, RunHandle>,
    req: crate::far::AgentRequest,
) -> std::result::Result<Reply, String> {
    let Some(r) = runs.get(&req.run) else {
        return Err(format!("no run {} here", req.run));
    };
    let (tx, rx) = channel();
    let n = req.acts.len();
    r.acts
        .send((req.acts, tx))
        .map_err(|_| format!("run {} has ended here", req.run))?;
    r.bell.ring();
    match rx.recv_timeout(crate::far::ACT_TIMEOUT) {
        Ok(answers) => Ok(Reply::Agents(answers)),
        Err(_) => Err(format!(
            "run {}: {n} process actions were not done within {} s",
            req.run,
            crate::far::ACT_TIMEOUT.as_secs()
        )),
    }
}

/// Starts a run's thread (relay + agents) and waits until its agents are spawned.
fn start_run(
    link: &Link,
    start: StartRun,
    agent_bin: &std::path::Path,
    opts: &TransportOptions,
) -> Result<(RunHandle, Reply)> {
    if start.slots.is_empty() || start.slots.iter().any(|&s| s >= start.n_agents) {
        bail!(
            "slots {:?} do not fit a fleet of {}",
            start.slots,
            start.n_agents
        );
    }
    if !start.generations.is_empty() && start.generations.len() != start.slots.len() {
        bail!(
            "{} generations for {} slots",
            start.generations.len(),
            start.slots.len()
        );
    }
    if let Some(v) = start.realtime {
        if !(v.is_finite() && v > 0.0) {
            bail!("realtime speed {v} is not a positive number");
        }
    }
    let (started_tx, started_rx) = channel::<Result<Reply>>();
    let (creds_tx, creds_rx) = channel();
    let (acts_tx, acts_rx) = channel();
    let run_stop = Arc::new(AtomicBool::new(false));
    // the agents' ends: reaped as soon as SIGCHLD rings it (and the control loop's work)
    let bell = ChildBell::new().context("watching the agents' ends")?;
    let run_bell = bell.clone();
    let link = link.clone();
    let agent_bin = agent_bin.to_path_buf();
    let opts = opts.clone();
    let stop = run_stop.clone();
    let thread = std::thread::Builder::new()
        .name(format!("run-{}", start.run))
        .spawn(move || {
            let inbox = RunInbox {
                started: &started_tx,
                creds: creds_rx,
                acts: acts_rx,
                stop: &stop,
                bell: run_bell,
            };
            // the agents are spawned from this thread (respawns too): their
            // PR_SET_PDEATHSIG fires when it ends
            if let Err(e) = run_thread(&link, &start, &agent_bin, &opts, inbox) {
                let msg = format!("{e:#}");
                tracing::warn!(run = %start.run, error = %msg, "run failed");
                let _ = started_tx.send(Err(e));
            }
        })
        .context("starting a run thread")?;
    let reply = started_rx
        .recv()
        .context("the run thread ended before it started the agents")??;
    Ok((
        RunHandle {
            creds: creds_tx,
            acts: acts_tx,
            stop: run_stop,
            bell,
            thread,
        },
        reply,
    ))
}

/// One iteration's look at a run, between its relay's frames (`crate::pump_host`'s
/// `keep_going`).
struct RunLoop<'a> {
    agents: &'a mut Agents,
    bell: &'a ChildBell,
    events: &'a zenoh::pubsub::Publisher<'a>,
    creds: &'a Receiver<Vec<(usize, String)>>,
    acts: &'a Receiver<ActJob>,
    world: &'a crate::AliveWatch,
    stop: &'a AtomicBool,
    /// Why the run ends here.
    why: &'static str,
    /// The agents were resumed for the world's shutdown.
    resumed: bool,
    last_reap: Instant,
}

impl RunLoop<'_> {
    fn step(&mut self, relay: &RelayHost) -> crate::Next {
        // ends first: a process that ended is reported before any action on its slot (at
        // once on SIGCHLD; every second anyway, should a ring ever be missed)
        if self.bell.take() || self.last_reap.elapsed() > Duration::from_secs(1) {
            self.last_reap = Instant::now();
            for e in self.agents.reap() {
                tracing::info!(slot = e.slot, generation = e.generation, status = %e.status, "agent process ended");
                let body = serde_json::to_vec(&e).unwrap_or_default();
                if let Err(err) = self.events.put(body).wait() {
                    tracing::warn!(error = %err, "reporting an agent's end failed");
                }
            }
        }
        while let Ok(lines) = self.creds.try_recv() {
            self.agents.hand_credentials(lines);
        }
        while let Ok((acts, answer)) = self.acts.try_recv() {
            let _ = answer.send(self.agents.act_all(&acts));
        }
        if self.world.gone() {
            self.why = "the world's side of the link is gone (orchestrator stopped or link cut)";
            return crate::Next::Stop;
        }
        if self.stop.load(Ordering::SeqCst) {
            self.why =
                "it is started here again (the orchestrator lost this host and sees it again)";
            return crate::Next::Stop;
        }
        // the world shut every slot down: the run is over here once its agents ended (a
        // paused one is resumed to read its shutdown frame)
        if relay.all_shut() {
            if !self.resumed {
                self.agents.resume_all();
                self.resumed = true;
            }
            if self.agents.is_empty() {
                return crate::Next::Done;
            }
        }
        crate::Next::Go
    }
}

/// What reaches a run's thread from the control loop.
struct RunInbox<'a> {
    /// Where the start's answer goes.
    started: &'a Sender<Result<Reply>>,
    /// Credential lines of spawned processes.
    creds: Receiver<Vec<(usize, String)>>,
    /// Process actions.
    acts: Receiver<ActJob>,
    /// Set: the run ends here.
    stop: &'a AtomicBool,
    /// Rung on an agent's end, and for the work above.
    bell: ChildBell,
}

fn run_thread(
    link: &Link,
    start: &StartRun,
    agent_bin: &std::path::Path,
    opts: &TransportOptions,
    inbox: RunInbox<'_>,
) -> Result<()> {
    let RunInbox {
        started,
        creds,
        acts,
        stop: run_stop,
        bell,
    } = inbox;
    let t0 = Instant::now();
    let local = RunId::generate();
    let dir = RunDir::create(&local)?;
    let setup = dir.path().join("agent.json");
    std::fs::write(&setup, &start.setup).with_context(|| format!("writing {}", setup.display()))?;
    let relay = RelayHost::create(&local, start.n_agents, &start.slots, opts)
        .with_context(|| format!("creating the services of local run {local}"))?;
    let _token = crate::declare_alive(link, &crate::host_alive_key(&start.run, start.host))?;
    let world = crate::AliveWatch::new(
        link,
        &crate::world_alive_key(&start.run),
        Duration::from_secs(10),
    )?;
    // the agents' ends are reported on the run's events key
    let events_key = crate::events_key(&start.run, start.host);
    let events = crate::pump::publisher(link, &events_key)?;
    let mut agents = Agents::new(
        Launch {
            bin: agent_bin.to_path_buf(),
            local: local.clone(),
            setup: setup.clone(),
            opts: opts.clone(),
            realtime: start.realtime,
        },
        &start.slots,
    );
    let spawned = (|| -> Result<()> {
        for (k, &slot) in start.slots.iter().enumerate() {
            let generation = start.generations.get(k).copied().unwrap_or(0);
            agents.spawn(slot, generation)?;
        }
        Ok(())
    })();
    let stats = PumpStats::default();
    let mut result = spawned;
    if result.is_ok() {
        let _ = started.send(Ok(Reply::Started {
            local_run: local.as_str().into(),
            pids: agents.pids(),
        }));
        tracing::info!(run = %start.run, %local, agents = agents.len(), ms = t0.elapsed().as_millis() as u64, "agents spawned");
        let n_slots = start.slots.len();
        let mut lp = RunLoop {
            agents: &mut agents,
            bell: &bell,
            events: &events,
            creds: &creds,
            acts: &acts,
            world: &world,
            stop: run_stop,
            why: "the run ended",
            resumed: false,
            last_reap: Instant::now(),
        };
        let pumped = crate::pump_host(
            link,
            relay,
            &crate::up_key(&start.run, start.host),
            &crate::down_key(&start.run, start.host),
            stop_flag(),
            &stats,
            Some(bell.fd()),
            |relay| lp.step(relay),
        );
        let mut why = lp.why;
        if stop_flag().load(Ordering::SeqCst) {
            why = "the daemon is stopping";
        }
        eprintln!("host: run {} ({n_slots} agents): {why}", start.run);
        tracing::info!(run = %start.run, why, sent = stats.sent.load(Ordering::Relaxed), received = stats.received.load(Ordering::Relaxed), "run over here");
        result = pumped.context("relaying");
    } else {
        drop(relay);
    }
    drop(events);
    agents.stop_all(Duration::from_secs(2));
    match swarm_ipc::purge_run(&local, opts) {
        Ok(r) if r.cleanup.alive > 0 => {
            tracing::warn!(%local, alive = r.cleanup.alive, "nodes of the local run are still alive")
        }
        Ok(_) => {}
        Err(e) => tracing::warn!(%local, error = %e, "purging the local run failed"),
    }
    let left = swarm_ipc::shm_leftovers(&local, opts).unwrap_or_default();
    if !left.is_empty() {
        tracing::warn!(?left, "files of the local run remain");
    }
    swarm_ipc::domain::remove_root_base_if_empty(opts);
    drop(dir);
    result
}
