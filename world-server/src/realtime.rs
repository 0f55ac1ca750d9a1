//! The barrier-free (real-time) fleet driver of SPEC section 3: no phases. Every agent process
//! runs the controller on its own τ timer from what it heard since its last step and sends
//! one uplink per step; the world runs a fixed tick of τ/4 simulated seconds, paced on wall
//! time × speed. Each world tick it takes every pending uplink, puts the broadcasts on air
//! (noise of 5.9) for every released, enabled agent within δ of the sender at that moment,
//! moves the agents at their last commanded velocities, and sends each agent one
//! `phase::ASYNC` frame: compass, region flags and everything it heard this tick.
//!
//! The [`Lockstep`] value is only the state container here (world, snapshots, trips, trace,
//! releases, pause failures, counters), so the summary is built by the same
//! [`sim::summarise`](crate::sim::summarise).

use crate::fleet::FleetHost;
use crate::lockstep::{release_step, AgentSnapshot, Lockstep, TripRecord};
use crate::radio::NeighbourGrid;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use swarm_agent::wire::*;
use swarm_agent::{BeaconMsg, State, Vec2};
use swarm_protocol::{
    downlink_flags, flags, kind, phase, BeaconWire, DownlinkHeader, ForagerWire, TransportError,
    UplinkFrame,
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
    pub world_ticks: u64,
    /// World ticks that started more than one tick period (wall) behind schedule.
    pub late_ticks: u64,
    pub uplinks: u64,
    pub broadcasts: u64,
    pub deliveries: u64,
    pub frames_sent: u64,
    /// Downlink frames the agent's queue did not take (also `Counters::downlink_overflow`).
    pub downlink_overflow: u64,
    /// Wall seconds of the paced loop.
    pub wall_s: f64,
    pub interrupted: bool,
    /// Agents counted dead that sent a valid uplink later (late, not dead): taken back.
    pub revived: u64,
}

fn snapshot(up: &UplinkFrame) -> Option<AgentSnapshot> {
    Some(AgentSnapshot {
        state: state_from_wire(up.state)?,
        heading: up.heading,
        w: up.beacon.w,
        v: [vec_from_wire(up.beacon.v[0]), vec_from_wire(up.beacon.v[1])],
    })
}

/// Run the whole configured duration in real time (`speed` simulated s per wall s), or
/// until `stop` is set.
// per-agent state lives in parallel vectors indexed by agent id
#[allow(clippy::needless_range_loop)]
pub fn run(
    ls: &mut Lockstep,
    host: &mut FleetHost,
    speed: f64,
    stop: &AtomicBool,
) -> RealtimeStats {
    let n = ls.snaps.len();
    let speed = speed.max(1e-6);
    let tau = ls.tau;
    let dt = tau / TICKS_PER_STEP as f64;
    let range = ls.radio.range;
    let half = ls.world.geometry().half;
    let n_buf = ls.radio.n_buf;
    let total_ticks = ls.steps * TICKS_PER_STEP;
    let trace_every = ls.trace_every();
    let per_step = ls.release_per_step();
    let mut st = RealtimeStats::default();

    // per agent
    let mut alive = vec![true; n];
    let mut enabled = vec![true; n];
    let mut last_heard = vec![0.0f64; n];
    let mut forager_vel: Vec<Option<Vec2>> = vec![None; n];
    let mut beacon_vel: Vec<Option<Vec2>> = vec![None; n];
    // forager messages delivered to a beacon since its last uplink (for n_buf accounting)
    let mut heard_since = vec![0u64; n];
    let mut bw: Vec<Vec<BeaconWire>> = vec![Vec::new(); n];
    let mut fw: Vec<Vec<ForagerWire>> = vec![Vec::new(); n];
    // scratch
    let mut on_air_b: Vec<(u32, Vec2, BeaconMsg)> = Vec::new();
    let mut on_air_f: Vec<(u32, Vec2, ForagerWire)> = Vec::new();
    let mut receivers: Vec<u32> = Vec::new();
    let mut recv_pos: Vec<Vec2> = Vec::new();
    let mut grid = NeighbourGrid::default();
    let mut moves: Vec<(u32, Vec2)> = Vec::new();

    let t0 = Instant::now();
    let tick_wall = dt / speed;
    let dead_after = (DEAD_AFTER_STEPS * tau).max(DEAD_AFTER_WALL_S * speed);
    for j in 0..total_ticks {
        if stop.load(Ordering::SeqCst) {
            st.interrupted = true;
            break;
        }
        let t = j as f64 * dt;
        let due = t / speed;
        let now = t0.elapsed().as_secs_f64();
        if due > now {
            std::thread::sleep(Duration::from_secs_f64(due - now));
        } else if now - due > tick_wall {
            st.late_ticks += 1;
        }
        st.world_ticks += 1;

        // ---- control step boundary: trace, releases, pause failures, |F(k)| ----
        if j.is_multiple_of(TICKS_PER_STEP) {
            let k = j / TICKS_PER_STEP;
            ls.step = k;
            if trace_every > 0 && k.is_multiple_of(trace_every) {
                ls.snapshot_trace();
            }
            for i in 0..n {
                if !ls.is_released(i) && release_step(i, per_step) <= k {
                    ls.release(i);
                    last_heard[i] = t;
                }
            }
            ls.apply_failures(host);
            for i in 0..n {
                let on = ls.is_active(i);
                if on && !enabled[i] {
                    // back from a pause: give it time to answer again
                    last_heard[i] = t;
                }
                enabled[i] = on;
            }
            let foragers = (0..n)
                .filter(|&i| ls.is_active(i) && !ls.snaps[i].state.is_beacon())
                .count();
            ls.foragers_per_step.push(foragers as u32);
        }

        // ---- uplinks ----
        on_air_b.clear();
        on_air_f.clear();
        for i in 0..n {
            loop {
                let up = match host.link.try_recv_from(i) {
                    Ok(Some(up)) => up,
                    Ok(None) => break,
                    Err(TransportError::Rejected { reason, .. }) => {
                        host.counters.rejected_messages += 1;
                        tracing::warn!(agent = i, reason = reason.name(), "uplink rejected");
                        if alive[i] {
                            last_heard[i] = t;
                        }
                        continue;
                    }
                    Err(e) => {
                        tracing::warn!(agent = i, error = %e, "receiving an uplink failed");
                        break;
                    }
                };
                if up.kind == kind::HELLO {
                    if !alive[i] {
                        alive[i] = true;
                        last_heard[i] = t;
                        host.counters.respawned_agents += 1;
                    }
                    continue;
                }
                if up.phase != phase::ASYNC || !ls.is_released(i) {
                    continue;
                }
                if !alive[i] {
                    alive[i] = true;
                    st.revived += 1;
                    tracing::info!(agent = i, "an agent counted dead answered again");
                }
                let Some(snap) = snapshot(&up) else {
                    host.counters.rejected_messages += 1;
                    continue;
                };
                st.uplinks += 1;
                last_heard[i] = t;
                let prev = ls.snaps[i];
                ls.snaps[i] = snap;
                if prev.state.is_beacon() {
                    if let Some(cap) = n_buf {
                        ls.counters.buffer_dropped += heard_since[i].saturating_sub(cap as u64);
                    }
                }
                heard_since[i] = 0;
                if up.flags & flags::TRIP != 0 {
                    if let State::Forager(from) = prev.state {
                        ls.trips.push(TripRecord {
                            agent: i as u32,
                            time_s: t,
                            from,
                            to: from.inverse(),
                        });
                    }
                }
                forager_vel[i] = None;
                beacon_vel[i] = None;
                match up.kind {
                    kind::FORAGER_MOVED => {
                        forager_vel[i] = Some(vec_from_wire(up.velocity));
                        if up.flags & flags::FORAGER_BROADCAST != 0 {
                            if let Some(m) = forager_from_wire(&up.forager) {
                                let m = ls.radio.on_air_forager(ls.seed, j, i as u32, m);
                                on_air_f.push((
                                    i as u32,
                                    ls.world.position(i),
                                    forager_to_wire(&m),
                                ));
                            }
                        }
                    }
                    kind::BEACON_MOVES => beacon_vel[i] = Some(vec_from_wire(up.velocity)),
                    _ => {}
                }
                if up.flags & flags::BEACON_BROADCAST != 0 {
                    if let Some(m) = snap.broadcast() {
                        let m = ls.radio.on_air_beacon(ls.seed, j, i as u32, m);
                        on_air_b.push((i as u32, ls.world.position(i), m));
                    }
                }
            }
        }

        // ---- radio: every broadcast to every released, enabled, live agent within δ ----
        receivers.clear();
        recv_pos.clear();
        for i in 0..n {
            if alive[i] && ls.is_active(i) {
                receivers.push(i as u32);
                recv_pos.push(ls.world.position(i));
            }
        }
        grid.build(half, range, &recv_pos);
        st.broadcasts += (on_air_b.len() + on_air_f.len()) as u64;
        for &(s, p, m) in &on_air_b {
            let w = beacon_to_wire(&m);
            grid.for_each_within(p, range, |slot| {
                let r = receivers[slot as usize];
                if r != s {
                    bw[r as usize].push(w);
                }
            });
        }
        for &(s, p, m) in &on_air_f {
            grid.for_each_within(p, range, |slot| {
                let r = receivers[slot as usize];
                if r != s {
                    fw[r as usize].push(m);
                }
            });
        }

        // ---- physics for one world tick ----
        moves.clear();
        for i in 0..n {
            if !(alive[i] && ls.is_active(i)) {
                continue;
            }
            match ls.snaps[i].state {
                State::Forager(_) => {
                    if let Some(v) = forager_vel[i] {
                        moves.push((i as u32, v));
                    }
                }
                State::Beacon => {
                    if let Some(v) = beacon_vel[i] {
                        if !ls.world.move_beacon(i, v, dt) {
                            ls.counters.beacon_moves_blocked += 1;
                            beacon_vel[i] = None;
                        }
                    }
                }
            }
        }
        ls.world.move_foragers(&moves, dt, &mut |_, r, o| {
            o.clear();
            o.resize(r.len(), [0.0, 0.0]);
        });

        // ---- downlinks: one ASYNC frame per released, enabled, live agent ----
        for &r in &receivers {
            let i = r as usize;
            let mut h = DownlinkHeader::new(j, phase::ASYNC);
            h.compass = ls.world.compass(i);
            h.region = region_to_wire(ls.world.region(i));
            h.flags = downlink_flags::RELEASED | downlink_flags::ENABLED;
            if ls.snaps[i].state.is_beacon() {
                heard_since[i] += fw[i].len() as u64;
            }
            st.deliveries += (bw[i].len() + fw[i].len()) as u64;
            match host.link.send_frame(i, &h, &bw[i], &fw[i]) {
                Ok(out) => {
                    st.frames_sent += 1;
                    if !out.delivered {
                        st.downlink_overflow += 1;
                    }
                }
                Err(e) => tracing::warn!(agent = i, error = %e, "sending a frame failed"),
            }
        }
        for i in 0..n {
            bw[i].clear();
            fw[i].clear();
        }

        // ---- death: no uplink for 3 τ ----
        for i in 0..n {
            if alive[i] && ls.is_active(i) && t - last_heard[i] > dead_after + 1e-9 {
                alive[i] = false;
                forager_vel[i] = None;
                beacon_vel[i] = None;
                host.counters.dead_agents += 1;
                tracing::warn!(agent = i, "agent stopped sending: counted dead");
            }
        }
    }
    if !st.interrupted {
        ls.step = ls.steps;
        // the run ends at T: wait for the last tick's simulated time to pass
        let due = ls.time() / speed;
        let now = t0.elapsed().as_secs_f64();
        if due > now {
            std::thread::sleep(Duration::from_secs_f64(due - now));
        }
        if trace_every > 0 && ls.step.is_multiple_of(trace_every) {
            ls.snapshot_trace();
        }
    } else {
        ls.step = (st.world_ticks.saturating_sub(1)) / TICKS_PER_STEP;
    }
    st.wall_s = t0.elapsed().as_secs_f64();
    ls.counters.downlink_overflow = st.downlink_overflow;
    st
}
