//! A fleet spread over two "hosts": two network namespaces made here, joined by a veth pair
//! (10.231.0.1/24 and 10.231.0.2/24, inside the namespaces only). The world-server and 15
//! agents run in the first, `orchestrator host` and 15 agents in the second, each side with
//! its own iceoryx2 prefix and root, so the only way between them is the zenoh link.
//!
//! Needs root (CI runs as root). Without it, or if namespaces cannot be made, the tests fail
//! with a message saying so: they never pass without having run.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};
use swarm_tests::{leftovers, orchestrator, root, strip_timing, Scratch};

/// The namespaces' tests share the machine's two cores: one at a time.
static SERIAL: Mutex<()> = Mutex::new(());

const PORT: u16 = 17447;

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("running `ip {}`: {e}", args.join(" ")))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "`ip {}` failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// Two namespaces joined by a veth pair; deleted on drop (also when a test fails).
struct Hosts {
    a: String,
    b: String,
    veth: String,
}

impl Hosts {
    fn make(tag: &str) -> Hosts {
        let pid = std::process::id();
        let h = Hosts {
            a: format!("swmh-{tag}-{pid}-a"),
            b: format!("swmh-{tag}-{pid}-b"),
            // interface names have at most 15 bytes
            veth: format!("sw{}{}", &tag[..1], pid % 100_000),
        };
        for ns in [&h.a, &h.b] {
            if let Err(e) = ip(&["netns", "add", ns]) {
                panic!(
                    "NETWORK NAMESPACES CANNOT BE MADE HERE, so the multi-host tests cannot run \
                     (they need root or CAP_NET_ADMIN and the `ip` tool): {e}"
                );
            }
            ip(&["-n", ns, "link", "set", "lo", "up"]).expect("bringing lo up");
        }
        h.link_up().unwrap_or_else(|e| {
            panic!(
                "NETWORK NAMESPACES CANNOT BE MADE HERE, so the multi-host tests cannot run \
                 (they need root or CAP_NET_ADMIN and the `ip` tool): {e}"
            )
        });
        h
    }

    /// The veth pair between the namespaces, addressed and up (again, after a [`Hosts::cut`]).
    fn link_up(&self) -> Result<(), String> {
        let peer = format!("{}p", self.veth);
        let (a, b, v) = (self.a.as_str(), self.b.as_str(), self.veth.as_str());
        ip(&[
            "-n", a, "link", "add", v, "type", "veth", "peer", "name", &peer, "netns", b,
        ])?;
        ip(&["-n", a, "addr", "add", "10.231.0.1/24", "dev", v])?;
        ip(&["-n", b, "addr", "add", "10.231.0.2/24", "dev", &peer])?;
        ip(&["-n", a, "link", "set", v, "up"])?;
        ip(&["-n", b, "link", "set", &peer, "up"])
    }

    /// A command run inside namespace `ns`.
    fn exec(ns: &str, program: &Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", ns])
            .arg(program)
            .current_dir(root());
        c
    }

    /// Cuts the link: deletes the veth pair (both ends).
    fn cut(&self) {
        ip(&["-n", &self.a, "link", "del", &self.veth]).expect("deleting the veth pair");
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        let _ = ip(&["-n", &self.a, "link", "del", &self.veth]);
        let _ = ip(&["netns", "del", &self.a]);
        let _ = ip(&["netns", "del", &self.b]);
    }
}

/// `orchestrator host keygen DIR/NAME` (a fresh key, mode 0600); its path.
fn keygen(dir: &Path, name: &str) -> PathBuf {
    let p = dir.join(name);
    let out = orchestrator()
        .args(["host", "keygen"])
        .arg(&p)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "host keygen: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    p
}

/// The link's key of the tests' daemons: `DIR/swarm.key` (made on first use).
fn the_key(dir: &Path) -> PathBuf {
    let p = dir.join("swarm.key");
    if p.exists() {
        p
    } else {
        keygen(dir, "swarm.key")
    }
}

/// The host daemon in namespace b, with the key [`the_key`]; SIGTERMed (then killed) on drop.
struct Daemon {
    child: Child,
    log: PathBuf,
}

impl Daemon {
    fn start(hosts: &Hosts, dir: &Path, extra: &[&str]) -> Daemon {
        let log = dir.join("host.log");
        let f = std::fs::File::create(&log).unwrap();
        let child = Hosts::exec(&hosts.b, &program())
            .args(["host", "--listen", &format!("tcp/10.231.0.2:{PORT}")])
            .arg("--key")
            .arg(the_key(dir))
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(f)
            .spawn()
            .expect("starting the host daemon");
        let d = Daemon { child, log };
        // listening once it says so
        let t0 = Instant::now();
        while !d.log_text().contains("listening on") {
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "the daemon did not start: {}",
                d.log_text()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        d
    }

    fn log_text(&self) -> String {
        let mut s = String::new();
        if let Ok(mut f) = std::fs::File::open(&self.log) {
            let _ = f.read_to_string(&mut s);
        }
        s
    }

    /// SIGTERM; the exit status within 10 s.
    fn stop(mut self) -> std::process::ExitStatus {
        // `ip netns exec` execs the program: the child's pid is the daemon's
        unsafe {
            libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM);
        }
        let t0 = Instant::now();
        loop {
            if let Ok(Some(st)) = self.child.try_wait() {
                return st;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "the daemon did not stop"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn program() -> PathBuf {
    PathBuf::from(orchestrator().get_program())
}

fn tmp(name: &str) -> Scratch {
    Scratch::created("swarm-mh", name)
}

/// `DIR/hosts.toml`: 15 agents on the daemon's host, with the daemon's key.
fn hosts_file(dir: &Path) -> PathBuf {
    the_key(dir);
    hosts_file_with(dir, Some("swarm.key"))
}

/// `DIR/hosts.toml` naming `key` (relative to DIR), or no key at all.
fn hosts_file_with(dir: &Path, key: Option<&str>) -> PathBuf {
    let p = dir.join("hosts.toml");
    let key = key.map(|k| format!("key = \"{k}\"\n")).unwrap_or_default();
    std::fs::write(
        &p,
        format!("{key}[[host]]\nconnect = \"tcp/10.231.0.2:{PORT}\"\nagents = 15\n"),
    )
    .unwrap();
    p
}

/// No process, shm object or iceoryx2 directory of the world's run or of the far host's
/// local run remains (waits up to `within` for the far side's clean-up).
fn assert_clean(out: &Path, within: Duration) {
    let run = std::fs::read_to_string(out.join("run-id")).unwrap();
    let hosts: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("hosts.json")).unwrap()).unwrap();
    // every local run the far host had (one more per rejoin)
    let locals: Vec<String> = hosts[0]["local_runs"]
        .as_array()
        .expect("the far host's local run ids")
        .iter()
        .map(|l| l.as_str().unwrap().to_owned())
        .collect();
    assert!(!locals.is_empty(), "{hosts}");
    let t0 = Instant::now();
    loop {
        let (p1, f1) = leftovers(&run);
        let (mut p2, mut f2) = (Vec::new(), Vec::new());
        for local in &locals {
            let (p, f) = leftovers(local);
            p2.extend(p);
            f2.extend(f);
            if Path::new("/dev/shm/swarm-host").join(local).exists() {
                f2.push(format!("swarm-host/{local}"));
            }
        }
        if p1.is_empty() && f1.is_empty() && p2.is_empty() && f2.is_empty() {
            return;
        }
        if t0.elapsed() > within {
            panic!("left behind: world side {p1:?} {f1:?}, far side {p2:?} {f2:?}");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn read(dir: &Path, f: &str) -> String {
    std::fs::read_to_string(dir.join(f)).unwrap_or_else(|e| panic!("{}/{f}: {e}", dir.display()))
}

#[test]
fn a_fleet_split_over_two_hosts_is_the_same_run_as_sim() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("same");
    let hosts = Hosts::make("same");
    let daemon = Daemon::start(&hosts, &dir, &[]);
    // with the thesis's pause failures and scheduled crashes, far agents included: agent 20
    // (far) and 3 (here) crash at 20 s, 20 comes back at 35 s
    let cfg = dir.join("crash.toml");
    std::fs::write(
        &cfg,
        std::fs::read_to_string(root().join("configs/symmetric.toml")).unwrap()
            + "\n[[failures.crash]]\nat = 20.0\nagents = [3]\n\n\
               [[failures.crash]]\nat = 20.0\nagents = [20]\nrespawn_after = 15.0\n",
    )
    .unwrap();
    let args = [
        cfg.to_str().unwrap(),
        "--agents",
        "30",
        "--duration",
        "60",
        "--trace-every",
        "5",
        "--set",
        "failures.n_off=5",
        "--set",
        "failures.tau_off=10",
    ];
    let (sim, run) = (dir.join("sim"), dir.join("run"));
    let st = orchestrator()
        .arg("sim")
        .args(args)
        .arg("--out")
        .arg(&sim)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "sim: {}",
        String::from_utf8_lossy(&st.stderr)
    );
    let t0 = Instant::now();
    let st = Hosts::exec(&hosts.a, &program())
        .arg("run")
        .args(args)
        .arg("--hosts")
        .arg(hosts_file(&dir))
        .arg("--out")
        .arg(&run)
        .output()
        .unwrap();
    let wall = t0.elapsed();
    assert!(
        st.status.success(),
        "run --hosts: {}\nhost daemon: {}",
        String::from_utf8_lossy(&st.stderr),
        daemon.log_text()
    );
    eprintln!(
        "split run of 60 s over two namespaces: {:.2} s wall",
        wall.as_secs_f64()
    );
    assert_eq!(
        read(&sim, "trips.csv"),
        read(&run, "trips.csv"),
        "trips.csv"
    );
    assert_eq!(
        read(&sim, "trace.csv"),
        read(&run, "trace.csv"),
        "trace.csv"
    );
    assert_eq!(
        strip_timing(&read(&sim, "summary.json")),
        strip_timing(&read(&run, "summary.json")),
        "summary.json"
    );
    assert_the_far_crash_was_a_kill_and_a_respawn(&run, 20);
    let h: serde_json::Value = serde_json::from_str(&read(&run, "hosts.json")).unwrap();
    assert_eq!(h[0]["lost"], false, "{h}");
    assert_eq!(h[0]["slots"].as_array().map(|a| a.len()), Some(15), "{h}");
    // every relayed frame was answered (a forager's quiet post-move reports ride along in
    // its next frame, so there is about one frame per far agent and step, not two)
    let (sent, got) = (
        h[0]["frames_sent"].as_u64(),
        h[0]["uplinks_received"].as_u64(),
    );
    assert!(sent.unwrap() > 15 * 30 && got >= sent, "{h}");
    assert_clean(&run, Duration::from_secs(5));
    assert!(
        daemon.log_text().contains("the run ended"),
        "{}",
        daemon.log_text()
    );
    assert!(daemon.stop().success());
    assert!(
        !Path::new("/dev/shm/swarm-host").exists()
            || std::fs::read_dir("/dev/shm/swarm-host")
                .unwrap()
                .next()
                .is_none(),
        "the daemon left its iceoryx2 root"
    );
}

/// The scheduled crash (with respawn) of far `slot`, besides one of a local agent: its
/// process SIGKILLed there (the daemon reaped it and said so), a fresh one spawned there
/// and admitted.
fn assert_the_far_crash_was_a_kill_and_a_respawn(run: &Path, slot: usize) {
    let summary: serde_json::Value = serde_json::from_str(&read(run, "summary.json")).unwrap();
    let c = &summary[0]["counters"];
    assert_eq!(
        (&c["dead_agents"], &c["respawned_agents"]),
        (&2.into(), &1.into()),
        "{c}"
    );
    let fleet: serde_json::Value = serde_json::from_str(&read(run, "fleet.json")).unwrap();
    let s = &fleet["slots"][slot];
    let exited = slot_events(&fleet, slot, "exited", None);
    assert!(
        exited.len() == 1
            && exited[0]["generation"] == 0
            && exited[0]["status"]
                .as_str()
                .is_some_and(|t| t.contains("SIGKILL")),
        "{s}"
    );
    assert_eq!(
        slot_events(&fleet, slot, "spawned", Some("respawn")).len(),
        1,
        "{s}"
    );
    assert_eq!(s["generation"], 1, "{s}");
}

#[test]
fn a_cut_link_makes_the_far_agents_dead_and_both_sides_end_clean() {
    lose_the_far_host(false);
}

#[test]
fn a_killed_daemon_makes_the_far_agents_dead_and_both_sides_end_clean() {
    lose_the_far_host(true);
}

/// The world's step, from the run's progress file (0 before it is written).
fn progress(run: &Path) -> u64 {
    let Ok(id) = std::fs::read_to_string(run.join("run-id")) else {
        return 0;
    };
    let p = std::env::temp_dir()
        .join(format!("swarm-run-{id}"))
        .join("progress");
    std::fs::read_to_string(p)
        .ok()
        .and_then(|t| t.trim().parse().ok())
        .unwrap_or(0)
}

/// Mid-run the far host goes: its link is cut, or its daemon is SIGKILLed.
fn lose_the_far_host(kill_daemon: bool) {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let tag = if kill_daemon { "kill" } else { "cut" };
    // A killed daemon closes its TCP socket: the link goes at once, and the run goes on to its
    // end. A cut link is known only when the link's lease runs out (`LEASE_MS`, 3 s, plus a
    // second of grace), which a lockstep run of any fixed length may outrun on a fast
    // machine: that run is endless, and is interrupted once the host is reported lost and the
    // run has gone on stepping without it.
    let duration = if kill_daemon { "3000" } else { "1000000" };
    let dir = tmp(tag);
    let hosts = Hosts::make(tag);
    let mut daemon = Daemon::start(&hosts, &dir, &[]);
    let run = dir.join("run");
    let mut child = Hosts::exec(&hosts.a, &program())
        .arg("run")
        .args([
            "configs/symmetric.toml",
            "--agents",
            "30",
            "--duration",
            duration,
            "--deadline-ms",
            "300",
        ])
        .arg("--hosts")
        .arg(hosts_file(&dir))
        .arg("--out")
        .arg(&run)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("run.log")).unwrap())
        .spawn()
        .unwrap();
    // cut once the run is well under way (its progress file: the world's step)
    let t0 = Instant::now();
    let mut cut_at = None;
    while cut_at.is_none() {
        let step = progress(&run);
        if step >= 200 {
            if kill_daemon {
                let _ = daemon.child.kill();
                let _ = daemon.child.wait();
            } else {
                hosts.cut();
            }
            cut_at = Some(step);
        }
        if let Ok(Some(st)) = child.try_wait() {
            panic!(
                "the run ended ({st}) before the link was cut: {}",
                read(&dir, "run.log")
            );
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the run made no progress: {}",
            read(&dir, "run.log")
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    if !kill_daemon {
        let step_when_lost = loop {
            if read(&dir, "run.log").contains(" lost: its 15 agents count as dead") {
                break progress(&run);
            }
            if let Ok(Some(st)) = child.try_wait() {
                panic!(
                    "the run ended ({st}) after the cut: {}",
                    read(&dir, "run.log")
                );
            }
            assert!(
                t0.elapsed() < Duration::from_secs(60),
                "the far host was never reported lost: {}",
                read(&dir, "run.log")
            );
            std::thread::sleep(Duration::from_millis(50));
        };
        // the run goes on without the far agents
        let t1 = Instant::now();
        while progress(&run) < step_when_lost + 100 {
            assert!(
                t1.elapsed() < Duration::from_secs(30),
                "the run stopped stepping after losing the far host: {}",
                read(&dir, "run.log")
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        unsafe {
            libc::kill(child.id() as i32, libc::SIGINT);
        }
    }
    let st = loop {
        if let Ok(Some(st)) = child.try_wait() {
            break st;
        }
        if t0.elapsed() > Duration::from_secs(120) {
            let _ = child.kill();
            panic!(
                "the run did not complete after the cut: {}",
                read(&dir, "run.log")
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(
        st.success(),
        kill_daemon,
        "the run ended on its own only if it was not interrupted: {}",
        read(&dir, "run.log")
    );
    let summary: serde_json::Value = serde_json::from_str(&read(&run, "summary.json")).unwrap();
    let dead = summary[0]["counters"]["dead_agents"].as_u64().unwrap();
    assert!(
        dead >= 15,
        "the 15 far agents count as dead (cut at step {cut_at:?}): {dead}"
    );
    let h: serde_json::Value = serde_json::from_str(&read(&run, "hosts.json")).unwrap();
    assert_eq!(h[0]["lost"], true, "{h}");
    // the far side notices within its lease (or, with the daemon killed, its agents see it
    // gone and its reaper removes the files), and stops its agents
    assert_clean(&run, Duration::from_secs(15));
    if !kill_daemon {
        assert!(
            daemon.log_text().contains("link is gone"),
            "the daemon did not see the link go: {}",
            daemon.log_text()
        );
        assert!(daemon.stop().success());
    }
}

#[test]
fn a_host_with_another_build_is_refused_before_anything_starts() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("build");
    let hosts = Hosts::make("build");
    let daemon = Daemon::start(&hosts, &dir, &["--pretend-protocol", "999"]);
    let run = dir.join("run");
    let st = Hosts::exec(&hosts.a, &program())
        .arg("run")
        .args([
            "configs/symmetric.toml",
            "--agents",
            "30",
            "--duration",
            "10",
        ])
        .arg("--hosts")
        .arg(hosts_file(&dir))
        .arg("--out")
        .arg(&run)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&st.stderr);
    assert!(
        !st.status.success(),
        "a host with protocol 999 was accepted"
    );
    assert!(
        err.contains("different build") && err.contains("999"),
        "{err}"
    );
    assert!(!run.join("run-id").exists(), "the run started anyway");
    assert!(
        !daemon.log_text().contains("agents spawned"),
        "{}",
        daemon.log_text()
    );
    assert!(daemon.stop().success());
}

/// The far agents of the daemon with pid `daemon`: `(pid, slot)` of every live process
/// (they are visible from here: the namespaces share the pid namespace).
fn far_agents(daemon: u32) -> Vec<(u32, usize)> {
    agents_where(&format!("--world-pid {daemon} "))
}

/// The agents of the world's run `run` on this side: `(pid, slot)`.
fn near_agents(run: &str) -> Vec<(u32, usize)> {
    agents_where(&format!("--run {run} "))
}

fn agents_where(needle: &str) -> Vec<(u32, usize)> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
        if !cmd.contains("swarm-agent") || !cmd.contains(needle) {
            continue;
        }
        if matches!(state_of(pid), None | Some('Z')) {
            continue;
        }
        let slot = cmd
            .split_whitespace()
            .skip_while(|w| *w != "--id")
            .nth(1)
            .and_then(|s| s.parse().ok());
        if let Some(slot) = slot {
            out.push((pid, slot));
        }
    }
    out.sort_unstable();
    out
}

/// A process's scheduler state (`/proc/<pid>/stat`): `R`, `S`, `T` (stopped), `Z`, ...
fn state_of(pid: u32) -> Option<char> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    stat[stat.rfind(')')? + 1..]
        .split_whitespace()
        .next()?
        .chars()
        .next()
}

/// `orchestrator run` of 30 agents (15 on the far host) in namespace a, endless: the test
/// interrupts it. Its stderr goes to `run.log`.
fn endless_run(hosts: &Hosts, dir: &Path, extra: &[&str]) -> Child {
    Hosts::exec(&hosts.a, &program())
        .arg("run")
        .args([
            "configs/symmetric.toml",
            "--agents",
            "30",
            "--duration",
            "1000000",
        ])
        .args(extra)
        .arg("--hosts")
        .arg(hosts_file(dir))
        .arg("--out")
        .arg(dir.join("run"))
        .env("RUST_LOG", "info")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("run.log")).unwrap())
        .spawn()
        .unwrap()
}

/// Waits (up to `within`) for `cond`, failing with the run's log if the run ends first.
fn wait_for(
    child: &mut Child,
    dir: &Path,
    within: Duration,
    what: &str,
    mut cond: impl FnMut() -> bool,
) {
    let t0 = Instant::now();
    while !cond() {
        if let Ok(Some(st)) = child.try_wait() {
            panic!(
                "the run ended ({st}) before {what}: {}",
                read(dir, "run.log")
            );
        }
        if t0.elapsed() > within {
            let _ = child.kill();
            panic!("no {what} within {within:?}: {}", read(dir, "run.log"));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// SIGINT to the run; its exit status (it writes its results first).
fn interrupt(mut child: Child, dir: &Path) -> std::process::ExitStatus {
    unsafe {
        libc::kill(child.id() as i32, libc::SIGINT);
    }
    let t0 = Instant::now();
    loop {
        if let Ok(Some(st)) = child.try_wait() {
            return st;
        }
        if t0.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            panic!("the run did not stop on SIGINT: {}", read(dir, "run.log"));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn json(dir: &Path, f: &str) -> serde_json::Value {
    serde_json::from_str(&read(dir, f)).unwrap_or_else(|e| panic!("{f}: {e}"))
}

/// The events of `fleet.json`'s slot `i` named `event` (and by `by`, if given).
fn slot_events<'a>(
    fleet: &'a serde_json::Value,
    i: usize,
    event: &str,
    by: Option<&str>,
) -> Vec<&'a serde_json::Value> {
    fleet["slots"][i]["events"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter(|e| e["event"] == event && by.is_none_or(|b| e["by"] == b))
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn kill_draws_far_agents_too_and_they_are_counted_dead_and_respawned() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("kill");
    let hosts = Hosts::make("kill");
    let daemon = Daemon::start(&hosts, &dir, &[]);
    let dpid = daemon.child.id();
    // 20 of the 30 agents in one round: with only 15 here, at least 5 are far ones
    let mut child = endless_run(
        &hosts,
        &dir,
        &[
            "--kill",
            "20",
            "--kill-every",
            "0.5",
            "--kill-rounds",
            "1",
            "--respawn-after",
            "0.2",
        ],
    );
    let run = dir.join("run");
    let mut first = Vec::new();
    wait_for(
        &mut child,
        &dir,
        Duration::from_secs(60),
        "30 agents",
        || {
            let Ok(id) = std::fs::read_to_string(run.join("run-id")) else {
                return false;
            };
            first = near_agents(&id);
            first.extend(far_agents(dpid));
            first.len() == 30
        },
    );
    let id = std::fs::read_to_string(run.join("run-id")).unwrap();
    // 20 fresh processes (the killed ones' next generation), here and there
    wait_for(
        &mut child,
        &dir,
        Duration::from_secs(30),
        "20 respawned agents",
        || {
            let mut now = near_agents(&id);
            now.extend(far_agents(dpid));
            now.len() == 30 && now.iter().filter(|p| !first.contains(p)).count() == 20
        },
    );
    let fresh_far: Vec<usize> = far_agents(dpid)
        .into_iter()
        .filter(|p| !first.contains(p))
        .map(|(_, slot)| slot)
        .collect();
    assert!(fresh_far.len() >= 5, "{fresh_far:?}");
    // a far process exists before its host's report of it and its HELLO reach this machine,
    // and the HELLOs are taken at a step boundary: wait until the world has taken all 20
    // over, then let the run step on
    wait_for(
        &mut child,
        &dir,
        Duration::from_secs(30),
        "the world taking the 20 respawned agents over",
        || {
            std::fs::read_to_string(dir.join("run.log"))
                .is_ok_and(|l| l.matches("a respawned process takes the slot over").count() >= 20)
        },
    );
    let step = progress(&run);
    wait_for(
        &mut child,
        &dir,
        Duration::from_secs(30),
        "50 more steps",
        || progress(&run) >= step + 50,
    );
    let st = interrupt(child, &dir);
    assert!(!st.success(), "interrupted");
    let fleet = json(&run, "fleet.json");
    let summary = json(&run, "summary.json");
    let c = &summary[0]["counters"];
    let p = &fleet["processes"];
    // one meaning per counter, far agents included
    assert_eq!(p["killed_by_chaos"], 20, "{p}");
    assert_eq!(p["respawned"], 20, "{p}");
    assert_eq!(c["dead_agents"], 20, "{c}");
    assert_eq!(c["respawned_agents"], 20, "{c}");
    for &slot in &fresh_far {
        assert!(slot >= 15, "slot {slot} is a far one");
        let killed = slot_events(&fleet, slot, "killed", Some("chaos"));
        let spawned = slot_events(&fleet, slot, "spawned", Some("respawn"));
        let noticed = slot_events(&fleet, slot, "death_noticed", None);
        let admitted = slot_events(&fleet, slot, "respawn_admitted", None);
        assert!(
            killed.len() == 1
                && spawned.len() == 1
                && spawned[0]["generation"] == 1
                && noticed.len() == 1
                && admitted.len() == 1
                && admitted[0]["generation"] == 1,
            "slot {slot}: {}",
            fleet["slots"][slot]
        );
        assert_eq!(
            fleet["slots"][slot]["generation"], 1,
            "{}",
            fleet["slots"][slot]
        );
        let at = |e: &[&serde_json::Value]| e[0]["at_unix_s"].as_f64().unwrap();
        eprintln!(
            "far slot {slot}: killed → death noticed by the world {:.1} ms, respawned → admitted {:.1} ms",
            (at(&noticed) - at(&killed)) * 1e3,
            (at(&admitted) - at(&spawned)) * 1e3
        );
    }
    let h = json(&run, "hosts.json");
    assert_eq!(h[0]["lost"], false, "{h}");
    assert_clean(&run, Duration::from_secs(10));
    assert!(daemon.stop().success());
}

#[test]
fn a_scheduled_pause_stops_and_resumes_a_far_process() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("pause");
    let hosts = Hosts::make("pause");
    let daemon = Daemon::start(&hosts, &dir, &[]);
    let dpid = daemon.child.id();
    // 10 of the 30 agents are paused at any time after the first τ_off
    let mut child = endless_run(
        &hosts,
        &dir,
        &["--set", "failures.n_off=10", "--set", "failures.tau_off=10"],
    );
    let mut paused = None;
    wait_for(
        &mut child,
        &dir,
        Duration::from_secs(60),
        "a far agent in state T (SIGSTOPped)",
        || {
            paused = far_agents(dpid)
                .into_iter()
                .find(|&(pid, _)| state_of(pid) == Some('T'));
            paused.is_some()
        },
    );
    let (pid, slot) = paused.unwrap();
    // and resumed (SIGCONT) when its pause ends
    wait_for(
        &mut child,
        &dir,
        Duration::from_secs(30),
        "the paused far agent resumed",
        || state_of(pid).is_some_and(|s| s != 'T'),
    );
    let st = interrupt(child, &dir);
    assert!(!st.success(), "interrupted");
    let run = dir.join("run");
    let fleet = json(&run, "fleet.json");
    // paused, not dead: still the slot's first process
    assert_eq!(fleet["slots"][slot]["pid"], pid, "{}", fleet["slots"][slot]);
    assert_eq!(json(&run, "hosts.json")[0]["lost"], false);
    assert_clean(&run, Duration::from_secs(10));
    assert!(daemon.stop().success());
}

#[test]
fn a_cut_link_restored_mid_run_rejoins_with_fresh_far_agents() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("back");
    let hosts = Hosts::make("back");
    let daemon = Daemon::start(&hosts, &dir, &[]);
    let dpid = daemon.child.id();
    let mut child = endless_run(&hosts, &dir, &["--deadline-ms", "300"]);
    let run = dir.join("run");
    wait_for(
        &mut child,
        &dir,
        Duration::from_secs(60),
        "step 100",
        || progress(&run) >= 100,
    );
    let first = far_agents(dpid);
    assert_eq!(first.len(), 15, "{first:?}");
    hosts.cut();
    wait_for(
        &mut child,
        &dir,
        Duration::from_secs(30),
        "the far host reported lost",
        || read(&dir, "run.log").contains(" lost: its 15 agents count as dead"),
    );
    hosts.link_up().expect("restoring the link");
    let t_up = Instant::now();
    wait_for(
        &mut child,
        &dir,
        Duration::from_secs(30),
        "the far host rejoined",
        || read(&dir, "run.log").contains(" rejoined: its 15 agents are respawned"),
    );
    eprintln!(
        "the far host rejoined {:?} after its link came back",
        t_up.elapsed()
    );
    // the fresh processes, and none of the old ones (the daemon ended them with their run)
    wait_for(
        &mut child,
        &dir,
        Duration::from_secs(10),
        "15 fresh far agents and no old one",
        || {
            let now = far_agents(dpid);
            now.len() == 15 && now.iter().all(|p| !first.contains(p))
        },
    );
    let step = progress(&run);
    wait_for(
        &mut child,
        &dir,
        Duration::from_secs(30),
        "100 more steps",
        || progress(&run) >= step + 100,
    );
    let st = interrupt(child, &dir);
    assert!(!st.success(), "interrupted");
    let h = json(&run, "hosts.json");
    assert_eq!(
        (&h[0]["lost"], &h[0]["losses"], &h[0]["rejoins"]),
        (&false.into(), &1.into(), &1.into()),
        "{h}"
    );
    assert_eq!(
        h[0]["local_runs"].as_array().map(|a| a.len()),
        Some(2),
        "{h}"
    );
    let fleet = json(&run, "fleet.json");
    let p = &fleet["processes"];
    assert_eq!(
        (&p["lost"], &p["rejoined"]),
        (&15.into(), &15.into()),
        "{p}"
    );
    for slot in 15..30 {
        let lost = slot_events(&fleet, slot, "lost", None);
        let back = slot_events(&fleet, slot, "spawned", Some("rejoin"));
        let admitted = slot_events(&fleet, slot, "respawn_admitted", None);
        assert!(
            lost.len() == 1
                && back.len() == 1
                && back[0]["generation"] == 1
                && admitted.len() == 1
                && admitted[0]["generation"] == 1,
            "slot {slot}: {}",
            fleet["slots"][slot]
        );
    }
    let c = &json(&run, "summary.json")[0]["counters"];
    assert!(c["dead_agents"].as_u64().unwrap() >= 15, "{c}");
    assert_eq!(c["respawned_agents"], 15, "{c}");
    assert_clean(&run, Duration::from_secs(15));
    let log = daemon.log_text();
    assert!(
        log.contains("link is gone") || log.contains("is started here again"),
        "the daemon did not end its first run: {log}"
    );
    assert!(daemon.stop().success());
}

/// `(unix_s, robot, [left, right])` of every command change the emulator applied
/// (its `--log` file).
fn robot_commands(log: &Path) -> Vec<(f64, usize, [i32; 2])> {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    text.lines()
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Some((
                f.first()?.parse().ok()?,
                f.get(2)?.parse().ok()?,
                [f.get(3)?.parse().ok()?, f.get(4)?.parse().ok()?],
            ))
        })
        .collect()
}

/// The emulated lab (base station, robots, tracker) in namespace a, its applied commands
/// logged to `log`.
fn start_emulator(hosts: &Hosts, dir: &Path, sets: &[String], log: &Path) -> Child {
    let ready = dir.join("emulator.ready");
    let mut emulator = Hosts::exec(
        &hosts.a,
        &swarm_tests::target_debug().join("elisa3-emulator"),
    );
    emulator
        .arg("--config")
        .arg(root().join("configs/lab-elisa3.toml"));
    for s in sets {
        emulator.args(["--set", s]);
    }
    let emulator = emulator
        .arg("--log")
        .arg(log)
        .arg("--report")
        .arg(dir.join("emulator.json"))
        .arg("--ready-file")
        .arg(&ready)
        .args(["--max-wall-s", "120"])
        .stdout(Stdio::null())
        .spawn()
        .expect("the emulator starts");
    let t0 = Instant::now();
    while !ready.exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the emulator did not start"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    emulator
}

/// `--world gateway` with `--hosts`: the emulated lab (base station, 20 robots, tracker)
/// and the gateway in namespace a, 10 of the robots' agents in namespace b. A far agent that
/// is SIGKILLed has its robot stopped as a local one's is: within one base-station cycle of
/// the world hearing of its end (its daemon reaps it and reports it at once), and for good.
#[test]
fn the_gateway_stops_the_robot_of_a_far_agent_that_dies() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("lab");
    let hosts = Hosts::make("lab");
    let daemon = Daemon::start(&hosts, &dir, &[]);
    let dpid = daemon.child.id();
    let sets = [
        format!("lab.socket={}", dir.join("bs.sock").display()),
        "lab.pose_listen=\"127.0.0.1:47911\"".to_string(),
        "lab.time_scale=8".into(),
        // a robot whose agent died must not be stopped by a stale command: only by its end
        "lab.emulator.command_timeout_s=1000".into(),
    ];
    let log = dir.join("commands.csv");
    let mut emulator = start_emulator(&hosts, &dir, &sets, &log);
    let hosts_toml = dir.join("hosts.toml");
    std::fs::write(
        &hosts_toml,
        format!(
            "key = \"swarm.key\"\n[[host]]\nconnect = \"tcp/10.231.0.2:{PORT}\"\nagents = 10\n"
        ),
    )
    .unwrap();
    let run = dir.join("run");
    let mut cmd = Hosts::exec(&hosts.a, &program());
    cmd.args(["run", "configs/lab-elisa3.toml", "--world", "gateway"])
        .args(["--deadline-ms", "200", "--duration", "1000000"])
        .arg("--hosts")
        .arg(&hosts_toml)
        .arg("--out")
        .arg(&run);
    for s in &sets {
        cmd.args(["--set", s]);
    }
    let mut child = cmd
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("run.log")).unwrap())
        .spawn()
        .unwrap();
    // a far robot that drives now (its latest applied command is not a stop)
    let mut victim = None;
    wait_for(
        &mut child,
        &dir,
        Duration::from_secs(60),
        "a far robot driving",
        || {
            let mut latest = [[0, 0]; 20];
            for (_, r, w) in robot_commands(&log) {
                if r < 20 {
                    latest[r] = w;
                }
            }
            victim = far_agents(dpid)
                .into_iter()
                .find(|&(_, slot)| (10..20).contains(&slot) && latest[slot] != [0, 0]);
            victim.is_some()
        },
    );
    let (pid, robot) = victim.unwrap();
    let t_kill = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64();
    unsafe {
        libc::kill(pid as i32, libc::SIGKILL);
    }
    // a while of wall time for the robot to stay stopped
    let step = progress(&run);
    wait_for(
        &mut child,
        &dir,
        Duration::from_secs(30),
        "5 more steps",
        || progress(&run) >= step + 5,
    );
    let st = interrupt(child, &dir);
    assert!(!st.success(), "interrupted");
    unsafe {
        libc::kill(emulator.id() as i32, libc::SIGTERM);
    }
    assert!(emulator.wait().unwrap().success(), "the emulator failed");
    // one base-station cycle (5 packets = 20 ms simulated, 2.5 ms wall at ×8), the report's
    // way (daemon → link → orchestrator → world: a few ms) and 100 ms for a loaded machine
    let allow = 0.020 / 8.0 + 0.150;
    let mut state = [0, 0];
    let stopped_at = robot_commands(&log)
        .into_iter()
        .find(|&(t, r, w)| r == robot && t > t_kill && w == [0, 0])
        .map(|(t, _, _)| t - t_kill);
    eprintln!("the far robot {robot} stopped {stopped_at:?} s after its agent's kill");
    for (t, r, w) in robot_commands(&log) {
        if r != robot {
            continue;
        }
        if t <= t_kill + allow {
            state = w;
        } else {
            assert_eq!(w, [0, 0], "the dead far agent's robot moved again");
        }
    }
    assert_eq!(
        state,
        [0, 0],
        "the dead far agent's robot still drove after {allow} s"
    );
    // (stopped by whichever comes first: the world's death notice to the gateway, or the
    // agent made inactive at the world's next phase: a few ms either way)
    let fleet = json(&run, "fleet.json");
    let exited = slot_events(&fleet, robot, "exited", None);
    assert_eq!(exited.len(), 1, "{}", fleet["slots"][robot]);
    assert_clean(&run, Duration::from_secs(10));
    assert!(daemon.stop().success());
}

/// The link is cut and the run interrupted at once, long before the link's lease (3 s)
/// would tell that the far host is gone: the far side's end never arrived (no bye), so the
/// host counts as lost all the same.
#[test]
fn a_far_host_cut_off_just_before_the_run_ends_counts_as_lost() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("late");
    let hosts = Hosts::make("late");
    let daemon = Daemon::start(&hosts, &dir, &[]);
    let mut child = endless_run(&hosts, &dir, &["--deadline-ms", "300"]);
    let run = dir.join("run");
    wait_for(
        &mut child,
        &dir,
        Duration::from_secs(60),
        "step 100",
        || progress(&run) >= 100,
    );
    hosts.cut();
    let t_cut = Instant::now();
    let st = interrupt(child, &dir);
    eprintln!("the run ended {:?} after the cut", t_cut.elapsed());
    assert!(!st.success(), "interrupted");
    let log = read(&dir, "run.log");
    assert!(
        !log.contains(" lost: its 15 agents count as dead"),
        "the lease ran out before the run ended ({:?} after the cut): {log}",
        t_cut.elapsed()
    );
    assert!(log.contains("did not end normally"), "{log}");
    let h = json(&run, "hosts.json");
    assert_eq!(
        (&h[0]["lost"], &h[0]["losses"]),
        (&true.into(), &1.into()),
        "{h}"
    );
    // the far side sees the world go once its lease runs out, and cleans up
    assert_clean(&run, Duration::from_secs(15));
    eprintln!("both sides clean {:?} after the cut", t_cut.elapsed());
    assert!(daemon.stop().success());
}

/// The processes whose parent is `pid`: `(pid, command name)`.
fn children(pid: u32) -> Vec<(u32, String)> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(stat) = std::fs::read_to_string(e.path().join("stat")) else {
            continue;
        };
        // `pid (comm) state ppid ...`; comm may hold spaces and parentheses
        let Some((head, tail)) = stat.rsplit_once(')') else {
            continue;
        };
        let comm = head.split_once('(').map(|(_, c)| c).unwrap_or("");
        let ppid = tail.split_whitespace().nth(1).and_then(|p| p.parse().ok());
        if ppid == Some(pid) {
            if let Ok(p) = e.file_name().to_string_lossy().parse() {
                out.push((p, comm.to_string()));
            }
        }
    }
    out
}

/// Processes whose command line mentions `needle`.
fn processes_naming(needle: &str) -> Vec<String> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        if let Ok(cmd) = std::fs::read(e.path().join("cmdline")) {
            let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
            if cmd.contains(needle) {
                out.push(format!("{}: {cmd}", e.file_name().to_string_lossy()));
            }
        }
    }
    out
}

#[test]
fn a_peer_without_the_key_is_refused_counted_and_nothing_starts() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("key");
    let hosts = Hosts::make("key");
    let daemon = Daemon::start(&hosts, &dir, &[]);
    keygen(&dir, "wrong.key");
    for (n, key, want) in [
        (1, Some("wrong.key"), "refused: the key does not match"),
        (2, None, "refused: no key"),
    ] {
        let run = dir.join(format!("run{n}"));
        let st = Hosts::exec(&hosts.a, &program())
            .arg("run")
            .args([
                "configs/symmetric.toml",
                "--agents",
                "30",
                "--duration",
                "10",
            ])
            .arg("--hosts")
            .arg(hosts_file_with(&dir, key))
            .arg("--out")
            .arg(&run)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&st.stderr);
        assert!(!st.status.success(), "a peer with key {key:?} was accepted");
        assert!(
            err.contains(&format!("host tcp/10.231.0.2:{PORT}: {want}")),
            "key {key:?}: {err}"
        );
        if let Some(k) = key {
            assert!(
                err.contains(k),
                "the refusal names this side's key file: {err}"
            );
        }
        // nothing started on this side: no run, no process of it
        assert!(!run.join("run-id").exists(), "the run started anyway");
        let left = processes_naming(&run.display().to_string());
        assert!(left.is_empty(), "left behind: {left:?}");
        // the daemon refused, logged what was asked and counted it
        let log = daemon.log_text();
        assert!(
            log.contains("refused a hand-shake") && log.contains(&format!("({n} refused so far)")),
            "{log}"
        );
    }
    // nothing spawned there: no agent, no run's files; only the daemon's reaper runs under it
    let log = daemon.log_text();
    assert!(!log.contains("agents spawned"), "{log}");
    let kids = children(daemon.child.id());
    assert!(
        kids.iter().all(|(_, comm)| comm != "swarm-agent") && kids.len() <= 1,
        "the daemon's children: {kids:?}"
    );
    assert!(
        std::fs::read_dir("/dev/shm/swarm-host").map_or(true, |mut d| d.next().is_none()),
        "the daemon made a run's files"
    );
    let daemon_log = daemon.log.clone();
    assert!(daemon.stop().success());
    let log = std::fs::read_to_string(daemon_log).unwrap();
    assert!(log.contains("0 requests admitted, 2 refused"), "{log}");
}

#[test]
fn a_key_file_others_can_read_is_refused_on_both_sides() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tmp("mode");
    let key = keygen(&dir, "swarm.key");
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).unwrap();
    let shown = key.display().to_string();
    // the daemon: before it listens
    let out = orchestrator()
        .args(["host", "--listen", "tcp/127.0.0.1:1", "--key"])
        .arg(&key)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "a daemon took a 0644 key");
    assert!(
        err.contains(&format!("key file {shown} has mode 0644"))
            && err.contains(&format!("chmod 600 {shown}")),
        "{err}"
    );
    assert!(!err.contains("listening"), "{err}");
    // the orchestrator: before it starts anything
    let run = dir.join("run");
    let out = orchestrator()
        .args([
            "run",
            "configs/symmetric.toml",
            "--agents",
            "30",
            "--duration",
            "1",
        ])
        .arg("--hosts")
        .arg(hosts_file_with(&dir, Some("swarm.key")))
        .arg("--out")
        .arg(&run)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "a run took a 0644 key");
    assert!(
        err.contains("--hosts") && err.contains("mode 0644") && err.contains("chmod 600"),
        "{err}"
    );
    assert!(!run.join("run-id").exists(), "the run started anyway");
    // a key is never written over
    let out = orchestrator()
        .args(["host", "keygen"])
        .arg(&key)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("exists"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
