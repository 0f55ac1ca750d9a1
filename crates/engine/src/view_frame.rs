//! The live view's frame (`orchestrator sim|run --view`): a compact binary snapshot of a
//! running swarm — time, counters, and per robot its position, heading, state, liveness,
//! ω^F1 + ω^F2 and two guiding velocities. Built from what the lockstep driver already holds
//! (its snapshots, the world's positions, its counters); the page decodes it with typed
//! arrays, so 10 000 robots cost 340 kB and no parsing.
//!
//! Layout (little endian): a [`HEADER`]-byte header, then eight `f32` arrays of n values
//! (x, y, heading, ω sum, v^F1 x, v^F1 y, v^F2 x, v^F2 y), then two `u8` arrays of n
//! values (state, liveness).
//!
//! | offset | type | field |
//! |---|---|---|
//! | 0 | u32 | magic [`MAGIC`] |
//! | 4 | u32 | n |
//! | 8 | f64 | simulated time (s) |
//! | 16 | f64 | wall time since the run started (s) |
//! | 24..52 | u32 × 7 | trips, beacons, foragers, dead, respawned, rejected, downlink overflow |
//! | 52 | u32 | flags ([`FLAG_PAUSED`]) |
//! | 56 | f64 | `--clock realtime`: the world's current speed (simulated s per wall s); else 0 |

use crate::lockstep::Lockstep;
use crate::run_state::{Counters, Liveness};
use swarm_controller::State;

/// "SWV1".
pub const MAGIC: u32 = 0x3156_5753;
/// Header size in bytes (keeps the `f32` arrays aligned).
pub const HEADER: usize = 64;
/// Bytes per robot.
pub const PER_ROBOT: usize = 8 * 4 + 2;
/// Byte offset of the header's flags ([`FLAG_PAUSED`]).
pub const FLAGS_OFFSET: usize = 52;
/// Byte offset of the header's speed (`f64`).
pub const SPEED_OFFSET: usize = 56;
/// Header flag: the whole run is paused.
pub const FLAG_PAUSED: u32 = 1;

/// Robot state codes.
pub const STATE_BEACON: u8 = 0;
/// A forager in F1.
pub const STATE_F1: u8 = 1;
/// A forager in F2.
pub const STATE_F2: u8 = 2;
/// Not released yet (not drawn).
pub const STATE_UNRELEASED: u8 = 3;
/// Tours: foragers of legs 3 and 4.
pub const STATE_F3: u8 = 4;
/// A forager in F4.
pub const STATE_F4: u8 = 5;

/// Liveness codes.
pub const LIVE_ALIVE: u8 = 0;
/// Paused by a temporary failure.
pub const LIVE_PAUSED: u8 = 1;
/// Crashed or stalled.
pub const LIVE_DEAD: u8 = 2;

/// The header's figures.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameHead {
    /// Number of robots.
    pub n: u32,
    /// Simulated time (s).
    pub time_s: f64,
    /// Wall time since the run started (s).
    pub wall_s: f64,
    /// Trips completed so far.
    pub trips: u32,
    /// Alive beacons.
    pub beacons: u32,
    /// Alive foragers.
    pub foragers: u32,
    /// Agents that left the run (crashed or stalled).
    pub dead: u32,
    /// Agents respawned as fresh agents.
    pub respawned: u32,
    /// Uplinks rejected.
    pub rejected: u32,
    /// Downlink frames a full agent queue did not take.
    pub overflow: u32,
    /// Flags ([`FLAG_PAUSED`]).
    pub flags: u32,
    /// Realtime fleet: the world's pacing speed (0: not paced on the wall clock).
    pub speed: f64,
}

/// One robot of a frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameRobot {
    /// x coordinate (m).
    pub x: f32,
    /// y coordinate (m).
    pub y: f32,
    /// Compass heading α (rad).
    pub heading: f32,
    /// A beacon's summed weights Σ_j ω^{F_j}.
    pub w: f32,
    /// A beacon's guiding velocities v^{F1}, v^{F2} as [x, y] (m/s).
    pub v: [[f32; 2]; 2],
    /// State code (`STATE_*`).
    pub state: u8,
    /// Liveness code (`LIVE_*`).
    pub live: u8,
}

/// The state code of a controller state.
pub fn state_code(s: State) -> u8 {
    match s {
        State::Beacon => STATE_BEACON,
        State::Forager(f) => [STATE_F1, STATE_F2, STATE_F3, STATE_F4][f.idx().min(3)],
    }
}

/// The state code of a trace's state column (`B`, `F1`, `F2`).
pub fn state_code_of_label(s: &str) -> u8 {
    match s {
        "B" => STATE_BEACON,
        "F2" => STATE_F2,
        "F3" => STATE_F3,
        "F4" => STATE_F4,
        _ => STATE_F1,
    }
}

/// Byte offset of robot `i`'s liveness in a frame of `n` robots.
pub fn live_offset(n: usize, i: usize) -> usize {
    HEADER + 32 * n + n + i
}

/// Encode a frame of `head.n` robots, robot `i` given by `robot(i)`, into `buf`.
pub fn encode(head: &FrameHead, robot: impl Fn(usize) -> FrameRobot, buf: &mut Vec<u8>) {
    let n = head.n as usize;
    buf.clear();
    buf.resize(HEADER + PER_ROBOT * n, 0);
    buf[0..4].copy_from_slice(&MAGIC.to_le_bytes());
    buf[4..8].copy_from_slice(&head.n.to_le_bytes());
    buf[8..16].copy_from_slice(&head.time_s.to_le_bytes());
    buf[16..24].copy_from_slice(&head.wall_s.to_le_bytes());
    let counts = [
        head.trips,
        head.beacons,
        head.foragers,
        head.dead,
        head.respawned,
        head.rejected,
        head.overflow,
        head.flags,
    ];
    for (k, c) in counts.iter().enumerate() {
        buf[24 + 4 * k..28 + 4 * k].copy_from_slice(&c.to_le_bytes());
    }
    buf[SPEED_OFFSET..SPEED_OFFSET + 8].copy_from_slice(&head.speed.to_le_bytes());
    let f = |arr: usize, i: usize| HEADER + 4 * (arr * n + i);
    for i in 0..n {
        let r = robot(i);
        let vals = [
            r.x, r.y, r.heading, r.w, r.v[0][0], r.v[0][1], r.v[1][0], r.v[1][1],
        ];
        for (arr, v) in vals.iter().enumerate() {
            let o = f(arr, i);
            buf[o..o + 4].copy_from_slice(&v.to_le_bytes());
        }
        buf[HEADER + 32 * n + i] = r.state;
        buf[live_offset(n, i)] = r.live;
    }
}

/// Decode a frame (tests and tools); `None` for a malformed buffer.
pub fn decode(buf: &[u8]) -> Option<(FrameHead, Vec<FrameRobot>)> {
    let u32_at = |o: usize| Some(u32::from_le_bytes(buf.get(o..o + 4)?.try_into().ok()?));
    let f64_at = |o: usize| Some(f64::from_le_bytes(buf.get(o..o + 8)?.try_into().ok()?));
    if u32_at(0)? != MAGIC {
        return None;
    }
    let n = u32_at(4)? as usize;
    if buf.len() != HEADER + PER_ROBOT * n {
        return None;
    }
    let c = |k: usize| u32_at(24 + 4 * k);
    let head = FrameHead {
        n: n as u32,
        time_s: f64_at(8)?,
        wall_s: f64_at(16)?,
        trips: c(0)?,
        beacons: c(1)?,
        foragers: c(2)?,
        dead: c(3)?,
        respawned: c(4)?,
        rejected: c(5)?,
        overflow: c(6)?,
        flags: c(7)?,
        speed: f64_at(SPEED_OFFSET)?,
    };
    let f = |arr: usize, i: usize| {
        let o = HEADER + 4 * (arr * n + i);
        f32::from_le_bytes(buf[o..o + 4].try_into().unwrap_or([0; 4]))
    };
    let robots = (0..n)
        .map(|i| FrameRobot {
            x: f(0, i),
            y: f(1, i),
            heading: f(2, i),
            w: f(3, i),
            v: [[f(4, i), f(5, i)], [f(6, i), f(7, i)]],
            state: buf[HEADER + 32 * n + i],
            live: buf[live_offset(n, i)],
        })
        .collect();
    Some((head, robots))
}

/// Encode the driver's current step (liveness from the run state); `extra`: host counters
/// the run state does not keep (the fleet's rejected uplinks).
pub fn encode_lockstep(ls: &Lockstep, extra: &Counters, wall_s: f64, buf: &mut Vec<u8>) {
    let rs = &ls.rs;
    let n = rs.snaps.len();
    let (mut beacons, mut foragers) = (0u32, 0u32);
    for i in 0..n {
        if rs.is_active(i) {
            if rs.snaps[i].state.is_beacon() {
                beacons += 1;
            } else {
                foragers += 1;
            }
        }
    }
    let c = rs.counters;
    let head = FrameHead {
        n: n as u32,
        time_s: ls.time(),
        wall_s,
        trips: rs.trips.len() as u32,
        beacons,
        foragers,
        dead: (c.dead_agents + extra.dead_agents) as u32,
        respawned: (c.respawned_agents + extra.respawned_agents) as u32,
        rejected: (c.rejected_messages + extra.rejected_messages) as u32,
        overflow: (c.downlink_overflow + extra.downlink_overflow) as u32,
        flags: 0,
        speed: 0.0,
    };
    encode(
        &head,
        |i| {
            let s = &rs.snaps[i];
            let p = ls.world.position(i);
            FrameRobot {
                x: p.x as f32,
                y: p.y as f32,
                heading: s.heading as f32,
                w: swarm_controller::weight_sum(&s.w) as f32,
                v: [
                    [s.v[0].x as f32, s.v[0].y as f32],
                    [s.v[1].x as f32, s.v[1].y as f32],
                ],
                state: if rs.is_released(i) {
                    state_code(s.state)
                } else {
                    STATE_UNRELEASED
                },
                live: match rs.liveness(i) {
                    Liveness::Dead { .. } | Liveness::Stalled => LIVE_DEAD,
                    Liveness::Paused { .. } => LIVE_PAUSED,
                    Liveness::Alive | Liveness::Unreleased => LIVE_ALIVE,
                },
            }
        },
        buf,
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use swarm_controller::Foraging;

    #[test]
    fn every_leg_of_a_tour_has_its_own_state_code_in_frames_and_replays() {
        let codes: Vec<u8> = (0..4)
            .map(|j| state_code(State::Forager(Foraging::leg(j).unwrap())))
            .collect();
        assert_eq!(codes, [STATE_F1, STATE_F2, STATE_F3, STATE_F4]);
        for (label, code) in ["F1", "F2", "F3", "F4"].iter().zip(&codes) {
            assert_eq!(state_code_of_label(label), *code, "{label}");
        }
        assert_eq!(state_code(State::Beacon), STATE_BEACON);
        assert_eq!(state_code_of_label("B"), STATE_BEACON);
        assert!(!codes.contains(&STATE_UNRELEASED));
    }

    #[test]
    fn a_frame_decodes_to_what_was_encoded() {
        let head = FrameHead {
            n: 3,
            time_s: 12.5,
            wall_s: 0.25,
            trips: 7,
            beacons: 1,
            foragers: 2,
            dead: 1,
            respawned: 0,
            rejected: 4,
            overflow: 9,
            flags: FLAG_PAUSED,
            speed: 4.0,
        };
        let robot = |i: usize| FrameRobot {
            x: i as f32,
            y: -(i as f32),
            heading: 0.5,
            w: 2.0 * i as f32,
            v: [[1.0, 2.0], [3.0, i as f32]],
            state: (i % 3) as u8,
            live: (i % 3) as u8,
        };
        let mut buf = Vec::new();
        encode(&head, robot, &mut buf);
        assert_eq!(buf.len(), HEADER + 3 * PER_ROBOT);
        let (h, rs) = decode(&buf).expect("a well-formed frame");
        assert_eq!(h, head);
        assert_eq!(rs, (0..3).map(robot).collect::<Vec<_>>());
        assert_eq!(buf[live_offset(3, 2)], 2);
        assert!(decode(&buf[..buf.len() - 1]).is_none());
    }
}
