//! Conversions between the controller's types and the wire types. Used by the
//! robot process and by the world process, so both sides map the same way.

use swarm_controller::step::{Output, Snapshot};
use swarm_controller::{
    Agent, BeaconAction, BeaconMsg, ForagerAction, ForagerMsg, Foraging, Region, State,
};
use swarm_controller::{Trip, Vec2, MAX_LEGS};

const _: () = assert!(MAX_LEGS == crate::MAX_LEGS);
use crate::{flags, kind, region, state, BeaconWire, ForagerWire, UplinkFrame};

#[inline]
fn v2(a: [f64; 2]) -> Vec2 {
    Vec2::new(a[0], a[1])
}
#[inline]
fn arr(v: Vec2) -> [f64; 2] {
    [v.x, v.y]
}

/// A beacon broadcast as its wire record.
pub fn beacon_to_wire(m: &BeaconMsg) -> BeaconWire {
    BeaconWire {
        w: m.w,
        v: m.v.map(arr),
    }
}

/// A beacon broadcast from its wire record.
pub fn beacon_from_wire(w: &BeaconWire) -> BeaconMsg {
    BeaconMsg {
        w: w.w,
        v: w.v.map(v2),
    }
}

/// The wire state code of foraging state `f`.
pub fn foraging_to_wire(f: Foraging) -> u8 {
    state::FORAGER[f.idx()]
}

/// The foraging state of wire state code `s` (`None`: not a forager code).
pub fn foraging_from_wire(s: u8) -> Option<Foraging> {
    state::leg(s).and_then(Foraging::leg)
}

/// The wire state code of role `s`.
pub fn state_to_wire(s: State) -> u8 {
    match s {
        State::Beacon => state::BEACON,
        State::Forager(f) => foraging_to_wire(f),
    }
}

/// The role of wire state code `s` (`None`: unknown code).
pub fn state_from_wire(s: u8) -> Option<State> {
    match s {
        state::BEACON => Some(State::Beacon),
        other => foraging_from_wire(other).map(State::Forager),
    }
}

/// A forager broadcast as its wire record.
pub fn forager_to_wire(m: &ForagerMsg) -> ForagerWire {
    ForagerWire::new(foraging_to_wire(m.state), m.in_region, m.delta, arr(m.v))
}

/// `None` for a wire record without a valid forager state.
pub fn forager_from_wire(w: &ForagerWire) -> Option<ForagerMsg> {
    Some(ForagerMsg {
        state: foraging_from_wire(w.state)?,
        delta: w.delta,
        v: v2(w.v),
        in_region: w.in_region != 0,
    })
}

/// Region flags as wire bits ([`region`]).
pub fn region_to_wire(r: Region) -> u8 {
    (if r.in_nest { region::IN_NEST } else { 0 })
        | (if r.in_food { region::IN_FOOD } else { 0 })
        | r.waypoints.wrapping_mul(region::IN_WAYPOINT)
}

/// Region flags from wire bits ([`region`]).
pub fn region_from_wire(bits: u8) -> Region {
    Region {
        in_nest: bits & region::IN_NEST != 0,
        in_food: bits & region::IN_FOOD != 0,
        waypoints: bits / region::IN_WAYPOINT,
    }
}

/// A vector as its wire `[x, y]`.
pub fn vec_to_wire(v: Vec2) -> [f64; 2] {
    arr(v)
}

/// A vector from its wire `[x, y]`.
pub fn vec_from_wire(a: [f64; 2]) -> Vec2 {
    v2(a)
}

// ---- uplinks: one encoder (agent side) and one decoder (world side) ----

/// Encode a step's decisions into its uplink: a trip (flag, and kind `TRIP` unless a
/// forager action follows), the forager's action, the beacon's action.
pub fn encode_output(up: &mut UplinkFrame, out: &Output) {
    if out.trip.is_some() {
        up.kind = kind::TRIP;
        up.flags |= flags::TRIP | flags::STATE_SWITCHED;
    }
    match out.forager {
        Some(ForagerAction::BecameBeacon) => {
            up.kind = kind::BECAME_BEACON;
            up.flags |= flags::STATE_SWITCHED;
        }
        Some(ForagerAction::Move {
            broadcast,
            velocity,
        }) => {
            up.kind = kind::FORAGER_MOVED;
            up.velocity = vec_to_wire(velocity);
            if let Some(m) = broadcast {
                up.forager = forager_to_wire(&m);
                up.flags |= flags::FORAGER_BROADCAST;
            }
        }
        None => {}
    }
    if let Some(BeaconAction {
        velocity,
        became_forager,
    }) = out.beacon
    {
        up.kind = if became_forager.is_some() {
            up.flags |= flags::STATE_SWITCHED;
            kind::BEACON_BECAME_FORAGER
        } else if velocity.is_some() {
            kind::BEACON_MOVES
        } else {
            kind::BEACON_STAYS
        };
        if let Some(v) = velocity {
            up.velocity = vec_to_wire(v);
            up.flags |= flags::BEACON_MOVED;
        }
    }
}

/// Encode the agent's state and memory (its snapshot) and, for a beacon, its broadcast flag.
pub fn encode_snapshot(up: &mut UplinkFrame, a: &Agent) {
    encode_snapshot_of(up, &Snapshot::of(a));
}

/// [`encode_snapshot`] from a snapshot: what a robot program other than the swarm controller
/// (a Python robot) reports of itself.
pub fn encode_snapshot_of(up: &mut UplinkFrame, s: &Snapshot) {
    up.state = state_to_wire(s.state);
    up.heading = s.heading;
    up.beacon.w = s.w;
    up.beacon.v = s.v.map(vec_to_wire);
    if s.state == State::Beacon {
        up.flags |= flags::BEACON_BROADCAST;
    }
}

/// The snapshot an uplink reports; `None` for an unknown state.
pub fn decode_snapshot(up: &UplinkFrame) -> Option<Snapshot> {
    Some(Snapshot {
        state: state_from_wire(up.state)?,
        heading: up.heading,
        w: up.beacon.w,
        v: up.beacon.v.map(vec_from_wire),
    })
}

/// A phase-B answer; `None` for a kind that is not a forager's decision.
pub fn decode_forager_action(up: &UplinkFrame) -> Option<ForagerAction> {
    match up.kind {
        kind::BECAME_BEACON => Some(ForagerAction::BecameBeacon),
        kind::FORAGER_MOVED if up.flags & flags::FORAGER_BROADCAST == 0 => {
            Some(ForagerAction::Move {
                broadcast: None,
                velocity: vec_from_wire(up.velocity),
            })
        }
        kind::FORAGER_MOVED => forager_from_wire(&up.forager).map(|m| ForagerAction::Move {
            broadcast: Some(m),
            velocity: vec_from_wire(up.velocity),
        }),
        _ => None,
    }
}

/// A phase-C answer; `None` for a kind that is not a beacon's decision.
pub fn decode_beacon_action(up: &UplinkFrame) -> Option<BeaconAction> {
    let became_forager = (up.kind == kind::BEACON_BECAME_FORAGER)
        .then(|| foraging_from_wire(up.state))
        .flatten();
    let moved = up.kind == kind::BEACON_MOVES || up.flags & flags::BEACON_MOVED != 0;
    let velocity = moved.then(|| vec_from_wire(up.velocity));
    matches!(
        up.kind,
        kind::BEACON_STAYS | kind::BEACON_MOVES | kind::BEACON_BECAME_FORAGER
    )
    .then_some(BeaconAction {
        velocity,
        became_forager,
    })
}

/// Whether the uplink claims a completed trip (the world checks it against the state it
/// knew the agent in: only a forager makes trips).
pub fn claims_trip(up: &UplinkFrame) -> bool {
    up.flags & flags::TRIP != 0 || up.kind == kind::TRIP
}

/// The trip a forager that was in `before` claims on a tour of `legs` legs (2: the
/// thesis); `None` when `before` is a beacon (a beacon makes no trips: the claim is
/// rejected).
pub fn trip_from(before: State, legs: usize) -> Option<Trip> {
    match before {
        State::Forager(from) => Some(Trip {
            from,
            to: from.next(legs),
        }),
        State::Beacon => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_beacon_action_survives_the_uplink() {
        let v = Vec2::new(0.015, -0.005);
        for velocity in [None, Some(v)] {
            for became_forager in [None, Some(Foraging::F1), Some(Foraging::F2)] {
                let act = BeaconAction {
                    velocity,
                    became_forager,
                };
                let out = Output {
                    beacon: Some(act),
                    ..Output::default()
                };
                let mut up = UplinkFrame::new(3, crate::phase::BEACON_UPDATE, kind::NONE);
                encode_output(&mut up, &out);
                // the agent's snapshot after the update: the state it became
                let state = became_forager.map_or(State::Beacon, State::Forager);
                up.state = state_to_wire(state);
                assert_eq!(decode_beacon_action(&up), Some(act), "{act:?}");
            }
        }
    }

    #[test]
    fn messages_round_trip_bit_exactly() {
        let b = BeaconMsg {
            w: [0.1, 1e-300, 0.5, 0.0],
            v: [
                Vec2::new(-0.3, 0.7),
                Vec2::new(1.0 / 3.0, 0.0),
                Vec2::new(0.0, -0.1),
                Vec2::zeros(),
            ],
        };
        assert_eq!(beacon_from_wire(&beacon_to_wire(&b)), b);
        let f = ForagerMsg {
            state: Foraging::F2,
            delta: [0.0, 0.8],
            v: Vec2::new(0.25, -0.0),
            in_region: true,
        };
        assert_eq!(forager_from_wire(&forager_to_wire(&f)), Some(f));
        for s in [
            State::Beacon,
            State::Forager(Foraging::F1),
            State::Forager(Foraging::F2),
            State::Forager(Foraging::leg(3).unwrap()),
        ] {
            assert_eq!(state_from_wire(state_to_wire(s)), Some(s));
        }
        for r in [
            Region {
                in_nest: true,
                ..Default::default()
            },
            Region {
                waypoints: 0b10,
                ..Default::default()
            },
        ] {
            assert_eq!(region_from_wire(region_to_wire(r)), r);
        }
    }
}
