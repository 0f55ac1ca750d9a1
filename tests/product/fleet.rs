//! The process fleet: one world-server and one process per robot over shared memory. These tests
//! run the real binaries and check outcomes on disk, in /proc and in /dev/shm.

use std::path::Path;
use std::process::{Child, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};
use swarm_tests::{leftovers, orchestrator, orchestrator_ok, strip_timing, Scratch};

/// Fleet tests share the machine's two cores: run them one at a time.
static SERIAL: Mutex<()> = Mutex::new(());

fn tmp(name: &str) -> Scratch {
    Scratch::new("swarm-fleet", name)
}

fn run_id(out: &Path) -> String {
    std::fs::read_to_string(out.join("run-id")).expect("run-id written at start")
}

fn assert_clean(out: &Path) {
    let run = run_id(out);
    // processes may take a moment to be reaped by the kernel after the orchestrator returns
    let t0 = Instant::now();
    loop {
        let (procs, files) = leftovers(&run);
        if procs.is_empty() && files.is_empty() {
            return;
        }
        if t0.elapsed() > Duration::from_secs(3) {
            panic!("run {run} left processes {procs:?} and files {files:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Equal texts, or a panic naming the first line that differs (never the whole file).
fn same(a: &str, b: &str, what: &str) {
    if a == b {
        return;
    }
    let (la, lb): (Vec<&str>, Vec<&str>) = (a.lines().collect(), b.lines().collect());
    let i = la
        .iter()
        .zip(lb.iter())
        .position(|(x, y)| x != y)
        .unwrap_or(la.len().min(lb.len()));
    panic!(
        "{what} differ at line {} of {}/{}:\n  sim: {:?}\n  run: {:?}",
        i + 1,
        la.len(),
        lb.len(),
        la.get(i),
        lb.get(i)
    );
}

fn files_of(dir: &Path) -> (String, String, String) {
    (
        strip_timing(&std::fs::read_to_string(dir.join("summary.json")).unwrap()),
        std::fs::read_to_string(dir.join("trips.csv")).unwrap(),
        std::fs::read_to_string(dir.join("trace.csv")).unwrap(),
    )
}

fn sim_and_run(name: &str, args: &[&str]) -> ((String, String, String), (String, String, String)) {
    let (s, f) = (tmp(&format!("{name}-sim")), tmp(&format!("{name}-run")));
    for (cmd, dir) in [("sim", &s), ("run", &f)] {
        orchestrator_ok(cmd, args, dir);
    }
    assert_clean(&f);
    (files_of(&s), files_of(&f))
}

#[test]
fn lockstep_fleet_gives_the_same_run_as_the_in_process_engine() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let tour = Scratch::new("swarm-fleet", "tour.toml");
    std::fs::write(&tour, swarm_tests::SMALL_TOUR).unwrap();
    for (name, args) in [
        (
            "n30",
            vec![
                "configs/symmetric.toml",
                "--agents",
                "30",
                "--duration",
                "200",
                "--trace-every",
                "10",
            ],
        ),
        (
            "n101",
            vec![
                "configs/symmetric.toml",
                "--duration",
                "60",
                "--trace-every",
                "5",
            ],
        ),
        (
            "ext",
            vec![
                "configs/asymmetric.toml",
                "--agents",
                "40",
                // seed 11 by 140 s: a moving beacon that moves and turns forager in the
                // same update (its move was lost on the wire before `flags::BEACON_MOVED`)
                "--duration",
                "140",
                "--set",
                "run.seed=11",
                "--trace-every",
                "4",
                "--set",
                "controller.switching=true",
                "--set",
                "controller.moving_beacons=true",
                "--set",
                "radio.n_buf=3",
                "--set",
                "radio.sigma_v=0.2",
                // 3.16 with noise: each beacon's own on-air sum travels in its frame
                "--set",
                "radio.sigma_w=0.2",
            ],
        ),
        (
            "event",
            vec![
                "configs/symmetric.toml",
                "--agents",
                "20",
                "--duration",
                "60",
                "--trace-every",
                "5",
                "--set",
                "controller.event_threshold=0.5",
            ],
        ),
        // a three-region tour: legs F3 on the wire, per-leg beacon memory
        (
            "tour",
            vec![
                tour.to_str().unwrap(),
                "--duration",
                "120",
                "--trace-every",
                "5",
            ],
        ),
    ] {
        let (sim, run) = sim_and_run(name, &args);
        same(&sim.1, &run.1, &format!("{name}: trips"));
        same(&sim.2, &run.2, &format!("{name}: traces"));
        same(&sim.0, &run.0, &format!("{name}: summaries"));
        if name == "tour" {
            assert!(
                sim.1.contains(",F3,F1\n"),
                "tour: no leg 3 completed in 120 s"
            );
        }
    }
}

/// A post-move report that cannot switch its agent is answered by the world and handed
/// over with the agent's next frame (`downlink_flags::QUIET_MOVE`); the run must be the one
/// a frame per report gives, trips (the reports that do switch) included.
#[test]
fn post_move_reports_answered_by_the_world_leave_the_run_unchanged() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // a three-leg tour: switching reports in all three goal regions
    let tour = Scratch::new("swarm-fleet", "quiet-tour.toml");
    std::fs::write(&tour, swarm_tests::SMALL_TOUR).unwrap();
    let args = [
        tour.to_str().unwrap(),
        "--duration",
        "150",
        "--trace-every",
        "3",
    ];
    let (quiet, every) = (tmp("quiet"), tmp("every"));
    for (dir, extra) in [(&quiet, None), (&every, Some("--every-post-move"))] {
        let args: Vec<&str> = args.iter().copied().chain(extra).collect();
        orchestrator_ok("run", &args, dir);
        assert_clean(dir);
    }
    let (q, e) = (files_of(&quiet), files_of(&every));
    same(&e.1, &q.1, "trips");
    same(&e.2, &q.2, "traces");
    same(&e.0, &q.0, "summaries");
    assert!(
        q.1.lines().count() > 3,
        "too few trips to check the switching reports"
    );
    let answered = |dir: &Path| {
        fleet_json(dir)["post_moves_answered_by_the_world"]
            .as_u64()
            .unwrap()
    };
    assert_eq!(answered(&every), 0);
    // most movers are outside their goal region most steps (878 reports here)
    assert!(
        answered(&quiet) > 500,
        "{} reports answered",
        answered(&quiet)
    );
}

#[test]
fn pause_failures_in_the_fleet_match_the_thesis_model() {
    // n_off agents are SIGSTOPped for τ_off and not asked while paused: they neither move
    // nor send nor hear, and resume with their memory — exactly the in-process model.
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (sim, run) = sim_and_run(
        "pause",
        &[
            "configs/symmetric.toml",
            "--agents",
            "40",
            "--duration",
            "90",
            "--trace-every",
            "1",
            "--set",
            "failures.n_off=8",
            "--set",
            "failures.tau_off=10",
        ],
    );
    same(&sim.2, &run.2, "traces with pauses");
    // an agent disabled at t = 10 s stays where it was until t = 20 s
    let rows: Vec<Vec<String>> = run
        .2
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    let still = |agent: &str| {
        let at = |t: &str| {
            rows.iter()
                .find(|r| r[0] == t && r[1] == agent)
                .map(|r| (r[3].clone(), r[4].clone()))
        };
        (11..=19).all(|t| at(&t.to_string()) == at("10"))
    };
    let paused = (1..40).filter(|a| still(&a.to_string())).count();
    assert!(
        paused >= 8,
        "only {paused} agents stood still through a pause"
    );
}

/// Starts `orchestrator run ARGS --out DIR`; its stderr goes to `DIR/orchestrator.stderr`
/// (a pipe nobody reads would fill and stop the orchestrator's logging).
fn spawn_run(name: &str, args: &[&str]) -> (Child, Scratch) {
    let out = Scratch::created("swarm-fleet", name);
    let err = std::fs::File::create(out.join("orchestrator.stderr")).unwrap();
    let child = orchestrator()
        .arg("run")
        .args(args)
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(err)
        .spawn()
        .unwrap();
    (child, out)
}

fn wait_for_agents(out: &Path, n: usize, timeout: Duration) -> Vec<u32> {
    let t0 = Instant::now();
    loop {
        if let Ok(run) = std::fs::read_to_string(out.join("run-id")) {
            let (procs, _) = leftovers(&run);
            let agents: Vec<u32> = procs
                .iter()
                .filter(|p| p.contains("swarm-agent"))
                .filter_map(|p| p.split(':').next()?.parse().ok())
                .collect();
            if agents.len() >= n {
                return agents;
            }
        }
        assert!(t0.elapsed() < timeout, "the fleet did not start");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn world_pid(out: &Path) -> u32 {
    let run = run_id(out);
    let (procs, _) = leftovers(&run);
    procs
        .iter()
        .find(|p| p.contains("world-server"))
        .and_then(|p| p.split(':').next()?.parse().ok())
        .expect("a world-server process")
}

#[test]
fn killing_10_of_50_agents_mid_run_is_counted_and_cleaned_up() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let out = tmp("kill10");
    let st = orchestrator()
        .args([
            "run",
            "configs/symmetric.toml",
            "--agents",
            "50",
            "--duration",
            "3000",
            "--deadline-ms",
            "300",
        ])
        .args([
            "--kill",
            "10",
            "--kill-every",
            "0.3",
            "--kill-rounds",
            "1",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let c = &v[0]["counters"];
    assert_eq!(c["dead_agents"], 10, "{c}");
    // the world learns of each death from the orchestrator, not from missed deadlines: a
    // process killed in the middle of a step misses at most that step's phases
    assert!(c["missed_deadlines"].as_u64().unwrap() <= 20, "{c}");
    assert_eq!(v[0]["duration_s"], 3000.0);
    let f = fleet_json(&out);
    assert_eq!(f["processes"]["killed_by_chaos"], 10, "{}", f["processes"]);
    assert_eq!(slot_events(&f, "death_noticed").len(), 10);
    assert_clean(&out);
}

/// `(slot, event)` of every `slots[i].events` entry named `name` in `fleet.json`.
fn slot_events(f: &serde_json::Value, name: &str) -> Vec<(usize, serde_json::Value)> {
    let mut out = Vec::new();
    for (i, s) in f["slots"].as_array().unwrap().iter().enumerate() {
        for e in s["events"].as_array().unwrap() {
            if e["event"] == name {
                out.push((i, e.clone()));
            }
        }
    }
    out
}

fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

/// A kill every wall second with respawn after 0.5 s, on an endless run stopped after
/// `wall` (the default phase deadline of 2 s: a death found by deadlines would stall the
/// run for seconds per kill): every kill is one dead agent, every fresh process admitted
/// one respawned agent, the same numbers as the orchestrator's own log.
fn chaos_counts_match_the_kill_log(name: &str, clock: &[&str], wall: Duration) {
    let mut args = vec!["configs/symmetric.toml", "--agents", "50"];
    args.extend_from_slice(&["--duration", "100000", "--set", "run.tau=0.01"]);
    args.extend_from_slice(&["--kill", "1", "--kill-every", "1", "--respawn-after", "0.5"]);
    args.extend_from_slice(clock);
    let (mut child, out) = spawn_run(name, &args);
    wait_for_agents(&out, 50, Duration::from_secs(60));
    std::thread::sleep(wall);
    let stopped_at = unix_now();
    unsafe {
        libc::kill(child.id() as i32, libc::SIGINT);
    }
    let _ = child.wait();
    let f = fleet_json(&out);
    let c = summary_counters(&out);
    let killed = slot_events(&f, "killed");
    assert!(killed.len() >= 3, "only {} kills in {wall:?}", killed.len());
    assert_eq!(
        f["processes"]["killed_by_chaos"].as_u64().unwrap() as usize,
        killed.len()
    );
    let noticed = slot_events(&f, "death_noticed");
    // every kill but those of the last second was noticed by the world, for that process
    for (slot, k) in &killed {
        if k["at_unix_s"].as_f64().unwrap() > stopped_at - 1.0 {
            continue;
        }
        assert!(
            noticed
                .iter()
                .any(|(s, n)| s == slot && n["generation"] == k["generation"]),
            "the kill of {slot} ({k}) was never noticed by the world"
        );
    }
    let dead = c["dead_agents"].as_u64().unwrap() as usize;
    assert_eq!(dead, noticed.len(), "{c}");
    assert!(
        dead <= killed.len() && dead + 1 >= killed.len(),
        "{c} vs {} kills",
        killed.len()
    );
    let admitted = slot_events(&f, "respawn_admitted").len();
    assert_eq!(
        c["respawned_agents"].as_u64().unwrap() as usize,
        admitted,
        "{c}"
    );
    let spawned = f["processes"]["respawned"].as_u64().unwrap() as usize;
    assert!(
        admitted <= spawned && admitted + 1 >= spawned,
        "{c}: {spawned} respawns spawned"
    );
    assert!(
        admitted + 2 >= killed.len(),
        "{admitted} respawns for {} kills",
        killed.len()
    );
    // each death was known at once (not after phase deadlines of 2 s)
    for (slot, k) in &killed {
        let t_kill = k["at_unix_s"].as_f64().unwrap();
        if let Some((_, n)) = noticed
            .iter()
            .find(|(s, n)| s == slot && n["generation"] == k["generation"])
        {
            let latency = n["at_unix_s"].as_f64().unwrap() - t_kill;
            assert!(
                latency < 0.5,
                "slot {slot}: death noticed {latency} s after the kill"
            );
        }
    }
    assert_clean(&out);
}

#[test]
fn lockstep_kills_every_second_with_respawn_are_counted_as_the_kill_log_says() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    chaos_counts_match_the_kill_log("chaos-lockstep", &[], Duration::from_millis(4500));
}

#[test]
fn realtime_kills_every_second_with_respawn_are_counted_as_the_kill_log_says() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    chaos_counts_match_the_kill_log(
        "chaos-realtime",
        &["--clock", "realtime", "--speed", "5"],
        Duration::from_millis(4500),
    );
}

#[test]
fn a_kill_9_in_lockstep_is_noticed_at_once_not_after_deadlines() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // a minute's deadline: a death found by missed deadlines would stall the run for minutes
    let (mut child, out) = spawn_run(
        "kill9-lockstep",
        &[
            "configs/symmetric.toml",
            "--agents",
            "8",
            "--duration",
            "100000",
            "--deadline-ms",
            "60000",
        ],
    );
    let agents = wait_for_agents(&out, 8, Duration::from_secs(30));
    let run = run_id(&out);
    std::thread::sleep(Duration::from_millis(300));
    let (victim, slot) = agents_of(&run)[2];
    unsafe {
        libc::kill(victim as i32, libc::SIGKILL);
    }
    // reaped by the orchestrator at once: gone, not a zombie
    let t0 = Instant::now();
    while std::fs::metadata(format!("/proc/{victim}")).is_ok() {
        assert!(
            t0.elapsed() < Duration::from_secs(2),
            "the killed process stays: {}",
            describe_process(victim)
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(700));
    unsafe {
        libc::kill(child.id() as i32, libc::SIGINT);
    }
    let _ = child.wait();
    assert_eq!(agents.len(), 8);
    let f = fleet_json(&out);
    let exited = slot_events(&f, "exited");
    let noticed = slot_events(&f, "death_noticed");
    assert_eq!(exited.len(), 1, "{f}");
    assert_eq!(noticed.len(), 1, "{f}");
    assert_eq!(exited[0].0, slot);
    assert_eq!(noticed[0].0, slot);
    let latency =
        noticed[0].1["at_unix_s"].as_f64().unwrap() - exited[0].1["at_unix_s"].as_f64().unwrap();
    assert!(
        latency < 0.5,
        "the world noticed the death {latency} s after the reap"
    );
    let c = summary_counters(&out);
    assert_eq!(c["dead_agents"], 1, "{c}");
    // the run went on after the death (no phase waited out its deadline for the dead
    // process: a single one would outlast the whole test)
    let step_noticed = noticed[0].1["step"].as_u64().unwrap();
    let err = std::fs::read_to_string(out.join("orchestrator.stderr")).unwrap();
    let last_step: u64 = err
        .split("interrupted at step ")
        .nth(1)
        .and_then(|t| t.split(|c: char| !c.is_ascii_digit()).next()?.parse().ok())
        .unwrap_or_else(|| panic!("no final step in {err}"));
    assert!(
        last_step > step_noticed + 10,
        "noticed at {step_noticed}, ended at {last_step}"
    );
    assert_clean(&out);
}

#[test]
fn a_scheduled_crash_without_respawn_leaves_no_zombie_and_the_trace_marks_it_dead() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (mut child, out) = spawn_run(
        "crash-zombie",
        &[
            "configs/symmetric.toml",
            "--agents",
            "6",
            "--duration",
            "100000",
            "--trace-every",
            "10",
            "--set",
            "failures.crash=[{ at = 30.0, agents = [3] }]",
        ],
    );
    // crashed at the start of the step after t = 30 s (the trace row at 30 s is the end of
    // the step before) and reaped: the other five
    // run, agent 3 has no process, and no child of the orchestrator is a zombie
    let t0 = Instant::now();
    let run = loop {
        if let Ok(run) = std::fs::read_to_string(out.join("run-id")) {
            let a = agents_of(&run);
            if a.len() == 5 && a.iter().all(|&(_, s)| s != 3) {
                break run;
            }
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "agent 3 was not crashed"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let zombies = || -> Vec<u32> {
        std::fs::read_dir("/proc")
            .unwrap()
            .flatten()
            .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
            .filter(|&pid| {
                let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
                    return false;
                };
                let f: Vec<&str> = stat[stat.rfind(')').unwrap() + 1..]
                    .split_whitespace()
                    .collect();
                f[0] == "Z" && f[1] == child.id().to_string()
            })
            .collect()
    };
    for _ in 0..10 {
        assert_eq!(
            zombies(),
            Vec::<u32>::new(),
            "zombie children of the orchestrator"
        );
        std::thread::sleep(Duration::from_millis(30));
    }
    assert_eq!(agents_of(&run).len(), 5);
    assert!(
        child.try_wait().unwrap().is_none(),
        "the run is still going"
    );
    unsafe {
        libc::kill(child.id() as i32, libc::SIGINT);
    }
    let _ = child.wait();
    assert_eq!(summary_counters(&out)["dead_agents"], 1);
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    let rows: Vec<Vec<&str>> = trace
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .filter(|r: &Vec<&str>| r[1] == "3")
        .collect();
    let before: Vec<_> = rows
        .iter()
        .filter(|r| r[0].parse::<f64>().unwrap() <= 30.0)
        .collect();
    let after: Vec<_> = rows
        .iter()
        .filter(|r| r[0].parse::<f64>().unwrap() > 30.0)
        .collect();
    assert!(
        !before.is_empty() && !after.is_empty(),
        "{} rows of agent 3",
        rows.len()
    );
    assert!(before.iter().all(|r| r[2] != "dead"));
    assert!(
        after.iter().all(|r| r[2] == "dead"),
        "rows after the crash: {after:?}"
    );
    assert!(trace
        .lines()
        .filter(|l| l.contains(",dead,"))
        .all(|l| l.split(',').nth(1) == Some("3")));
    assert_clean(&out);
}

#[test]
fn user_kill_9_of_an_agent_leaves_the_run_going() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (mut child, out) = spawn_run(
        "kill9",
        &[
            "configs/symmetric.toml",
            "--agents",
            "20",
            "--clock",
            "realtime",
            "--speed",
            "20",
            "--duration",
            "60",
        ],
    );
    let agents = wait_for_agents(&out, 20, Duration::from_secs(30));
    std::thread::sleep(Duration::from_millis(500));
    unsafe {
        libc::kill(agents[3] as i32, libc::SIGKILL);
    }
    let st = child.wait().unwrap();
    assert!(st.success());
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(v[0]["counters"]["dead_agents"], 1);
    assert_clean(&out);
}

#[test]
fn killing_the_world_server_stops_every_agent_and_cleans_up() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (mut child, out) = spawn_run(
        "worldkill",
        &[
            "configs/symmetric.toml",
            "--agents",
            "30",
            "--clock",
            "realtime",
            "--speed",
            "5",
            "--duration",
            "300",
        ],
    );
    wait_for_agents(&out, 30, Duration::from_secs(30));
    let w = world_pid(&out);
    unsafe {
        libc::kill(w as i32, libc::SIGKILL);
    }
    let t0 = Instant::now();
    let st = child.wait().unwrap();
    assert!(!st.success(), "the run cannot succeed without its world");
    assert!(
        t0.elapsed() < Duration::from_secs(5),
        "took {:?}",
        t0.elapsed()
    );
    assert_clean(&out);
}

#[test]
fn sigint_to_the_orchestrator_stops_the_fleet_and_cleans_up() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (mut child, out) = spawn_run(
        "sigint",
        &[
            "configs/symmetric.toml",
            "--agents",
            "30",
            "--clock",
            "realtime",
            "--speed",
            "5",
            "--duration",
            "300",
        ],
    );
    wait_for_agents(&out, 30, Duration::from_secs(30));
    unsafe {
        libc::kill(child.id() as i32, libc::SIGINT);
    }
    let st = child.wait().unwrap();
    assert!(!st.success());
    assert_clean(&out);
}

#[test]
fn two_runs_at_once_do_not_interfere() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let args = |seed: &'static str| {
        vec![
            "configs/symmetric.toml",
            "--agents",
            "25",
            "--duration",
            "100",
            "--trace-every",
            "10",
            "--seed",
            seed,
        ]
    };
    let (mut a, oa) = spawn_run("twoA", &args("5"));
    let (mut b, ob) = spawn_run("twoB", &args("6"));
    assert!(a.wait().unwrap().success());
    assert!(b.wait().unwrap().success());
    for (seed, out) in [("5", &oa), ("6", &ob)] {
        let s = tmp(&format!("two-sim-{seed}"));
        let st = orchestrator()
            .arg("sim")
            .args(args(seed))
            .arg("--out")
            .arg(&s)
            .output()
            .unwrap();
        assert!(st.status.success());
        same(
            &files_of(&s).2,
            &files_of(out).2,
            &format!("seed {seed}: traces"),
        );
        assert_clean(out);
    }
    assert!(
        files_of(&oa).2 != files_of(&ob).2,
        "two seeds gave the same trace"
    );
}

#[test]
fn malformed_uplinks_are_rejected_and_counted() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let out = tmp("malformed");
    let st = orchestrator()
        .args([
            "run",
            "configs/symmetric.toml",
            "--agents",
            "12",
            "--duration",
            "40",
            "--misbehave",
            "1",
            "--deadline-ms",
            "300",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let c = &v[0]["counters"];
    // agent 1 corrupts every uplink: each is refused (it stays silent and still) but the
    // agent is not taken for dead
    assert!(c["rejected_messages"].as_u64().unwrap() >= 30, "{c}");
    assert_eq!(c["dead_agents"], 0, "{c}");
    assert_clean(&out);
}

#[test]
fn realtime_fleet_runs_barrier_free_at_the_requested_speed() {
    // 30 agents on their own τ timers, 120 s at 20× real time (6 s of wall time)
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let out = tmp("realtime");
    let st = orchestrator()
        .args([
            "run",
            "configs/symmetric.toml",
            "--agents",
            "30",
            "--clock",
            "realtime",
            "--speed",
            "20",
            "--duration",
            "120",
            "--trace-every",
            "10",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let s = &v[0];
    assert_eq!(s["duration_s"], 120.0, "{s}");
    assert!(s["beacons_final"].as_u64().unwrap() > 0, "{s}");
    assert_eq!(s["counters"]["dead_agents"], 0, "{s}");
    let fleet: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("fleet.json")).unwrap()).unwrap();
    let rtf = fleet["realtime_factor"].as_f64().unwrap();
    assert!(
        (rtf - 20.0).abs() <= 0.2 * 20.0,
        "real-time factor {rtf}: {fleet}"
    );
    assert_eq!(fleet["clock"], "realtime");
    assert!(
        fleet["realtime"]["uplinks"].as_u64().unwrap() > 1000,
        "{fleet}"
    );
    assert!(fleet["downlink_overflow"].is_u64(), "{fleet}");
    // agents moved: some agent's position at the end differs from where it was released
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    let rows: Vec<Vec<String>> = trace
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    let pos = |t: &str, a: &str| {
        rows.iter()
            .find(|r| r[0] == t && r[1] == a)
            .map(|r| (r[3].clone(), r[4].clone()))
    };
    let moved = (1..30)
        .filter(|a| {
            let a = a.to_string();
            pos("20", &a).is_some() && pos("20", &a) != pos("120", &a)
        })
        .count();
    assert!(moved > 0, "no agent moved between t = 20 s and t = 120 s");
    assert!(rows.iter().any(|r| r[0] == "120"), "no trace at the end");
    assert_clean(&out);
}

#[test]
fn a_scheduled_crash_with_respawn_in_realtime_kills_the_agent_and_its_fresh_process_acts() {
    // agent 3 crashes at 10 s (a real SIGKILL) and is respawned 5 s later; 40 s at 20× real
    // time (2 s of wall time): the fresh process (generation 1) holds the slot at the end
    // and has sent its uplinks for the steps after the respawn (~25 at 1 per τ)
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let cfg = config_with(
        "rt-crash",
        "[[failures.crash]]\nat = 10.0\nagents = [3]\nrespawn_after = 5.0\n",
    );
    let out = tmp("rt-crash");
    let st = orchestrator()
        .args(["run", cfg.to_str().unwrap()])
        .args(["--agents", "10", "--clock", "realtime", "--speed", "20"])
        .args(["--duration", "40", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let c = summary_counters(&out);
    assert_eq!(c["respawned_agents"], 1, "{c}");
    assert!(c["dead_agents"].as_u64().unwrap() >= 1, "{c}");
    let slot = &fleet_json(&out)["slots"][3];
    assert_eq!(slot["generation"], 1, "{slot}");
    assert!(slot["uplinks"].as_u64().unwrap() > 5, "{slot}");
    assert_clean(&out);
}

/// A realtime run at a speed no machine holds says so. τ = 10 ms at 10⁴× gives a world tick
/// 0.25 µs of wall time: 400 ticks in 0.1 ms, where any machine needs more than a
/// microsecond a tick for 10 agents. The run goes to its end, and fleet.json and the
/// printed summary say the speed was not held, with the late ticks and the speed reached.
#[test]
fn a_realtime_run_that_cannot_hold_its_speed_says_so() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let out = tmp("not-held");
    let st = orchestrator()
        .args(["run", "configs/symmetric.toml", "--agents", "10"])
        .args([
            "--clock",
            "realtime",
            "--speed",
            "10000",
            "--set",
            "run.tau=0.01",
        ])
        .args(["--duration", "1", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let f = fleet_json(&out);
    let rt = &f["realtime"];
    assert_eq!(rt["speed_held"], false, "{f}");
    assert_eq!(rt["world_ticks"], 400, "{f}");
    assert!(rt["late_ticks"].as_u64().unwrap() > 0, "{f}");
    assert_eq!(rt["simulated_s"], 1.0, "{f}");
    let (wall, scheduled) = (
        rt["wall_s"].as_f64().unwrap(),
        rt["scheduled_wall_s"].as_f64().unwrap(),
    );
    assert!(
        (scheduled - 1e-4).abs() < 1e-9 && wall > 1.05 * scheduled,
        "{f}"
    );
    assert!(f["realtime_factor"].as_f64().unwrap() < 0.95 * 1e4, "{f}");
    let stdout = String::from_utf8_lossy(&st.stdout);
    let line = stdout
        .lines()
        .find(|l| l.contains("speed not held: "))
        .unwrap_or_else(|| panic!("no `speed not held` line in: {stdout}"));
    assert!(
        line.contains("% of world ticks late") && line.contains("of the requested 10000x"),
        "{line}"
    );
    assert_clean(&out);
}

/// The realtime clock with bodies: 20 Elisa-3 robots, 40 s at 5× (8 s of wall time). The
/// world ticks at the motor rate (1/elisa3.physics_dt) and each robot's own process answers
/// its motor frames: robots drive away from the nest, never leave the free space, the motor
/// loops answer in their tick, and nothing is left behind. (Seen: seed 1 finds the food at
/// 24 s with the food beside the nest; the test does not ask for it, a loaded machine may
/// be slower.)
#[test]
fn realtime_elisa3_fleet_drives_its_bodies_on_wall_time_in_free_space() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let out = tmp("realtime-elisa3");
    let sets = ["world.food=[-1.0, 0.8]", "world.region_radius=0.3"];
    let st = orchestrator()
        .args([
            "run",
            "configs/symmetric-elisa3.toml",
            "--agents",
            "20",
            "--clock",
            "realtime",
            "--speed",
            "5",
            "--duration",
            "40",
            "--trace-every",
            "5",
            "--set",
            sets[0],
            "--set",
            sets[1],
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    swarm_tests::assert_realtime_motor_loops_answered(&fleet_json(&out), 3000);
    let cfg = swarm_tests::config("symmetric-elisa3", &sets);
    let geo = cfg.geometry();
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    let mut far = std::collections::BTreeSet::new();
    for l in trace.lines().skip(1) {
        let f: Vec<&str> = l.split(',').collect();
        let p = swarm_controller::Vec2::new(f[3].parse().unwrap(), f[4].parse().unwrap());
        assert!(geo.is_free(p), "robot {} at {p:?} at t = {}", f[1], f[0]);
        if (p - geo.nest.centre).norm() > 0.3 {
            far.insert(f[1].to_string());
        }
    }
    assert!(
        far.len() >= 5,
        "only {} robots got 0.3 m from the nest",
        far.len()
    );
    assert_clean(&out);
}

/// `configs/symmetric.toml` with `extra` appended, written to a temporary file.
fn config_with(name: &str, extra: &str) -> Scratch {
    let base = std::fs::read_to_string(swarm_tests::root().join("configs/symmetric.toml")).unwrap();
    let p = Scratch::new("swarm-fleet", &format!("{name}.toml"));
    std::fs::write(&p, format!("{base}\n{extra}\n")).unwrap();
    p
}

#[test]
fn scheduled_crashes_and_respawns_give_the_same_run_in_sim_and_fleet() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // agent 0 (the first beacon) and 3 foragers crash at 20 s; two of them come back at 35 s.
    // Dynamic world in the same run: at 10 s an obstacle covers the nest centre
    // (the first beacon is pushed out and, with pushed_beacon = "forager", turns forager), at
    // 30 s the food moves, from 40 s the central obstacle slides up over the swarm.
    let cfg = config_with(
        "crash",
        "[[failures.crash]]\nat = 20.0\nagents = [0, 5]\n\n\
         [[failures.crash]]\nat = 20.0\ncount = 2\nrole = \"forager\"\nrespawn_after = 15.0\n\n\
         [[events]]\nat = 10.0\nkind = \"add_obstacle\"\n\
         polygon = [[-1.05, -0.05], [-0.95, -0.05], [-0.95, 0.05], [-1.05, 0.05]]\n\n\
         [[events]]\nat = 30.0\nkind = \"move_food\"\nto = [1.0, 0.8]\n\n\
         [[events]]\nat = 40.0\nkind = \"obstacle_path\"\nobstacle = 0\n\
         path = [[0.0, 0.5]]\nspeed = 0.05\nend = \"reverse\"\n",
    );
    let cfg = cfg.to_str().unwrap();
    let (sim, run) = sim_and_run(
        "crash",
        &[
            cfg,
            "--agents",
            "20",
            "--duration",
            "60",
            "--trace-every",
            "5",
            "--set",
            "world.pushed_beacon=\"forager\"",
        ],
    );
    same(&sim.1, &run.1, "crash: trips");
    same(&sim.2, &run.2, "crash: traces");
    same(&sim.0, &run.0, "crash: summaries");
    let v: serde_json::Value = serde_json::from_str(&run.0).unwrap();
    let c = &v[0]["counters"];
    assert_eq!(c["dead_agents"], 4, "{c}");
    assert_eq!(c["respawned_agents"], 2, "{c}");
    assert_eq!(c["missed_deadlines"], 0, "{c}");
    let ev = &v[0]["events"];
    assert_eq!(ev.as_array().map(Vec::len), Some(3), "{ev}");
    assert!(ev[0]["pushed_beacons"].as_u64() >= Some(1), "{ev}");
}

#[test]
fn an_agent_sigstopped_for_10_s_in_lockstep_is_back_after_sigcont() {
    // the case, with the default deadline (2 s): after 3 missed deadlines (6 s) the
    // stopped agent counts dead and is no longer waited for; 10 s after SIGSTOP, SIGCONT: it
    // answers again and the world takes it back (memory kept). The run is far longer than
    // the test: it is stopped by SIGINT once the agent had 2 s to come back (the world
    // still writes its summary).
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (mut child, out) = spawn_run(
        "stall",
        &[
            "configs/symmetric.toml",
            "--agents",
            "10",
            "--duration",
            "1000000",
        ],
    );
    let agents = wait_for_agents(&out, 10, Duration::from_secs(30));
    std::thread::sleep(Duration::from_millis(300));
    let a = agents[4] as i32;
    unsafe {
        libc::kill(a, libc::SIGSTOP);
    }
    std::thread::sleep(Duration::from_secs(10));
    unsafe {
        libc::kill(a, libc::SIGCONT);
    }
    std::thread::sleep(Duration::from_secs(2));
    unsafe {
        libc::kill(child.id() as i32, libc::SIGINT);
    }
    let st = child.wait().unwrap();
    assert!(!st.success(), "interrupted");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let c = &v[0]["counters"];
    assert_eq!(c["dead_agents"], 1, "{c}");
    assert_eq!(c["revived_agents"], 1, "{c}");
    // taken back and not stalled again; the misses: 3 before it counted dead, at most one
    // as it came back, and at most one per agent at the interruption (the agents get
    // SIGTERM as the world does)
    assert!(c["missed_deadlines"].as_u64().unwrap() <= 3 + 1 + 10, "{c}");
    assert_clean(&out);
}

// ---- failures as the orchestrator injects them: respawn, pause, crashes, impostors ----

fn fleet_json(out: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("fleet.json")).unwrap()).unwrap()
}

fn summary_counters(out: &Path) -> serde_json::Value {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    v[0]["counters"].clone()
}

/// `(pid, slot)` of the run's live agent processes.
fn agents_of(run: &str) -> Vec<(u32, usize)> {
    let (procs, _) = leftovers(run);
    procs
        .iter()
        .filter(|p| p.contains("swarm-agent"))
        .filter_map(|p| {
            let pid = p.split(':').next()?.parse().ok()?;
            let mut words = p.split_whitespace();
            words.find(|w| *w == "--id")?;
            Some((pid, words.next()?.parse().ok()?))
        })
        .collect()
}

fn alive(pid: u32) -> bool {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return false;
    };
    let state = stat[stat.rfind(')').unwrap() + 1..]
        .split_whitespace()
        .next();
    !matches!(state, None | Some("Z") | Some("X"))
}

/// A process's command line, state and, per thread, name and kernel wait channel.
fn describe_process(pid: u32) -> String {
    let read = |f: &str| std::fs::read_to_string(format!("/proc/{pid}/{f}")).unwrap_or_default();
    let mut d = format!(
        "{pid} [{}] {}",
        state_of(pid).unwrap_or_default(),
        read("cmdline").replace('\0', " ")
    );
    if let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) {
        for t in tasks.flatten() {
            let name = std::fs::read_to_string(t.path().join("comm")).unwrap_or_default();
            let wchan = std::fs::read_to_string(t.path().join("wchan")).unwrap_or_default();
            d += &format!("; {} waits in {wchan}", name.trim());
        }
    }
    d
}

fn state_of(pid: u32) -> Option<String> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    Some(
        stat[stat.rfind(')')? + 1..]
            .split_whitespace()
            .next()?
            .to_owned(),
    )
}

/// Runs a short lockstep fleet with kills and respawns; returns its output folder. The kills
/// are on wall time and lockstep goes as fast as it can (~100 simulated s per wall second
/// with 5 agents in the test build), so `duration` must last several kill periods of wall
/// time on a fast machine.
fn run_with_respawns(name: &str, duration: &str, extra: &[&str]) -> Scratch {
    let out = tmp(name);
    let st = orchestrator()
        .args([
            "run",
            "configs/symmetric.toml",
            "--agents",
            "5",
            "--duration",
            duration,
            "--set",
            "run.tau=0.01",
            "--deadline-ms",
            "100",
            "--kill",
            "1",
            "--respawn-after",
            "0.2",
        ])
        .args(extra)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    out
}

/// Slots held at the end by a respawned process that answered frames (more than its HELLO).
fn respawned_slots_that_answered(out: &Path) -> usize {
    fleet_json(out)["slots"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| {
            s["generation"].as_u64().unwrap_or(0) >= 1 && s["uplinks"].as_u64().unwrap() > 5
        })
        .count()
}

#[test]
fn a_killed_agent_is_respawned_and_its_new_process_answers_in_lockstep() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let out = run_with_respawns(
        "respawn1",
        "200",
        &["--kill-every", "0.5", "--kill-rounds", "1"],
    );
    let f = fleet_json(&out);
    assert_eq!(f["transport"]["respawns_admitted"], 1, "{f}");
    assert_eq!(respawned_slots_that_answered(&out), 1, "{f}");
    assert_eq!(summary_counters(&out)["respawned_agents"], 1);
    assert_clean(&out);
}

#[test]
fn repeated_kills_without_a_round_limit_are_all_respawned() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let out = run_with_respawns("respawn2", "400", &["--kill-every", "0.6"]);
    let f = fleet_json(&out);
    let admitted = f["transport"]["respawns_admitted"].as_u64().unwrap();
    assert!(admitted >= 2, "{f}");
    assert!(respawned_slots_that_answered(&out) >= 1, "{f}");
    // every slot ends with a live, answering process
    for s in f["slots"].as_array().unwrap() {
        assert!(s["pid"].is_u64(), "{f}");
    }
    assert_clean(&out);
}

#[test]
fn pause_failures_reach_a_respawned_process() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (mut child, out) = spawn_run(
        "pause-respawn",
        &[
            "configs/symmetric.toml",
            "--agents",
            "4",
            // endless at any build speed: the test interrupts the run once it has seen
            // the respawned process paused
            "--duration",
            "100000",
            "--set",
            "run.tau=0.01",
            "--set",
            "failures.n_off=3",
            "--set",
            "failures.tau_off=0.3",
            "--deadline-ms",
            "100",
            "--kill",
            "1",
            "--kill-every",
            "0.5",
            "--kill-rounds",
            "1",
            "--respawn-after",
            "0.1",
        ],
    );
    let first: Vec<u32> = wait_for_agents(&out, 4, Duration::from_secs(30));
    let run = run_id(&out);
    // the respawned process: an agent pid that was not there at the start
    let t0 = Instant::now();
    let fresh = loop {
        if let Some(&(pid, _)) = agents_of(&run).iter().find(|(p, _)| !first.contains(p)) {
            break pid;
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "no respawn seen");
        std::thread::sleep(Duration::from_millis(20));
    };
    let t0 = Instant::now();
    let mut stopped = false;
    while t0.elapsed() < Duration::from_secs(8) && !stopped {
        stopped = state_of(fresh).as_deref() == Some("T");
        std::thread::sleep(Duration::from_millis(5));
    }
    unsafe {
        libc::kill(child.id() as i32, libc::SIGINT);
    }
    let _ = child.wait();
    assert!(
        stopped,
        "the respawned process {fresh} was never paused (SIGSTOP)"
    );
    assert_clean(&out);
}

/// The world's step as it reports it (`<tmp>/swarm-run-<run>/progress`, every 0.25 s).
fn world_step(run: &str) -> u64 {
    std::fs::read_to_string(std::env::temp_dir().join(format!("swarm-run-{run}/progress")))
        .ok()
        .and_then(|t| t.trim().parse().ok())
        .unwrap_or(0)
}

/// Open files in `/proc/<pid>/fd`.
fn open_files(pid: u32) -> usize {
    std::fs::read_dir(format!("/proc/{pid}/fd")).map_or(0, |d| d.count())
}

/// Limits `cmd` (and the processes it starts) to `n` open files, soft and hard.
fn limit_open_files(cmd: &mut std::process::Command, n: u64) {
    use std::os::unix::process::CommandExt;
    // SAFETY: setrlimit is async-signal-safe; it runs in the child before exec.
    unsafe {
        cmd.pre_exec(move || {
            let r = libc::rlimit {
                rlim_cur: n,
                rlim_max: n,
            };
            if libc::setrlimit(libc::RLIMIT_NOFILE, &r) == 0 {
                Ok(())
            } else {
                Err(std::io::Error::last_os_error())
            }
        });
    }
}

/// Beyond the old ceiling (the world held 10-15 descriptors per agent and the orchestrator
/// two, so 1 500 agents ran out of this machine's 20 000 and lost their results): 1 500
/// agents start (every slot's HELLO admitted), step to the end and leave no process and no
/// shared memory, each process within 64 open files, because none holds a descriptor per
/// agent.
#[test]
fn fifteen_hundred_agents_run_to_the_end_within_64_open_files_per_process_and_leave_nothing() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    const N: usize = 1500;
    let out = tmp("n1500");
    let mut cmd = orchestrator();
    cmd.args(["run", "configs/large-100k.toml", "--agents", "1500"])
        .args(["--duration", "5", "--out"])
        .arg(&out);
    limit_open_files(&mut cmd, 64);
    let o = cmd.output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let fleet: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("fleet.json")).unwrap()).unwrap();
    assert_eq!(fleet["interrupted"], false, "{fleet}");
    let counted = summary[0]["beacons_final"].as_u64().unwrap_or(0)
        + summary[0]["foragers_final"].as_u64().unwrap_or(0);
    assert_eq!(counted, N as u64, "{summary}");
    let slots = fleet["slots"].as_array().expect("slots");
    assert_eq!(slots.len(), N);
    let admitted = slots.iter().filter(|s| s["generation"] == 0).count();
    assert_eq!(admitted, N, "every agent's first process was admitted");
    for who in ["world_open_files", "orchestrator_open_files"] {
        let k = fleet[who].as_u64().unwrap_or(u64::MAX);
        assert!(k < 64, "{who}: {k} descriptors with {N} agents");
    }
    assert_clean(&out);
}

#[test]
fn sigkill_of_the_orchestrator_of_1000_agents_ends_every_child_within_2_s_and_leaves_no_shared_memory(
) {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    const N: usize = 1000;
    let out = tmp("orch-kill");
    std::fs::create_dir_all(&out).unwrap();
    // stderr to a file: a pipe nobody reads would fill and stall the orchestrator
    let log = std::fs::File::create(out.join("stderr")).unwrap();
    let mut child = orchestrator()
        .args(["run", "configs/symmetric.toml", "--agents", "1000"])
        // endless at any build speed: the test kills the orchestrator once the fleet steps
        .args(["--duration", "100000"])
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .unwrap();
    let stderr = || std::fs::read_to_string(out.join("stderr")).unwrap_or_default();
    // a failure before the kill still stops the fleet (Ctrl-C: a clean stop)
    struct Interrupt(u32);
    impl Drop for Interrupt {
        fn drop(&mut self) {
            if std::thread::panicking() {
                unsafe {
                    libc::kill(self.0 as i32, libc::SIGINT);
                }
            }
        }
    }
    let interrupt = Interrupt(child.id());
    let mut pids = wait_for_agents(&out, N, Duration::from_secs(120));
    let run = run_id(&out);
    // every agent has said HELLO once the world steps (no kill during start-up)
    let t0 = Instant::now();
    while world_step(&run) == 0 {
        if let Some(s) = child.try_wait().unwrap() {
            panic!("the run ended ({s}) before it stepped: {}", stderr());
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the fleet did not step"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(pids.len(), N);
    let world = world_pid(&out);
    pids.push(world);
    // neither holds a descriptor per agent
    for (who, pid) in [("world-server", world), ("orchestrator", child.id())] {
        let k = open_files(pid);
        assert!(k < 64, "the {who} holds {k} descriptors with {N} agents");
    }
    std::mem::forget(interrupt);
    // from the kill itself: the orchestrator's own death (its threads, its lifeline) counts
    let t0 = Instant::now();
    unsafe {
        libc::kill(child.id() as i32, libc::SIGKILL);
    }
    let _ = child.wait();
    let mut last_seen = Duration::ZERO;
    while pids.iter().any(|&p| alive(p)) && t0.elapsed() < Duration::from_secs(2) {
        last_seen = t0.elapsed();
        std::thread::sleep(Duration::from_millis(10));
    }
    let left: Vec<u32> = pids.iter().copied().filter(|&p| alive(p)).collect();
    // what each leftover is and where it sits, for the failure message
    let described: Vec<String> = left.iter().take(5).map(|&p| describe_process(p)).collect();
    for &p in &left {
        unsafe {
            libc::kill(p as i32, libc::SIGKILL);
        }
    }
    assert!(
        left.is_empty(),
        "{} of {} children still alive 2 s after the orchestrator's SIGKILL: {described:#?}",
        left.len(),
        pids.len()
    );
    eprintln!("the last of {N} agents and their world seen alive {last_seen:?} after the orchestrator's SIGKILL");
    // The world removed the run's shared memory on its way out (its agents are killed with
    // the orchestrator, so it need not wait for them): nothing to wait for, no sweep needed.
    let (_, files) = leftovers(&run);
    assert!(
        files.is_empty(),
        "the world-server left {} files of run {run}, e.g. {:?}",
        files.len(),
        &files[..files.len().min(5)]
    );
    // The orchestrator's own folder (config, lock) is the next run's to sweep, which
    // `the_next_run_removes_what_a_sigkilled_orchestrator_and_world_left` checks; this test
    // removes it itself rather than spend seconds on another run.
    let _ = std::fs::remove_dir_all(std::env::temp_dir().join(format!("swarm-run-{run}")));
    assert_clean(&out);
}

#[test]
fn the_next_run_removes_what_a_sigkilled_orchestrator_and_world_left() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (mut child, out) = spawn_run(
        "orch-world-kill",
        &[
            "configs/symmetric.toml",
            "--agents",
            "6",
            "--duration",
            "3000",
        ],
    );
    let agents = wait_for_agents(&out, 6, Duration::from_secs(30));
    let w = world_pid(&out);
    unsafe {
        libc::kill(w as i32, libc::SIGKILL);
        libc::kill(child.id() as i32, libc::SIGKILL);
    }
    let _ = child.wait();
    let run = run_id(&out);
    let t0 = Instant::now();
    while agents.iter().any(|&p| alive(p)) && t0.elapsed() < Duration::from_secs(3) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let (_, files) = leftovers(&run);
    assert!(
        !files.is_empty(),
        "the crash left nothing to clean (test is void)"
    );
    std::thread::sleep(Duration::from_secs(2));
    let next = orchestrator()
        .args([
            "run",
            "configs/symmetric.toml",
            "--agents",
            "2",
            "--duration",
            "2",
        ])
        .output()
        .unwrap();
    assert!(
        next.status.success(),
        "{}",
        String::from_utf8_lossy(&next.stderr)
    );
    assert_clean(&out);
    assert!(!std::env::temp_dir()
        .join(format!("swarm-run-{run}"))
        .exists());
}

#[test]
fn an_impostor_hello_is_refused_and_counted() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (mut child, out) = spawn_run(
        "impostor",
        &[
            "configs/symmetric.toml",
            "--agents",
            "3",
            "--duration",
            "20",
            "--set",
            "run.tau=0.01",
            "--deadline-ms",
            "200",
        ],
    );
    // as soon as the run id is known, claim slot 1 before the orchestrator spawns it
    let t0 = Instant::now();
    let run = loop {
        if let Ok(r) = std::fs::read_to_string(out.join("run-id")) {
            break r;
        }
        assert!(t0.elapsed() < Duration::from_secs(30), "no run id");
        std::thread::sleep(Duration::from_millis(2));
    };
    // the impostor reads the run's own agent set-up (a process of the same user can)
    let setup = std::env::temp_dir().join(format!("swarm-run-{run}/agent.json"));
    while !setup.exists() {
        assert!(t0.elapsed() < Duration::from_secs(30), "no agent set-up");
        std::thread::sleep(Duration::from_millis(2));
    }
    let bin = orchestrator().get_program().to_owned();
    let agent_bin = Path::new(&bin).with_file_name("swarm-agent");
    let mut impostor = std::process::Command::new(agent_bin)
        .args(["--run", &run, "--id", "1", "--config"])
        .arg(&setup)
        .current_dir(swarm_tests::root())
        .stdin(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let st = child.wait().unwrap();
    // the impostor hears the run's shutdown frame too and ends, giving its port back; give
    // it time to end by itself before it is killed
    let t_end = Instant::now();
    while impostor.try_wait().unwrap().is_none() && t_end.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = impostor.kill();
    let _ = impostor.wait();
    assert!(st.success(), "the run must go on with its real agent");
    let f = fleet_json(&out);
    assert!(f["impostors_refused"].as_u64().unwrap() >= 1, "{f}");
    let slot = &f["slots"][1];
    assert_eq!(slot["generation"], 0, "{f}");
    assert_ne!(slot["pid"], impostor.id(), "{f}");
    assert!(
        slot["uplinks"].as_u64().unwrap() > 100,
        "the real agent kept its slot: {f}"
    );
    assert_eq!(summary_counters(&out)["dead_agents"], 0);
    assert_clean(&out);
}

#[test]
fn bad_chaos_flag_values_are_refused_before_anything_is_spawned() {
    for (flag, value) in [
        ("--kill-every", "inf"),
        ("--kill-every", "NaN"),
        ("--kill-every", "-1"),
        ("--kill-every", "0"),
        ("--respawn-after", "-0.5"),
        ("--respawn-after", "inf"),
        ("--respawn-after", "NaN"),
    ] {
        let out = tmp("badflag");
        let st = orchestrator()
            .args([
                "run",
                "configs/symmetric.toml",
                "--agents",
                "2",
                "--kill",
                "1",
            ])
            .args([flag, value, "--out"])
            .arg(&out)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&st.stderr);
        assert!(!st.status.success(), "{flag} {value} accepted");
        assert!(
            err.contains(flag),
            "{flag} {value}: message does not name the flag: {err}"
        );
        assert!(
            !out.join("run-id").exists(),
            "{flag} {value}: a run was started"
        );
    }
}

#[test]
fn sigterm_right_after_start_leaves_no_world_server() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (mut child, out) = spawn_run(
        "early-term",
        &[
            "configs/symmetric.toml",
            "--agents",
            "4",
            "--duration",
            "3000",
        ],
    );
    let t0 = Instant::now();
    while !out.join("run-id").exists() {
        assert!(t0.elapsed() < Duration::from_secs(30), "no run id");
        std::thread::sleep(Duration::from_millis(1));
    }
    unsafe {
        libc::kill(child.id() as i32, libc::SIGTERM);
    }
    let st = child.wait().unwrap();
    assert!(!st.success());
    assert_clean(&out);
    let run = run_id(&out);
    assert!(!std::env::temp_dir()
        .join(format!("swarm-run-{run}"))
        .exists());
}
