//! Conversions between the controller's types and the iceoryx2 wire types of
//! `swarm-protocol` (feature `process`). Used by the agent process and by the world-server,
//! so both sides map the same way.

use crate::{BeaconMsg, ForagerMsg, Foraging, Region, State, Vec2};
use swarm_protocol::{region, state, BeaconWire, ForagerWire};

#[inline]
fn v2(a: [f64; 2]) -> Vec2 {
    Vec2::new(a[0], a[1])
}
#[inline]
fn arr(v: Vec2) -> [f64; 2] {
    [v.x, v.y]
}

pub fn beacon_to_wire(m: &BeaconMsg) -> BeaconWire {
    BeaconWire {
        w: m.w,
        v: [arr(m.v[0]), arr(m.v[1])],
    }
}

pub fn beacon_from_wire(w: &BeaconWire) -> BeaconMsg {
    BeaconMsg {
        w: w.w,
        v: [v2(w.v[0]), v2(w.v[1])],
    }
}

pub fn foraging_to_wire(f: Foraging) -> u8 {
    match f {
        Foraging::F1 => state::F1,
        Foraging::F2 => state::F2,
    }
}

pub fn foraging_from_wire(s: u8) -> Option<Foraging> {
    match s {
        state::F1 => Some(Foraging::F1),
        state::F2 => Some(Foraging::F2),
        _ => None,
    }
}

pub fn state_to_wire(s: State) -> u8 {
    match s {
        State::Beacon => state::BEACON,
        State::Forager(f) => foraging_to_wire(f),
    }
}

pub fn state_from_wire(s: u8) -> Option<State> {
    match s {
        state::BEACON => Some(State::Beacon),
        other => foraging_from_wire(other).map(State::Forager),
    }
}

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

pub fn region_to_wire(r: Region) -> u8 {
    (if r.in_nest { region::IN_NEST } else { 0 }) | (if r.in_food { region::IN_FOOD } else { 0 })
}

pub fn region_from_wire(bits: u8) -> Region {
    Region {
        in_nest: bits & region::IN_NEST != 0,
        in_food: bits & region::IN_FOOD != 0,
    }
}

pub fn vec_to_wire(v: Vec2) -> [f64; 2] {
    arr(v)
}

pub fn vec_from_wire(a: [f64; 2]) -> Vec2 {
    v2(a)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_round_trip_bit_exactly() {
        let b = BeaconMsg {
            w: [0.1, 1e-300],
            v: [Vec2::new(-0.3, 0.7), Vec2::new(1.0 / 3.0, 0.0)],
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
        ] {
            assert_eq!(state_from_wire(state_to_wire(s)), Some(s));
        }
        let r = Region {
            in_nest: true,
            in_food: false,
        };
        assert_eq!(region_from_wire(region_to_wire(r)), r);
    }
}
