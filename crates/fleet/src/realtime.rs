//! The barrier-free (real-time) fleet driver of docs/spec.md §3: no phases. Every agent process
//! runs the controller on its own τ timer from what it heard since its last step and sends
//! one uplink per step; the world runs a fixed tick of τ/4 simulated seconds, paced on wall
//! time × speed. Each world tick it takes every pending uplink, puts the broadcasts on air
//! (noise of 5.9) for every released, enabled agent within δ of the sender at that moment,
//! moves the agents at their last commanded velocities, and sends each agent one
//! `phase::ASYNC` frame: compass, region flags and everything it heard this tick.
//!
//! A world with bodies (the Elisa-3 world, the hardware gateway) ticks instead at its motor
//! tick ([`World::motor_dt`](swarm_engine::world::World::motor_dt), `elisa3.physics_dt`: the
//! configurable motor rate, which the gateway checks against the base station's
//! 250/⌈N/4⌉ Hz). Each tick every enabled robot gets a `phase::MOTOR` frame (compass, IR);
//! its process's motor loop answers wheel speeds at once, and the world waits for the
//! answers at most half a tick of wall time ([`MOTOR_WAIT`]): the motor loop turns on the
//! spot assuming its command drives this tick, so an answer applied a tick late would make
//! it oscillate. A robot whose answer is late keeps its last wheel speeds (stopped until
//! its first); late answers are counted and dropped.
//!
//! Releases, failures, liveness, snapshots, trips, the trace and the counters are the same
//! [`RunState`](swarm_engine::RunState) the lockstep driver uses (inside the
//! [`Lockstep`] value, which also holds the world and the radio), so the summary is built by
//! the same [`sim::summarise`](swarm_engine::sim::summarise).

use crate::host::FleetHost;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use swarm_controller::{BeaconMsg, State, Vec2};
use swarm_engine::radio::NeighbourGrid;
use swarm_engine::world::MotorReq;
use swarm_engine::HostEvent;
use swarm_engine::Liveness;
use swarm_engine::Lockstep;
use swarm_ipc::codec::*;
use swarm_ipc::{
    downlink_flags, flags, kind, phase, BeaconWire, DownlinkHeader, ForagerWire, RejectReason,
    TransportError, UplinkFrame,
};

/// World ticks per control step τ.
pub const TICKS_PER_STEP: u64 = 4;
/// An agent without an uplink for this many τ (simulated) counts as dead...
pub const DEAD_AFTER_STEPS: f64 = 3.0;
/// ...and for at least this many wall seconds (at high speed an overloaded machine is late,
/// not dead).
pub const DEAD_AFTER_WALL_S: f64 = 1.0;

/// Figures of a realtime run (for `fleet.json`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RealtimeStats {
    /// World ticks run.
    pub world_ticks: u64,
    /// World ticks that started more than one tick period (wall) behind schedule.
    pub late_ticks: u64,
    /// Wall seconds the pace gave the ticks run (each tick's τ/4 over the speed of its
    /// time): the run's wall time had it kept its speed (see [`RealtimeStats::speed_held`]).
    pub scheduled_wall_s: f64,
    /// Uplinks taken.
    pub uplinks: u64,
    /// Broadcasts put on air (beacons' and foragers').
    pub broadcasts: u64,
    /// Messages delivered (one per receiver).
    pub deliveries: u64,
    /// Downlink frames sent.
    pub frames_sent: u64,
    /// Downlink frames the agent's queue did not take (also `Counters::downlink_overflow`).
    pub downlink_overflow: u64,
    /// Wall seconds of the paced loop.
    pub wall_s: f64,
    /// Whether a stop request ended the run early.
    pub interrupted: bool,
    /// Agents counted dead that sent a valid uplink later (late, not dead): taken back.
    pub revived: u64,
    /// Bodies: `MOTOR` frames sent, wheel-speed answers taken in their tick, answers late.
    pub motor_frames: u64,
    /// Wheel-speed answers taken in their tick.
    pub motor_answers: u64,
    /// Wheel-speed answers that came too late.
    pub motor_late: u64,
}

/// The most world ticks that may start late (the share of all) in a run that held its speed.
/// A loaded machine makes a few ticks late and the world catches up: the release build's
/// 100× run of docs/guide/realtime.md has 3.5 %.
pub const HELD_LATE_SHARE: f64 = 0.05;
/// The most a run that held its speed may overrun its schedule in wall time (the share of the
/// schedule): a run at 95 % of its speed or faster.
pub const HELD_WALL_SLACK: f64 = 0.05;

impl RealtimeStats {
    /// Whether the run held its speed: at most [`HELD_LATE_SHARE`] of its world ticks late
    /// and its wall time at most [`HELD_WALL_SLACK`] over its schedule
    /// ([`RealtimeStats::scheduled_wall_s`]).
    pub fn speed_held(&self) -> bool {
        let late = self.late_ticks as f64 <= HELD_LATE_SHARE * self.world_ticks as f64;
        late && self.wall_s <= (1.0 + HELD_WALL_SLACK) * self.scheduled_wall_s
    }
}

/// The driver's per-agent state and scratch buffers.
struct Realtime<'a> {
    ls: &'a mut Lockstep,
    host: &'a mut FleetHost,
    st: RealtimeStats,
    dt: f64,
    dead_after: f64,
    last_heard: Vec<f64>,
    forager_vel: Vec<Option<Vec2>>,
    beacon_vel: Vec<Option<Vec2>>,
    /// Forager messages delivered to a beacon since its last uplink (n_buf accounting).
    heard_since: Vec<u64>,
    bw: Vec<Vec<BeaconWire>>,
    fw: Vec<Vec<ForagerWire>>,
    on_air_b: Vec<(u32, Vec2, BeaconMsg)>,
    on_air_f: Vec<(u32, Vec2, ForagerWire)>,
    receivers: Vec<u32>,
    recv_pos: Vec<Vec2>,
    grid: NeighbourGrid,
    moves: Vec<(u32, Vec2)>,
    /// Bodies: the last wheel speeds each robot's motor loop answered.
    motor: Option<Motor>,
}

/// The share of a tick's wall time the world waits for the motor loops' answers.
pub const MOTOR_WAIT: f64 = 0.5;

/// The realtime driver's motor part (worlds with bodies).
struct Motor {
    wheels: Vec<[f64; 2]>,
    /// How long a motor round waits for the answers.
    wait: Duration,
    /// Other uplinks that arrived while waiting (handled at the next tick's uplinks).
    stash: Vec<(usize, Result<UplinkFrame, RejectReason>)>,
    waiting: Vec<usize>,
}

/// Run the whole configured duration in real time (`speed` simulated s per wall s), or
/// until `stop` is set.
pub fn run(
    ls: &mut Lockstep,
    host: &mut FleetHost,
    speed: f64,
    stop: &AtomicBool,
) -> RealtimeStats {
    run_observed(ls, host, speed, stop, &mut |_, _, _| None)
}

/// The live view's hook (`orchestrator run --view`): called after every world tick with the
/// current speed; a `Some(v)` paces the rest of the run at `v` simulated s per wall s.
pub type TickObserver<'o> = dyn FnMut(&Lockstep, &FleetHost, f64) -> Option<f64> + 'o;

/// [`run`] with `observe` called after every world tick (its speed changes take effect from
/// the next tick on; the dead-after period stays the one of the starting speed).
pub fn run_observed(
    ls: &mut Lockstep,
    host: &mut FleetHost,
    speed: f64,
    stop: &AtomicBool,
    observe: &mut TickObserver<'_>,
) -> RealtimeStats {
    let n = ls.rs.len();
    let speed = speed.max(1e-6);
    let tau = ls.rs.tau;
    // world ticks per τ: TICKS_PER_STEP, or τ / the motor tick with bodies
    let ticks_per_step = match ls.world.motor_dt() {
        Some(d) => (tau / d).round().max(1.0) as u64,
        None => TICKS_PER_STEP,
    };
    let dt = tau / ticks_per_step as f64;
    let motor = ls.world.motor_dt().map(|_| Motor {
        wheels: vec![[0.0, 0.0]; n],
        wait: Duration::from_secs_f64(MOTOR_WAIT * dt / speed),
        stash: Vec::new(),
        waiting: Vec::new(),
    });
    let total_ticks = ls.rs.steps * ticks_per_step;
    let mut rt = Realtime {
        ls,
        host,
        st: RealtimeStats::default(),
        dt,
        dead_after: (DEAD_AFTER_STEPS * tau).max(DEAD_AFTER_WALL_S * speed),
        last_heard: vec![0.0; n],
        forager_vel: vec![None; n],
        beacon_vel: vec![None; n],
        heard_since: vec![0; n],
        bw: vec![Vec::new(); n],
        fw: vec![Vec::new(); n],
        on_air_b: Vec::new(),
        on_air_f: Vec::new(),
        receivers: Vec::new(),
        recv_pos: Vec::new(),
        grid: NeighbourGrid::default(),
        moves: Vec::new(),
        motor,
    };
    let t0 = Instant::now();
    let mut speed = speed;
    let mut tick_wall = dt / speed;
    // the pace: simulated time `anchor.1` is due at wall time `anchor.0` (s since t0)
    let mut anchor = (0.0, 0.0);
    for j in 0..total_ticks {
        if stop.load(Ordering::SeqCst) {
            rt.st.interrupted = true;
            break;
        }
        let t = j as f64 * dt;
        let due = anchor.0 + (t - anchor.1) / speed;
        let now = t0.elapsed().as_secs_f64();
        if due > now {
            std::thread::sleep(Duration::from_secs_f64(due - now));
        } else if now - due > tick_wall {
            rt.st.late_ticks += 1;
        }
        rt.st.world_ticks += 1;
        rt.st.scheduled_wall_s += dt / speed;
        if j.is_multiple_of(ticks_per_step) {
            rt.step_boundary(j / ticks_per_step, t);
        }
        rt.uplinks(j, t);
        rt.radio();
        rt.physics(j);
        rt.downlinks(j);
        rt.deaths(t);
        if let Some(v) = observe(&*rt.ls, &*rt.host, speed) {
            // the next tick is due on the old schedule, or now if behind it (no catching up)
            let next = t + dt;
            let on_time = anchor.0 + (next - anchor.1) / speed;
            anchor = (on_time.max(t0.elapsed().as_secs_f64()), next);
            speed = v.max(1e-6);
            tick_wall = dt / speed;
        }
    }
    let Realtime { ls, mut st, .. } = rt;
    if !st.interrupted {
        // the run ends at T: wait for the last tick's simulated time to pass
        let due = anchor.0 + (ls.rs.steps as f64 * tau - anchor.1) / speed;
        let now = t0.elapsed().as_secs_f64();
        if due > now {
            std::thread::sleep(Duration::from_secs_f64(due - now));
        }
        ls.rs.end_step(&*ls.world);
    } else {
        ls.rs.step = (st.world_ticks.saturating_sub(1)) / ticks_per_step;
    }
    st.wall_s = t0.elapsed().as_secs_f64();
    ls.rs.counters.downlink_overflow = st.downlink_overflow;
    st
}

impl Realtime<'_> {
    /// A control step boundary: the run state's step (trace, releases, failures, host
    /// events) and |F(k)|; agents that (re)join get a full dead-after period to answer.
    fn step_boundary(&mut self, k: u64, t: f64) {
        let rs = &mut self.ls.rs;
        let n = rs.len();
        let was: Vec<bool> = (0..n).map(|i| rs.is_active(i)).collect();
        if k > 0 {
            rs.end_step(&*self.ls.world);
        }
        rs.poll_host(&mut *self.ls.world, self.host);
        rs.begin_step(&mut *self.ls.world, self.host);
        for (i, &w) in was.iter().enumerate() {
            if rs.is_active(i) && !w {
                self.last_heard[i] = t;
            }
        }
        rs.count_foragers();
    }

    /// Take every pending uplink: snapshots, trips, and the broadcasts that go on air.
    fn uplinks(&mut self, j: u64, t: f64) {
        self.on_air_b.clear();
        self.on_air_f.clear();
        let stash = self
            .motor
            .as_mut()
            .map(|m| std::mem::take(&mut m.stash))
            .unwrap_or_default();
        for (i, up) in stash {
            match up {
                Ok(up) => self.uplink(i, j, t, &up),
                Err(reason) => self.rejected(i, t, reason),
            }
        }
        for i in 0..self.ls.rs.len() {
            loop {
                let up = match self.host.link.try_recv_from(i) {
                    Ok(Some(up)) => up,
                    Ok(None) => break,
                    Err(TransportError::Rejected { reason, .. }) => {
                        self.rejected(i, t, reason);
                        continue;
                    }
                    Err(e) => {
                        tracing::warn!(agent = i, error = %e, "receiving an uplink failed");
                        break;
                    }
                };
                self.uplink(i, j, t, &up);
            }
        }
    }

    /// A rejected uplink: counted; its sender is alive.
    fn rejected(&mut self, i: usize, t: f64, reason: RejectReason) {
        self.host.counters.rejected_messages += 1;
        tracing::warn!(agent = i, reason = reason.name(), "uplink rejected");
        if self.ls.rs.is_active(i) {
            self.last_heard[i] = t;
        }
    }

    fn uplink(&mut self, i: usize, j: u64, t: f64, up: &UplinkFrame) {
        let live = self.ls.rs.liveness(i);
        if up.kind == kind::HELLO {
            // admitted only for a newer generation than the slot's: a fresh process, also
            // when the death of the one before has not been noticed yet
            self.host.fresh_process(i);
            self.ls
                .rs
                .apply(i, HostEvent::Respawned, &mut *self.ls.world);
            self.last_heard[i] = t;
            self.forager_vel[i] = None;
            self.beacon_vel[i] = None;
            if let Some(m) = &mut self.motor {
                m.wheels[i] = [0.0, 0.0];
            }
            return;
        }
        if up.phase == phase::MOTOR {
            // an answer that missed its tick's wait: the robot drove its last wheels
            self.st.motor_late += 1;
            return;
        }
        if up.phase != phase::ASYNC {
            return;
        }
        if live == Liveness::Stalled {
            self.ls
                .rs
                .apply(i, HostEvent::Returned, &mut *self.ls.world);
            self.st.revived += 1;
        }
        if !self.ls.rs.is_active(i) {
            return;
        }
        let Some(snap) = decode_snapshot(up) else {
            self.host.counters.rejected_messages += 1;
            return;
        };
        self.st.uplinks += 1;
        self.last_heard[i] = t;
        let rs = &mut self.ls.rs;
        let prev = rs.snaps[i];
        rs.snaps[i] = snap;
        if prev.state.is_beacon() {
            if let Some(cap) = self.ls.radio.n_buf {
                rs.counters.buffer_dropped += self.heard_since[i].saturating_sub(cap as u64);
            }
        }
        self.heard_since[i] = 0;
        if claims_trip(up) {
            match trip_from(prev.state, rs.params.legs) {
                Some(trip) => rs.claim_trip(i, t, prev.state, trip),
                None => rs.counters.rejected_messages += 1,
            }
        }
        self.forager_vel[i] = None;
        self.beacon_vel[i] = None;
        let (seed, pos) = (rs.seed, self.ls.world.position(i));
        match up.kind {
            kind::FORAGER_MOVED => {
                self.forager_vel[i] = Some(vec_from_wire(up.velocity));
                if up.flags & flags::FORAGER_BROADCAST != 0 {
                    if let Some(m) = forager_from_wire(&up.forager) {
                        let m = self.ls.radio.on_air_forager(seed, j, i as u32, m);
                        self.on_air_f.push((i as u32, pos, forager_to_wire(&m)));
                    }
                }
            }
            kind::BEACON_MOVES => self.beacon_vel[i] = Some(vec_from_wire(up.velocity)),
            _ => {}
        }
        if up.flags & flags::BEACON_BROADCAST != 0 {
            if let Some(m) = snap.broadcast() {
                let m = self.ls.radio.on_air_beacon(seed, j, i as u32, m);
                self.on_air_b.push((i as u32, pos, m));
            }
        }
    }

    /// Every broadcast reaches every alive agent within δ of the sender (both on air).
    fn radio(&mut self) {
        let (range, half) = (self.ls.radio.range, self.ls.world.geometry().half);
        let world = &*self.ls.world;
        self.on_air_b.retain(|&(s, ..)| world.on_air(s as usize));
        self.on_air_f.retain(|&(s, ..)| world.on_air(s as usize));
        self.receivers.clear();
        self.recv_pos.clear();
        for i in 0..self.ls.rs.len() {
            if self.ls.rs.is_active(i) && self.ls.world.on_air(i) {
                self.receivers.push(i as u32);
                self.recv_pos.push(self.ls.world.position(i));
            }
        }
        self.grid.build(half, range, &self.recv_pos);
        self.st.broadcasts += (self.on_air_b.len() + self.on_air_f.len()) as u64;
        let (grid, receivers) = (&self.grid, &self.receivers);
        let msgs = &mut self.ls.rs.messages;
        msgs.beacon_sent += self.on_air_b.len() as u64;
        msgs.forager_sent += self.on_air_f.len() as u64;
        for &(s, p, m) in &self.on_air_b {
            let w = beacon_to_wire(&m);
            grid.for_each_within(p, range, |slot| {
                let r = receivers[slot as usize];
                if r != s {
                    self.bw[r as usize].push(w);
                    msgs.beacon_delivered += 1;
                }
            });
        }
        for &(s, p, m) in &self.on_air_f {
            grid.for_each_within(p, range, |slot| {
                let r = receivers[slot as usize];
                if r != s {
                    self.fw[r as usize].push(m);
                    msgs.forager_delivered += 1;
                }
            });
        }
    }

    /// One world tick of physics at the alive agents' last commanded velocities (with
    /// bodies: at the wheel speeds their motor loops answered, see [`Motor`]).
    fn physics(&mut self, j: u64) {
        self.moves.clear();
        for i in 0..self.ls.rs.len() {
            if !self.ls.rs.is_active(i) {
                continue;
            }
            match self.ls.rs.snaps[i].state {
                State::Forager(_) => {
                    if let Some(v) = self.forager_vel[i] {
                        self.moves.push((i as u32, v));
                    }
                }
                State::Beacon => {
                    if let Some(v) = self.beacon_vel[i] {
                        if !self.ls.world.move_beacon(i, v, self.dt) {
                            self.ls.rs.counters.beacon_moves_blocked += 1;
                            self.beacon_vel[i] = None;
                        }
                    }
                }
            }
        }
        match &mut self.motor {
            Some(m) => {
                let (host, st) = (&mut *self.host, &mut self.st);
                self.ls
                    .world
                    .move_foragers(&self.moves, self.dt, &mut |_, r, o| {
                        m.round(host, st, j, r, o)
                    });
            }
            None => self
                .ls
                .world
                .move_foragers(&self.moves, self.dt, &mut |_, r, o| {
                    o.clear();
                    o.resize(r.len(), [0.0, 0.0]);
                }),
        }
    }

    /// One ASYNC frame per alive agent: compass, region flags, what it heard this tick.
    fn downlinks(&mut self, j: u64) {
        for &r in &self.receivers {
            let i = r as usize;
            let mut h = DownlinkHeader::new(j, phase::ASYNC);
            h.compass = self.ls.world.compass(i);
            h.region = region_to_wire(self.ls.world.region(i));
            h.flags = downlink_flags::RELEASED | downlink_flags::ENABLED;
            if self.ls.rs.snaps[i].state.is_beacon() {
                self.heard_since[i] += self.fw[i].len() as u64;
            }
            self.st.deliveries += (self.bw[i].len() + self.fw[i].len()) as u64;
            match self.host.link.send_frame(i, &h, &self.bw[i], &self.fw[i]) {
                Ok(out) => {
                    self.st.frames_sent += 1;
                    if !out.delivered {
                        self.st.downlink_overflow += 1;
                    }
                }
                Err(e) => tracing::warn!(agent = i, error = %e, "sending a frame failed"),
            }
        }
        for i in 0..self.bw.len() {
            self.bw[i].clear();
            self.fw[i].clear();
        }
    }

    /// Agents whose process ended (the orchestrator's notices) are dead at once; an alive
    /// agent without an uplink for the dead-after period has stalled.
    fn deaths(&mut self, t: f64) {
        if self.host.take_death_notices() {
            self.ls.rs.poll_host(&mut *self.ls.world, self.host);
            for i in 0..self.ls.rs.len() {
                if !self.ls.rs.is_active(i) {
                    self.forager_vel[i] = None;
                    self.beacon_vel[i] = None;
                    if let Some(m) = &mut self.motor {
                        m.wheels[i] = [0.0, 0.0];
                    }
                }
            }
        }
        for i in 0..self.ls.rs.len() {
            if self.ls.rs.is_active(i) && t - self.last_heard[i] > self.dead_after + 1e-9 {
                self.forager_vel[i] = None;
                self.beacon_vel[i] = None;
                if let Some(m) = &mut self.motor {
                    m.wheels[i] = [0.0, 0.0];
                }
                self.ls.rs.apply(i, HostEvent::Stalled, &mut *self.ls.world);
            }
        }
    }
}

impl Motor {
    /// One motor round of world tick `j`: each robot asked gets its compass and IR readings
    /// in a `MOTOR` frame; its motor loop's answer (validated by the transport) drives it
    /// this tick if it comes within [`Motor::wait`], else its last wheel speeds do.
    fn round(
        &mut self,
        host: &mut FleetHost,
        st: &mut RealtimeStats,
        j: u64,
        reqs: &[MotorReq],
        out: &mut Vec<[f64; 2]>,
    ) {
        out.clear();
        for r in reqs {
            let mut h = DownlinkHeader::new(j, phase::MOTOR);
            h.compass = r.compass;
            h.ir = r.ir;
            h.flags = downlink_flags::RELEASED | downlink_flags::ENABLED;
            match host.link.send_frame(r.id as usize, &h, &[], &[]) {
                Ok(o) => {
                    st.motor_frames += 1;
                    if !o.delivered {
                        st.downlink_overflow += 1;
                    }
                }
                Err(e) => tracing::warn!(agent = r.id, error = %e, "sending a motor frame failed"),
            }
        }
        let until = Instant::now() + self.wait;
        self.waiting.clear();
        self.waiting.extend(reqs.iter().map(|r| r.id as usize));
        while !self.waiting.is_empty() && !host.link.stopped() {
            let left = until.saturating_duration_since(Instant::now());
            let g = match host.link.gather(&self.waiting, left) {
                Ok(g) => g,
                Err(e) => {
                    tracing::warn!(error = %e, "gathering motor answers failed");
                    break;
                }
            };
            // an agent that sent something else first is waited for again
            self.waiting.clear();
            for (a, answer) in g.answers {
                match answer {
                    Ok(up) if up.phase == phase::MOTOR && up.run_step == j => {
                        self.wheels[a] = up.velocity;
                        st.motor_answers += 1;
                    }
                    other => {
                        self.stash.push((a, other));
                        self.waiting.push(a);
                    }
                }
            }
            if Instant::now() >= until {
                break;
            }
            self.waiting.extend(g.missing);
            self.waiting.sort_unstable();
            self.waiting.dedup();
        }
        out.extend(reqs.iter().map(|r| self.wheels[r.id as usize]));
    }
}
