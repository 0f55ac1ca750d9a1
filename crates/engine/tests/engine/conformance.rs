//! docs/spec.md §3, rule by rule: a recording host drives [`Lockstep`] (the agents are the
//! in-process controllers; the host records every request the world sends) and each test
//! checks one rule of the lockstep protocol.

use swarm_controller::step::Snapshot;
use swarm_controller::{
    Agent, BeaconAction, BeaconMsg, ControllerParams, ForagerAction, ForagerMsg,
};
use swarm_controller::{Foraging, State, Trip, Vec2};
use swarm_engine::config::{workspace_configs_dir, Config, CrashConfig, CrashRole};
use swarm_engine::sim;
use swarm_engine::world::ParticleWorld;
use swarm_engine::InProcessHost;
use swarm_engine::Liveness;
use swarm_engine::Lockstep;
use swarm_engine::RunState;
use swarm_engine::{AgentHost, BeaconRound, ForagerReq, Heard, HostEvent, Reply};

/// One request round the world sent.
#[derive(Clone, Debug, PartialEq)]
enum Call {
    /// Phase B: (forager id, beacons heard).
    Foragers(u64, Vec<(u32, usize)>),
    /// Phase C: movers' post-move reports, and (beacon id, foragers heard, beacons heard).
    Beacons(u64, Vec<u32>, Vec<(u32, usize, usize)>),
}

/// The in-process agents, with every request recorded.
struct Recorder {
    inner: InProcessHost,
    calls: Vec<Call>,
}

impl AgentHost for Recorder {
    fn forager_round(
        &mut self,
        step: u64,
        reqs: &[ForagerReq],
        heard: Heard<'_, BeaconMsg>,
        out: &mut Vec<Reply<ForagerAction>>,
    ) {
        let ids = reqs
            .iter()
            .map(|r| (r.id, (r.heard.1 - r.heard.0) as usize))
            .collect();
        self.calls.push(Call::Foragers(step, ids));
        self.inner.forager_round(step, reqs, heard, out);
    }
    fn beacon_round(
        &mut self,
        step: u64,
        round: BeaconRound<'_>,
        post_out: &mut Vec<Reply<Option<Trip>>>,
        out: &mut Vec<Reply<BeaconAction>>,
    ) {
        let BeaconRound { post, reqs, .. } = round;
        let b = reqs
            .iter()
            .map(|r| {
                (
                    r.id,
                    (r.foragers.1 - r.foragers.0) as usize,
                    (r.beacons.1 - r.beacons.0) as usize,
                )
            })
            .collect();
        self.calls
            .push(Call::Beacons(step, post.iter().map(|r| r.id).collect(), b));
        self.inner.beacon_round(step, round, post_out, out);
    }
    fn crash(&mut self, id: u32) {
        self.inner.crash(id)
    }
    fn respawn(&mut self, id: u32, compass: f64) -> bool {
        self.inner.respawn(id, compass)
    }
}

fn config(sets: &[&str]) -> Config {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Config::load(&workspace_configs_dir().join("no-obstacle.toml"), &sets).unwrap()
}

/// A lockstep run of `cfg` with the agents at `pos` (headings 0), recorded.
fn placed(cfg: &Config, pos: &[(f64, f64)]) -> (Lockstep, Recorder) {
    let pos: Vec<Vec2> = pos.iter().map(|&(x, y)| Vec2::new(x, y)).collect();
    let n = pos.len();
    let world = ParticleWorld::new(cfg.geometry(), pos, vec![0.0; n]);
    let agents = sim::initial_agents(cfg, &vec![0.0; n]);
    let snaps = agents.iter().map(Snapshot::of).collect();
    let ls = Lockstep::new(cfg, Box::new(world), snaps, 0);
    let host = Recorder {
        inner: InProcessHost::new(cfg, agents),
        calls: Vec::new(),
    };
    (ls, host)
}

fn foragers_of(c: &Call) -> Vec<u32> {
    match c {
        Call::Foragers(_, f) => f.iter().map(|x| x.0).collect(),
        _ => panic!("not a forager round: {c:?}"),
    }
}

fn beacons_of(c: &Call) -> Vec<u32> {
    match c {
        Call::Beacons(_, _, b) => b.iter().map(|x| x.0).collect(),
        _ => panic!("not a beacon round: {c:?}"),
    }
}

#[test]
fn every_step_runs_phase_b_then_phase_c_in_order() {
    let cfg = config(&["swarm.agents=5", "run.duration=4"]);
    let (mut ls, mut host) = placed(
        &cfg,
        &[
            (-1.0, 0.0),
            (-1.1, 0.0),
            (-0.9, 0.0),
            (-1.0, 0.1),
            (-1.0, -0.1),
        ],
    );
    ls.run(&mut host, |_| {});
    let order: Vec<(char, u64)> = host
        .calls
        .iter()
        .map(|c| match c {
            Call::Foragers(k, _) => ('B', *k),
            Call::Beacons(k, _, _) => ('C', *k),
        })
        .collect();
    let expected: Vec<(char, u64)> = (0..4).flat_map(|k| [('B', k), ('C', k)]).collect();
    assert_eq!(order, expected);
}

#[test]
fn two_foragers_that_hear_no_beacon_both_become_beacons_in_the_same_step() {
    // R9: agent 0 (the beacon) is out of range of 1 and 2, which are within δ of each other
    let cfg = config(&[
        "swarm.agents=3",
        "run.duration=1",
        "swarm.release_per_step=10",
    ]);
    let (mut ls, mut host) = placed(&cfg, &[(-1.0, 0.0), (0.5, 0.0), (0.6, 0.0)]);
    ls.step(&mut host);
    assert_eq!(ls.rs.snaps[1].state, State::Beacon);
    assert_eq!(ls.rs.snaps[2].state, State::Beacon);
}

#[test]
fn a_forager_that_becomes_a_beacon_skips_phase_c_of_that_step() {
    let cfg = config(&[
        "swarm.agents=2",
        "run.duration=2",
        "swarm.release_per_step=10",
    ]);
    let (mut ls, mut host) = placed(&cfg, &[(-1.0, 0.0), (0.5, 0.0)]);
    ls.run(&mut host, |_| {});
    assert_eq!(foragers_of(&host.calls[0]), vec![1]);
    assert_eq!(
        beacons_of(&host.calls[1]),
        vec![0],
        "step 0: only the old beacon"
    );
    assert_eq!(
        beacons_of(&host.calls[3]),
        vec![0, 1],
        "step 1: both beacons"
    );
}

#[test]
fn n_buf_limits_only_the_forager_messages_a_beacon_hears_in_phase_c() {
    let cfg = config(&[
        "swarm.agents=6",
        "run.duration=1",
        "swarm.release_per_step=10",
        "radio.n_buf=2",
    ]);
    let b = (-1.0, 0.0);
    let fs = [
        (-1.1, 0.0),
        (-0.9, 0.0),
        (-1.0, 0.1),
        (-1.0, -0.1),
        (-1.05, 0.05),
    ];
    let mut pos = vec![b];
    pos.extend(fs);
    let (mut ls, mut host) = placed(&cfg, &pos);
    ls.step(&mut host);
    let Call::Foragers(_, heard) = &host.calls[0] else {
        panic!()
    };
    assert!(heard.iter().all(|&(_, n)| n == 1), "phase B is not limited");
    let Call::Beacons(_, _, b) = &host.calls[1] else {
        panic!()
    };
    assert_eq!(b, &vec![(0, 2, 0)]);
    assert_eq!(ls.rs.counters.buffer_dropped, 3);
}

fn crash(agents: Vec<u32>, at: f64, respawn_after: Option<f64>) -> CrashConfig {
    CrashConfig {
        at,
        agents,
        count: None,
        role: CrashRole::Any,
        respawn_after,
    }
}

#[test]
fn a_crashed_beacon_is_heard_by_nobody_from_the_next_step() {
    let mut cfg = config(&[
        "swarm.agents=3",
        "run.duration=4",
        "swarm.release_per_step=10",
    ]);
    cfg.failures.crash.push(crash(vec![0], 2.0, None));
    cfg.validate("test").unwrap();
    let (mut ls, mut host) = placed(&cfg, &[(-1.0, 0.0), (-1.1, 0.0), (-0.9, 0.0)]);
    ls.run(&mut host, |_| {});
    let heard = |c: &Call| match c {
        Call::Foragers(_, f) => f.iter().map(|x| x.1).sum::<usize>(),
        _ => panic!(),
    };
    assert!(heard(&host.calls[2]) > 0, "step 1: the beacon is heard");
    for c in host.calls.iter().skip(4).step_by(2) {
        assert!(!foragers_of(c).contains(&0));
        // the foragers may have become beacons themselves; nobody hears agent 0
        if let Call::Foragers(k, f) = c {
            assert!(f.iter().all(|&(_, n)| n == 0), "step {k}: {f:?}");
        }
    }
    for c in host.calls.iter().skip(5).step_by(2) {
        assert!(!beacons_of(c).contains(&0), "a dead beacon gets no phase C");
    }
    assert_eq!(ls.rs.liveness(0), Liveness::Dead { respawn_at: None });
    assert_eq!(ls.rs.counters.dead_agents, 1);
    assert_eq!(ls.rs.counters.missed_deadlines, 0);
}

#[test]
fn a_crashed_forager_drops_out_of_the_forager_count_from_its_step() {
    let mut cfg = config(&[
        "swarm.agents=4",
        "run.duration=3",
        "swarm.release_per_step=10",
    ]);
    cfg.failures.crash.push(crash(vec![2], 2.0, None));
    cfg.validate("test").unwrap();
    let (mut ls, mut host) = placed(&cfg, &[(-1.0, 0.0), (-1.1, 0.0), (-0.9, 0.0), (-1.0, 0.1)]);
    let at_crash = ls.world.position(2);
    ls.run(&mut host, |_| {});
    assert_eq!(ls.rs.foragers_per_step, [3, 3, 2]);
    let p = ls.world.position(2);
    assert_ne!(p, at_crash, "it moved before the crash");
    for c in host.calls.iter().skip(4).step_by(2) {
        assert!(!foragers_of(c).contains(&2));
    }
}

#[test]
fn a_respawned_agent_starts_fresh_where_its_body_stopped() {
    let mut cfg = config(&[
        "swarm.agents=3",
        "run.duration=6",
        "swarm.release_per_step=10",
    ]);
    cfg.failures.crash.push(crash(vec![1], 1.0, Some(2.0)));
    cfg.validate("test").unwrap();
    let (mut ls, mut host) = placed(&cfg, &[(-1.0, 0.0), (-1.1, 0.0), (-0.9, 0.0)]);
    for _ in 0..2 {
        ls.step(&mut host);
    }
    let body = ls.world.position(1);
    ls.step(&mut host);
    assert_eq!(ls.world.position(1), body, "a dead body does not move");
    ls.step(&mut host); // step 3: respawned at its start
    assert_eq!(ls.rs.liveness(1), Liveness::Alive);
    assert_eq!(ls.rs.counters.respawned_agents, 1);
    assert!(foragers_of(&host.calls[6]).contains(&1));
}

#[test]
fn a_trip_claimed_by_a_beacon_is_rejected() {
    let cfg = config(&["swarm.agents=2"]);
    let snaps = vec![
        Snapshot::of(&Agent::new(1, 0, State::Beacon, 0.0)),
        Snapshot::of(&Agent::new(1, 1, State::Forager(Foraging::F1), 0.0)),
    ];
    let mut rs = RunState::new(&cfg, snaps, 0);
    let trip = Trip {
        from: Foraging::F2,
        to: Foraging::F1,
    };
    rs.claim_trip(0, 1.0, State::Beacon, trip);
    assert!(rs.trips.is_empty());
    assert_eq!(rs.counters.rejected_messages, 1);
    // a forager in F1 cannot make an F2→F1 trip either
    rs.claim_trip(1, 1.0, State::Forager(Foraging::F1), trip);
    assert!(rs.trips.is_empty());
    rs.claim_trip(1, 1.0, State::Forager(Foraging::F2), trip);
    assert_eq!(rs.trips.len(), 1);
}

#[test]
fn a_stalled_agent_is_not_waited_for_and_is_taken_back_when_it_answers() {
    let cfg = config(&[
        "swarm.agents=3",
        "run.duration=4",
        "swarm.release_per_step=10",
    ]);
    let (mut ls, mut host) = placed(&cfg, &[(-1.0, 0.0), (-1.1, 0.0), (-0.9, 0.0)]);
    ls.step(&mut host);
    ls.rs.apply(2, HostEvent::Stalled, &mut *ls.world);
    ls.step(&mut host);
    assert!(!foragers_of(&host.calls[2]).contains(&2));
    assert_eq!(ls.rs.foragers_per_step[1], 1);
    ls.rs.apply(2, HostEvent::Returned, &mut *ls.world);
    ls.step(&mut host);
    assert!(foragers_of(&host.calls[4]).contains(&2));
    let c = ls.rs.counters;
    assert_eq!(
        (c.dead_agents, c.revived_agents, c.missed_deadlines),
        (1, 1, 0)
    );
}

fn beacon_with(w: [f64; 2]) -> Agent {
    // a beacon's memory is built by hearing foragers; start from a fresh beacon and feed it
    let p = ControllerParams {
        rho_w: 1.0,
        ..Default::default()
    };
    let mut a = Agent::new(1, 0, State::Beacon, 0.0);
    let m = |s, d| ForagerMsg {
        state: s,
        delta: d,
        v: Vec2::new(0.1, 0.0),
        in_region: false,
    };
    a.beacon_update(
        &p,
        // Δ is [own leg, next leg]
        &[m(Foraging::F1, [w[0], 0.0]), m(Foraging::F2, [w[1], 0.0])],
        &[],
    );
    assert_eq!(a.weights()[..2], w);
    a
}

/// Two beacons that hear each other, each hearing a forager that lowers its weights.
fn outranking(wa: [f64; 2], wb: [f64; 2]) -> (bool, bool) {
    let p = ControllerParams {
        rho_w: 0.5,
        switching: true,
        moving_beacons: true,
        ..Default::default()
    };
    let (mut a, mut b) = (beacon_with(wa), beacon_with(wb));
    let (ma, mb) = (a.beacon_broadcast().unwrap(), b.beacon_broadcast().unwrap());
    let low = ForagerMsg {
        state: Foraging::F1,
        delta: [0.0, 0.0],
        v: Vec2::new(0.1, 0.0),
        in_region: false,
    };
    let la = a.beacon_update(&p, &[low], &[mb]).unwrap();
    let lb = b.beacon_update(&p, &[low], &[ma]).unwrap();
    (la.became_forager.is_some(), lb.became_forager.is_some())
}

#[test]
fn of_two_beacons_that_hear_each_other_only_the_smaller_leaves() {
    // before the fix each compared its lowered sum with the other's broadcast: both left
    assert_eq!(outranking([0.3, 0.3], [0.25, 0.25]), (false, true));
    assert_eq!(outranking([0.25, 0.25], [0.3, 0.3]), (true, false));
}

#[test]
fn two_beacons_with_equal_sums_both_stay() {
    assert_eq!(outranking([0.25, 0.25], [0.125, 0.375]), (false, false));
}

/// One lockstep step of two beacons with equal weights within δ of each other (moving
/// beacons, 5.9 noise σ_ω = 0.5, run seed `seed`): which of them left (became a forager).
fn noisy_pair_step(seed: u64) -> (bool, bool) {
    let cfg = config(&[
        "swarm.agents=2",
        "run.duration=1",
        "swarm.release_per_step=10",
        "controller.switching=true",
        "controller.moving_beacons=true",
        "radio.sigma_w=0.5",
        &format!("run.seed={seed}"),
    ]);
    let agents = vec![beacon_with([0.25, 0.25]), beacon_with([0.25, 0.25])];
    let snaps = agents.iter().map(Snapshot::of).collect();
    let pos = vec![Vec2::new(-1.0, 0.0), Vec2::new(-0.9, 0.0)];
    let world = ParticleWorld::new(cfg.geometry(), pos, vec![0.0; 2]);
    let mut ls = Lockstep::new(&cfg, Box::new(world), snaps, 0);
    let mut host = InProcessHost::new(&cfg, agents);
    ls.step(&mut host);
    let left = |i: usize| !ls.rs.snaps[i].state.is_beacon();
    (left(0), left(1))
}

#[test]
fn with_radio_noise_of_two_beacons_that_hear_each_other_at_most_one_leaves() {
    // 3.16 with 5.9 noise: each beacon compares the other's noisy on-air sum with its own
    // on-air sum (as the others heard it), never with its exact one; with the exact one
    // both leave whenever each heard the other larger (about a quarter of these seeds)
    let outcomes: Vec<(bool, bool)> = (1..=40).map(noisy_pair_step).collect();
    assert!(
        outcomes.iter().all(|&(a, b)| !(a && b)),
        "both left: {outcomes:?}"
    );
    // and the rule still acts: the one heard smaller leaves in some runs
    assert!(outcomes.iter().any(|&(a, b)| a != b), "{outcomes:?}");
}

/// Trips and final snapshots of a short run of 600 agents with the world's parallel
/// threshold lowered to 32, on `threads` threads.
fn run_on(threads: usize, parallel_from: usize) -> (Vec<(u32, u64)>, Vec<Snapshot>) {
    let cfg = config(&[
        "swarm.agents=600",
        "run.duration=30",
        "swarm.release_per_step=50",
        "radio.n_buf=3",
        "radio.sigma_w=0.1",
    ]);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let (world, agents) = sim::build_start(&cfg).unwrap();
        let snaps = agents.iter().map(Snapshot::of).collect();
        let mut host = InProcessHost::new(&cfg, agents);
        let mut ls = Lockstep::new(&cfg, world, snaps, 0);
        ls.parallel_from = parallel_from;
        ls.run(&mut host, |_| {});
        let trips = ls
            .rs
            .trips
            .iter()
            .map(|t| (t.agent, t.time_s.to_bits()))
            .collect();
        (trips, ls.rs.snaps.clone())
    })
}

#[test]
fn a_run_is_the_same_on_one_two_and_four_threads() {
    let serial = run_on(1, usize::MAX);
    assert!(!serial.0.is_empty() || serial.1.iter().any(|s| s.state.is_beacon()));
    for threads in [1, 2, 4] {
        assert_eq!(run_on(threads, 32), serial, "{threads} threads");
    }
}

/// The in-process agents answering only through rounds of requests (as every host but the
/// in-process one does): they do not lend themselves to the driver's loops.
struct Rounds(InProcessHost);

impl AgentHost for Rounds {
    fn forager_round(
        &mut self,
        step: u64,
        reqs: &[ForagerReq],
        heard: Heard<'_, BeaconMsg>,
        out: &mut Vec<Reply<ForagerAction>>,
    ) {
        self.0.forager_round(step, reqs, heard, out)
    }
    fn beacon_round(
        &mut self,
        step: u64,
        round: BeaconRound<'_>,
        post_out: &mut Vec<Reply<Option<Trip>>>,
        out: &mut Vec<Reply<BeaconAction>>,
    ) {
        self.0.beacon_round(step, round, post_out, out)
    }
    fn set_disabled(&mut self, id: u32, disabled: bool) {
        self.0.set_disabled(id, disabled)
    }
    fn crash(&mut self, id: u32) {
        self.0.crash(id)
    }
    fn respawn(&mut self, id: u32, compass: f64) -> bool {
        self.0.respawn(id, compass)
    }
}

/// Everything a run decided, bit for bit: trips, |F(k)|, final snapshots, counters, messages.
fn outcome(ls: &Lockstep) -> String {
    let trips: Vec<_> = ls
        .rs
        .trips
        .iter()
        .map(|t| (t.agent, t.time_s.to_bits(), t.from, t.to))
        .collect();
    let snaps: Vec<_> = ls
        .rs
        .snaps
        .iter()
        .map(|s| {
            let w: Vec<u64> = s.w.iter().map(|x| x.to_bits()).collect();
            let v: Vec<(u64, u64)> = s.v.iter().map(|x| (x.x.to_bits(), x.y.to_bits())).collect();
            (s.state, s.heading.to_bits(), w, v)
        })
        .collect();
    format!(
        "{trips:?}\n{:?}\n{snaps:?}\n{:?}\n{:?}",
        ls.rs.foragers_per_step, ls.rs.counters, ls.rs.messages
    )
}

#[test]
fn agents_called_inside_the_phases_give_the_same_run_as_rounds_of_requests() {
    let variants: [&[&str]; 4] = [
        &[],
        &["radio.n_buf=3", "radio.sigma_w=0.1", "radio.sigma_v=0.2"],
        &[
            "controller.switching=true",
            "controller.moving_beacons=true",
            "controller.double_update=\"mirrored\"",
        ],
        &[
            "failures.n_off=5",
            "failures.tau_off=10.0",
            "failures.crash=[{at=20.0,count=5,respawn_after=10.0},{at=30.0,count=3,role=\"beacon\"}]",
        ],
    ];
    for sets in variants {
        let mut sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        sets.extend(
            [
                "swarm.agents=300",
                "swarm.release_per_step=300",
                "run.duration=120",
            ]
            .map(String::from),
        );
        let cfg = Config::load(&workspace_configs_dir().join("symmetric.toml"), &sets).unwrap();
        let run = |local: bool, parallel_from: usize| {
            let (world, agents) = sim::build_start(&cfg).unwrap();
            let snaps = agents.iter().map(Snapshot::of).collect();
            let mut ls = Lockstep::new(&cfg, world, snaps, 0);
            ls.parallel_from = parallel_from;
            let inner = InProcessHost::new(&cfg, agents);
            if local {
                ls.run(&mut { inner }, |_| {});
            } else {
                ls.run(&mut Rounds(inner), |_| {});
            }
            assert!(ls.rs.trips.len() > 3, "{sets:?}: the run makes trips");
            outcome(&ls)
        };
        let rounds = run(false, usize::MAX);
        assert_eq!(run(true, usize::MAX), rounds, "{sets:?}");
        assert_eq!(run(true, 32), rounds, "{sets:?}, in chunks");
        assert_eq!(run(false, 32), rounds, "{sets:?}, rounds in chunks");
    }
}

#[test]
fn a_bad_crash_entry_is_refused_naming_its_key() {
    let mut cfg = config(&["swarm.agents=5"]);
    cfg.failures.crash.push(crash(vec![7], 1.0, None));
    let e = cfg.validate("x.toml").unwrap_err();
    assert_eq!(e.key, "failures.crash[0].agents");
    cfg.failures.crash[0] = crash(vec![1], 1.0, Some(f64::INFINITY));
    let e = cfg.validate("x.toml").unwrap_err();
    assert_eq!(e.key, "failures.crash[0].respawn_after");
    cfg.failures.crash[0] = CrashConfig {
        count: Some(2),
        ..crash(vec![1], 1.0, None)
    };
    let e = cfg.validate("x.toml").unwrap_err();
    assert_eq!(e.key, "failures.crash[0].count");
}
