//! Run ids, service names, the per-run iceoryx2 configuration, QoS, and file bookkeeping.

use std::path::{Path as StdPath, PathBuf};
use std::time::Duration;

use iceoryx2::config::Config;
use iceoryx2::prelude::*;

use crate::error::{iox_err, Result, TransportError};
use crate::wire::Limits;

/// Where POSIX shared memory objects live on Linux.
pub const SHM_DIR: &str = "/dev/shm";

/// Default parent of the per-run iceoryx2 root directories (tmpfs).
pub const DEFAULT_ROOT_BASE: &str = "/dev/shm/swarm-iox2";

/// Longest run id accepted.
pub const MAX_RUN_ID_LEN: usize = 16;

/// Identifies one run. Two runs with different ids never see each other: every iceoryx2 file of
/// a run is named with the prefix `iox2_<run>_` and every non-shm file lives under
/// `<root_base>/<run>/`, and service names additionally contain the run id.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct RunId(String);

impl RunId {
    /// A given id: 1..=16 ASCII letters or digits.
    pub fn new(id: &str) -> Result<RunId> {
        if id.is_empty()
            || id.len() > MAX_RUN_ID_LEN
            || !id.bytes().all(|b| b.is_ascii_alphanumeric())
        {
            return Err(TransportError::InvalidRunId(id.to_owned()));
        }
        Ok(RunId(id.to_owned()))
    }

    /// A fresh id: 16 hex digits mixed from the process id, the wall clock (ns) and a process
    /// counter, so runs started at once by one or several processes differ.
    pub fn generate() -> RunId {
        use std::sync::atomic::{AtomicU64, Ordering};
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0);
        let pid = u64::from(std::process::id());
        let count = COUNTER.fetch_add(1, Ordering::Relaxed);
        let mixed = splitmix64(nanos ^ splitmix64(pid << 32 ^ count));
        RunId(format!("{mixed:016x}"))
    }

    /// The id text.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The iceoryx2 file name prefix of this run: `iox2_<run>_`.
    pub fn file_prefix(&self) -> String {
        format!("iox2_{}_", self.0)
    }
}

impl std::fmt::Display for RunId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::str::FromStr for RunId {
    type Err = TransportError;
    fn from_str(s: &str) -> Result<RunId> {
        RunId::new(s)
    }
}

fn splitmix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

/// The four kinds of services of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ServiceKind {
    /// Pub/sub world→agent i: `[HeardWire]` slice with a `DownlinkHeader` user header.
    Downlink(usize),
    /// Pub/sub agent i→world: `UplinkFrame`.
    Uplink(usize),
    /// Event world→agent i ("a frame is waiting").
    AgentWake(usize),
    /// Event all agents→world ("an uplink is waiting"); event id = agent index.
    WorldWake,
}

/// The iceoryx2 service name: `swarm/<run>/agent/<i>/{down,up,wake}` or `swarm/<run>/world/wake`.
pub fn service_name(run: &RunId, kind: ServiceKind) -> String {
    match kind {
        ServiceKind::Downlink(i) => format!("swarm/{run}/agent/{i}/down"),
        ServiceKind::Uplink(i) => format!("swarm/{run}/agent/{i}/up"),
        ServiceKind::AgentWake(i) => format!("swarm/{run}/agent/{i}/wake"),
        ServiceKind::WorldWake => format!("swarm/{run}/world/wake"),
    }
}

pub(crate) fn iox_service_name(run: &RunId, kind: ServiceKind) -> Result<ServiceName> {
    let name = service_name(run, kind);
    ServiceName::new(&name).map_err(|e| iox_err(format!("building service name {name}"), e))
}

/// Node names: `world` and `agent-<i>`.
pub fn node_name_of_agent(agent: usize) -> String {
    format!("agent-{agent}")
}

/// Node name of the world-server.
pub const WORLD_NODE_NAME: &str = "world";

/// Options shared by both sides. Both sides of a run must use the same `root_base`.
#[derive(Debug, Clone)]
pub struct TransportOptions {
    /// Parent of the per-run iceoryx2 root directory `<root_base>/<run>/` (created if
    /// missing). Default [`DEFAULT_ROOT_BASE`] `/dev/shm/swarm-iox2`, on tmpfs: iceoryx2
    /// fsyncs every static service/node file, and on the ext4 `/tmp` (iceoryx2's default root)
    /// creating the 4 001 services of a 1 000-agent run took 12 s instead of 1.5 s. Keep it
    /// short: the event sockets live there and a unix socket path is limited to 107 bytes.
    pub root_base: PathBuf,
    /// Largest number of heard messages in one downlink frame (slice capacity). `None` = the
    /// fleet size, which can never overflow (an agent hears at most every other agent once).
    pub max_heard: Option<usize>,
    /// Downlink frames an agent can have queued (subscriber buffer).
    pub downlink_buffer: usize,
    /// Uplink frames the world can have queued per agent (subscriber buffer).
    pub uplink_buffer: usize,
    /// If set, the world validates every uplink with these limits and returns
    /// `TransportError::Rejected` for bad ones.
    pub limits: Option<Limits>,
    /// How long an agent waits for the world's services to appear.
    pub open_timeout: Duration,
    /// iceoryx2's own log level (process-global). Default `Error`: quiet.
    pub iox_log_level: LogLevel,
}

impl Default for TransportOptions {
    fn default() -> Self {
        TransportOptions {
            root_base: PathBuf::from(DEFAULT_ROOT_BASE),
            max_heard: None,
            downlink_buffer: 2,
            uplink_buffer: 4,
            limits: Some(Limits::default()),
            open_timeout: Duration::from_secs(10),
            iox_log_level: LogLevel::Error,
        }
    }
}

impl TransportOptions {
    /// `<root_base>/<run>`: every non-shm file of the run is below it.
    pub fn run_root(&self, run: &RunId) -> PathBuf {
        self.root_base.join(run.as_str())
    }
}

/// The QoS the world creates every service with. Computed by [`Qos::for_fleet`]; the world is
/// the only creator, agents only open (the creator fixes the QoS).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Slice capacity of a downlink sample (heard messages).
    pub max_heard: usize,
    /// Downlink/uplink: 2 publishers (world resp. agent, plus one spare).
    pub max_publishers: usize,
    /// Downlink/uplink: 2 subscribers (agent resp. world, plus one spare).
    pub max_subscribers: usize,
    /// Per-agent services: world + agent + 2 spare slots for a dead-but-not-yet-cleaned or
    /// restarted agent.
    pub max_nodes_per_agent_service: usize,
    /// Downlink subscriber buffer.
    pub downlink_buffer: usize,
    /// Uplink subscriber buffer.
    pub uplink_buffer: usize,
    /// No history: a hand-shake (HELLO) replaces it.
    pub history: usize,
    /// Samples a subscriber may hold at once (we copy out and release at once).
    pub max_borrowed: usize,
    /// Samples a publisher may loan at once.
    pub max_loaned: usize,
    /// Agent wake event: notifiers/listeners (world + spare).
    pub agent_wake_ports: usize,
    /// World wake event: one notifier per agent + spare.
    pub world_wake_notifiers: usize,
    /// World wake event: listeners (world + spare).
    pub world_wake_listeners: usize,
    /// World wake event: nodes (all agents + world + spare).
    pub world_wake_nodes: usize,
    /// Largest event id on the world wake service: the agent index, plus one id for
    /// "a notifier died" ([`Qos::dead_notifier_event`]).
    pub world_event_id_max: usize,
}

impl Qos {
    /// QoS for a fleet of `n_agents`.
    pub fn for_fleet(n_agents: usize, opts: &TransportOptions) -> Qos {
        Qos {
            max_heard: opts.max_heard.unwrap_or(n_agents).max(1),
            // One spare port per side: a respawned agent can connect before its dead
            // predecessor's ports are cleaned up, and a process that is not the slot's agent
            // (it proves nothing, see `admission`) cannot lock the real one out by opening
            // the slot's services first; the world ignores every port but the admitted one.
            max_publishers: 2,
            max_subscribers: 2,
            max_nodes_per_agent_service: 4,
            downlink_buffer: opts.downlink_buffer.max(1),
            uplink_buffer: opts.uplink_buffer.max(1),
            history: 0,
            max_borrowed: 1,
            max_loaned: 1,
            agent_wake_ports: 2,
            world_wake_notifiers: n_agents + 2,
            world_wake_listeners: 2,
            world_wake_nodes: n_agents + 4,
            world_event_id_max: n_agents,
        }
    }

    /// Event id the world wake service emits when the resources of a dead notifier (agent) are
    /// cleaned up.
    pub fn dead_notifier_event(&self) -> usize {
        self.world_event_id_max
    }
}

/// Which side builds the config.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The world-server: its node sweeps dead nodes on creation and destruction.
    World,
    /// An agent: its node never sweeps (all three cleanup flags off).
    Agent,
}

/// The iceoryx2 config of a run, built in code (no config file is read): per-run prefix and
/// root path; agents never scan for dead nodes (the world does, off the hot path). Public for
/// tools that need raw iceoryx2 ports inside a run's domain (e.g. the ping-pong benchmark).
/// Also sets iceoryx2's process-global log level to `opts.iox_log_level`.
pub fn iceoryx_config(run: &RunId, opts: &TransportOptions, role: Role) -> Result<Config> {
    set_log_level(opts.iox_log_level);
    let mut config = Config::default();
    let prefix = run.file_prefix();
    config.global.prefix = FileName::new(prefix.as_bytes())
        .map_err(|e| iox_err(format!("using file prefix {prefix}"), e))?;
    let root = opts.run_root(run);
    let root_text = root.to_str().ok_or_else(|| {
        TransportError::InvalidOptions(format!("root path {} is not UTF-8", root.display()))
    })?;
    // Event sockets are `<root>/<prefix><u128 id>.event`: keep that within sun_path.
    let longest_socket = root_text.len() + 1 + prefix.len() + 39 + ".event".len();
    if longest_socket > 107 {
        return Err(TransportError::InvalidOptions(format!(
            "root path {root_text} too long: event socket paths would have {longest_socket} bytes (max 107)"
        )));
    }
    std::fs::create_dir_all(&opts.root_base).map_err(|source| TransportError::Io {
        path: opts.root_base.display().to_string(),
        source,
    })?;
    let root_with_slash = format!("{root_text}/");
    let path = Path::new(root_with_slash.as_bytes())
        .map_err(|e| iox_err(format!("using root path {root_with_slash}"), e))?;
    config.global.set_root_path(&path);
    let world = role == Role::World;
    config.global.node.cleanup_dead_nodes_on_creation = world;
    config.global.node.cleanup_dead_nodes_on_destruction = world;
    config.global.service.cleanup_dead_nodes_on_open = false;
    Ok(config)
}

/// A node of the run's domain (built with [`iceoryx_config`]) named `name`. iceoryx2's own
/// signal handling is off: the process's handler ([`crate::process::stop_on_signals`]) owns
/// SIGINT and SIGTERM. `what` names the node in an error ("the world node of run …").
pub(crate) fn create_node(config: &Config, name: &str, what: &str) -> Result<Node<ipc::Service>> {
    let node_name =
        NodeName::new(name).map_err(|e| iox_err(format!("building the name of {what}"), e))?;
    NodeBuilder::new()
        .name(&node_name)
        .config(config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| iox_err(format!("creating {what}"), e))
}

/// Result of a dead-node sweep.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CleanupReport {
    /// Nodes found alive.
    pub alive: usize,
    /// Dead nodes found.
    pub dead: usize,
    /// Dead nodes whose stale resources were removed.
    pub cleaned: usize,
    /// Dead nodes whose cleanup failed (or another process is cleaning them).
    pub failed: usize,
    /// Agent indices (from node names `agent-<i>`) of the dead nodes found.
    pub dead_agents: Vec<usize>,
}

/// Lists the nodes of the run's iceoryx2 domain and removes the stale resources of dead ones.
pub(crate) fn cleanup_dead_nodes_with(config: &Config) -> Result<CleanupReport> {
    sweep_nodes(config, true)
}

/// Lists the nodes of the run's domain; with `remove_stale`, removes each dead node's stale
/// resources (iceoryx2 walks every service per dead node: costly for a thousand dead nodes,
/// and needless when the whole run's files go anyway, see [`purge_run`]).
fn sweep_nodes(config: &Config, remove_stale: bool) -> Result<CleanupReport> {
    let mut report = CleanupReport::default();
    let mut dead = Vec::new();
    Node::<ipc::Service>::list(config, |state| {
        match state {
            NodeState::Alive(_) => report.alive += 1,
            NodeState::Dead(view) => dead.push(view),
            NodeState::Inaccessible(id) | NodeState::Undefined(id) => {
                tracing::warn!(node = %id, "node in the run is inaccessible or undefined");
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| iox_err("listing nodes", e))?;
    report.dead = dead.len();
    if !remove_stale {
        for view in dead {
            use iceoryx2::node::NodeView;
            if let Some(i) = view.details().as_ref().and_then(|d| {
                d.name()
                    .as_str()
                    .strip_prefix("agent-")?
                    .parse::<usize>()
                    .ok()
            }) {
                report.dead_agents.push(i);
            }
        }
        report.dead_agents.sort_unstable();
        return Ok(report);
    }
    for view in dead {
        use iceoryx2::node::NodeView;
        let name = view
            .details()
            .as_ref()
            .map(|d| d.name().as_str().to_owned())
            .unwrap_or_default();
        if let Some(i) = name
            .strip_prefix("agent-")
            .and_then(|s| s.parse::<usize>().ok())
        {
            report.dead_agents.push(i);
        }
        // blocking with a short timeout: within one process iceoryx2 serialises cleanups with a
        // static flag, so a concurrent sweep elsewhere in the process would make `try_…` fail
        match view.blocking_remove_stale_resources(Duration::from_millis(200)) {
            Ok(()) => {
                report.cleaned += 1;
                tracing::info!(node = %name, "removed stale resources of dead node");
            }
            Err(e) => {
                report.failed += 1;
                tracing::warn!(node = %name, error = ?e, "could not remove stale resources");
            }
        }
    }
    report.dead_agents.sort_unstable();
    Ok(report)
}

/// Counts the nodes (alive or not) registered in the run's domain.
pub(crate) fn count_nodes(config: &Config) -> Result<usize> {
    let mut n = 0;
    Node::<ipc::Service>::list(config, |_| {
        n += 1;
        CallbackProgression::Continue
    })
    .map_err(|e| iox_err("listing nodes", e))?;
    Ok(n)
}

/// Every file and directory that belongs to the run: the shm objects `/dev/shm/iox2_<run>_*`
/// and everything under (and including) `<root_base>/<run>/`. Empty after a clean end.
pub fn shm_leftovers(run: &RunId, opts: &TransportOptions) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let prefix = run.file_prefix();
    let shm = StdPath::new(SHM_DIR);
    for entry in read_dir(shm)? {
        if entry.file_name().to_string_lossy().starts_with(&prefix) {
            out.push(entry.path());
        }
    }
    let root = opts.run_root(run);
    if root.exists() {
        out.push(root.clone());
        walk(&root, &mut out)?;
    }
    out.sort();
    Ok(out)
}

fn read_dir(dir: &StdPath) -> Result<Vec<std::fs::DirEntry>> {
    let io = |source| TransportError::Io {
        path: dir.display().to_string(),
        source,
    };
    let mut v = Vec::new();
    for e in std::fs::read_dir(dir).map_err(io)? {
        v.push(e.map_err(io)?);
    }
    Ok(v)
}

fn walk(dir: &StdPath, out: &mut Vec<PathBuf>) -> Result<()> {
    for entry in read_dir(dir)? {
        let path = entry.path();
        let is_dir = entry.file_type().map(|t| t.is_dir()).unwrap_or(false);
        out.push(path.clone());
        if is_dir {
            walk(&path, out)?;
        }
    }
    Ok(())
}

/// Once no node of the run is left, removes what iceoryx2 keeps on purpose: the persistent
/// `…node.<version>.global_mgmt` shm object (a node-id counter) and the now empty
/// `services/`, `nodes/` and run root directories. Anything else that remains is a real leak and
/// shows up in [`shm_leftovers`]. Returns whether the domain was idle.
pub(crate) fn finalize_if_idle(run: &RunId, opts: &TransportOptions, config: &Config) -> bool {
    // Cheap test first (one readdir): every node has entries in `<root>/nodes/`. Listing the
    // nodes costs ~0.1-0.2 ms per node, too much for 1000 agents leaving one after another.
    let nodes_dir = opts.run_root(run).join("nodes");
    match std::fs::read_dir(&nodes_dir) {
        Ok(mut entries) => {
            if entries.next().is_some() {
                return false;
            }
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(_) => return false,
    }
    match count_nodes(config) {
        Ok(0) => {}
        Ok(n) => {
            tracing::debug!(run = %run, nodes = n, "run still has nodes, leaving its files");
            return false;
        }
        Err(e) => {
            tracing::debug!(run = %run, error = %e, "cannot list nodes, leaving the run's files");
            return false;
        }
    }
    let prefix = run.file_prefix();
    if let Ok(entries) = read_dir(StdPath::new(SHM_DIR)) {
        for e in entries {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with(&prefix) && name.ends_with(".global_mgmt") {
                if let Err(err) = std::fs::remove_file(e.path()) {
                    tracing::debug!(file = %name, error = %err, "could not remove global mgmt segment");
                }
            }
        }
    }
    let root = opts.run_root(run);
    for sub in ["services", "nodes"] {
        let _ = std::fs::remove_dir(root.join(sub));
    }
    let _ = std::fs::remove_dir(&root);
    true
}

/// For tools with their own raw iceoryx2 nodes in a run's domain: once no node of the run is
/// left, removes the persistent counter segment and the empty directories (what
/// `WorldTransport`/`AgentTransport` do on drop). Returns whether the run was idle.
pub fn finalize_run(run: &RunId, opts: &TransportOptions) -> Result<bool> {
    let config = iceoryx_config(run, opts, Role::Agent)?;
    Ok(finalize_if_idle(run, opts, &config))
}

/// What [`purge_run`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PurgeReport {
    /// The dead-node sweep.
    pub cleanup: CleanupReport,
    /// Whether the run's leftover files were removed (only when no node is alive).
    pub removed_files: usize,
}

/// Crash recovery for a run that is over: removes the stale resources of dead nodes and, if no
/// node of the run is alive any more, deletes every remaining file of the run (as listed by
/// [`shm_leftovers`]). Refuses to delete files while a node of the run is alive.
pub fn purge_run(run: &RunId, opts: &TransportOptions) -> Result<PurgeReport> {
    let config = iceoryx_config(run, opts, Role::Agent)?;
    // survey first: with a node alive only dead nodes' stale resources may go (node by
    // node); with none alive every file of the run is stale and goes below in one pass
    // (O(files), where iceoryx2's per-node removal is O(dead nodes × services) listings of
    // /dev/shm: minutes for a 1000-agent fleet after a Ctrl-C)
    let survey = sweep_nodes(&config, false)?;
    let mut report = PurgeReport {
        cleanup: if survey.alive > 0 {
            cleanup_dead_nodes_with(&config)?
        } else {
            survey
        },
        removed_files: 0,
    };
    if report.cleanup.alive > 0 {
        return Ok(report);
    }
    finalize_if_idle(run, opts, &config);
    let mut left = shm_leftovers(run, opts)?;
    // files first, deepest paths first, so directories are empty when we reach them
    left.sort_by_key(|p| std::cmp::Reverse(p.components().count()));
    for p in left {
        let removed = if p.is_dir() {
            std::fs::remove_dir(&p)
        } else {
            std::fs::remove_file(&p)
        };
        if removed.is_ok() {
            report.removed_files += 1;
        }
    }
    Ok(report)
}

/// Deletes every file of the run at once, whoever still has one mapped (a mapping outlives
/// its file), on two threads: the shared-memory objects `/dev/shm/iox2_<run>_*` (they hold
/// the run's memory) and the services' files on one, the nodes' folders on the other, then
/// the rest of the run's root. No listing of iceoryx2's nodes or services (~31 000 files at
/// N = 1000), for a run no process will use again (the world's end once the orchestrator is
/// gone). Returns whether nothing of the run is left.
pub(crate) fn remove_run_files_now(run: &RunId, opts: &TransportOptions) -> bool {
    fn remove_tree(dir: &StdPath) {
        match std::fs::remove_dir_all(dir) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => tracing::debug!(dir = %dir.display(), error = %e, "could not remove"),
        }
    }
    let prefix = run.file_prefix();
    let root = opts.run_root(run);
    std::thread::scope(|s| {
        s.spawn(|| remove_tree(&root.join("nodes")));
        if let Ok(entries) = std::fs::read_dir(SHM_DIR) {
            for e in entries.flatten() {
                if e.file_name()
                    .as_encoded_bytes()
                    .starts_with(prefix.as_bytes())
                {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
        remove_tree(&root.join("services"));
    });
    remove_tree(&root);
    shm_leftovers(run, opts).is_ok_and(|left| left.is_empty())
}

/// Nodes of the run's domain that are alive (nothing is cleaned up).
pub fn alive_nodes(run: &RunId, opts: &TransportOptions) -> Result<usize> {
    let config = iceoryx_config(run, opts, Role::Agent)?;
    let mut n = 0;
    Node::<ipc::Service>::list(&config, |state| {
        if matches!(state, NodeState::Alive(_)) {
            n += 1;
        }
        CallbackProgression::Continue
    })
    .map_err(|e| iox_err("listing nodes", e))?;
    Ok(n)
}

/// Removes the stale resources of the run's dead nodes (e.g. a SIGKILLed agent) so that a
/// fresh process can take their ports. Safe while the run goes on: live nodes are untouched.
pub fn cleanup_dead_nodes_of_run(run: &RunId, opts: &TransportOptions) -> Result<CleanupReport> {
    let config = iceoryx_config(run, opts, Role::Agent)?;
    cleanup_dead_nodes_with(&config)
}

/// Run ids that have files on this machine: every directory `<root_base>/<run>/`, and the
/// run part of `/dev/shm/iox2_<run>_*` objects when it looks like a generated id (16 hex
/// digits) — other iceoryx2 users' objects (`iox2_<hash>…`) are never taken for runs.
pub fn runs_on_disk(opts: &TransportOptions) -> Vec<RunId> {
    let mut ids = std::collections::BTreeSet::new();
    if let Ok(entries) = std::fs::read_dir(&opts.root_base) {
        for e in entries.flatten() {
            if e.file_type().is_ok_and(|t| t.is_dir()) {
                if let Ok(run) = RunId::new(&e.file_name().to_string_lossy()) {
                    ids.insert(run.0);
                }
            }
        }
    }
    if let Ok(entries) = std::fs::read_dir(SHM_DIR) {
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let Some(rest) = name.strip_prefix("iox2_") else {
                continue;
            };
            let id = rest.split('_').next().unwrap_or("");
            if id.len() == 16 && id.bytes().all(|b| b.is_ascii_hexdigit()) && rest.len() > 16 {
                ids.insert(id.to_owned());
            }
        }
    }
    ids.into_iter().map(RunId).collect()
}

/// Age of the youngest file of the run (its root directory and shm objects).
fn youngest_age(run: &RunId, opts: &TransportOptions) -> Option<Duration> {
    let files = shm_leftovers(run, opts).ok()?;
    files
        .iter()
        .filter_map(|p| std::fs::symlink_metadata(p).ok()?.modified().ok())
        .filter_map(|t| t.elapsed().ok())
        .min()
}

/// Crash recovery across runs: purges ([`purge_run`]) every run found by [`runs_on_disk`]
/// that `stale` does not reject, that has no alive node, and whose youngest file is at least
/// `min_age` old (a run that is just being created has no node yet). A run with an alive
/// node is never touched. Returns what was purged.
pub fn sweep_stale_runs(
    opts: &TransportOptions,
    min_age: Duration,
    stale: impl Fn(&RunId) -> bool,
) -> Vec<(RunId, PurgeReport)> {
    let mut out = Vec::new();
    for run in runs_on_disk(opts) {
        if !stale(&run) {
            continue;
        }
        if youngest_age(&run, opts).is_some_and(|age| age < min_age) {
            continue;
        }
        match alive_nodes(&run, opts) {
            Ok(0) => {}
            _ => continue,
        }
        match purge_run(&run, opts) {
            Ok(r) => out.push((run, r)),
            Err(e) => tracing::warn!(run = %run, error = %e, "could not purge a stale run"),
        }
    }
    out
}

/// Removes `root_base` (e.g. `/dev/shm/swarm-iox2/`) if it is empty; returns whether it is
/// gone. A run that starts at the same moment re-creates it (`iceoryx_config`).
pub fn remove_root_base_if_empty(opts: &TransportOptions) -> bool {
    match std::fs::remove_dir(&opts.root_base) {
        Ok(()) => true,
        Err(e) => e.kind() == std::io::ErrorKind::NotFound,
    }
}
