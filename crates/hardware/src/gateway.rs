//! The gateway world: a [`World`] whose bodies are real (or emulated) Elisa-3 robots.
//!
//! * **Who is where**: the tracker's pose stream ([`crate::pose`]), received on a thread;
//!   positions drive the radio (range δ), regions and the agents' compass (the tracked
//!   heading — the Elisa-3 has no compass).
//! * **What each sensor reads**: the IR proximity values of the ack payloads (types 3, 4).
//! * **What moves**: every physics tick (`elisa3.physics_dt` of simulated time, paced on wall
//!   time / `lab.time_scale`) each released, enabled robot with a fresh pose gets a motor
//!   round through the agent host (its own motor loop answers wheel speeds), and the
//!   base-station thread sends the speeds: four robots per 4 ms packet, cycling the roster.
//!   The lockstep driver asks for τ of ticks (the world paces them); the realtime driver
//!   ticks the world itself on wall time, one tick per call (`set_self_paced(false)`).
//! * **Stale poses**: a robot whose pose was stale at the last refresh is off the air
//!   ([`World::on_air`]): the drivers treat it as silent, unheard and still; counted.
//!
//! Safety, all in the base-station thread so it holds whatever the driver does: a robot is
//! sent a stop when it is not active, its command is older than `lab.command_timeout_s`, its
//! pose is stale, or its agent process is gone (checked for the four robots of every packet,
//! so within one cycle); when the world is dropped (normal end, a signal, an error) every
//! robot is sent stops for two whole cycles before the thread exits.

use crate::lab::LabConfig;
use crate::packet::{
    decode_in, encode_out, Ack, RobotCommand, Slot, BLOCK_SENSORS, ROBOTS_PER_PACKET,
};
use crate::pose::{self, PoseRecord};
use crate::transport::{BaseStation, LinkError};
use serde::Serialize;
use std::collections::BTreeMap;
use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use swarm_controller::Vec2;
use swarm_engine::config::Config;
use swarm_engine::geometry::Geometry;
use swarm_engine::world::{MotorFn, MotorReq, World};

/// What the gateway counted (written to `gateway.json`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct GatewayCounters {
    /// OUT packets exchanged with the base station.
    pub packets: u64,
    /// Robot slots sent (four per packet at most).
    pub slots: u64,
    /// Slots the base station reported failed (status 2: the radio lost it).
    pub slots_failed: u64,
    /// Slots sent without an ack (status 0 / 1).
    pub slots_no_ack: u64,
    /// Exchanges that failed on the link itself.
    pub link_errors: u64,
    /// Slots that carried a stop because the command was older than the timeout.
    pub stale_commands: u64,
    /// Slots that carried a stop because the robot's agent process is gone.
    pub dead_agent_stops: u64,
    /// Robot motor ticks skipped because its pose was stale (robot stopped, agent not asked).
    pub stale_pose_ticks: u64,
    /// Active robots found off the radio at a pose refresh (once per step in lockstep, per
    /// tick in realtime) because their pose was stale: silent, unheard and still until a
    /// fresh pose comes.
    pub stale_pose_off_air: u64,
    /// Pose datagrams accepted.
    pub pose_datagrams: u64,
    /// Pose datagrams rejected (malformed).
    pub pose_rejected: u64,
    /// Pose records for an id not on the roster.
    pub pose_unknown: u64,
    /// Motor ticks run.
    pub motor_ticks: u64,
    /// Motor ticks that started more than one tick period late.
    pub late_ticks: u64,
    /// Stop packets sent at shutdown.
    pub shutdown_packets: u64,
}

/// Why the gateway world could not start.
#[derive(Debug, thiserror::Error)]
pub enum GatewayError {
    /// The pose stream's UDP socket could not be bound.
    #[error("binding the pose stream socket {addr}: {source}")]
    PoseSocket {
        /// The address it was bound to.
        addr: String,
        /// The bind error.
        source: std::io::Error,
    },
    /// Some robots had no tracked pose within the wait.
    #[error("no tracked pose within {seconds} s for the robots at addresses {missing:?}")]
    NoPose {
        /// How long it waited (s, `lab.wait_poses_s`).
        seconds: f64,
        /// The radio addresses of the robots without a pose.
        missing: Vec<u16>,
    },
    /// The base-station link failed.
    #[error(transparent)]
    Link(#[from] LinkError),
}

#[derive(Clone, Copy, Debug)]
struct Robot {
    address: u16,
    command: RobotCommand,
    command_at: Option<Instant>,
    active: bool,
    pose: Option<(Vec2, f64, Instant)>,
    ir_raw: [u16; 8],
    last_ack: Option<Instant>,
}

struct Shared {
    robots: Mutex<Vec<Robot>>,
    counters: Mutex<GatewayCounters>,
    /// Agent process ids (a gone process stops its robot).
    pids: Mutex<Vec<Option<u32>>>,
    /// The orchestrator's notices that agents' processes ended `(slot, generation)`: the
    /// only word of an agent on another host (`--hosts`), whose pid means nothing here.
    deaths: Mutex<Option<std::sync::mpsc::Receiver<(u32, u32)>>>,
    /// Agents whose process ended by a notice: their robots stay stopped, as a gone pid's.
    gone: Mutex<Vec<bool>>,
    stop: AtomicBool,
    /// The process's interrupt flag (a signal): the base-station thread starts its shutdown
    /// stops at once, whatever the driver is waiting for.
    interrupt: Arc<AtomicBool>,
    /// Set once the base-station thread has sent its shutdown stops.
    stopped: AtomicBool,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Is process `pid` still running (not gone, not a zombie)?
pub fn process_alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(s) => match s.rfind(')') {
            Some(k) => !matches!(s[k + 1..].trim_start().chars().next(), Some('Z' | 'X')),
            None => true,
        },
        Err(_) => false,
    }
}

/// The counters and the shutdown of a [`GatewayWorld`] owned by a driver.
#[derive(Clone)]
pub struct GatewayHandle {
    shared: Arc<Shared>,
}

impl GatewayHandle {
    /// The gateway's counters so far.
    pub fn counters(&self) -> GatewayCounters {
        *lock(&self.shared.counters)
    }

    /// The agent processes' ids (index = agent id); a gone process has its robot stopped.
    pub fn set_pids(&self, pids: &[Option<u32>]) {
        let mut p = lock(&self.shared.pids);
        for (i, &pid) in pids.iter().enumerate().take(p.len()) {
            p[i] = pid;
        }
    }

    /// The orchestrator's death notices `(slot, generation)`: an agent's robot is stopped
    /// within one base-station cycle of its notice, as of a process seen gone here (the
    /// only way for agents on other hosts).
    pub fn watch_deaths(&self, notices: std::sync::mpsc::Receiver<(u32, u32)>) {
        *lock(&self.shared.deaths) = Some(notices);
    }

    /// Send every robot stops (two whole roster cycles); true once they are sent, false if
    /// `timeout` passed first.
    pub fn stop_and_wait(&self, timeout: Duration) -> bool {
        self.shared.stop.store(true, Ordering::SeqCst);
        let t0 = Instant::now();
        while !self.shared.stopped.load(Ordering::SeqCst) {
            if t0.elapsed() > timeout {
                return false;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        true
    }
}

/// The gateway world (see the module docs).
pub struct GatewayWorld {
    geo: Geometry,
    lab: LabConfig,
    shared: Arc<Shared>,
    pos: Vec<Vec2>,
    heading: Vec<f64>,
    /// Robots whose pose was stale at the last refresh: off the radio.
    off_air: Vec<bool>,
    physics_dt: f64,
    /// Phase B paces its motor ticks on wall time (lockstep); off when a driver ticks the
    /// world on wall time itself (realtime).
    self_paced: bool,
    tick: u64,
    next_tick: Option<Instant>,
    reqs: Vec<MotorReq>,
    wheels: Vec<[f64; 2]>,
    /// Set from outside (a signal): motor rounds end early.
    interrupt: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl GatewayWorld {
    /// Start the pose receiver and the base-station thread over `link`, wait for a first
    /// pose of every robot, and return the world (every robot inactive and stopped).
    pub fn start(
        cfg: &Config,
        lab: &LabConfig,
        link: Box<dyn BaseStation>,
        interrupt: Arc<AtomicBool>,
    ) -> Result<GatewayWorld, GatewayError> {
        let n = lab.addresses.len();
        let robots = lab
            .addresses
            .iter()
            .map(|&address| Robot {
                address,
                command: RobotCommand::STOP,
                command_at: None,
                active: false,
                pose: None,
                ir_raw: [0; 8],
                last_ack: None,
            })
            .collect();
        let shared = Arc::new(Shared {
            robots: Mutex::new(robots),
            counters: Mutex::new(GatewayCounters::default()),
            pids: Mutex::new(vec![None; n]),
            deaths: Mutex::new(None),
            gone: Mutex::new(vec![false; n]),
            stop: AtomicBool::new(false),
            interrupt: interrupt.clone(),
            stopped: AtomicBool::new(false),
        });
        let sock =
            UdpSocket::bind(&lab.pose_listen).map_err(|source| GatewayError::PoseSocket {
                addr: lab.pose_listen.clone(),
                source,
            })?;
        sock.set_read_timeout(Some(Duration::from_millis(50)))
            .map_err(|source| GatewayError::PoseSocket {
                addr: lab.pose_listen.clone(),
                source,
            })?;
        let index: BTreeMap<u32, usize> = lab
            .addresses
            .iter()
            .enumerate()
            .map(|(i, &a)| (a as u32, i))
            .collect();
        let mut threads = Vec::new();
        {
            let shared = shared.clone();
            threads.push(std::thread::spawn(move || pose_loop(sock, index, &shared)));
        }
        {
            let shared = shared.clone();
            let lab = lab.clone();
            threads.push(std::thread::spawn(move || {
                base_station_loop(link, &lab, &shared)
            }));
        }
        let mut w = GatewayWorld {
            geo: cfg.geometry(),
            lab: lab.clone(),
            shared,
            pos: vec![Vec2::zeros(); n],
            heading: vec![0.0; n],
            off_air: vec![false; n],
            physics_dt: cfg.elisa3.physics_dt,
            self_paced: true,
            tick: 0,
            next_tick: None,
            reqs: Vec::with_capacity(n),
            wheels: Vec::with_capacity(n),
            interrupt,
            threads,
        };
        let t0 = Instant::now();
        loop {
            let missing: Vec<u16> = lock(&w.shared.robots)
                .iter()
                .filter(|r| r.pose.is_none())
                .map(|r| r.address)
                .collect();
            if missing.is_empty() {
                break;
            }
            if t0.elapsed().as_secs_f64() > lab.wait_poses_s || w.interrupt.load(Ordering::SeqCst) {
                return Err(GatewayError::NoPose {
                    seconds: lab.wait_poses_s,
                    missing,
                });
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        w.refresh_poses();
        Ok(w)
    }

    /// The agent processes' ids (index = agent id); a gone process has its robot stopped.
    pub fn set_pids(&self, pids: &[Option<u32>]) {
        self.handle().set_pids(pids)
    }

    /// Whether [`World::move_foragers`] paces its motor ticks on wall time / time scale
    /// (the default, for the lockstep driver); the realtime driver paces the world itself.
    pub fn set_self_paced(&mut self, on: bool) {
        self.self_paced = on;
    }

    /// The gateway's counters so far.
    pub fn counters(&self) -> GatewayCounters {
        *lock(&self.shared.counters)
    }

    /// Send every robot stops (two whole cycles) and end the threads. Idempotent; also done
    /// on drop.
    pub fn shutdown(&mut self) -> GatewayCounters {
        self.shared.stop.store(true, Ordering::SeqCst);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        self.counters()
    }

    /// A handle on the counters and the shutdown that outlives handing the world to a driver.
    pub fn handle(&self) -> GatewayHandle {
        GatewayHandle {
            shared: self.shared.clone(),
        }
    }

    fn pose_fresh(&self, at: Instant, now: Instant) -> bool {
        now.saturating_duration_since(at).as_secs_f64() * self.lab.time_scale
            <= self.lab.pose_timeout_s
    }

    /// Which robots are off the radio (stale pose), counted for the active ones; called
    /// once per [`World::move_foragers`], before the next radio decisions.
    fn refresh_radio(&mut self) {
        let now = Instant::now();
        let flags: Vec<(bool, bool)> = lock(&self.shared.robots)
            .iter()
            .map(|r| {
                let stale = !r.pose.is_some_and(|(_, _, at)| self.pose_fresh(at, now));
                (stale, r.active)
            })
            .collect();
        let mut off = 0u64;
        for (i, (stale, active)) in flags.into_iter().enumerate() {
            self.off_air[i] = stale;
            off += u64::from(stale && active);
        }
        lock(&self.shared.counters).stale_pose_off_air += off;
    }

    /// Copy the tracked poses into the world's view.
    fn refresh_poses(&mut self) {
        let robots = lock(&self.shared.robots);
        for (i, r) in robots.iter().enumerate() {
            if let Some((p, h, _)) = r.pose {
                self.pos[i] = p;
                self.heading[i] = h;
            }
        }
    }

    /// One motor tick: ask the motor loops of the active robots with fresh poses, command
    /// their wheels; stale robots are stopped.
    fn motor_tick(&mut self, motor: &mut MotorFn) {
        let now = Instant::now();
        self.reqs.clear();
        let mut stale = 0u64;
        {
            let mut robots = lock(&self.shared.robots);
            for (i, r) in robots.iter_mut().enumerate() {
                if !r.active {
                    continue;
                }
                match r.pose {
                    Some((_, h, at)) if self.pose_fresh(at, now) => {
                        let ir = std::array::from_fn(|k| r.ir_raw[k] as f64 * self.lab.ir_scale);
                        self.reqs.push(MotorReq {
                            id: i as u32,
                            compass: h,
                            ir,
                        });
                    }
                    _ => {
                        stale += 1;
                        r.command = RobotCommand::STOP;
                        r.command_at = Some(now);
                    }
                }
            }
        }
        motor(self.tick, &self.reqs, &mut self.wheels);
        let now = Instant::now();
        {
            let mut robots = lock(&self.shared.robots);
            for (q, w) in self.reqs.iter().zip(self.wheels.iter()) {
                let r = &mut robots[q.id as usize];
                if !r.active {
                    continue;
                }
                r.command.left = self.lab.speed_units(w[0]);
                r.command.right = self.lab.speed_units(w[1]);
                r.command_at = Some(now);
            }
        }
        let mut c = lock(&self.shared.counters);
        c.motor_ticks += 1;
        c.stale_pose_ticks += stale;
    }
}

impl Drop for GatewayWorld {
    fn drop(&mut self) {
        self.shutdown();
    }
}

impl World for GatewayWorld {
    fn geometry(&self) -> &Geometry {
        &self.geo
    }
    fn len(&self) -> usize {
        self.pos.len()
    }
    fn position(&self, i: usize) -> Vec2 {
        self.pos[i]
    }
    fn compass(&self, i: usize) -> f64 {
        self.heading[i]
    }
    /// `tau` (τ in lockstep, one tick in realtime) of motor ticks at the physics rate, on
    /// wall time / time scale when self-paced: the robots drive what their motor loops
    /// command.
    fn move_foragers(&mut self, _moves: &[(u32, Vec2)], tau: f64, motor: &mut MotorFn) {
        let tick_wall = Duration::from_secs_f64(self.physics_dt / self.lab.time_scale);
        let ticks = (tau / self.physics_dt).round().max(1.0) as u64;
        for _ in 0..ticks {
            if self.interrupt.load(Ordering::SeqCst) {
                break;
            }
            if !self.self_paced {
                self.refresh_poses();
                self.motor_tick(motor);
                self.tick += 1;
                continue;
            }
            let now = Instant::now();
            let due = *self.next_tick.get_or_insert(now);
            if due > now {
                std::thread::sleep(due - now);
            } else if now - due > tick_wall {
                lock(&self.shared.counters).late_ticks += 1;
            }
            // keep the schedule; after a stall (the controller phases) start from now
            let mut next = due + tick_wall;
            let now = Instant::now();
            if next + tick_wall < now {
                next = now + tick_wall;
            }
            self.next_tick = Some(next);
            self.refresh_poses();
            self.motor_tick(motor);
            self.tick += 1;
        }
        self.refresh_poses();
        self.refresh_radio();
    }
    /// A moving beacon's command is kept by its robot side and driven during the next
    /// interval (as in the simulated Elisa-3 world).
    fn move_beacon(&mut self, _i: usize, velocity: Vec2, _tau: f64) -> bool {
        let speed = velocity.norm();
        speed.is_finite() && speed > 0.0
    }
    fn motor_dt(&self) -> Option<f64> {
        Some(self.physics_dt)
    }
    fn on_air(&self, i: usize) -> bool {
        !self.off_air[i]
    }
    fn set_active(&mut self, i: usize, active: bool) {
        let mut robots = lock(&self.shared.robots);
        let r = &mut robots[i];
        r.active = active;
        if !active {
            r.command = RobotCommand::STOP;
        }
    }
}

fn pose_loop(sock: UdpSocket, index: BTreeMap<u32, usize>, shared: &Shared) {
    let mut buf = [0u8; 2048];
    let mut recs: Vec<PoseRecord> = Vec::new();
    while !shared.stop.load(Ordering::SeqCst) {
        let len = match sock.recv(&mut buf) {
            Ok(len) => len,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                continue
            }
            Err(e) => {
                tracing::warn!(error = %e, "pose socket");
                std::thread::sleep(Duration::from_millis(10));
                continue;
            }
        };
        let now = Instant::now();
        match pose::decode(&buf[..len], &mut recs) {
            Ok(_) => {
                let mut unknown = 0;
                {
                    let mut robots = lock(&shared.robots);
                    for r in &recs {
                        match index.get(&r.id) {
                            Some(&i) => robots[i].pose = Some((Vec2::new(r.x, r.y), r.theta, now)),
                            None => unknown += 1,
                        }
                    }
                }
                let mut c = lock(&shared.counters);
                c.pose_datagrams += 1;
                c.pose_unknown += unknown;
            }
            Err(e) => {
                tracing::debug!(error = %e, "pose datagram rejected");
                lock(&shared.counters).pose_rejected += 1;
            }
        }
    }
}

/// Stop packets are sent for this many whole roster cycles at shutdown (a lost packet is
/// repeated; the payload id changes every packet so the firmware takes each).
const SHUTDOWN_CYCLES: usize = 2;

/// Whether the agents `ids` (robots of one packet) still have a process: not gone by the
/// orchestrator's notice, and (for a local one) its pid alive.
fn agents_alive(shared: &Shared, ids: &[usize], alive: &mut [bool; ROBOTS_PER_PACKET]) {
    let mut gone = lock(&shared.gone);
    if let Some(rx) = lock(&shared.deaths).as_ref() {
        for (slot, _) in rx.try_iter() {
            if let Some(g) = gone.get_mut(slot as usize) {
                *g = true;
            }
        }
    }
    let pids = lock(&shared.pids);
    for (s, &i) in ids.iter().enumerate() {
        alive[s] = !gone[i] && pids[i].is_none_or(process_alive);
    }
}

fn base_station_loop(mut link: Box<dyn BaseStation>, lab: &LabConfig, shared: &Shared) {
    let n = lab.addresses.len();
    let n_packets = n.div_ceil(ROBOTS_PER_PACKET).max(1);
    let period = Duration::from_secs_f64(lab.packet_period_wall());
    let mut payload_id: u8 = 0;
    let mut cursor = 0usize;
    let mut shutdown_left: Option<usize> = None;
    let mut next = Instant::now();
    let mut alive = [true; ROBOTS_PER_PACKET];
    loop {
        if shutdown_left.is_none()
            && (shared.stop.load(Ordering::SeqCst) || shared.interrupt.load(Ordering::SeqCst))
        {
            shutdown_left = Some(SHUTDOWN_CYCLES * n_packets);
        }
        let stopping = shutdown_left.is_some();
        let first = cursor * ROBOTS_PER_PACKET;
        let ids: Vec<usize> = (first..(first + ROBOTS_PER_PACKET).min(n)).collect();
        agents_alive(shared, &ids, &mut alive);
        let now = Instant::now();
        let mut slots = [None; ROBOTS_PER_PACKET];
        let (mut stale, mut dead) = (0u64, 0u64);
        {
            let robots = lock(&shared.robots);
            for (s, &i) in ids.iter().enumerate() {
                let r = &robots[i];
                let fresh_cmd = r.command_at.is_some_and(|at| {
                    now.saturating_duration_since(at).as_secs_f64() * lab.time_scale
                        <= lab.command_timeout_s
                });
                let mut command = r.command;
                if stopping || !r.active {
                    command = RobotCommand::STOP;
                } else if !alive[s] {
                    if !command.is_stopped() {
                        dead += 1;
                    }
                    command = RobotCommand::STOP;
                } else if !fresh_cmd {
                    if !command.is_stopped() {
                        stale += 1;
                    }
                    command = RobotCommand::STOP;
                }
                slots[s] = Some(Slot {
                    address: r.address,
                    command,
                });
            }
        }
        let out = encode_out(&slots, payload_id);
        let result = link.exchange(&out);
        {
            let mut c = lock(&shared.counters);
            c.stale_commands += stale;
            c.dead_agent_stops += dead;
            if stopping {
                c.shutdown_packets += 1;
            }
            match &result {
                Ok(inp) => {
                    c.packets += 1;
                    c.slots += ids.len() as u64;
                    let acks = decode_in(inp);
                    let mut robots = lock(&shared.robots);
                    for (s, &i) in ids.iter().enumerate() {
                        let r = &mut robots[i];
                        match acks[s] {
                            Ack::Failed => c.slots_failed += 1,
                            Ack::Sent | Ack::Acked => c.slots_no_ack += 1,
                            Ack::Proximity { prox, .. } => {
                                for (k, &v) in BLOCK_SENSORS.iter().zip(prox.iter()) {
                                    r.ir_raw[*k] = v;
                                }
                                r.last_ack = Some(now);
                            }
                            Ack::Ground { prox4, .. } => {
                                r.ir_raw[4] = prox4;
                                r.last_ack = Some(now);
                            }
                            _ => r.last_ack = Some(now),
                        }
                    }
                }
                Err(_) => c.link_errors += 1,
            }
        }
        if let Err(e) = &result {
            tracing::warn!(error = %e, "base-station exchange failed");
            if matches!(e, LinkError::Closed) && stopping {
                break;
            }
        }
        payload_id = payload_id.wrapping_add(1);
        cursor = (cursor + 1) % n_packets;
        if let Some(left) = shutdown_left.as_mut() {
            *left -= 1;
            if *left == 0 {
                shared.stopped.store(true, Ordering::SeqCst);
                break;
            }
        }
        next += period;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            next = now;
        }
    }
}
