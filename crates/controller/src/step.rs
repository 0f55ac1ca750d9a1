//! One agent step, the same under both clocks: a host turns what arrived (a lockstep phase
//! frame, or the real-time receive buffer) into an [`Input`], calls [`step`], and reports
//! the [`Output`] and the agent's [`Snapshot`]. The in-process engine, the agent process (both
//! clocks) and a hardware gateway sequence the controller through this one function.

use crate::controller::{
    goal_reached, heading_after_move, Agent, BeaconAction, ForagerAction, Trip,
};
use crate::messages::{Beacon, ForagerMsg, Region, State, MAX_LEGS};
use crate::params::ControllerParams;
use crate::reflex::command_of;
use crate::Vec2;

/// What the world knows of an agent's controller: what the agent last reported. `L` is the
/// number of legs its beacon memory holds (as [`Agent`]'s).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Snapshot<const L: usize = MAX_LEGS> {
    /// Its role.
    pub state: State,
    /// Its compass heading α (rad).
    pub heading: f64,
    /// Its beacon memory's weights ω^{F_j}, one per leg.
    pub w: [f64; L],
    /// Its beacon memory's guiding velocities v^{F_j} (m/s), one per leg.
    pub v: [Vec2; L],
}

impl<const L: usize> Snapshot<L> {
    /// The snapshot of agent `a` as it is now.
    pub fn of(a: &Agent<L>) -> Snapshot<L> {
        Snapshot {
            state: a.state(),
            heading: a.heading(),
            w: a.weights(),
            v: a.guiding(),
        }
    }
    /// The phase-A broadcast of a beacon.
    pub fn broadcast(&self) -> Option<Beacon<L>> {
        self.state.is_beacon().then_some(Beacon {
            w: self.w,
            v: self.v,
        })
    }
    /// The snapshot after a post-move report ([`Agent::after_move`]) that cannot switch
    /// the agent's state: a forager outside its goal region only takes the compass as its
    /// heading, a beacon does nothing. `None` when this post-move may switch (a forager
    /// inside its goal region): only the agent can tell what happens then. A host that
    /// knows an agent's last snapshot can answer such a report for it (the process fleet
    /// does, and hands the agent the report with its next frame).
    pub fn after_quiet_move(&self, compass: f64, region: Region, legs: usize) -> Option<Self> {
        match self.state {
            State::Beacon => Some(*self),
            State::Forager(s) => match goal_reached(s, region, legs) {
                Some(_) => None,
                None => Some(Snapshot {
                    heading: heading_after_move(self.heading, compass),
                    ..*self
                }),
            },
        }
    }

    /// The same snapshot in a record of `M` legs (see [`Beacon::resize`]).
    pub fn resize<const M: usize>(&self) -> Snapshot<M> {
        let b = Beacon {
            w: self.w,
            v: self.v,
        }
        .resize::<M>();
        Snapshot {
            state: self.state,
            heading: self.heading,
            w: b.w,
            v: b.v,
        }
    }
}

/// What one step gives the agent to act on.
#[derive(Clone, Copy, Debug)]
pub enum Input<'a, const L: usize = MAX_LEGS> {
    /// Lockstep phase B (a forager): the beacons it heard and its region flags.
    ForagerAct {
        /// Its region flags.
        region: Region,
        /// The beacon broadcasts it heard in phase A.
        beacons: &'a [Beacon<L>],
    },
    /// Lockstep, after phase B's move: compass and region flags now.
    PostMove {
        /// Its compass heading after the move (rad; not finite: no reading).
        compass: f64,
        /// Its region flags after the move.
        region: Region,
    },
    /// Lockstep phase C (a beacon): the forager broadcasts of phase B (at most n_buf) and
    /// the beacon broadcasts of phase A it heard.
    BeaconUpdate {
        /// The forager broadcasts it heard in phase B.
        foragers: &'a [ForagerMsg],
        /// The beacon broadcasts it heard in phase A.
        beacons: &'a [Beacon<L>],
        /// The summed weights of its own phase-A broadcast as the others heard it (3.16
        /// with 5.9 noise); `None`: its exact sum.
        own_on_air: Option<f64>,
    },
    /// Lockstep phase C (a beacon) in a dynamic world: an obstacle pushed it aside this
    /// step (it switches to foraging instead of updating).
    Pushed,
    /// Real-time clock: everything in the receive buffer since the last step. A forager
    /// first checks its region (a trip), then acts; a beacon updates.
    Async {
        /// Its compass heading now (rad; not finite: no reading).
        compass: f64,
        /// Its region flags now.
        region: Region,
        /// The beacon broadcasts received.
        beacons: &'a [Beacon<L>],
        /// The forager broadcasts received.
        foragers: &'a [ForagerMsg],
    },
}

/// What one step decided.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Output {
    /// The trip a forager completed this step, if any.
    pub trip: Option<Trip>,
    /// What a forager did (`None` for a beacon or a post-move).
    pub forager: Option<ForagerAction>,
    /// What a beacon did (`None` for a forager).
    pub beacon: Option<BeaconAction>,
}

impl Output {
    /// The robot side's motor command (heading, speed) this decision sets: a mover's new
    /// velocity, a moving beacon's step, else standing still.
    pub fn command(&self) -> (f64, f64) {
        let v = match (self.forager, self.beacon) {
            (Some(ForagerAction::Move { velocity, .. }), _) => Some(velocity),
            (_, Some(BeaconAction { velocity, .. })) => velocity,
            _ => None,
        };
        v.map(|v| command_of(v.x, v.y)).unwrap_or((0.0, 0.0))
    }
}

/// Run one step of agent `a` on `input`.
pub fn step<const L: usize>(a: &mut Agent<L>, p: &ControllerParams, input: &Input<L>) -> Output {
    let mut out = Output::default();
    match *input {
        Input::ForagerAct { region, beacons } => out.forager = a.forager_act(p, beacons, region),
        Input::PostMove { compass, region } => out.trip = a.after_move(compass, region, p.legs),
        Input::BeaconUpdate {
            foragers,
            beacons,
            own_on_air,
        } => out.beacon = a.beacon_update_heard(p, foragers, beacons, own_on_air),
        Input::Pushed => out.beacon = a.pushed_by_obstacle(),
        Input::Async {
            compass,
            region,
            beacons,
            foragers,
        } => match a.state() {
            State::Forager(_) => {
                out.trip = a.after_move(compass, region, p.legs);
                out.forager = a.forager_act(p, beacons, region);
            }
            State::Beacon => out.beacon = a.beacon_update(p, foragers, beacons),
        },
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Foraging;

    /// Every region combination of a 4-leg tour (nest, food, two waypoints).
    fn regions() -> impl Iterator<Item = Region> {
        (0u8..16).map(|b| Region {
            in_nest: b & 1 != 0,
            in_food: b & 2 != 0,
            waypoints: b >> 2,
        })
    }

    #[test]
    fn a_quiet_post_move_answered_from_the_snapshot_is_what_the_agent_does() {
        let mut quiet = 0;
        let mut switching = 0;
        for legs in 2..=MAX_LEGS {
            let states = std::iter::once(State::Beacon)
                .chain((0..legs).filter_map(Foraging::leg).map(State::Forager));
            for state in states {
                for region in regions() {
                    for compass in [0.3, -2.9, 3.5, f64::NAN] {
                        let mut a = Agent::new(7, 3, state, 1.25);
                        let before = Snapshot::of(&a);
                        let trip = a.after_move(compass, region, legs);
                        match before.after_quiet_move(compass, region, legs) {
                            Some(s) => {
                                quiet += 1;
                                assert_eq!(trip, None, "{state:?} in {region:?}: a trip");
                                let after = Snapshot::of(&a);
                                // NaN-free comparison of the heading (bit for bit)
                                assert_eq!(s.heading.to_bits(), after.heading.to_bits());
                                assert_eq!((s.state, s.w, s.v), (after.state, after.w, after.v));
                            }
                            None => {
                                switching += 1;
                                assert!(trip.is_some(), "{state:?} in {region:?}: no trip");
                            }
                        }
                    }
                }
            }
        }
        assert!(
            quiet > 0 && switching > 0,
            "{quiet} quiet, {switching} switching"
        );
    }
}
