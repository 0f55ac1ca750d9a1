//! The hardware path end to end without hardware: `elisa3-emulator` (base station + robots +
//! tracker), `orchestrator run --world gateway` (the gateway in the world-server's place)
//! and the unchanged agent processes. The emulator runs at `lab.time_scale` simulated
//! seconds per wall second so each run takes seconds, not minutes.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use swarm_tests::{build_binaries as build, leftovers, root, target_debug};

/// The lab runs share the machine's cores (and the emulator's timing): one at a time.
static SERIAL: Mutex<()> = Mutex::new(());

fn unix_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// One lab: a scratch directory, the `--set`s both processes get, the emulator process.
struct Lab {
    dir: PathBuf,
    sets: Vec<String>,
    emulator: Option<Child>,
}

impl Lab {
    fn new(name: &str, extra: &[&str]) -> Lab {
        build();
        let dir = std::env::temp_dir().join(format!("swarm-lab-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let mut sets = vec![
            format!("lab.socket={}", dir.join("bs.sock").display()),
            format!("lab.pose_listen=\"127.0.0.1:{}\"", free_udp_port()),
        ];
        sets.extend(extra.iter().map(|s| s.to_string()));
        let mut lab = Lab {
            dir,
            sets,
            emulator: None,
        };
        lab.start_emulator();
        lab
    }

    fn start_emulator(&mut self) {
        let ready = self.dir.join("emulator.ready");
        let mut c = Command::new(target_debug().join("elisa3-emulator"));
        c.arg("--config")
            .arg(root().join("configs/lab-elisa3.toml"));
        for s in &self.sets {
            c.args(["--set", s]);
        }
        c.arg("--log")
            .arg(self.dir.join("commands.csv"))
            .arg("--report")
            .arg(self.dir.join("emulator.json"))
            .arg("--ready-file")
            .arg(&ready)
            .args(["--max-wall-s", "300"])
            .stdout(Stdio::null());
        self.emulator = Some(c.spawn().expect("the emulator starts"));
        let t0 = Instant::now();
        while !ready.exists() {
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "the emulator did not start"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn orchestrator(&self, args: &[&str]) -> Command {
        let mut c = Command::new(target_debug().join("orchestrator"));
        c.current_dir(root())
            .arg("run")
            .arg("configs/lab-elisa3.toml")
            .args(["--world", "gateway", "--deadline-ms", "200"])
            .args(args)
            .arg("--out")
            .arg(self.dir.join("out"));
        for s in &self.sets {
            c.args(["--set", s]);
        }
        c.stdout(Stdio::null());
        c
    }

    /// SIGTERM the emulator, wait for it, read its report.
    fn finish(&mut self) -> serde_json::Value {
        if let Some(mut e) = self.emulator.take() {
            unsafe {
                libc::kill(e.id() as i32, libc::SIGTERM);
            }
            let st = e.wait().unwrap();
            assert!(st.success(), "the emulator failed: {st}");
        }
        json(&self.dir.join("emulator.json"))
    }

    /// `(unix_s, robot, [left, right], cause)` of every command change the emulator applied.
    fn commands(&self) -> Vec<(f64, usize, [i32; 2], String)> {
        let text = std::fs::read_to_string(self.dir.join("commands.csv")).unwrap_or_default();
        text.lines()
            .filter_map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                Some((
                    f.first()?.parse().ok()?,
                    f.get(2)?.parse().ok()?,
                    [f.get(3)?.parse().ok()?, f.get(4)?.parse().ok()?],
                    f.get(5)?.to_string(),
                ))
            })
            .collect()
    }

    fn out(&self) -> PathBuf {
        self.dir.join("out")
    }
}

impl Drop for Lab {
    fn drop(&mut self) {
        if let Some(mut e) = self.emulator.take() {
            let _ = e.kill();
            let _ = e.wait();
        }
        // the scratch folder goes with a passing test (kept for inspection when it fails)
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

fn json(p: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&text).unwrap()
}

fn assert_clean(out: &Path) {
    let run = std::fs::read_to_string(out.join("run-id")).expect("run-id written at start");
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

/// Agent id → pid of the run's agent processes (from their command lines).
fn agent_pids(out: &Path, n: usize, timeout: Duration) -> Vec<(usize, u32)> {
    let t0 = Instant::now();
    loop {
        if let Ok(run) = std::fs::read_to_string(out.join("run-id")) {
            let (procs, _) = leftovers(&run);
            let agents: Vec<(usize, u32)> = procs
                .iter()
                .filter(|p| p.contains("swarm-agent"))
                .filter_map(|p| {
                    let (pid, cmd) = p.split_once(':')?;
                    let mut it = cmd.split_whitespace();
                    it.find(|w| *w == "--id")?;
                    Some((it.next()?.parse().ok()?, pid.trim().parse().ok()?))
                })
                .collect();
            if agents.len() >= n {
                return agents;
            }
        }
        assert!(t0.elapsed() < timeout, "the fleet did not start");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The food close to the nest (straight above it, clear of the obstacle) and both regions
/// wider, so that a short run finds it whatever the wall-clock timing does: in the engine
/// (`orchestrator sim configs/lab-elisa3.toml --set world.food=[-1.0,0.8] --set
/// world.region_radius=0.3 --duration 150`, seeds 1–100) the food is found by 61 s in
/// every seed, 32 s in 97 of them. (Beside the obstacle, at [-0.5, 0.75] with δ = 0.2, 5 of
/// 60 seeds took over 120 s and one never found it: a flaky lab test.)
const NEAR_FOOD: &str = "world.food=[-1.0, 0.8]";
const WIDE_REGIONS: &str = "world.region_radius=0.3";
const SCALE: &str = "lab.time_scale=4";
/// The foraging runs go at ×8: 30 s of wall for [`FORAGE_S`]. A lab run uses about a third
/// of one core at ×4 (the emulator's bodies, the gateway, 20 agents), so ×8 stays well inside
/// a 2-core machine that runs another test beside it.
const FORAGE_SCALE: &str = "lab.time_scale=8";

/// How long the foraging lab runs go (simulated s). Wall-clock runs are
/// not reproducible, so this is chosen from the engine's tail on the same world: with
/// 120–200 s, 1 of 200 seeds finds no food (CI met one such run, with 20 % loss, at 160 s);
/// with 240 s, 0 of 200 (`orchestrator sim configs/lab-elisa3.toml --set
/// 'world.food=[-1.0, 0.8]' --set world.region_radius=0.3 --duration 240 --runs 200`).
const FORAGE_S: &str = "240";

/// 20 robots, 240 s simulated at ×8: the swarm finds the food and records trips, no robot
/// centre ever leaves the free space, and every process and shared-memory file is gone.
/// A killed agent's robot is stopped within one base-station cycle (5 packets = 20 ms
/// simulated, 2.5 ms wall at ×8; the test allows 100 ms of wall for the scheduler of a loaded
/// CI machine) and stays stopped.
#[test]
fn gateway_and_emulator_forage_with_20_robots_and_a_killed_agents_robot_stops() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let mut lab = Lab::new(
        "forage",
        &[
            NEAR_FOOD,
            WIDE_REGIONS,
            FORAGE_SCALE,
            "lab.emulator.command_timeout_s=1000",
        ],
    );
    let mut child = lab
        .orchestrator(&["--duration", FORAGE_S])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let agents = agent_pids(&lab.out(), 20, Duration::from_secs(60));
    // let the swarm drive a while, then kill the agent of a robot that is driving now (the
    // emulator's latest applied command is not a stop); polled, so that a slow machine's
    // start-up does not decide the outcome
    std::thread::sleep(Duration::from_secs(2));
    let t_wait = Instant::now();
    let victim = loop {
        let mut latest = [[0, 0]; 20];
        for (_, r, w, _) in lab.commands() {
            latest[r] = w;
        }
        if let Some(r) = (1..20).find(|&r| latest[r] != [0, 0]) {
            break r;
        }
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before any robot drove"
        );
        assert!(
            t_wait.elapsed() < Duration::from_secs(120),
            "no robot drove within 120 s of wall"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    let (_, pid) = *agents.iter().find(|(id, _)| *id == victim).unwrap();
    let t_kill = unix_s();
    unsafe {
        libc::kill(pid as i32, libc::SIGKILL);
    }
    let st = child.wait().unwrap();
    assert!(st.success(), "the lab run failed: {st}");
    let report = lab.finish();
    assert_clean(&lab.out());

    let summary = json(&lab.out().join("summary.json"));
    assert!(
        summary[0]["first_food_time_s"].is_number(),
        "food not found: {}",
        summary[0]
    );
    let trips = std::fs::read_to_string(lab.out().join("trips.csv")).unwrap();
    assert!(trips.lines().count() > 1, "no trips recorded");
    assert_eq!(report["outside_free"], 0, "a robot left the free space");
    assert_eq!(report["bad_packets"], 0);
    assert!(report["packets"].as_u64().unwrap() > 1000);

    // the victim's robot: its command at t_kill + one cycle + slack is a stop, and it never
    // moves again
    let cmds = lab.commands();
    let allow = 0.020 / 8.0 + 0.100;
    let mut state = [0, 0];
    let mut moved_before = false;
    for (t, r, w, cause) in &cmds {
        if *r != victim {
            continue;
        }
        if *t <= t_kill {
            moved_before |= *w != [0, 0];
        }
        if *t <= t_kill + allow {
            state = *w;
        } else {
            assert_eq!(*w, [0, 0], "the dead agent's robot moved again ({cause})");
        }
    }
    assert!(
        moved_before,
        "the victim's robot never moved before the kill"
    );
    assert_eq!(
        state,
        [0, 0],
        "the dead agent's robot still drove after one cycle"
    );
    let fleet = json(&lab.out().join("fleet.json"));
    // the stop came from the world's death notice (the robot inactive) or from the
    // gateway's own look at the pid (`dead_agent_stops`), whichever came first
    assert_eq!(summary[0]["counters"]["dead_agents"], 1, "{}", summary[0]);
    // at the end every robot was sent stops
    assert!(fleet["gateway"]["shutdown_packets"].as_u64().unwrap() >= 10);
    assert!(report["final_wheels"]
        .as_array()
        .unwrap()
        .iter()
        .all(|w| w[0] == 0 && w[1] == 0));
}

/// 20 % of the robots' transfers fail (status 2): the swarm still finds food within
/// [`FORAGE_S`] (simulated; 30 s wall at ×8), and the
/// gateway counts the failures (close to 20 % of its slots; tolerance ±5 points).
#[test]
fn with_20_percent_packet_loss_the_run_still_forages_and_the_loss_is_counted() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let mut lab = Lab::new(
        "loss",
        &[
            NEAR_FOOD,
            WIDE_REGIONS,
            FORAGE_SCALE,
            "lab.emulator.drop=0.2",
        ],
    );
    let st = lab
        .orchestrator(&["--duration", FORAGE_S])
        .stderr(Stdio::null())
        .status()
        .unwrap();
    assert!(st.success(), "the lab run failed: {st}");
    let report = lab.finish();
    assert_clean(&lab.out());
    let summary = json(&lab.out().join("summary.json"));
    assert!(
        summary[0]["first_food_time_s"].is_number(),
        "food not found: {}",
        summary[0]
    );
    let fleet = json(&lab.out().join("fleet.json"));
    let g = &fleet["gateway"];
    let (failed, slots) = (
        g["slots_failed"].as_u64().unwrap(),
        g["slots"].as_u64().unwrap(),
    );
    let rate = failed as f64 / slots as f64;
    assert!(
        (0.15..=0.25).contains(&rate),
        "loss rate {rate} ({failed}/{slots})"
    );
    assert!(report["slots_dropped"].as_u64().unwrap() > 0);
}

/// SIGTERM to the gateway mid-run: it sends every robot stops before it exits, the run ends
/// (the orchestrator reports the failure) and leaves nothing behind. The emulator's own
/// command timeout is off here, so the stops can only be the gateway's.
#[test]
fn sigterm_to_the_gateway_stops_every_emulated_robot() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let mut lab = Lab::new(
        "sigterm",
        &[
            SCALE,
            "swarm.agents=8",
            "lab.emulator.command_timeout_s=1000",
            "lab.addresses=[3301, 3302, 3303, 3304, 3305, 3306, 3307, 3308]",
        ],
    );
    let mut child = lab
        .orchestrator(&["--duration", "300", "--agents", "8"])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let out = lab.out();
    agent_pids(&out, 8, Duration::from_secs(60));
    // robots drove before the SIGTERM (so that stopping them is not trivially true): wait
    // until the emulator applied a moving command, however slow the machine
    let t_wait = Instant::now();
    while !lab.commands().iter().any(|(_, _, c, _)| *c != [0, 0]) {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before any robot drove"
        );
        assert!(
            t_wait.elapsed() < Duration::from_secs(120),
            "no robot drove within 120 s of wall"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_secs(1));
    let run = std::fs::read_to_string(out.join("run-id")).unwrap();
    let (procs, _) = leftovers(&run);
    let gw: u32 = procs
        .iter()
        .find(|p| p.contains("/gateway "))
        .and_then(|p| p.split(':').next()?.parse().ok())
        .expect("a gateway process");
    // the latest command of each may be a stop between two phases
    let moving_before = lab
        .commands()
        .iter()
        .filter(|(_, _, c, _)| *c != [0, 0])
        .count();
    unsafe {
        libc::kill(gw as i32, libc::SIGTERM);
    }
    let _ = child.wait().unwrap();
    let report = lab.finish();
    assert_clean(&out);
    assert!(moving_before > 0, "no robot was moving before the SIGTERM");
    let wheels = report["final_wheels"].as_array().unwrap();
    assert_eq!(wheels.len(), 8);
    for (i, w) in wheels.iter().enumerate() {
        assert!(w[0] == 0 && w[1] == 0, "robot {i} still drives {w}");
    }
    assert_eq!(
        report["timeout_stops"], 0,
        "the stops came from the emulator's timeout"
    );
}

/// The realtime clock with robots: 20 robots, 40 s simulated at ×4 (10 s wall). Every
/// physics tick the gateway sends each tracked robot's agent a `MOTOR` frame and the base
/// station drives the answer: the robots drive (the emulator applied moving commands to
/// most of them), none leaves the free space, the motor loops answered in their tick, every
/// robot is stopped at the end and nothing is left behind.
#[test]
fn the_realtime_gateway_drives_the_robots_from_their_motor_loops_on_wall_time() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let mut lab = Lab::new("realtime", &[NEAR_FOOD, WIDE_REGIONS, SCALE]);
    let st = lab
        .orchestrator(&["--duration", "40", "--clock", "realtime", "--speed", "4"])
        .stderr(Stdio::null())
        .status()
        .unwrap();
    assert!(st.success(), "the realtime lab run failed: {st}");
    let report = lab.finish();
    assert_clean(&lab.out());
    assert_eq!(report["outside_free"], 0, "a robot left the free space");
    assert_eq!(report["bad_packets"], 0);
    assert!(report["final_wheels"]
        .as_array()
        .unwrap()
        .iter()
        .all(|w| w[0] == 0 && w[1] == 0));
    let mut drove = [false; 20];
    for (_, r, w, _) in lab.commands() {
        drove[r] |= w != [0, 0];
    }
    let drove = drove.iter().filter(|d| **d).count();
    assert!(drove >= 10, "only {drove} of 20 robots ever drove");
    let fleet = json(&lab.out().join("fleet.json"));
    assert_eq!(fleet["world"], "gateway");
    swarm_tests::assert_realtime_motor_loops_answered(&fleet, 3000);
}

/// With robots the realtime clock runs at the lab's time scale: another `--speed` is refused
/// before anything starts, naming the key.
#[test]
fn the_realtime_gateway_refuses_a_speed_other_than_the_labs_time_scale() {
    build();
    let out = std::env::temp_dir().join(format!("swarm-lab-{}-speed", std::process::id()));
    let st = Command::new(target_debug().join("gateway"))
        .current_dir(root())
        .args(["--run", "speedcheck", "--config", "configs/lab-elisa3.toml"])
        .arg("--out")
        .arg(&out)
        .args(["--clock", "realtime", "--speed", "3"])
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert!(!st.status.success());
    let err = String::from_utf8_lossy(&st.stderr);
    assert!(
        err.contains("`lab.time_scale`") && err.contains("--speed 3"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&out);
}
