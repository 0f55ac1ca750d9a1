//! Run ids, service names, the per-run iceoryx2 configuration, QoS, and file bookkeeping.

use std::path::{Path as StdPath, PathBuf};
use std::time::Duration;

use iceoryx2::config::Config;
use iceoryx2::prelude::*;

use crate::error::{iox_err, Result, TransportError};
use crate::table::TableView;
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

/// The sizes the world creates the run's table with. Computed by [`Qos::for_fleet`]; the world
/// is the only creator, agents read the sizes from the table's header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Capacity of a downlink frame (heard messages).
    pub max_heard: usize,
    /// Ports per slot: the agent's, and a spare one (a respawned process takes it while its
    /// killed predecessor's claim is still there; a process that proves nothing cannot lock
    /// the slot's agent out).
    pub ports: usize,
    /// Downlink frames a slot's reader can have unread (its ring).
    pub downlink_buffer: usize,
    /// Uplinks a port can have unread by the world (its ring).
    pub uplink_buffer: usize,
}

impl Qos {
    /// The sizes for a fleet of `n_agents`.
    pub fn for_fleet(n_agents: usize, opts: &TransportOptions) -> Qos {
        Qos {
            max_heard: opts.max_heard.unwrap_or(n_agents).max(1),
            ports: 2,
            downlink_buffer: opts.downlink_buffer.max(1),
            uplink_buffer: opts.uplink_buffer.max(1),
        }
    }

    /// The table layout of `n_agents` slots with these sizes (`None`: it does not fit).
    pub(crate) fn layout(&self, n_agents: usize) -> Option<crate::table::Layout> {
        crate::table::Layout::new(
            n_agents,
            self.max_heard,
            self.downlink_buffer,
            self.uplink_buffer,
            self.ports,
            crate::table::page_size(),
        )
    }

    /// The size of the table file of `n_agents` slots (sparse: most of it is never written)
    /// and the bytes a run typically touches, i.e. the memory it costs: `(file, touched)`.
    pub fn table_bytes(&self, n_agents: usize) -> Option<(u64, u64)> {
        let lay = self.layout(n_agents)?;
        Some((
            lay.total as u64,
            (lay.header_len + n_agents * lay.touched_per_slot()) as u64,
        ))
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

/// What a survey of a run's processes found (the table's world and port holders; for raw
/// iceoryx2 nodes of tools, those nodes).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CleanupReport {
    /// Processes found alive (the world, each live port holder).
    pub alive: usize,
    /// Ended processes found (the world if it is gone, each dead port holder).
    pub dead: usize,
    /// Ports of ended processes freed (iceoryx2: dead nodes whose stale resources went).
    pub cleaned: usize,
    /// Dead iceoryx2 nodes whose clean-up failed.
    pub failed: usize,
    /// Slots (agent indices) with a dead holder.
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
    /// The survey: processes of the run alive, dead holders of its slots.
    pub cleanup: CleanupReport,
    /// Files and directories of the run removed (only when no process of it is alive).
    pub removed_files: usize,
}

/// The processes a table names: its world (counted in `alive` or `dead`) and every port's
/// holder; with `release`, the ports of dead holders are freed (`cleaned`).
pub(crate) fn release_dead_claims(table: &TableView, release: bool) -> CleanupReport {
    let mut report = CleanupReport::default();
    if crate::process::process_alive(table.world_pid()) {
        report.alive += 1;
    } else {
        report.dead += 1;
    }
    for agent in 0..table.layout().n_agents {
        let Some(slot) = table.slot(agent) else {
            continue;
        };
        let mut dead_here = false;
        for p in 0..slot.ports() {
            let c = slot.claim(p);
            if c == 0 {
                continue;
            }
            if crate::process::process_alive(crate::table::claim_pid(c)) {
                report.alive += 1;
                continue;
            }
            report.dead += 1;
            dead_here = true;
            if release && slot.release_port(p, c) {
                report.cleaned += 1;
            }
        }
        if dead_here {
            report.dead_agents.push(agent);
        }
    }
    report
}

/// The run's table for a survey (any state, any build of the same layout version), if
/// there is one.
fn survey_table(run: &RunId, opts: &TransportOptions) -> Option<TableView> {
    TableView::open_for_survey(&crate::world::table_path(run, opts))
}

/// The run's iceoryx2 nodes (tools that use raw iceoryx2 ports inside a run's domain), if
/// the run has a `nodes/` folder: `(alive, dead)`.
fn iceoryx_nodes(run: &RunId, opts: &TransportOptions) -> Result<Option<CleanupReport>> {
    if !opts.run_root(run).join("nodes").is_dir() {
        return Ok(None);
    }
    let config = iceoryx_config(run, opts, Role::Agent)?;
    sweep_nodes(&config, false).map(Some)
}

/// Crash recovery for a run that is over: if no process of the run is alive any more (its
/// world, the holders of its slots, any raw iceoryx2 node of a tool), deletes every file of
/// the run (as listed by [`shm_leftovers`]). Refuses to delete anything while one is alive.
pub fn purge_run(run: &RunId, opts: &TransportOptions) -> Result<PurgeReport> {
    let mut report = PurgeReport::default();
    if let Some(table) = survey_table(run, opts) {
        report.cleanup = release_dead_claims(&table, false);
    }
    if let Some(nodes) = iceoryx_nodes(run, opts)? {
        report.cleanup.alive += nodes.alive;
        report.cleanup.dead += nodes.dead;
        report.cleanup.dead_agents.extend(nodes.dead_agents);
    }
    if report.cleanup.alive > 0 {
        return Ok(report);
    }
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

/// Processes of the run that are alive: its world and the holders of its slots (and raw
/// iceoryx2 nodes of tools in the run's domain). Nothing is changed.
pub fn alive_nodes(run: &RunId, opts: &TransportOptions) -> Result<usize> {
    let mut n = survey_table(run, opts).map_or(0, |t| release_dead_claims(&t, false).alive);
    if let Some(nodes) = iceoryx_nodes(run, opts)? {
        n += nodes.alive;
    }
    Ok(n)
}

/// Frees the ports of the run's processes that are gone (e.g. a SIGKILLed agent) so that a
/// fresh process finds one free. Safe while the run goes on: live holders are untouched.
pub fn cleanup_dead_nodes_of_run(run: &RunId, opts: &TransportOptions) -> Result<CleanupReport> {
    let mut report = survey_table(run, opts)
        .map_or_else(CleanupReport::default, |t| release_dead_claims(&t, true));
    if opts.run_root(run).join("nodes").is_dir() {
        let config = iceoryx_config(run, opts, Role::Agent)?;
        let nodes = cleanup_dead_nodes_with(&config)?;
        report.alive += nodes.alive;
        report.dead += nodes.dead;
        report.cleaned += nodes.cleaned;
        report.failed += nodes.failed;
        report.dead_agents.extend(nodes.dead_agents);
    }
    Ok(report)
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
