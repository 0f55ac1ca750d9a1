//! What a fleet run needs of this machine, checked before anything is started: open files
//! per process, tasks (processes and threads) and memory. A run that cannot have them is
//! refused with the limit and the number named, instead of failing half-way (or, worse, at
//! its end, losing its results).
//!
//! The figures per agent are measured (release build, `swarm-bench`'s fleet benches): an
//! agent process is one task (its orchestrator watch is a signal, not a thread), 0.25–0.3 MiB
//! of proportional memory (PSS: its share of the pages all agents share falls with their
//! number) and 0.05 MiB of page tables; its slot of the run's table touches three pages. Neither the orchestrator
//! nor the world holds a descriptor per agent (the table is one mapping, agents are reaped
//! with `waitpid`, and they all watch one lifeline pipe), so the open files a run needs do not
//! grow with the fleet: a limit below them refuses every run.
//!
//! ```
//! use swarm_fleet::budget::{Demand, Machine};
//! let machine = Machine {
//!     open_files: (1024, 1024),
//!     tasks_free: 30_000,
//!     task_limit: "pid_max 32768".into(),
//!     memory_available: 16 << 30,
//!     shm_free: Some(8 << 30),
//! };
//! let fleet = |n| Demand { agents: n, slots: n, max_heard: n };
//! assert!(fleet(500).check(&machine).is_ok());
//! // 64 descriptors per process, whatever the number of agents
//! let tight = Machine { open_files: (48, 48), ..machine.clone() };
//! let refused = fleet(500).check(&tight).unwrap_err();
//! assert!(refused.contains("64 open files") && refused.contains("limit of 48"), "{refused}");
//! // a task per agent process
//! let refused = fleet(31_000).check(&machine).unwrap_err();
//! assert!(refused.contains("31064 tasks") && refused.contains("pid_max"), "{refused}");
//! // memory, then the table's shared memory
//! let small = Machine { memory_available: 1 << 30, ..machine.clone() };
//! let refused = fleet(2000).check(&small).unwrap_err();
//! assert!(refused.contains("memory") && refused.contains("1.0 GiB available"), "{refused}");
//! let no_shm = Machine { shm_free: Some(1 << 20), ..machine };
//! let refused = fleet(2000).check(&no_shm).unwrap_err();
//! assert!(refused.contains("shared memory"), "{refused}");
//! ```

use std::path::Path;

/// Open files the orchestrator needs, whatever the fleet's size: its runtime, the lifeline and
/// the world-server's pipes, the run's files, the view's sockets, with room to spare
/// (measured: about 20).
pub const ORCHESTRATOR_FILES: u64 = 64;
/// Open files a world process needs, whatever the fleet's size (the table is one mapping,
/// no descriptor): its pipes, outputs, trace and view sockets, and the reserve it keeps for
/// writing its results ([`FileReserve`]).
pub const WORLD_FILES: u64 = 64;
/// Descriptors the world keeps in reserve until it writes its results, so that nothing it
/// opened during the run can take the last ones.
pub const WORLD_RESERVE: usize = 16;
/// Tasks (kernel threads) of one agent process: the robot (its orchestrator watch is a
/// signal on the run's lifeline, see `swarm_ipc::process::watch_lifeline`).
pub const AGENT_TASKS: u64 = 1;
/// Tasks of the world and the orchestrator together, with room to spare.
pub const FIXED_TASKS: u64 = 64;
/// Memory of one agent process: its proportional memory (PSS, measured 0.29 MiB in a
/// 1000-agent fleet, 0.25 MiB at 10 000, where more processes share the same pages), its page
/// tables (0.05 MiB) and its kernel task, rounded up.
pub const AGENT_MEMORY: u64 = 512 << 10;
/// The world's memory per agent (its run state, the host's per-slot vectors), rounded up.
pub const WORLD_MEMORY_PER_AGENT: u64 = 16 << 10;
/// The world's and the orchestrator's memory besides that.
pub const FIXED_MEMORY: u64 = 256 << 20;

/// What this machine offers a run (see [`Machine::probe`]).
#[derive(Debug, Clone)]
pub struct Machine {
    /// This process's limit on open files, `(soft, hard)` (children inherit it).
    pub open_files: (u64, u64),
    /// Tasks that can still be created (the tightest of the kernel's pid and thread limits,
    /// and, when not root, this user's process limit).
    pub tasks_free: u64,
    /// Which limit `tasks_free` comes from, with its value (for the message).
    pub task_limit: String,
    /// `MemAvailable` of `/proc/meminfo`, in bytes.
    pub memory_available: u64,
    /// Free bytes of the file system that holds the run's table, if known.
    pub shm_free: Option<u64>,
}

fn read_u64(path: &str) -> Option<u64> {
    std::fs::read_to_string(path).ok()?.trim().parse().ok()
}

/// Descriptors this process has open now (`/proc/self/fd`; 0 if it cannot be read).
pub fn open_files_now() -> usize {
    std::fs::read_dir("/proc/self/fd").map_or(0, |d| d.count().saturating_sub(1))
}

/// The `(soft, hard)` limit on open files of this process.
pub fn open_files_limit() -> (u64, u64) {
    let mut r = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit fills the struct we pass.
    if unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut r) } != 0 {
        return (1024, 1024);
    }
    (r.rlim_cur, r.rlim_max)
}

/// Raises this process's soft limit on open files to its hard limit (what an unprivileged
/// process may do; children inherit it). Returns the limits after.
pub fn raise_open_files() -> (u64, u64) {
    let (soft, hard) = open_files_limit();
    if soft < hard {
        let r = libc::rlimit {
            rlim_cur: hard,
            rlim_max: hard,
        };
        // SAFETY: setrlimit with a soft limit at the hard one, which is always allowed.
        if unsafe { libc::setrlimit(libc::RLIMIT_NOFILE, &r) } != 0 {
            tracing::debug!("could not raise the soft limit on open files");
        }
    }
    open_files_limit()
}

/// Tasks that exist on the machine now (`/proc/loadavg`'s fourth field, after the slash).
fn tasks_now() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/loadavg").ok()?;
    text.split_whitespace()
        .nth(3)?
        .split('/')
        .nth(1)?
        .parse()
        .ok()
}

/// Tasks of processes owned by `uid`.
fn tasks_of_user(uid: u32) -> u64 {
    use std::os::unix::fs::MetadataExt;
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return 0;
    };
    let mut n = 0;
    for e in entries.flatten() {
        let name = e.file_name();
        if !name.to_string_lossy().bytes().all(|b| b.is_ascii_digit()) {
            continue;
        }
        if e.metadata().is_ok_and(|m| m.uid() == uid) {
            n += std::fs::read_dir(e.path().join("task")).map_or(1, |t| t.count() as u64);
        }
    }
    n
}

fn mem_available() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib << 10)
}

fn free_bytes(dir: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let mut probe = dir;
    // the folder may not exist yet: ask its nearest existing parent
    while !probe.exists() {
        probe = probe.parent()?;
    }
    let c = std::ffi::CString::new(probe.as_os_str().as_bytes()).ok()?;
    // SAFETY: statvfs fills the struct we pass for a valid C path.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: as above.
    if unsafe { libc::statvfs(c.as_ptr(), &mut st) } != 0 {
        return None;
    }
    Some(st.f_bavail * st.f_frsize)
}

impl Machine {
    /// Looks at this machine: the open-file limit of this process, the kernel's task limits
    /// (`kernel.pid_max`, `kernel.threads-max`, and `RLIMIT_NPROC` when not root) against the
    /// tasks that exist, `MemAvailable`, and the free space where the run's table goes
    /// (`table_dir`).
    pub fn probe(table_dir: &Path) -> Machine {
        let now = tasks_now().unwrap_or(0);
        let mut limits = Vec::new();
        if let Some(p) = read_u64("/proc/sys/kernel/pid_max") {
            limits.push((
                p.saturating_sub(now),
                format!("kernel.pid_max {p}, {now} tasks exist"),
            ));
        }
        if let Some(t) = read_u64("/proc/sys/kernel/threads-max") {
            limits.push((
                t.saturating_sub(now),
                format!("kernel.threads-max {t}, {now} tasks exist"),
            ));
        }
        // SAFETY: geteuid cannot fail.
        let uid = unsafe { libc::geteuid() };
        if uid != 0 {
            let mut r = libc::rlimit {
                rlim_cur: 0,
                rlim_max: 0,
            };
            // SAFETY: getrlimit fills the struct we pass.
            let ok = unsafe { libc::getrlimit(libc::RLIMIT_NPROC, &mut r) } == 0;
            if ok && r.rlim_cur != libc::RLIM_INFINITY {
                let mine = tasks_of_user(uid);
                limits.push((
                    r.rlim_cur.saturating_sub(mine),
                    format!("ulimit -u {}, {mine} tasks of this user exist", r.rlim_cur),
                ));
            }
        }
        let (tasks_free, task_limit) = limits
            .into_iter()
            .min_by_key(|(free, _)| *free)
            .unwrap_or((u64::MAX, "no task limit found".into()));
        Machine {
            open_files: open_files_limit(),
            tasks_free,
            task_limit,
            memory_available: mem_available().unwrap_or(u64::MAX),
            shm_free: free_bytes(table_dir),
        }
    }
}

/// What a run asks of this machine.
#[derive(Debug, Clone, Copy)]
pub struct Demand {
    /// Agent processes this machine runs.
    pub agents: usize,
    /// Slots of the run's table: the fleet's size (other hosts' agents included).
    pub slots: usize,
    /// The table's heard capacity per frame (the fleet size unless capped).
    pub max_heard: usize,
}

/// Bytes in GiB, for messages.
fn gib(b: u64) -> String {
    format!("{:.1} GiB", b as f64 / (1u64 << 30) as f64)
}

impl Demand {
    /// Open files each process of the run needs at most (the orchestrator's and the
    /// world's fixed needs; none grows with the fleet).
    pub fn open_files(&self) -> u64 {
        ORCHESTRATOR_FILES.max(WORLD_FILES)
    }

    /// Tasks the run creates.
    pub fn tasks(&self) -> u64 {
        self.agents as u64 * AGENT_TASKS + FIXED_TASKS
    }

    /// Bytes of the run's table that a run touches (its memory; the file is sparse).
    pub fn table_bytes(&self) -> u64 {
        let slots = self.slots.max(1);
        let qos = swarm_ipc::Qos::for_fleet(
            slots,
            &swarm_ipc::TransportOptions {
                max_heard: Some(self.max_heard),
                ..Default::default()
            },
        );
        qos.table_bytes(slots).map_or(u64::MAX, |(_, t)| t)
    }

    /// Memory the run needs: its agents, the world's share per slot, its table.
    pub fn memory(&self) -> u64 {
        self.agents as u64 * AGENT_MEMORY
            + self.slots as u64 * WORLD_MEMORY_PER_AGENT
            + self.table_bytes()
            + FIXED_MEMORY
    }

    /// Whether `machine` can run it; the refusal names what is short, the number needed and
    /// the limit.
    pub fn check(&self, machine: &Machine) -> Result<(), String> {
        let n = self.agents;
        let (soft, hard) = machine.open_files;
        let files = self.open_files();
        if files > soft {
            return Err(format!(
                "the orchestrator and the world-server need {files} open files each (whatever \
                 the number of agents), more than the limit of {soft} (`ulimit -n`; hard limit \
                 {hard}): raise the limit"
            ));
        }
        let tasks = self.tasks();
        if tasks > machine.tasks_free {
            return Err(format!(
                "{n} agent processes need {tasks} tasks ({AGENT_TASKS} per agent process, plus \
                 {FIXED_TASKS}), more than the {} this machine can still create ({}): run fewer \
                 agents",
                machine.tasks_free, machine.task_limit
            ));
        }
        let memory = self.memory();
        if memory > machine.memory_available {
            return Err(format!(
                "{n} agent processes need about {} of memory ({} KiB per agent process, and per \
                 slot the world's share and the run's table, plus {}), more than the {} available \
                 (MemAvailable): run fewer agents",
                gib(memory),
                AGENT_MEMORY >> 10,
                gib(FIXED_MEMORY),
                gib(machine.memory_available)
            ));
        }
        if let Some(free) = machine.shm_free {
            let table = self.table_bytes();
            if table > free {
                return Err(format!(
                    "the run's table needs {} of shared memory, more than the {} free where it \
                     goes: free some or run fewer agents",
                    gib(table),
                    gib(free)
                ));
            }
        }
        Ok(())
    }
}

/// Descriptors held back for the end of a run: taken at the start (duplicates of
/// `/dev/null`), given back just before the results are written, so that a run which used
/// every other descriptor still has the ones its results need.
pub struct FileReserve {
    held: Vec<std::os::fd::OwnedFd>,
}

impl FileReserve {
    /// Takes `n` descriptors; fails (naming the limit) if the process cannot have them.
    pub fn take(n: usize) -> std::io::Result<FileReserve> {
        let null = std::fs::File::open("/dev/null")?;
        let mut held = Vec::with_capacity(n);
        for _ in 0..n {
            held.push(std::os::fd::OwnedFd::from(null.try_clone()?));
        }
        held.push(null.into());
        Ok(FileReserve { held })
    }

    /// Gives every held descriptor back.
    pub fn release(self) {
        drop(self.held);
    }
}
