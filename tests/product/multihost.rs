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
        let peer = format!("{}p", h.veth);
        let steps: Vec<Vec<String>> = vec![
            vec!["netns".into(), "add".into(), h.a.clone()],
            vec!["netns".into(), "add".into(), h.b.clone()],
            vec![
                "-n".into(),
                h.a.clone(),
                "link".into(),
                "add".into(),
                h.veth.clone(),
                "type".into(),
                "veth".into(),
                "peer".into(),
                "name".into(),
                peer.clone(),
                "netns".into(),
                h.b.clone(),
            ],
            vec![
                "-n".into(),
                h.a.clone(),
                "addr".into(),
                "add".into(),
                "10.231.0.1/24".into(),
                "dev".into(),
                h.veth.clone(),
            ],
            vec![
                "-n".into(),
                h.b.clone(),
                "addr".into(),
                "add".into(),
                "10.231.0.2/24".into(),
                "dev".into(),
                peer.clone(),
            ],
            vec![
                "-n".into(),
                h.a.clone(),
                "link".into(),
                "set".into(),
                h.veth.clone(),
                "up".into(),
            ],
            vec![
                "-n".into(),
                h.b.clone(),
                "link".into(),
                "set".into(),
                peer.clone(),
                "up".into(),
            ],
            vec![
                "-n".into(),
                h.a.clone(),
                "link".into(),
                "set".into(),
                "lo".into(),
                "up".into(),
            ],
            vec![
                "-n".into(),
                h.b.clone(),
                "link".into(),
                "set".into(),
                "lo".into(),
                "up".into(),
            ],
        ];
        for s in steps {
            let args: Vec<&str> = s.iter().map(String::as_str).collect();
            if let Err(e) = ip(&args) {
                panic!(
                    "NETWORK NAMESPACES CANNOT BE MADE HERE, so the multi-host tests cannot run \
                     (they need root or CAP_NET_ADMIN and the `ip` tool): {e}"
                );
            }
        }
        h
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
    let local = hosts[0]["local_run"]
        .as_str()
        .expect("the far host's local run id")
        .to_owned();
    let t0 = Instant::now();
    loop {
        let (p1, f1) = leftovers(&run);
        let (p2, mut f2) = leftovers(&local);
        if Path::new("/dev/shm/swarm-host").join(&local).exists() {
            f2.push(format!("swarm-host/{local}"));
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
    let args = [
        "configs/symmetric.toml",
        "--agents",
        "30",
        "--duration",
        "60",
        "--trace-every",
        "5",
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
