//! A robot whose tracked pose is stale takes no part in the radio: the gateway world marks
//! it off the air (and counts it) until a fresh pose comes, and the driver then treats it
//! as silent, unheard and still.

use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use swarm_controller::step::Snapshot;
use swarm_controller::Vec2;
use swarm_engine::world::{MotorFn, MotorReq, World};
use swarm_engine::InProcessHost;
use swarm_engine::Lockstep;
use swarm_engine::{geometry::Geometry, sim};
use swarm_hardware::gateway::GatewayWorld;
use swarm_hardware::lab::LabConfig;
use swarm_hardware::packet::{encode_in, Ack, PACKET_SIZE};
use swarm_hardware::pose::{self, PoseRecord};
use swarm_hardware::transport::{BaseStation, LinkError};
use swarm_tests::config;

/// A base station whose robots ack every transfer.
struct AckAll;
impl BaseStation for AckAll {
    fn exchange(&mut self, _out: &[u8; PACKET_SIZE]) -> Result<[u8; PACKET_SIZE], LinkError> {
        Ok(encode_in(&[Ack::Acked; 4]))
    }
}

fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn no_motor() -> impl FnMut(u64, &[MotorReq], &mut Vec<[f64; 2]>) {
    |_, r, o| {
        o.clear();
        o.resize(r.len(), [0.0, 0.0]);
    }
}

/// A tracker that stops reporting robot 2 after a while, then reports it again: the robot
/// goes off the air once its pose is `lab.pose_timeout_s` old (counted at every refresh)
/// and is back with the next pose; robot 1 stays on the air.
#[test]
fn a_robot_with_a_stale_pose_is_off_the_radio_until_it_is_tracked_again() {
    let port = free_udp_port();
    let sets = [
        "swarm.agents=2",
        "lab.addresses=[1, 2]",
        &format!("lab.pose_listen=\"127.0.0.1:{port}\""),
        "lab.pose_timeout_s=0.1",
        "lab.time_scale=1",
    ];
    let cfg = config("lab-elisa3", &sets);
    let lab = LabConfig::of(&cfg, "lab-elisa3.toml").unwrap();
    let track_2 = Arc::new(AtomicBool::new(true));
    let done = Arc::new(AtomicBool::new(false));
    let tracker = {
        let (track_2, done) = (track_2.clone(), done.clone());
        std::thread::spawn(move || {
            let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
            let rec = |id, x| PoseRecord {
                id,
                x,
                y: 0.0,
                theta: 0.0,
            };
            while !done.load(Ordering::SeqCst) {
                let mut recs = vec![rec(1, -1.0)];
                if track_2.load(Ordering::SeqCst) {
                    recs.push(rec(2, -0.9));
                }
                let _ = sock.send_to(&pose::encode(0.0, &recs), ("127.0.0.1", port));
                std::thread::sleep(Duration::from_millis(5));
            }
        })
    };
    let mut w = GatewayWorld::start(
        &cfg,
        &lab,
        Box::new(AckAll),
        Arc::new(AtomicBool::new(false)),
    )
    .unwrap();
    w.set_self_paced(false);
    w.set_active(0, true);
    w.set_active(1, true);
    let dt = cfg.elisa3.physics_dt;
    let mut motor = no_motor();
    w.move_foragers(&[], dt, &mut motor);
    assert!(w.on_air(0) && w.on_air(1));
    assert_eq!(w.counters().stale_pose_off_air, 0);

    track_2.store(false, Ordering::SeqCst);
    std::thread::sleep(Duration::from_millis(400));
    w.move_foragers(&[], dt, &mut motor);
    assert!(w.on_air(0), "robot 1 is tracked");
    assert!(!w.on_air(1), "robot 2's pose is 0.4 s old (timeout 0.1 s)");
    w.move_foragers(&[], dt, &mut motor);
    assert_eq!(w.counters().stale_pose_off_air, 2, "one per refresh");
    assert!(
        w.counters().stale_pose_ticks >= 2,
        "and its motor ticks skipped"
    );

    track_2.store(true, Ordering::SeqCst);
    std::thread::sleep(Duration::from_millis(100));
    w.move_foragers(&[], dt, &mut motor);
    assert!(w.on_air(1), "tracked again");
    done.store(true, Ordering::SeqCst);
    tracker.join().unwrap();
    w.shutdown();
}

/// A world that keeps one robot off the air (as the gateway does with a stale pose).
struct OffAir {
    inner: Box<dyn World>,
    off: usize,
}

impl World for OffAir {
    fn geometry(&self) -> &Geometry {
        self.inner.geometry()
    }
    fn len(&self) -> usize {
        self.inner.len()
    }
    fn position(&self, i: usize) -> Vec2 {
        self.inner.position(i)
    }
    fn compass(&self, i: usize) -> f64 {
        self.inner.compass(i)
    }
    fn move_foragers(&mut self, moves: &[(u32, Vec2)], tau: f64, motor: &mut MotorFn) {
        self.inner.move_foragers(moves, tau, motor)
    }
    fn move_beacon(&mut self, i: usize, velocity: Vec2, tau: f64) -> bool {
        self.inner.move_beacon(i, velocity, tau)
    }
    fn set_active(&mut self, i: usize, active: bool) {
        self.inner.set_active(i, active)
    }
    fn on_air(&self, i: usize) -> bool {
        i != self.off
    }
}

fn run_with_off_air(off: usize, steps: u64) -> Lockstep {
    let cfg = config(
        "symmetric",
        &["swarm.agents=10", "swarm.release_per_step=10"],
    );
    let (world, agents) = sim::build_start(&cfg).unwrap();
    let snaps = agents.iter().map(Snapshot::of).collect();
    let mut host = InProcessHost::new(&cfg, agents);
    let mut ls = Lockstep::new(&cfg, Box::new(OffAir { inner: world, off }), snaps, 0);
    for _ in 0..steps {
        ls.step(&mut host);
    }
    ls
}

/// In the lockstep driver an off-air robot is silent, unheard and still: the beacon
/// (agent 0) is never asked to update (its weights stay as they started, where the same
/// beacon on the air updates them), and an off-air forager never moves.
#[test]
fn an_off_air_robot_is_silent_unheard_and_still_in_lockstep() {
    let start = run_with_off_air(usize::MAX, 0);
    let ls = run_with_off_air(0, 30);
    assert_eq!(
        ls.rs.snaps[0], start.rs.snaps[0],
        "the off-air beacon changed"
    );
    // with the beacon on the air the same run has foragers that heard it and moved on
    let on = run_with_off_air(usize::MAX, 30);
    assert_ne!(
        on.rs.snaps[0], start.rs.snaps[0],
        "the on-air beacon never updated"
    );
    let ls = run_with_off_air(3, 30);
    assert_eq!(
        ls.world.position(3),
        start.world.position(3),
        "the off-air forager moved"
    );
    assert_ne!(on.world.position(3), start.world.position(3));
}
