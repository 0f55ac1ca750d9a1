//! Process-fleet benchmark (`cargo bench -p swarm-bench --bench fleet`): lockstep runs of
//! one world-server and N robot processes, each started by the release `orchestrator` in
//! `target/release/`. The bench builds the release binaries first (`cargo build --release -p
//! orchestrator -p world-server -p swarm-agent`, nothing to do when they are current), so
//! `cargo bench -p swarm-bench` alone gives every figure.
//!
//! Named benches (all by default; give names to run some, `--quick` for a short smoke run):
//!
//! * `fleet-1000`: `configs/symmetric.toml`, N = 1000, 300 s, every agent released at step 0.
//! * `fleet-10000`: `configs/large-100k.toml`, N = 10 000, 60 s (its uniform start: every
//!   agent at once).
//!
//! Each prints the real-time factor and the start-up (`fleet.json`), and, sampled once
//! every agent is in and the world steps: the proportional memory (PSS) of the agent
//! processes (mean of up to 50) and of the world, the descriptors the world and the
//! orchestrator hold (per agent), and the tasks of the run. `machine` prints what this
//! machine can hold ([`swarm_fleet::budget`] with the PSS measured here).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use swarm_fleet::budget::{self, Demand, Machine};

/// One named bench.
struct Bench {
    name: &'static str,
    config: &'static str,
    agents: usize,
    duration: f64,
    extra: &'static [&'static str],
}

const BENCHES: &[Bench] = &[
    Bench {
        name: "fleet-1000",
        config: "configs/symmetric.toml",
        agents: 1000,
        duration: 300.0,
        extra: &["--set", "swarm.release_per_step=1000"],
    },
    Bench {
        name: "fleet-10000",
        config: "configs/large-100k.toml",
        agents: 10_000,
        duration: 60.0,
        extra: &[],
    },
];

/// The workspace root (this package is `tools/bench`).
fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The release orchestrator: `target/release/orchestrator`, next to this bench's `deps/`.
fn orchestrator() -> PathBuf {
    let me = std::env::current_exe().expect("the bench's own path");
    let release = me
        .parent()
        .and_then(Path::parent)
        .expect("the bench runs from target/<profile>/deps");
    release.join("orchestrator")
}

/// Build the release binaries a fleet run needs (cargo says nothing when they are current),
/// with the cargo that runs this bench; exit with its message if that fails.
fn build_release_binaries() {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let args = [
        "build",
        "--release",
        "-p",
        "orchestrator",
        "-p",
        "world-server",
        "-p",
        "swarm-agent",
    ];
    eprintln!("fleet: cargo {}", args.join(" "));
    let ok = Command::new(&cargo)
        .args(args)
        .current_dir(root())
        .status()
        .is_ok_and(|s| s.success());
    if !ok || !orchestrator().exists() {
        eprintln!(
            "fleet: building the release binaries failed ({} missing)",
            orchestrator().display()
        );
        std::process::exit(2);
    }
}

/// Pids whose command line mentions `run` (the world-server and the agents of that run).
fn processes_of(run: &str) -> (Option<u32>, Vec<u32>) {
    let (mut world, mut agents) = (None, Vec::new());
    let Ok(rd) = std::fs::read_dir("/proc") else {
        return (None, agents);
    };
    for e in rd.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let cmd = String::from_utf8_lossy(&cmd);
        if !cmd.contains(run) {
            continue;
        }
        if cmd.contains("world-server") {
            world = Some(pid);
        } else if cmd.contains("swarm-agent") {
            agents.push(pid);
        }
    }
    (world, agents)
}

/// `VmPTE:` of `/proc/<pid>/status` (page tables, not in PSS), in KiB.
fn pte_kib(pid: u32) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = text.lines().find(|l| l.starts_with("VmPTE:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// `Pss:` of `/proc/<pid>/smaps_rollup`, in KiB.
fn pss_kib(pid: u32) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/smaps_rollup")).ok()?;
    let line = text.lines().find(|l| l.starts_with("Pss:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

fn count_dir(path: String) -> usize {
    std::fs::read_dir(path).map_or(0, |d| d.count())
}

/// What one look at a stepping fleet saw.
#[derive(Default)]
struct Sample {
    agents: usize,
    agent_pss_kib: f64,
    agent_pte_kib: f64,
    sampled: usize,
    world_pss_kib: u64,
    world_pte_kib: u64,
    world_fds: usize,
    orchestrator_fds: usize,
    tasks: usize,
}

fn sample(run: &str, orchestrator: u32) -> Sample {
    let (world, agents) = processes_of(run);
    // every k-th agent: up to 50 spread over the fleet
    let step = (agents.len() / 50).max(1);
    let pss: Vec<u64> = agents
        .iter()
        .step_by(step)
        .filter_map(|&p| pss_kib(p))
        .collect();
    let pte: Vec<u64> = agents
        .iter()
        .step_by(step)
        .filter_map(|&p| pte_kib(p))
        .collect();
    let tasks = agents
        .iter()
        .map(|p| count_dir(format!("/proc/{p}/task")))
        .sum::<usize>()
        + world.map_or(0, |w| count_dir(format!("/proc/{w}/task")))
        + count_dir(format!("/proc/{orchestrator}/task"));
    Sample {
        agents: agents.len(),
        agent_pss_kib: pss.iter().sum::<u64>() as f64 / pss.len().max(1) as f64,
        agent_pte_kib: pte.iter().sum::<u64>() as f64 / pte.len().max(1) as f64,
        sampled: pss.len(),
        world_pss_kib: world.and_then(pss_kib).unwrap_or(0),
        world_pte_kib: world.and_then(pte_kib).unwrap_or(0),
        world_fds: world.map_or(0, |w| count_dir(format!("/proc/{w}/fd"))),
        orchestrator_fds: count_dir(format!("/proc/{orchestrator}/fd")),
        tasks,
    }
}

/// The world's step from the run folder's progress file.
fn world_step(run: &str) -> u64 {
    std::fs::read_to_string(std::env::temp_dir().join(format!("swarm-run-{run}/progress")))
        .ok()
        .and_then(|t| t.trim().parse().ok())
        .unwrap_or(0)
}

/// Runs one bench; returns the mean agent PSS it measured (KiB).
fn run(b: &Bench, quick: bool) -> Option<f64> {
    let (agents, duration) = if quick {
        (b.agents / 5, b.duration / 10.0)
    } else {
        (b.agents, b.duration)
    };
    let out = std::env::temp_dir().join(format!("swarm-bench-{}-{}", b.name, std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    // a file, not a pipe nobody reads while the run goes (a full pipe would stall it)
    let err_path = out.with_extension("stderr");
    let err_file = std::fs::File::create(&err_path).expect("creating the run's stderr file");
    let t0 = Instant::now();
    let mut child = Command::new(orchestrator())
        .current_dir(root())
        .args(["run", b.config, "--agents", &agents.to_string()])
        .args(["--duration", &duration.to_string()])
        .args(b.extra)
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(err_file)
        .spawn()
        .expect("the orchestrator starts");
    let mut seen = Sample::default();
    let mut sampled = false;
    let status = loop {
        if let Some(st) = child.try_wait().expect("waiting for the orchestrator") {
            break st;
        }
        if !sampled {
            if let Ok(run) = std::fs::read_to_string(out.join("run-id")) {
                if world_step(&run) > 0 {
                    seen = sample(&run, child.id());
                    sampled = seen.agents >= agents;
                }
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let wall = t0.elapsed().as_secs_f64();
    let err = std::fs::read_to_string(&err_path).unwrap_or_default();
    let _ = std::fs::remove_file(&err_path);
    if !status.success() {
        eprintln!("{}: the run failed ({status}): {err}", b.name);
        let _ = std::fs::remove_dir_all(&out);
        return None;
    }
    let fleet: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("fleet.json")).ok()?).ok()?;
    let _ = std::fs::remove_dir_all(&out);
    let n = agents as f64;
    println!(
        "{} ({}, N = {agents}, {duration} s): {:.1}x real time, start-up {:.2} s ({:.1} s in all)",
        b.name,
        b.config,
        fleet["realtime_factor"].as_f64().unwrap_or(f64::NAN),
        fleet["startup_s"].as_f64().unwrap_or(f64::NAN),
        wall
    );
    if sampled {
        println!(
            "  PSS {:.2} MiB per agent process (mean of {}; page tables {:.0} KiB more), world \
             {:.0} MiB (page tables {:.0} MiB); descriptors: world {} ({:.4} per agent), \
             orchestrator {}; {} tasks ({:.2} per agent)",
            seen.agent_pss_kib / 1024.0,
            seen.sampled,
            seen.agent_pte_kib,
            seen.world_pss_kib as f64 / 1024.0,
            seen.world_pte_kib as f64 / 1024.0,
            seen.world_fds,
            seen.world_fds as f64 / n,
            seen.orchestrator_fds,
            seen.tasks,
            seen.tasks as f64 / n
        );
        Some(seen.agent_pss_kib)
    } else {
        println!("  (the run ended before every agent could be sampled)");
        None
    }
}

/// The largest fleet this machine could hold now: tasks, memory and the table's shared
/// memory, with `pss_kib` per agent process (measured, else the budget's figure).
fn machine(pss_kib: Option<f64>) {
    let m = Machine::probe(&swarm_ipc::TransportOptions::default().root_base);
    let per_agent = pss_kib.map_or(budget::AGENT_MEMORY, |k| (k * 1024.0) as u64)
        + budget::WORLD_MEMORY_PER_AGENT;
    let fits = |n: usize| {
        let d = Demand {
            agents: n,
            slots: n,
            max_heard: n,
        };
        d.tasks() <= m.tasks_free
            && n as u64 * per_agent + d.table_bytes() + budget::FIXED_MEMORY <= m.memory_available
            && m.shm_free.is_none_or(|f| d.table_bytes() <= f)
    };
    let (mut lo, mut hi) = (0usize, 1usize << 21);
    while lo < hi {
        let mid = (lo + hi).div_ceil(2);
        if fits(mid) {
            lo = mid;
        } else {
            hi = mid - 1;
        }
    }
    println!(
        "machine: at most {lo} agent processes now ({} tasks free: {}; {:.1} GiB available at \
         {:.2} MiB per agent; open files {} of {}, not per agent)",
        m.tasks_free,
        m.task_limit,
        m.memory_available as f64 / (1u64 << 30) as f64,
        per_agent as f64 / (1u64 << 20) as f64,
        budget::ORCHESTRATOR_FILES.max(budget::WORLD_FILES),
        m.open_files.0
    );
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let quick = args.iter().any(|a| a == "--quick");
    // `cargo bench` passes `--bench`; names are the other words
    let names: Vec<&str> = args
        .iter()
        .filter(|a| !a.starts_with("--"))
        .map(String::as_str)
        .collect();
    if args.iter().any(|a| a == "--list") {
        for b in BENCHES {
            println!(
                "{:<16} the process fleet, {}, N = {}, {} s",
                b.name, b.config, b.agents, b.duration
            );
        }
        println!("{:<16} what this machine can hold", "machine");
        return;
    }
    let selected = |name: &str| names.is_empty() || names.contains(&name);
    let known = |n: &&str| BENCHES.iter().any(|b| b.name == *n) || *n == "machine";
    if !names.is_empty() && !names.iter().any(known) {
        let ours: Vec<&str> = BENCHES.iter().map(|b| b.name).chain(["machine"]).collect();
        eprintln!(
            "fleet: no bench here is named {names:?} (these are: {})",
            ours.join(", ")
        );
        return;
    }
    if BENCHES.iter().any(|b| selected(b.name)) {
        build_release_binaries();
    }
    let mut pss = None;
    for b in BENCHES {
        if selected(b.name) {
            pss = run(b, quick).or(pss);
        }
    }
    if selected("machine") {
        machine(pss);
    }
}
