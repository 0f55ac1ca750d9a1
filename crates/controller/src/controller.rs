//! The agent state machine: one beacon/forager with its memory and its own generator.
//!
//! A host drives it through the phases of docs/spec.md §3:
//! * phase A: [`Agent::beacon_broadcast`] for every beacon;
//! * phase B: [`Agent::forager_act`] for every forager, then the world moves it and reports
//!   its compass and region flags to [`Agent::after_move`];
//! * phase C: [`Agent::beacon_update`] for every beacon (not for one that became a beacon
//!   in this step's phase B).
//!
//! In the real-time mode a host calls the same functions on each agent's own timer.

use crate::equations;
use crate::messages::{weight_sum, Beacon, ForagerMsg, Foraging, Region, State, MAX_LEGS};
use crate::params::{ControllerParams, Evaporation, RandomTurn, Reversal, VelocitySource};
use crate::seeding::{rng_for, Stream, SwarmRng};
use crate::Vec2;
use rand::Rng;
use rand_distr::{Distribution, Normal};
use std::f64::consts::PI;

/// What a forager does in phase B.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ForagerAction {
    /// It heard no beacon: it became a beacon on the spot (zeroed memory) and does not move.
    BecameBeacon,
    /// It broadcasts `broadcast` (`None`: it stays silent, event-triggered updates) and
    /// moves with `velocity` for τ.
    Move {
        /// Its phase-B message (`None`: silent this step).
        broadcast: Option<ForagerMsg>,
        /// The velocity to move with for τ (m/s).
        velocity: Vec2,
    },
}

/// What a beacon does in phase C.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BeaconAction {
    /// Moving beacons: the velocity to move with for τ (the world may block it).
    pub velocity: Option<Vec2>,
    /// Switching: it returned to this foraging state (memory reset).
    pub became_forager: Option<Foraging>,
}

/// A completed trip (R6): F1→F2 inside T, or F2→F1 inside S; on a tour a completed leg
/// F_j→F_{(j mod K)+1} inside R_{j mod K}.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Trip {
    /// The foraging state the trip started in.
    pub from: Foraging,
    /// The foraging state it switched to on arrival.
    pub to: Foraging,
}

/// The state agent `id` starts in (3.1.3): agent 0 is the first beacon, the others are F1
/// foragers; without beacons (the random baseline) every agent is an F1 forager.
pub fn initial_state(id: u64, p: &ControllerParams) -> State {
    if id == 0 && p.beacons {
        State::Beacon
    } else {
        State::Forager(Foraging::F1)
    }
}

/// Event-triggered updates: whether forager message `m` goes on air, given the beacons it
/// heard: when the mean [`equations::novelty`] over them exceeds θ. Always with the
/// extension off, and always inside S or T.
fn worth_sending<const L: usize>(
    p: &ControllerParams,
    m: &ForagerMsg,
    beacons: &[Beacon<L>],
) -> bool {
    if p.event_threshold <= 0.0 || m.in_region || beacons.is_empty() {
        return true;
    }
    let total: f64 = beacons
        .iter()
        .map(|b| equations::novelty(m, b, p.double_update, p.eta_w, p.legs))
        .sum();
    total > p.event_threshold * beacons.len() as f64
}

/// The post-move rule (3.4, 3.12) on its own: the state a forager in `s` switches to when
/// its region flags after a move are `region`, if it reached its goal (`F_j`: inside
/// `R_{j mod K}`; any other region does nothing). `legs` is the tour's K.
pub fn goal_reached(s: Foraging, region: Region, legs: usize) -> Option<Foraging> {
    let to = s.next(legs);
    region.inside(to.idx()).then_some(to)
}

/// A forager's heading after a move: the compass reading, when it gave one.
pub fn heading_after_move(heading: f64, compass: f64) -> f64 {
    if compass.is_finite() {
        wrap_angle(compass)
    } else {
        heading
    }
}

/// Wrap an angle to (−π, π].
#[inline]
pub fn wrap_angle(a: f64) -> f64 {
    // `%` returns an operand smaller than the modulus unchanged (exactly, sign of zero
    // included), so the common case skips the division
    let mut x = if a.abs() < 2.0 * PI {
        a
    } else {
        a % (2.0 * PI)
    };
    if x <= -PI {
        x += 2.0 * PI
    } else if x > PI {
        x -= 2.0 * PI
    }
    x
}

/// One agent of the swarm. `L` is how many legs its beacon memory holds: [`MAX_LEGS`]
/// (any tour) unless a host picks a smaller record for a run with fewer legs (the engine
/// uses 2 for the thesis's runs); the numbers are the same either way.
#[derive(Clone, Debug)]
pub struct Agent<const L: usize = MAX_LEGS> {
    state: State,
    /// s⁻: the foraging state before the agent last became a beacon (3.13).
    last_foraging: Foraging,
    /// Compass heading α (rad): the base of a random turn.
    heading: f64,
    /// Direction of the velocity it commanded last (unit vector), v_f = v0 · dir.
    dir: Vec2,
    /// One weight ω^{F_j} and one guiding velocity v^{F_j} per leg (legs beyond K stay 0).
    w: [f64; L],
    v: [Vec2; L],
    /// Steps spent as a forager since it last became one.
    forager_steps: u32,
    /// It reached its goal in its last move (3.12): with `reversal = "next_move"` its next
    /// move is the reversed velocity.
    just_reversed: bool,
    /// Stall escape: the strongest weight of the followed field heard since the last trip,
    /// and the steps since it last grew.
    best_w: f64,
    stalled: u32,
    rng: SwarmRng,
}

impl Agent {
    /// Agent `id` of the run with seed `seed`, in `state`, heading `heading`. Its generator is
    /// derived from `(seed, id)` only, so it is the same in every host.
    pub fn new(seed: u64, id: u64, state: State, heading: f64) -> Agent {
        Agent::with_legs(seed, id, state, heading)
    }
}

impl<const L: usize> Agent<L> {
    /// [`Agent::new`] with beacon memory for `L` legs.
    pub fn with_legs(seed: u64, id: u64, state: State, heading: f64) -> Agent<L> {
        let last_foraging = match state {
            State::Forager(f) => f,
            State::Beacon => Foraging::F1,
        };
        Agent {
            state,
            last_foraging,
            heading: wrap_angle(heading),
            dir: Vec2::new(heading.cos(), heading.sin()),
            w: [0.0; L],
            v: [Vec2::zeros(); L],
            forager_steps: 0,
            just_reversed: false,
            best_w: 0.0,
            stalled: 0,
            rng: rng_for(seed, Stream::Agent, id, 0),
        }
    }

    /// Its current role (beacon or foraging state).
    pub fn state(&self) -> State {
        self.state
    }
    /// Its compass heading α (rad).
    pub fn heading(&self) -> f64 {
        self.heading
    }
    /// Its beacon memory's weights ω^{F_j}, one per leg.
    pub fn weights(&self) -> [f64; L] {
        self.w
    }
    /// Its beacon memory's guiding velocities v^{F_j}, one per leg.
    pub fn guiding(&self) -> [Vec2; L] {
        self.v
    }
    /// s⁻: the foraging state before it last became a beacon (3.13).
    pub fn last_foraging(&self) -> Foraging {
        self.last_foraging
    }

    /// Phase A: a beacon's broadcast (ω^{F1}, ω^{F2}, v^{F1}, v^{F2}; on a tour every leg's);
    /// `None` for a forager.
    pub fn beacon_broadcast(&self) -> Option<Beacon<L>> {
        self.state.is_beacon().then_some(Beacon {
            w: self.w,
            v: self.v,
        })
    }

    fn become_beacon(&mut self, from: Foraging) {
        self.state = State::Beacon;
        self.last_foraging = from;
        self.w = [0.0; L];
        self.v = [Vec2::zeros(); L];
    }

    fn become_forager(&mut self) -> Foraging {
        let f = self.last_foraging;
        self.state = State::Forager(f);
        self.dir = Vec2::new(self.heading.cos(), self.heading.sin());
        self.w = [0.0; L];
        self.v = [Vec2::zeros(); L];
        self.forager_steps = 0;
        self.just_reversed = false;
        self.reset_stall();
        f
    }

    fn reset_stall(&mut self) {
        self.best_w = 0.0;
        self.stalled = 0;
    }

    /// Stall escape: has the followed field's strongest weight `max_w` not grown for
    /// `p.stall_steps` steps? Always `false` with the extension off.
    fn stalled(&mut self, p: &ControllerParams, max_w: f64) -> bool {
        if p.stall_steps == 0 {
            return false;
        }
        if max_w > self.best_w {
            self.best_w = max_w;
            self.stalled = 0;
        } else {
            self.stalled = self.stalled.saturating_add(1);
        }
        self.stalled >= p.stall_steps
    }

    /// Phase B for a forager that heard `beacons` (the set B_f) while sensing `region`.
    /// Returns `None` when called on a beacon.
    pub fn forager_act(
        &mut self,
        p: &ControllerParams,
        beacons: &[Beacon<L>],
        region: Region,
    ) -> Option<ForagerAction> {
        let State::Forager(s) = self.state else {
            return None;
        };
        let may_become_beacon = !p.switching || self.forager_steps >= p.min_forager_steps;
        self.forager_steps = self.forager_steps.saturating_add(1);
        if beacons.is_empty()
            && may_become_beacon
            && p.beacons
            && (p.beacon_probability >= 1.0 || self.rng.random::<f64>() < p.beacon_probability)
        {
            self.become_beacon(s);
            return Some(ForagerAction::BecameBeacon);
        }
        // Reward message (3.6): for its own state, and with double updating also for the
        // field it follows (the next leg's; with two regions: both states).
        let next = s.next(p.legs);
        let mut delta = [
            equations::reward_message(s, region, beacons, p.reward, p.lambda),
            0.0,
        ];
        if p.double_update != crate::DoubleUpdate::Off {
            delta[1] = equations::reward_message(next, region, beacons, p.reward, p.lambda);
        }
        let arrived_with = match p.velocity_source {
            VelocitySource::Commanded => self.dir * p.v0,
            VelocitySource::Compass => Vec2::new(self.heading.cos(), self.heading.sin()) * p.v0,
        };
        let msg = ForagerMsg {
            state: s,
            delta,
            v: arrived_with,
            in_region: region.any(),
        };
        let broadcast = worth_sending(p, &msg, beacons).then_some(msg);
        let reversed = std::mem::take(&mut self.just_reversed);
        if reversed && p.reversal == Reversal::NextMove {
            return Some(ForagerAction::Move {
                broadcast,
                velocity: self.dir * p.v0,
            });
        }
        // Motion (3.10, 3.11, R1): follow the field of the inverse state (on a tour: of the
        // next leg, laid by foragers that left the region this one heads for).
        let (g, max_w) = equations::guiding_vector(beacons, next);
        let explore = self.rng.random::<f64>() < p.epsilon;
        let g_norm = g.norm();
        if explore
            || self.stalled(p, max_w)
            || g_norm.is_nan()
            || g_norm <= p.g_zero
            || max_w < p.eta_w
        {
            let turn = match p.random_turn {
                RandomTurn::Uniform => self.rng.random_range(-PI..PI),
                RandomTurn::Normal => Normal::new(0.0, p.sigma_p)
                    .map(|d| d.sample(&mut self.rng))
                    .unwrap_or(0.0),
            };
            self.heading = wrap_angle(self.heading + turn);
        } else {
            self.heading = g.y.atan2(g.x);
        }
        self.dir = Vec2::new(self.heading.cos(), self.heading.sin());
        Some(ForagerAction::Move {
            broadcast,
            velocity: self.dir * p.v0,
        })
    }

    /// After a forager moved: its compass heading now (the world may have reflected it) and
    /// its region flags. Inside its goal region (F_j: R_{j mod K}; any other region does
    /// nothing) it switches state and reverses (3.4, 3.12) and the trip is returned (R6).
    /// `legs` is the tour's K (2: the thesis).
    pub fn after_move(&mut self, compass: f64, region: Region, legs: usize) -> Option<Trip> {
        let State::Forager(s) = self.state else {
            return None;
        };
        self.heading = heading_after_move(self.heading, compass);
        let to = goal_reached(s, region, legs)?;
        self.state = State::Forager(to);
        self.heading = wrap_angle(self.heading + PI);
        self.dir = -self.dir;
        self.just_reversed = true;
        self.reset_stall();
        Some(Trip { from: s, to })
    }

    /// Phase C for a beacon that heard `foragers` (at most n_buf of them) in phase B and
    /// `beacons` in phase A. Returns `None` when called on a forager. The outranking rule
    /// (3.16) compares the others' sums with this beacon's own exact phase-A sum: right for
    /// a noiseless radio; with 5.9 noise use [`Agent::beacon_update_heard`].
    pub fn beacon_update(
        &mut self,
        p: &ControllerParams,
        foragers: &[ForagerMsg],
        beacons: &[Beacon<L>],
    ) -> Option<BeaconAction> {
        self.beacon_update_heard(p, foragers, beacons, None)
    }

    /// [`Agent::beacon_update`], with `own_on_air` the summed weights of this beacon's
    /// phase-A broadcast as the others heard it (with the 5.9 noise; the world tells it).
    /// `None`: its exact sum.
    pub fn beacon_update_heard(
        &mut self,
        p: &ControllerParams,
        foragers: &[ForagerMsg],
        beacons: &[Beacon<L>],
        own_on_air: Option<f64>,
    ) -> Option<BeaconAction> {
        if !self.state.is_beacon() {
            return None;
        }
        // 3.16 compares phase-A quantities on both sides, as they went on air: the sum this
        // beacon broadcast (before this update, as the others heard it) with the sums the
        // others broadcast (as it heard them). Every receiver hears the same perturbed
        // values of a broadcast, so of two beacons that hear each other at most one leaves
        // (the larger stays; equal sums: both stay), with or without radio noise.
        let broadcast_sum = own_on_air.unwrap_or(weight_sum(&self.w));
        let updated = equations::beacon_update(
            &mut self.w,
            &mut self.v,
            foragers,
            p.rho_w,
            p.rho_v,
            p.double_update,
            p.legs,
        );
        if p.evaporation == Evaporation::EveryStep {
            for (w, _) in self.w.iter_mut().zip(updated).filter(|(_, u)| !u) {
                *w = equations::smooth(*w, p.rho_w, 0.0);
            }
        }
        let mut velocity = None;
        if p.moving_beacons && !foragers.iter().any(|f| f.in_region) {
            let vb = equations::moving_beacon_velocity(&self.v, p.vb0, p.legs);
            if vb != Vec2::zeros() {
                velocity = Some(vb);
            }
        }
        let own = weight_sum(&self.w);
        let starved = p.switching && own < p.eta_w && foragers.is_empty();
        let outranked = p.moving_beacons && beacons.iter().any(|b| b.weight_sum() > broadcast_sum);
        let became_forager = (starved || outranked).then(|| self.become_forager());
        Some(BeaconAction {
            velocity,
            became_forager,
        })
    }

    /// Dynamic worlds, instead of phase C's update: a beacon that an obstacle pushed aside
    /// returns to its last foraging state, memory reset (thesis 6.3: beacons "touched by
    /// moving obstacles" switch to foragers). Returns `None` when called on a forager.
    pub fn pushed_by_obstacle(&mut self) -> Option<BeaconAction> {
        if !self.state.is_beacon() {
            return None;
        }
        Some(BeaconAction {
            velocity: None,
            became_forager: Some(self.become_forager()),
        })
    }

    /// The velocity it commanded last, v_f = v0 · dir.
    #[inline]
    pub fn velocity(&self, v0: f64) -> Vec2 {
        self.dir * v0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::BeaconMsg;

    const NOWHERE: Region = Region {
        in_nest: false,
        in_food: false,
        waypoints: 0,
    };

    fn f1(seed: u64) -> Agent {
        Agent::new(seed, 1, State::Forager(Foraging::F1), 0.0)
    }

    fn beacon_msg(w: [f64; 2], v2: [f64; 2]) -> BeaconMsg {
        BeaconMsg::two(w, [Vec2::zeros(), Vec2::new(v2[0], v2[1])])
    }

    #[test]
    fn forager_hearing_no_beacon_becomes_beacon_with_zero_memory() {
        let p = ControllerParams::default();
        let mut a = f1(1);
        assert_eq!(
            a.forager_act(&p, &[], NOWHERE),
            Some(ForagerAction::BecameBeacon)
        );
        assert_eq!(a.state(), State::Beacon);
        assert_eq!(a.weights(), [0.0; MAX_LEGS]);
        assert_eq!(a.last_foraging(), Foraging::F1);
    }

    #[test]
    fn with_switching_a_fresh_forager_waits_two_steps_before_becoming_beacon() {
        let p = ControllerParams {
            switching: true,
            ..Default::default()
        };
        let mut a = f1(1);
        assert!(matches!(
            a.forager_act(&p, &[], NOWHERE),
            Some(ForagerAction::Move { .. })
        ));
        assert!(matches!(
            a.forager_act(&p, &[], NOWHERE),
            Some(ForagerAction::Move { .. })
        ));
        assert_eq!(
            a.forager_act(&p, &[], NOWHERE),
            Some(ForagerAction::BecameBeacon)
        );
    }

    #[test]
    fn f1_forager_follows_f2_field_when_not_exploring() {
        let p = ControllerParams {
            epsilon: 0.0,
            ..Default::default()
        };
        let mut a = f1(1);
        let bs = [beacon_msg([0.0, 0.5], [0.0, 1.0])];
        let Some(ForagerAction::Move {
            broadcast,
            velocity,
        }) = a.forager_act(&p, &bs, NOWHERE)
        else {
            panic!("expected a move")
        };
        assert!((velocity - Vec2::new(0.0, 0.25)).norm() < 1e-12);
        let broadcast = broadcast.expect("the extension is off: it always broadcasts");
        // it broadcasts the velocity it arrived with (heading 0) and Δ^{F1} = 0 + 0.8·0
        assert!((broadcast.v - Vec2::new(0.25, 0.0)).norm() < 1e-12);
        assert_eq!(broadcast.delta, [0.0, 0.0]);
        assert_eq!(broadcast.state, Foraging::F1);
    }

    /// What an F1 forager arriving with heading 0 sends after hearing two beacons whose F1
    /// memory holds its report (Δ^{F1} = 0.8·0.5 = 0.4, −v_f along −x), the second with its
    /// weight shifted by `off` (≤ 0.1, so Δ stays 0.4): novelties 0.2 (0.5 vs 0.4) and
    /// |off| / max(0.4, 0.4 + off).
    fn event_run(threshold: f64, off: f64, region: Region) -> Option<ForagerMsg> {
        let p = ControllerParams {
            epsilon: 0.0,
            event_threshold: threshold,
            ..Default::default()
        };
        let b = BeaconMsg::two([0.5, 0.5], [Vec2::new(-0.1, 0.0), Vec2::new(0.0, 1.0)]);
        let stored = BeaconMsg::two([0.4 + off, 0.5], [b.v[0], b.v[1]]);
        match f1(1).forager_act(&p, &[b, stored], region) {
            Some(ForagerAction::Move { broadcast, .. }) => broadcast,
            other => panic!("expected a move, got {other:?}"),
        }
    }

    #[test]
    fn event_triggered_forager_is_silent_when_the_beacons_already_store_its_report() {
        // mean novelty (0.2 + 0) / 2 = 0.1: news at θ = 0.05, not at θ = 0.15
        assert!(event_run(0.05, 0.0, NOWHERE).is_some());
        assert!(event_run(0.15, 0.0, NOWHERE).is_none());
        // a second beacon storing 0.1 (novelty 0.75): mean 0.475 is news at θ = 0.3
        assert!(event_run(0.3, -0.3, NOWHERE).is_some());
        // the extension off: always on air
        assert!(event_run(0.0, 0.0, NOWHERE).is_some());
    }

    #[test]
    fn event_triggered_forager_always_broadcasts_inside_a_region() {
        let in_nest = Region {
            in_nest: true,
            in_food: false,
            waypoints: 0,
        };
        assert!(event_run(10.0, 0.0, in_nest).is_some());
        assert!(event_run(10.0, 0.0, NOWHERE).is_none());
    }

    #[test]
    fn weak_field_below_eta_gives_a_random_turn() {
        let p = ControllerParams {
            epsilon: 0.0,
            ..Default::default()
        };
        let bs = [beacon_msg([0.0, 1e-6], [0.0, 1.0])];
        let mut turned = 0;
        for seed in 0..50 {
            let mut a = f1(seed);
            if let Some(ForagerAction::Move { velocity, .. }) = a.forager_act(&p, &bs, NOWHERE) {
                if (velocity - Vec2::new(0.0, 0.25)).norm() > 1e-9 {
                    turned += 1;
                }
            }
        }
        assert_eq!(turned, 50);
    }

    #[test]
    fn exploration_rate_one_always_turns_randomly_and_is_seeded() {
        let p = ControllerParams {
            epsilon: 1.0,
            ..Default::default()
        };
        let bs = [beacon_msg([0.0, 1.0], [0.0, 1.0])];
        let headings = |seed| {
            let mut a = f1(seed);
            (0..5)
                .map(|_| {
                    a.forager_act(&p, &bs, NOWHERE);
                    a.heading()
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(headings(3), headings(3));
        assert_ne!(headings(3), headings(4));
    }

    #[test]
    fn arriving_in_goal_switches_state_reverses_and_counts_a_trip() {
        let mut a = f1(1);
        let food = Region {
            in_nest: false,
            in_food: true,
            waypoints: 0,
        };
        let nest = Region {
            in_nest: true,
            in_food: false,
            waypoints: 0,
        };
        assert_eq!(a.after_move(0.5, nest, 2), None);
        let t = a.after_move(0.5, food, 2).unwrap();
        assert_eq!((t.from, t.to), (Foraging::F1, Foraging::F2));
        assert!((a.heading() - wrap_angle(0.5 + PI)).abs() < 1e-12);
        assert_eq!(a.after_move(a.heading(), food, 2), None);
        assert_eq!(
            a.after_move(a.heading(), nest, 2).map(|t| t.to),
            Some(Foraging::F1)
        );
    }

    #[test]
    fn a_forager_entering_a_region_out_of_order_completes_no_leg() {
        // a three-region tour S → T → W → S: only the region a leg heads for ends it
        let at = |r: usize| Region {
            in_nest: r == 0,
            in_food: r == 1,
            waypoints: if r >= 2 { 1 << (r - 2) } else { 0 },
        };
        let f3 = Foraging::leg(2).unwrap();
        let mut a = f1(1);
        // F1 (heading for T): the nest and the waypoint do nothing
        assert_eq!(a.after_move(0.0, at(0), 3), None);
        assert_eq!(a.after_move(0.0, at(2), 3), None);
        assert_eq!(a.state(), State::Forager(Foraging::F1));
        let t = a.after_move(0.0, at(1), 3).unwrap();
        assert_eq!((t.from, t.to), (Foraging::F1, Foraging::F2));
        // F2 (heading for W): the nest (where a two-region F2 would go) and T do nothing
        assert_eq!(a.after_move(0.0, at(0), 3), None);
        assert_eq!(a.after_move(0.0, at(1), 3), None);
        assert_eq!(a.state(), State::Forager(Foraging::F2));
        let t = a.after_move(0.0, at(2), 3).unwrap();
        assert_eq!((t.from, t.to), (Foraging::F2, f3));
        // F3 (heading for S): T and W do nothing, S closes the tour
        assert_eq!(a.after_move(0.0, at(1), 3), None);
        assert_eq!(a.after_move(0.0, at(2), 3), None);
        let t = a.after_move(0.0, at(0), 3).unwrap();
        assert_eq!((t.from, t.to), (f3, Foraging::F1));
    }

    #[test]
    fn on_a_tour_a_forager_follows_the_field_of_the_leg_that_leaves_its_target() {
        // a leg-2 forager of a three-region tour heads for W: it follows field F3 (laid by
        // foragers that left W), not F1 (which a two-region F2 follows)
        let p = ControllerParams {
            epsilon: 0.0,
            legs: 3,
            ..Default::default()
        };
        let m = BeaconMsg {
            w: [0.5, 0.0, 0.5, 0.0],
            v: [
                Vec2::new(1.0, 0.0),
                Vec2::zeros(),
                Vec2::new(0.0, 1.0),
                Vec2::zeros(),
            ],
        };
        let mut a = Agent::new(1, 1, State::Forager(Foraging::F2), 0.0);
        let Some(ForagerAction::Move { velocity, .. }) = a.forager_act(&p, &[m], NOWHERE) else {
            panic!("expected a move")
        };
        assert!((velocity - Vec2::new(0.0, 0.25)).norm() < 1e-12);
    }

    #[test]
    fn starved_beacon_returns_to_last_foraging_state_only_with_switching() {
        let mut p = ControllerParams::default();
        let mut b = Agent::new(1, 0, State::Forager(Foraging::F2), 0.0);
        b.forager_steps = 5;
        b.forager_act(&p, &[], NOWHERE);
        assert_eq!(b.state(), State::Beacon);
        assert_eq!(b.beacon_update(&p, &[], &[]).unwrap().became_forager, None);
        p.switching = true;
        let act = b.beacon_update(&p, &[], &[]).unwrap();
        assert_eq!(act.became_forager, Some(Foraging::F2));
        assert_eq!(b.state(), State::Forager(Foraging::F2));
    }

    #[test]
    fn moving_beacon_is_outranked_by_heavier_beacon_and_stays_near_regions() {
        let p = ControllerParams {
            switching: true,
            moving_beacons: true,
            ..Default::default()
        };
        let mut b = Agent::new(1, 0, State::Beacon, 0.0);
        b.w = [0.3, 0.3, 0.0, 0.0];
        b.v = [
            Vec2::new(1.0, 0.0),
            Vec2::new(0.0, 1.0),
            Vec2::zeros(),
            Vec2::zeros(),
        ];
        let fmsg = ForagerMsg {
            state: Foraging::F1,
            delta: [0.6, 0.0],
            v: Vec2::zeros(),
            in_region: false,
        };
        let act = b.beacon_update(&p, &[fmsg], &[]).unwrap();
        let vel = act.velocity.unwrap();
        assert!((vel.norm() - 0.02 * 2f64.sqrt()).abs() < 0.01);
        assert_eq!(act.became_forager, None);
        let near_region = ForagerMsg {
            in_region: true,
            ..fmsg
        };
        assert_eq!(
            b.beacon_update(&p, &[near_region], &[]).unwrap().velocity,
            None
        );
        let heavier = BeaconMsg::two([1.0, 1.0], [Vec2::zeros(); 2]);
        let act = b.beacon_update(&p, &[fmsg], &[heavier]).unwrap();
        assert_eq!(act.became_forager, Some(Foraging::F1));
        assert_eq!(b.weights(), [0.0; MAX_LEGS]);
    }

    #[test]
    fn wrap_angle_stays_in_half_open_interval() {
        for k in -20..20 {
            let a = wrap_angle(k as f64 * 0.7);
            assert!(a > -PI && a <= PI);
        }
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
    }
}
