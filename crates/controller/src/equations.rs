//! The update rules of the self-guided swarm, each implemented exactly once.
//! Equation numbers are the thesis's.

use crate::messages::{Beacon, ForagerMsg, Foraging, Region, MAX_LEGS};
use crate::params::DoubleUpdate;
use crate::Vec2;

/// γ_f^s (3.7): the reward `r` when a forager in state `s` is in its start region
/// (F1 inside S, F2 inside T; on a tour F_j inside R_{j−1}), else 0.
#[inline]
pub fn gamma(s: Foraging, region: Region, r: f64) -> f64 {
    if region.inside(s.idx()) {
        r
    } else {
        0.0
    }
}

/// max_{b ∈ B_f} ω_b^s, or 0 for an empty set.
#[inline]
pub fn max_weight<const L: usize>(beacons: &[Beacon<L>], s: Foraging) -> f64 {
    beacons.iter().map(|b| b.w[s.idx()]).fold(0.0_f64, f64::max)
}

/// Δ_f^s (3.6): γ_f^s + λ · max_{b ∈ B_f} ω_b^s.
#[inline]
pub fn reward_message<const L: usize>(
    s: Foraging,
    region: Region,
    beacons: &[Beacon<L>],
    r: f64,
    lambda: f64,
) -> f64 {
    gamma(s, region, r) + lambda * max_weight(beacons, s)
}

/// The guiding vector of (3.10) before normalisation, for the field of state `field`:
/// g = Σ_b ω_b^{field} v_b^{field}; also returns max_b ω_b^{field}.
#[inline]
pub fn guiding_vector<const L: usize>(beacons: &[Beacon<L>], field: Foraging) -> (Vec2, f64) {
    let i = field.idx();
    let mut g = Vec2::zeros();
    let mut max_w = 0.0_f64;
    for b in beacons {
        g += b.v[i] * b.w[i];
        max_w = max_w.max(b.w[i]);
    }
    (g, max_w)
}

/// One exponential-smoothing step x ← (1 − ρ)·x + ρ·mean, the shape of (3.8), (3.9), (3.17),
/// (3.18).
#[inline]
pub fn smooth<T>(x: T, rho: f64, mean: T) -> T
where
    T: std::ops::Mul<f64, Output = T> + std::ops::Add<Output = T>,
{
    x * (1.0 - rho) + mean * rho
}

/// What forager message `f` contributes to the field of leg `field` in a tour of `legs`
/// legs (3.8, 3.9; with double updating 3.17, 3.18, ruling R8): its Δ and its velocity
/// contribution, or `None` when it does not update that field. A forager updates its own
/// leg's field and, with double updating, the field it follows (the next leg's; with two
/// regions the other state's).
#[inline]
pub fn contribution(
    f: &ForagerMsg,
    field: Foraging,
    double: DoubleUpdate,
    legs: usize,
) -> Option<(f64, Vec2)> {
    if field == f.state {
        return Some((f.delta[0], -f.v));
    }
    if field != f.state.next(legs) {
        return None;
    }
    match double {
        DoubleUpdate::Off => None,
        DoubleUpdate::Thesis => Some((f.delta[1], -f.v)),
        DoubleUpdate::Mirrored => Some((f.delta[1], f.v)),
    }
}

/// The fields of a tour of `legs` legs, in leg order.
#[inline]
pub fn fields(legs: usize) -> impl Iterator<Item = Foraging> {
    (0..legs.min(MAX_LEGS)).filter_map(Foraging::leg)
}

/// Event-triggered updates (thesis 6.3, not a thesis equation): how much forager
/// message `f` would tell a beacon that stores `b`, in [0, 1]. For each field `f` updates
/// (see [`contribution`]): the weight's relative difference |Δ − ω| / max(|Δ|, |ω|) (0 when
/// both are below `floor`) and half the distance between the unit directions of the velocity
/// contribution and of the stored guiding velocity (1 when either is zero); the largest.
pub fn novelty<const L: usize>(
    f: &ForagerMsg,
    b: &Beacon<L>,
    double: DoubleUpdate,
    floor: f64,
    legs: usize,
) -> f64 {
    let unit = |v: Vec2| {
        let n = v.norm();
        (n > 0.0 && n.is_finite()).then(|| v / n)
    };
    let mut most = 0.0_f64;
    for field in fields(legs.min(L)) {
        let i = field.idx();
        let Some((delta, dv)) = contribution(f, field, double, legs) else {
            continue;
        };
        let scale = delta.abs().max(b.w[i].abs());
        if scale > floor {
            most = most.max(((delta - b.w[i]).abs() / scale).min(1.0));
        }
        let turn = match (unit(dv), unit(b.v[i])) {
            (Some(a), Some(c)) => (a - c).norm() * 0.5,
            _ => 1.0,
        };
        most = most.max(turn);
    }
    most
}

/// The beacon memory update (3.8, 3.9; with double updating 3.17, 3.18, ruling R8) of the
/// `legs` fields. Each field is updated only when at least one forager contributed to it
/// (R5); returns which fields were updated.
pub fn beacon_update<const L: usize>(
    w: &mut [f64; L],
    v: &mut [Vec2; L],
    foragers: &[ForagerMsg],
    rho_w: f64,
    rho_v: f64,
    double: DoubleUpdate,
    legs: usize,
) -> [bool; L] {
    let mut updated = [false; L];
    for field in fields(legs.min(L)) {
        let i = field.idx();
        let mut n = 0usize;
        let mut sum_delta = 0.0;
        let mut sum_v = Vec2::zeros();
        for f in foragers {
            if let Some((delta, dv)) = contribution(f, field, double, legs) {
                n += 1;
                sum_delta += delta;
                sum_v += dv;
            }
        }
        if n > 0 {
            let inv = 1.0 / n as f64;
            w[i] = smooth(w[i], rho_w, sum_delta * inv);
            v[i] = smooth(v[i], rho_v, sum_v * inv);
            updated[i] = true;
        }
    }
    updated
}

/// The moving-beacon velocity (3.15, ruling R7): v_b0 · (v^{F1}/|v^{F1}| + v^{F2}/|v^{F2}|),
/// zero when either guiding velocity is zero; on a tour the sum runs over the `legs` fields
/// (zero when any is zero).
#[inline]
pub fn moving_beacon_velocity<const L: usize>(v: &[Vec2; L], vb0: f64, legs: usize) -> Vec2 {
    let mut sum = Vec2::zeros();
    for (k, x) in v.iter().take(legs.clamp(1, L)).enumerate() {
        let n = x.norm();
        if !(n > 0.0 && n.is_finite()) {
            return Vec2::zeros();
        }
        sum = if k == 0 { x / n } else { sum + x / n };
    }
    sum * vb0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::BeaconMsg;

    fn beacon(w: [f64; 2], v1: [f64; 2], v2: [f64; 2]) -> BeaconMsg {
        BeaconMsg::two(w, [Vec2::new(v1[0], v1[1]), Vec2::new(v2[0], v2[1])])
    }

    fn forager(state: Foraging, delta: [f64; 2], v: [f64; 2]) -> ForagerMsg {
        ForagerMsg {
            state,
            delta,
            v: Vec2::new(v[0], v[1]),
            in_region: false,
        }
    }

    #[test]
    fn gamma_rewards_f1_in_nest_and_f2_in_food_only() {
        let nest = Region {
            in_nest: true,
            in_food: false,
            waypoints: 0,
        };
        let food = Region {
            in_nest: false,
            in_food: true,
            waypoints: 0,
        };
        assert_eq!(gamma(Foraging::F1, nest, 1.0), 1.0);
        assert_eq!(gamma(Foraging::F1, food, 1.0), 0.0);
        assert_eq!(gamma(Foraging::F2, food, 2.0), 2.0);
        assert_eq!(gamma(Foraging::F2, nest, 2.0), 0.0);
    }

    #[test]
    fn reward_message_is_gamma_plus_discounted_max() {
        let bs = [
            beacon([0.5, 0.1], [0.0; 2], [0.0; 2]),
            beacon([0.25, 0.9], [0.0; 2], [0.0; 2]),
        ];
        let nest = Region {
            in_nest: true,
            in_food: false,
            waypoints: 0,
        };
        // F1 in S: 1 + 0.8 * 0.5
        assert!((reward_message(Foraging::F1, nest, &bs, 1.0, 0.8) - 1.4).abs() < 1e-15);
        // F2 outside T: 0 + 0.8 * 0.9
        assert!((reward_message(Foraging::F2, nest, &bs, 1.0, 0.8) - 0.72).abs() < 1e-15);
        assert_eq!(
            reward_message::<MAX_LEGS>(Foraging::F2, nest, &[], 1.0, 0.8),
            0.0
        );
    }

    #[test]
    fn guiding_vector_is_weight_sum_of_velocities() {
        let bs = [
            beacon([0.0, 2.0], [9.0, 9.0], [1.0, 0.0]),
            beacon([0.0, 1.0], [9.0, 9.0], [0.0, 3.0]),
        ];
        let (g, m) = guiding_vector(&bs, Foraging::F2);
        assert_eq!(g, Vec2::new(2.0, 3.0));
        assert_eq!(m, 2.0);
    }

    #[test]
    fn beacon_update_smooths_towards_mean_of_own_state_foragers() {
        let mut w = [0.5, 0.2, 0.0, 0.0];
        let mut v = [
            Vec2::new(1.0, 0.0),
            Vec2::zeros(),
            Vec2::zeros(),
            Vec2::zeros(),
        ];
        let fs = [
            forager(Foraging::F1, [1.0, 0.0], [0.25, 0.0]),
            forager(Foraging::F1, [0.0, 0.0], [0.0, 0.25]),
        ];
        beacon_update(&mut w, &mut v, &fs, 0.1, 0.2, DoubleUpdate::Off, 2);
        // ω1 = 0.9*0.5 + 0.1*0.5 = 0.5 ; v1 = 0.8*(1,0) + 0.2*(-0.125,-0.125)
        assert!((w[0] - 0.5).abs() < 1e-15);
        assert!((v[0] - Vec2::new(0.8 - 0.025, -0.025)).norm() < 1e-15);
        // no F2 forager heard: field F2 untouched (R5)
        assert_eq!(w[1], 0.2);
        assert_eq!(v[1], Vec2::zeros());
    }

    #[test]
    fn double_update_variants_differ_only_in_opposite_state_sign() {
        let fs = [forager(Foraging::F1, [0.4, 0.6], [0.25, 0.0])];
        let z = Vec2::zeros();
        let (mut w, mut v) = ([0.0; MAX_LEGS], [z; MAX_LEGS]);
        beacon_update(&mut w, &mut v, &fs, 0.5, 0.5, DoubleUpdate::Thesis, 2);
        assert_eq!(w, [0.2, 0.3, 0.0, 0.0]);
        assert_eq!(v, [Vec2::new(-0.125, 0.0), Vec2::new(-0.125, 0.0), z, z]);
        let (mut w, mut v) = ([0.0; MAX_LEGS], [z; MAX_LEGS]);
        beacon_update(&mut w, &mut v, &fs, 0.5, 0.5, DoubleUpdate::Mirrored, 2);
        assert_eq!(w, [0.2, 0.3, 0.0, 0.0]);
        assert_eq!(v, [Vec2::new(-0.125, 0.0), Vec2::new(0.125, 0.0), z, z]);
    }

    #[test]
    fn on_a_three_leg_tour_a_forager_updates_its_own_leg_and_the_one_it_follows_only() {
        // a forager on leg 3 (heading for S) with double updating: its own field F3 and the
        // field it follows, F1's (laid by foragers that left S); never F2's
        let f3 = Foraging::leg(2).unwrap();
        let fs = [forager(f3, [0.4, 0.6], [0.25, 0.0])];
        let z = Vec2::zeros();
        let (mut w, mut v) = ([0.0; MAX_LEGS], [z; MAX_LEGS]);
        let up = beacon_update(&mut w, &mut v, &fs, 0.5, 0.5, DoubleUpdate::Mirrored, 3);
        assert_eq!(up, [true, false, true, false]);
        assert_eq!(w, [0.3, 0.0, 0.2, 0.0]);
        assert_eq!(v, [Vec2::new(0.125, 0.0), z, Vec2::new(-0.125, 0.0), z]);
        assert_eq!(f3.next(3), Foraging::F1);
        assert_eq!(Foraging::F2.next(3), f3);
        assert_eq!(Foraging::F2.next(2), Foraging::F1);
    }

    #[test]
    fn moving_beacon_velocity_sums_normalised_fields() {
        let z = Vec2::zeros();
        let v = [Vec2::new(2.0, 0.0), Vec2::new(0.0, 0.5), z, z];
        assert!((moving_beacon_velocity(&v, 0.02, 2) - Vec2::new(0.02, 0.02)).norm() < 1e-15);
        assert_eq!(
            moving_beacon_velocity(&[Vec2::new(1.0, 0.0), z, z, z], 0.02, 2),
            Vec2::zeros()
        );
        // on a three-leg tour a zero third field stops it
        assert_eq!(moving_beacon_velocity(&v, 0.02, 3), Vec2::zeros());
    }
}
