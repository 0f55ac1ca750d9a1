//! The in-process agent host: the controllers live in this process and are called directly
//! (in parallel for large swarms; every agent owns its generator, so the result does not
//! depend on the thread count).
//!
//! The host answers the driver's rounds like any other host, and it also lends its agents
//! to the driver ([`AgentHost::local`]): the driver then calls each agent inside its own
//! phase loops, with no round of requests and replies in between. Both ways run the same
//! per-agent code ([`Robot`]'s methods), so they give the same run (tested).

use crate::agent_host::{AgentHost, BeaconReq, BeaconRound, ForagerReq, Heard, PostMoveReq, Reply};
use crate::config::Config;
use crate::par::{for_each_by_id, Visit, PARALLEL_FROM};
use crate::world::MotorReq;
use swarm_controller::reflex::{command_of, Reflex};
use swarm_controller::step::Snapshot;
use swarm_controller::{
    Agent, Beacon, BeaconAction, ControllerParams, ForagerAction, ForagerMsg, Region, Trip, Vec2,
    MAX_LEGS,
};

/// `L`: the legs of the agents' beacon memories (see [`swarm_controller::Agent`]).
pub struct InProcessHost<const L: usize = MAX_LEGS> {
    /// The controller parameters every agent runs with.
    pub params: ControllerParams,
    seed: u64,
    reflex_params: swarm_controller::reflex::ReflexParams,
    robots: Vec<Robot<L>>,
    /// The robot side of worlds with bodies: each agent's motor loop, which turns the
    /// velocity the agent last commanded into a motor command (heading, speed) on the motor
    /// ticks (worlds without bodies have none).
    reflex: Vec<Reflex>,
}

/// An agent with the velocity its own last decision commanded (`None`: stand still), kept
/// next to it so that a round's parallel visit sets both.
pub(crate) struct Robot<const L: usize> {
    agent: Agent<L>,
    target: Option<Vec2>,
}

impl<const L: usize> Robot<L> {
    /// Phase B: the agent's answer to the beacons it heard in `region`; a move sets its
    /// motor target.
    #[inline]
    pub(crate) fn forager_act(
        &mut self,
        p: &ControllerParams,
        heard: &[Beacon<L>],
        region: Region,
    ) -> Option<ForagerAction> {
        let act = self.agent.forager_act(p, heard, region);
        self.target = match act {
            Some(ForagerAction::Move { velocity, .. }) => Some(velocity),
            _ => None,
        };
        act
    }

    /// After phase B's move: the agent's post-move report (a trip, if it reached its goal);
    /// it stands still until its next decision.
    #[inline]
    pub(crate) fn after_move(
        &mut self,
        p: &ControllerParams,
        compass: f64,
        region: Region,
    ) -> Option<Option<Trip>> {
        let trip = self.agent.after_move(compass, region, p.legs);
        self.target = None;
        Some(trip)
    }

    /// Phase C: a beacon's update from what it heard (or its switch when an obstacle
    /// pushed it); a moving beacon's step sets its motor target.
    #[inline]
    pub(crate) fn beacon_update(
        &mut self,
        p: &ControllerParams,
        r: &BeaconReq,
        foragers: &[ForagerMsg],
        beacons: &[Beacon<L>],
    ) -> Option<BeaconAction> {
        let act = if r.pushed {
            self.agent.pushed_by_obstacle()
        } else {
            self.agent
                .beacon_update_heard(p, foragers, beacons, Some(r.own_on_air))
        };
        self.target = act.and_then(|a| a.velocity);
        act
    }

    /// The agent's snapshot now.
    #[inline]
    pub(crate) fn snapshot(&self) -> Snapshot<L> {
        Snapshot::of(&self.agent)
    }
}

/// The agents of an in-process host, lent to the driver ([`AgentHost::local`]) so that it
/// calls them inside its phase loops.
pub struct LocalAgents<'a, const L: usize> {
    pub(crate) params: &'a ControllerParams,
    pub(crate) robots: &'a mut [Robot<L>],
}

impl<const L: usize> InProcessHost<L> {
    /// A host for `agents` under `cfg` (each with its own motor loop, none commanded yet).
    pub fn new(cfg: &Config, agents: Vec<Agent<L>>) -> InProcessHost<L> {
        let rp = crate::elisa3::reflex_params(cfg);
        let n = agents.len();
        InProcessHost {
            params: cfg.controller.clone(),
            seed: cfg.run.seed,
            reflex_params: rp.clone(),
            robots: agents
                .into_iter()
                .map(|agent| Robot {
                    agent,
                    target: None,
                })
                .collect(),
            reflex: (0..n).map(|_| Reflex::new(rp.clone())).collect(),
        }
    }
}

/// A worker's buffers for the messages one agent heard (the driver hands out slots; the
/// controller reads slices).
#[derive(Default)]
struct Scratch<const L: usize> {
    beacons: Vec<Beacon<L>>,
    foragers: Vec<ForagerMsg>,
}

/// Answer one request per agent with `f` (on all cores for large rounds) into `out`, each
/// reply carrying the agent's snapshot afterwards. Requests are in strictly increasing id
/// order (the driver builds every round in id order). `out`'s slots are reused: all of
/// them are overwritten.
fn answer<const L: usize, Q, T, F>(
    robots: &mut [Robot<L>],
    reqs: &[Q],
    id: impl Fn(&Q) -> u32 + Sync,
    f: F,
    ahead: impl Fn(&Q) + Sync,
    out: &mut Vec<Reply<T, L>>,
) where
    Q: Sync,
    T: Send + Copy,
    F: Fn(&Q, &mut Robot<L>, &mut Scratch<L>) -> Option<T> + Sync + Send,
{
    let unset = Reply {
        out: None,
        snap: None,
    };
    out.resize(reqs.len(), unset);
    let grain = if reqs.len() >= PARALLEL_FROM {
        PARALLEL_FROM / 4
    } else {
        usize::MAX
    };
    let g = |s: &mut Scratch<L>, _: u32, r: &mut Robot<L>, q: &Q, rep: &mut Reply<T, L>| {
        let act = f(q, r, s);
        *rep = Reply {
            out: act,
            snap: Some(r.snapshot()),
        };
    };
    let id = |j: usize| id(&reqs[j]);
    let visit = Visit {
        id: &id,
        grain,
        init: &Scratch::default,
        f: &g,
        ahead: &ahead,
    };
    for_each_by_id(robots, reqs, out, &visit);
}

impl<const L: usize> AgentHost<L> for InProcessHost<L> {
    /// A crash removes the agent's memory: nothing runs for it until a respawn.
    fn crash(&mut self, id: u32) {
        self.robots[id as usize].target = None;
    }

    /// A fresh agent (initial state and generator) in the slot, as the agent process does.
    fn respawn(&mut self, id: u32, compass: f64) -> bool {
        let i = id as usize;
        self.robots[i] = Robot {
            agent: crate::run_state::fresh_agent::<L>(self.seed, id, &self.params, compass),
            target: None,
        };
        self.reflex[i] = Reflex::new(self.reflex_params.clone());
        true
    }

    fn local(&mut self) -> Option<LocalAgents<'_, L>> {
        Some(LocalAgents {
            params: &self.params,
            robots: &mut self.robots,
        })
    }

    fn forager_round(
        &mut self,
        _step: u64,
        reqs: &[ForagerReq],
        heard: Heard<'_, Beacon<L>>,
        out: &mut Vec<Reply<ForagerAction, L>>,
    ) {
        let p = &self.params;
        let f = |r: &ForagerReq, a: &mut Robot<L>, s: &mut Scratch<L>| {
            heard.fill(r.heard, &mut s.beacons);
            a.forager_act(p, &s.beacons, r.region)
        };
        let ahead = |r: &ForagerReq| heard.prefetch(r.heard);
        answer(&mut self.robots, reqs, |r| r.id, f, ahead, out);
    }

    fn motor_round(&mut self, _tick: u64, reqs: &[MotorReq], out: &mut Vec<[f64; 2]>) {
        out.clear();
        for r in reqs {
            let i = r.id as usize;
            let (heading, speed) = self.robots[i]
                .target
                .map_or((0.0, 0.0), |v| command_of(v.x, v.y));
            out.push(self.reflex[i].tick_at(heading, r.compass, &r.ir, speed));
        }
    }

    fn beacon_round(
        &mut self,
        _step: u64,
        round: BeaconRound<'_, L>,
        post_out: &mut Vec<Reply<Option<Trip>, L>>,
        out: &mut Vec<Reply<BeaconAction, L>>,
    ) {
        let BeaconRound {
            post,
            reqs,
            heard_f,
            heard_b,
        } = round;
        let p = &self.params;
        let after = |r: &PostMoveReq, a: &mut Robot<L>, _: &mut Scratch<L>| {
            a.after_move(p, r.compass, r.region)
        };
        answer(&mut self.robots, post, |r| r.id, after, |_| (), post_out);
        let update = |r: &BeaconReq, a: &mut Robot<L>, s: &mut Scratch<L>| {
            if !r.pushed {
                heard_f.fill(r.foragers, &mut s.foragers);
                heard_b.fill(r.beacons, &mut s.beacons);
            }
            a.beacon_update(p, r, &s.foragers, &s.beacons)
        };
        let ahead = |r: &BeaconReq| {
            heard_f.prefetch(r.foragers);
            heard_b.prefetch(r.beacons);
        };
        answer(&mut self.robots, reqs, |r| r.id, update, ahead, out);
    }
}
