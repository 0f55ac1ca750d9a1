//! Multi-process tests of the transport: a world in the test process, agents as real
//! processes (`ipc-test-agent`). Every child is killed and reaped by a Drop guard; every run is
//! purged at the end even if the test failed.

use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use swarm_ipc::{
    downlink_flags, phase, purge_run, shm_leftovers, BeaconWire, DownlinkHeader, ForagerWire,
    RejectReason, RunId, TransportOptions, UplinkFrame, WorldTransport,
};

const AGENT_BIN: &str = env!("CARGO_BIN_EXE_ipc-test-agent");

fn init_tracing() {
    swarm_ipc::process::init_logging("warn");
}

/// Owns the agent processes of one run; kills and reaps whatever is still running on drop,
/// then purges the run's files (so a failing test leaves nothing behind either).
struct Fleet {
    run: RunId,
    children: Vec<Option<Child>>,
}

impl Fleet {
    fn spawn(run: &RunId, n: usize, extra: impl Fn(usize) -> Vec<String>) -> Fleet {
        let mut fleet = Fleet {
            run: run.clone(),
            children: Vec::with_capacity(n),
        };
        for i in 0..n {
            let child = Command::new(AGENT_BIN)
                .args(["--run", run.as_str(), "--agent", &i.to_string()])
                .args(extra(i))
                .stdin(Stdio::null())
                .spawn()
                .expect("spawn ipc-test-agent");
            fleet.children.push(Some(child));
        }
        fleet
    }

    fn kill(&mut self, i: usize) {
        if let Some(mut c) = self.children[i].take() {
            c.kill().expect("SIGKILL agent");
            c.wait().expect("reap agent");
        }
    }

    /// Waits for every remaining child to exit; returns their statuses.
    fn wait_all(&mut self, timeout: Duration) -> Vec<(usize, ExitStatus)> {
        let deadline = Instant::now() + timeout;
        let mut out = Vec::new();
        for (i, slot) in self.children.iter_mut().enumerate() {
            let Some(child) = slot.as_mut() else { continue };
            loop {
                if let Some(status) = child.try_wait().expect("try_wait") {
                    out.push((i, status));
                    *slot = None;
                    break;
                }
                assert!(Instant::now() < deadline, "agent {i} did not exit in time");
                std::thread::sleep(Duration::from_millis(5));
            }
        }
        out
    }
}

impl Drop for Fleet {
    fn drop(&mut self) {
        for c in self.children.iter_mut().flatten() {
            let _ = c.kill();
            let _ = c.wait();
        }
        let _ = purge_run(&self.run, &TransportOptions::default());
    }
}

fn compass(agent: usize, step: u64) -> f64 {
    ((agent as f64) * 0.37 + (step as f64) * 0.11) % 3.0
}

/// Heard messages for (agent, step): a few beacons with known ω^{F1} and a few foragers.
fn heard(agent: usize, step: u64) -> (Vec<BeaconWire>, Vec<ForagerWire>) {
    let nb = (agent + step as usize) % 5;
    let nf = (step % 3) as usize;
    let beacons = (0..nb)
        .map(|k| BeaconWire {
            w: [k as f64 + 0.5, 1.0, 0.0, 0.0],
            v: [[0.1, 0.0], [0.0, -0.1], [0.0; 2], [0.0; 2]],
        })
        .collect();
    let foragers = (0..nf)
        .map(|k| ForagerWire::new(1 + (k % 2) as u8, k == 0, [0.25, 0.5], [0.3, 0.4]))
        .collect();
    (beacons, foragers)
}

/// Sends one step's frame to every agent in `agents`.
fn send_step(world: &mut WorldTransport, agents: &[usize], step: u64) {
    for &i in agents {
        let mut h = DownlinkHeader::new(step, phase::FORAGER_ACT);
        h.compass = compass(i, step);
        h.flags = downlink_flags::RELEASED | downlink_flags::ENABLED;
        let (b, f) = heard(i, step);
        let out = world.send_frame(i, &h, &b, &f).expect("send frame");
        assert!(
            out.delivered,
            "frame to agent {i} at step {step} not delivered"
        );
        assert_eq!(out.dropped_heard, 0);
    }
}

/// Checks an echo of `send_step` (see ipc-test-agent's docs).
fn check_echo(agent: usize, step: u64, u: &UplinkFrame) {
    let c = compass(agent, step);
    let (b, f) = heard(agent, step);
    assert_eq!(u.run_step, step, "agent {agent}");
    assert_eq!(u.phase, phase::FORAGER_ACT);
    assert_eq!(u.heading, c);
    assert_eq!(u.velocity, [0.5 * c.cos(), 0.5 * c.sin()]);
    assert_eq!(u.forager.delta, [b.len() as f64, f.len() as f64]);
    let sum_w: f64 = b.iter().map(|b| b.w[0]).sum();
    assert_eq!(u.beacon.w, [sum_w, agent as f64, 0.0, 0.0]);
}

fn round(world: &mut WorldTransport, agents: &[usize], step: u64, timeout: Duration) {
    send_step(world, agents, step);
    let g = world.gather(agents, timeout).expect("gather");
    assert!(g.missing.is_empty(), "step {step}: missing {:?}", g.missing);
    assert_eq!(g.answers.len(), agents.len());
    for (agent, answer) in &g.answers {
        let u = answer.as_ref().expect("valid uplink");
        check_echo(*agent, step, u);
    }
}

fn shutdown_all(world: &mut WorldTransport, agents: &[usize]) {
    for &i in agents {
        let mut h = DownlinkHeader::new(u64::MAX, phase::CONTROL);
        h.flags = downlink_flags::SHUTDOWN;
        world.send_frame(i, &h, &[], &[]).expect("send shutdown");
    }
}

fn assert_clean_exit(statuses: &[(usize, ExitStatus)]) {
    for (i, s) in statuses {
        assert!(s.success(), "agent {i} exited with {s}");
    }
}

/// Options of every test run: the synthetic heard lists below have up to 6 entries, more than
/// a small fleet could hear, so raise the slice capacity above the default (= fleet size).
fn opts() -> TransportOptions {
    TransportOptions {
        max_heard: Some(16),
        ..TransportOptions::default()
    }
}

const READY: Duration = Duration::from_secs(20);
const ROUND: Duration = Duration::from_secs(10);

/// (a) + (b): one world, 20 agent processes, 200 round trips each, nothing lost, and no file
/// of the run left afterwards.
#[test]
fn twenty_agents_200_round_trips_without_loss() {
    init_tracing();
    let run = RunId::generate();
    let n = 20;
    let mut world = WorldTransport::create(&run, n, opts()).expect("world");
    let mut fleet = Fleet::spawn(&run, n, |_| vec![]);
    world.wait_ready(READY).expect("all agents ready");
    let agents: Vec<usize> = (0..n).collect();
    let t0 = Instant::now();
    for step in 0..200 {
        round(&mut world, &agents, step, ROUND);
    }
    let elapsed = t0.elapsed();
    eprintln!(
        "20 agents x 200 rounds in {:.2} s ({:.0} round trips/s)",
        elapsed.as_secs_f64(),
        (200 * n) as f64 / elapsed.as_secs_f64()
    );
    shutdown_all(&mut world, &agents);
    assert_clean_exit(&fleet.wait_all(Duration::from_secs(10)));
    let s = world.stats().clone();
    assert_eq!(s.uplinks_received, (200 * n + n) as u64, "{s:?}"); // + HELLOs
    assert_eq!(s.uplinks_lost, 0);
    assert_eq!(s.frames_undelivered, 0);
    assert_eq!(s.uplinks_rejected, 0);
    assert_eq!(s.heard_dropped, 0);
    assert!(world.shutdown(), "domain idle at the end");
    assert_eq!(
        shm_leftovers(&run, &opts()).expect("list"),
        Vec::<std::path::PathBuf>::new()
    );
}

/// (b): files of a run exist while it runs, all are named after the run, and none is left
/// after a normal end.
#[test]
fn normal_end_leaves_no_files() {
    init_tracing();
    let run = RunId::generate();
    let opts = opts();
    let n = 4;
    let mut world = WorldTransport::create(&run, n, opts.clone()).expect("world");
    let mut fleet = Fleet::spawn(&run, n, |_| vec![]);
    world.wait_ready(READY).expect("ready");
    let agents: Vec<usize> = (0..n).collect();
    for step in 0..10 {
        round(&mut world, &agents, step, ROUND);
    }
    let during = shm_leftovers(&run, &opts).expect("list");
    let root = opts.run_root(&run);
    assert!(
        during.contains(&root.join("fleet.table")),
        "expected the run's table, got {during:?}"
    );
    let prefix = format!("/dev/shm/iox2_{run}_");
    for p in &during {
        assert!(
            p.starts_with(&root) || p.to_string_lossy().starts_with(&prefix),
            "{p:?} is not named after the run"
        );
    }
    shutdown_all(&mut world, &agents);
    assert_clean_exit(&fleet.wait_all(Duration::from_secs(10)));
    drop(world);
    let after = shm_leftovers(&run, &opts).expect("list");
    assert!(after.is_empty(), "leftovers: {after:?}");
}

/// (c): SIGKILL 5 agents mid-run: the world times out on them, the sweep frees their ports,
/// the rest carry on, and no file of the run remains at the end.
#[test]
fn sigkilled_agents_are_noticed_and_cleaned_up() {
    init_tracing();
    let run = RunId::generate();
    let opts = opts();
    let n = 10;
    let mut world = WorldTransport::create(&run, n, opts.clone()).expect("world");
    let mut fleet = Fleet::spawn(&run, n, |_| vec![]);
    world.wait_ready(READY).expect("ready");
    let all: Vec<usize> = (0..n).collect();
    for step in 0..5 {
        round(&mut world, &all, step, ROUND);
    }
    let killed = [1usize, 3, 5, 7, 9];
    for &i in &killed {
        fleet.kill(i);
    }
    // the world notices: those agents do not answer
    send_step(&mut world, &all, 5);
    let t0 = Instant::now();
    let g = world
        .gather(&all, Duration::from_millis(500))
        .expect("gather");
    assert!(t0.elapsed() >= Duration::from_millis(500));
    assert_eq!(g.missing, killed.to_vec());
    assert_eq!(g.answers.len(), n - killed.len());
    // the sweep finds the killed processes' ports (the world and each live agent alive)
    let report = world.cleanup_dead_nodes().expect("cleanup");
    assert_eq!(report.dead, killed.len(), "{report:?}");
    assert_eq!(report.cleaned, killed.len(), "{report:?}");
    assert_eq!(report.dead_agents, killed.to_vec());
    assert_eq!(report.alive, 1 + n - killed.len());
    // a second sweep finds nothing: the dead processes' ports are free again
    let again = world.cleanup_dead_nodes().expect("cleanup");
    assert_eq!((again.dead, again.alive), (0, 1 + n - killed.len()));
    let alive: Vec<usize> = all
        .iter()
        .copied()
        .filter(|i| !killed.contains(i))
        .collect();
    for step in 6..20 {
        round(&mut world, &alive, step, ROUND);
    }
    shutdown_all(&mut world, &alive);
    assert_clean_exit(&fleet.wait_all(Duration::from_secs(10)));
    assert!(world.shutdown());
    let after = shm_leftovers(&run, &opts).expect("list");
    assert!(after.is_empty(), "leftovers: {after:?}");
}

/// (d): two runs at once with the same agent indices never see each other's samples.
#[test]
fn two_runs_at_once_are_isolated() {
    init_tracing();
    let opts = opts();
    let (run_a, run_b) = (RunId::generate(), RunId::generate());
    assert_ne!(run_a, run_b);
    let n = 3;
    let mut wa = WorldTransport::create(&run_a, n, opts.clone()).expect("world a");
    let mut wb = WorldTransport::create(&run_b, n, opts.clone()).expect("world b");
    let mut fa = Fleet::spawn(&run_a, n, |_| vec![]);
    let mut fb = Fleet::spawn(&run_b, n, |_| vec![]);
    wa.wait_ready(READY).expect("ready a");
    wb.wait_ready(READY).expect("ready b");
    let agents: Vec<usize> = (0..n).collect();
    for step in 0..20u64 {
        // run A gets compass 0.25, run B compass 2.5 (plus the step), interleaved
        for (w, c) in [(&mut wa, 0.25), (&mut wb, 2.5)] {
            for &i in &agents {
                let mut h = DownlinkHeader::new(step, phase::FORAGER_ACT);
                h.compass = c + step as f64 * 1e-3;
                w.send_frame(i, &h, &[], &[]).expect("send");
            }
        }
        for (w, c) in [(&mut wa, 0.25), (&mut wb, 2.5)] {
            let g = w.gather(&agents, ROUND).expect("gather");
            assert!(g.missing.is_empty());
            for (_, a) in &g.answers {
                let u = a.as_ref().expect("valid");
                assert_eq!(
                    u.heading,
                    c + step as f64 * 1e-3,
                    "sample from the other run"
                );
                assert_eq!(u.run_step, step);
            }
            // exactly one answer per agent and nothing extra queued
            for &i in &agents {
                assert!(w.try_recv_from(i).expect("recv").is_none());
            }
        }
    }
    // the file sets are disjoint and each is named after its run
    let files_a = shm_leftovers(&run_a, &opts).expect("list a");
    let files_b = shm_leftovers(&run_b, &opts).expect("list b");
    assert!(!files_a.is_empty() && !files_b.is_empty());
    assert!(files_a.iter().all(|p| !files_b.contains(p)));
    // a sweep of run A only sees run A's processes
    let ra = wa.cleanup_dead_nodes().expect("sweep a");
    assert_eq!((ra.alive, ra.dead), (1 + n, 0));
    shutdown_all(&mut wa, &agents);
    shutdown_all(&mut wb, &agents);
    assert_clean_exit(&fa.wait_all(Duration::from_secs(10)));
    assert_clean_exit(&fb.wait_all(Duration::from_secs(10)));
    assert_eq!(wa.stats().uplinks_lost + wb.stats().uplinks_lost, 0);
    drop(wa);
    drop(wb);
    assert!(shm_leftovers(&run_a, &opts).expect("list").is_empty());
    assert!(shm_leftovers(&run_b, &opts).expect("list").is_empty());
}

/// (e): malformed uplinks from real processes are rejected with the right reason, counted,
/// and the agents' later frames still arrive.
#[test]
fn malformed_uplinks_are_rejected_with_reason() {
    init_tracing();
    let run = RunId::generate();
    let mut world = WorldTransport::create(&run, 2, opts()).expect("world");
    let mut fleet = Fleet::spawn(&run, 2, |i| {
        let (bad, step) = if i == 0 {
            ("nan-velocity", "2")
        } else {
            ("negative-weight", "3")
        };
        vec!["--bad".into(), bad.into(), "--bad-step".into(), step.into()]
    });
    world.wait_ready(READY).expect("ready");
    let agents = [0usize, 1];
    for step in 0..6u64 {
        send_step(&mut world, &agents, step);
        let g = world.gather(&agents, ROUND).expect("gather");
        assert!(g.missing.is_empty());
        for (agent, answer) in &g.answers {
            let expected = match (agent, step) {
                (0, 2) => Some(RejectReason::NonFinite),
                (1, 3) => Some(RejectReason::NegativeWeight),
                _ => None,
            };
            match (answer, expected) {
                (Err(got), Some(want)) => assert_eq!(*got, want),
                (Ok(u), None) => check_echo(*agent, step, u),
                other => panic!("agent {agent} step {step}: unexpected {other:?}"),
            }
        }
    }
    let s = world.stats().clone();
    assert_eq!(s.uplinks_rejected, 2);
    assert_eq!(s.rejected_by_reason[RejectReason::NonFinite.index()], 1);
    assert_eq!(
        s.rejected_by_reason[RejectReason::NegativeWeight.index()],
        1
    );
    shutdown_all(&mut world, &agents);
    assert_clean_exit(&fleet.wait_all(Duration::from_secs(10)));
}

/// Crash recovery: the world process and all agents are SIGKILLed mid-run; their files stay
/// behind until `purge_run`, which then removes every one of them.
#[test]
fn purge_after_everything_was_sigkilled() {
    use std::io::BufRead;
    init_tracing();
    let run = RunId::generate();
    let opts = opts();
    let n = 3;
    let mut world_proc = Fleet {
        run: run.clone(),
        children: vec![Some(
            Command::new(AGENT_BIN)
                .args(["--run", run.as_str(), "--world", &n.to_string()])
                .stdin(Stdio::null())
                .stdout(Stdio::piped())
                .spawn()
                .expect("spawn world"),
        )],
    };
    let mut fleet = Fleet::spawn(&run, n, |_| vec![]);
    let stdout = world_proc.children[0]
        .as_mut()
        .and_then(|c| c.stdout.take())
        .expect("world stdout");
    let mut line = String::new();
    std::io::BufReader::new(stdout)
        .read_line(&mut line)
        .expect("read world stdout");
    assert_eq!(line.trim(), "ready");
    std::thread::sleep(Duration::from_millis(200)); // some rounds
    world_proc.kill(0);
    for i in 0..n {
        fleet.kill(i);
    }
    let before = shm_leftovers(&run, &opts).expect("list");
    assert!(!before.is_empty(), "a crashed run leaves files");
    let report = purge_run(&run, &opts).expect("purge");
    assert_eq!(report.cleanup.alive, 0, "{report:?}");
    assert_eq!(report.cleanup.dead, n + 1, "{report:?}");
    let after = shm_leftovers(&run, &opts).expect("list");
    assert!(after.is_empty(), "leftovers after purge: {after:?}");
}

/// Full queues and too many heard messages are never silent: world and agent in one process
/// (two nodes), the agent not reading while the world keeps publishing, and vice versa.
#[test]
fn overflow_truncation_and_loss_are_counted() {
    use swarm_ipc::AgentTransport;
    init_tracing();
    let run = RunId::generate();
    let opts = TransportOptions {
        max_heard: Some(2),
        ..TransportOptions::default()
    };
    let mut world = WorldTransport::create(&run, 1, opts.clone()).expect("world");
    let mut agent = AgentTransport::open(&run, 0, opts.clone()).expect("agent");
    world.wait_ready(READY).expect("ready");

    // truncation: 3 beacons + 1 forager into a capacity of 2
    let b = BeaconWire {
        w: [1.0, 2.0, 0.0, 0.0],
        v: [[0.0; 2]; 4],
    };
    let f = ForagerWire::new(1, false, [0.0; 2], [0.0; 2]);
    let out = world
        .send_frame(
            0,
            &DownlinkHeader::new(0, phase::BEACON_UPDATE),
            &[b, b, b],
            &[f],
        )
        .expect("send");
    assert_eq!(out.dropped_heard, 2);
    assert!(out.delivered);
    let frame = agent
        .wait_frame(Duration::from_secs(2))
        .expect("wait")
        .expect("frame");
    assert_eq!(frame.header.n_dropped, 2);
    assert_eq!((frame.beacons.len(), frame.foragers.len()), (2, 0));
    assert_eq!(world.stats().heard_dropped, 2);
    assert_eq!(world.stats().frames_truncated, 1);

    // downlink overflow: buffer of 2, the agent does not read; the 3rd frame is refused
    let h = DownlinkHeader::new(1, phase::FORAGER_ACT);
    let delivered: Vec<bool> = (0..3)
        .map(|_| {
            world
                .publish_to(0, &h, &[], &[])
                .expect("publish")
                .delivered
        })
        .collect();
    assert_eq!(delivered, [true, true, false]);
    assert_eq!(world.stats().frames_undelivered, 1);
    let mut frame = swarm_ipc::DownlinkFrame::default();
    for _ in 0..2 {
        assert!(agent.try_frame_into(&mut frame).expect("recv"));
    }
    assert!(!agent.try_frame_into(&mut frame).expect("recv"));
    world.publish_to(0, &h, &[], &[]).expect("publish");
    assert!(agent.try_frame_into(&mut frame).expect("recv"));
    assert_eq!(
        agent.stats().frames_lost,
        1,
        "the refused frame shows as a gap"
    );

    // uplink overflow: buffer of 4, the world does not read; the 5th uplink is refused
    let u = UplinkFrame::new(1, phase::FORAGER_ACT, swarm_ipc::kind::NONE);
    let sent: Vec<bool> = (0..5).map(|_| agent.send(&u).expect("send")).collect();
    assert_eq!(sent, [true, true, true, true, false]);
    assert_eq!(agent.stats().uplinks_undelivered, 1);
    for _ in 0..4 {
        assert!(world.try_recv_from(0).expect("recv").is_some());
    }
    assert!(world.try_recv_from(0).expect("recv").is_none());
    agent.send(&u).expect("send");
    assert!(world.try_recv_from(0).expect("recv").is_some());
    assert_eq!(
        world.stats().uplinks_lost,
        1,
        "the refused uplink shows as a gap"
    );

    // a wait with nothing queued times out, and counts it
    assert!(agent
        .wait_frame(Duration::from_millis(20))
        .expect("wait")
        .is_none());
    assert_eq!(agent.stats().wait_timeouts, 1);
    let mut hints = Vec::new();
    world
        .wait_any(Duration::from_millis(20), &mut hints)
        .expect("wait");
    let w = world
        .wait_any(Duration::from_millis(20), &mut hints)
        .expect("wait");
    assert!(w.timed_out);

    drop(agent);
    drop(world);
    assert!(shm_leftovers(&run, &opts).expect("list").is_empty());
}
