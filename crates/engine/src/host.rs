//! The in-process agent host: the controllers live in this process and are called directly
//! (in parallel for large swarms; every agent owns its generator, so the result does not
//! depend on the thread count).

use crate::agent_host::{AgentHost, BeaconReq, BeaconRound, ForagerReq, Heard, PostMoveReq, Reply};
use crate::config::Config;
use crate::par::{for_each_by_id, Visit, PARALLEL_FROM};
use crate::world::MotorReq;
use swarm_controller::reflex::{command_of, Reflex};
use swarm_controller::step::Snapshot;
use swarm_controller::{
    Agent, Beacon, BeaconAction, ControllerParams, ForagerAction, ForagerMsg, Trip, Vec2, MAX_LEGS,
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
struct Robot<const L: usize> {
    agent: Agent<L>,
    target: Option<Vec2>,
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
/// reply carrying the agent's snapshot afterwards and setting the agent's motor target to
/// `target(reply)`. Requests are in strictly increasing id order (the driver builds every
/// round in id order). `out`'s slots are reused: all of them are overwritten.
fn answer<const L: usize, Q, T, F>(
    robots: &mut [Robot<L>],
    reqs: &[Q],
    id: impl Fn(&Q) -> u32 + Sync,
    f: F,
    target: impl Fn(Option<T>) -> Option<Vec2> + Sync,
    ahead: impl Fn(&Q) + Sync,
    out: &mut Vec<Reply<T, L>>,
) where
    Q: Sync,
    T: Send + Copy,
    F: Fn(&Q, &mut Agent<L>, &mut Scratch<L>) -> Option<T> + Sync + Send,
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
        let act = f(q, &mut r.agent, s);
        r.target = target(act);
        *rep = Reply {
            out: act,
            snap: Some(Snapshot::of(&r.agent)),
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

    fn forager_round(
        &mut self,
        _step: u64,
        reqs: &[ForagerReq],
        heard: Heard<'_, Beacon<L>>,
        out: &mut Vec<Reply<ForagerAction, L>>,
    ) {
        let p = &self.params;
        let f = |r: &ForagerReq, a: &mut Agent<L>, s: &mut Scratch<L>| {
            heard.fill(r.heard, &mut s.beacons);
            a.forager_act(p, &s.beacons, r.region)
        };
        let target = |act| match act {
            Some(ForagerAction::Move { velocity, .. }) => Some(velocity),
            _ => None,
        };
        let ahead = |r: &ForagerReq| heard.prefetch(r.heard);
        answer(&mut self.robots, reqs, |r| r.id, f, target, ahead, out);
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
        let after = |r: &PostMoveReq, a: &mut Agent<L>, _: &mut Scratch<L>| {
            Some(a.after_move(r.compass, r.region, p.legs))
        };
        answer(
            &mut self.robots,
            post,
            |r| r.id,
            after,
            |_| None,
            |_| (),
            post_out,
        );
        let update = |r: &BeaconReq, a: &mut Agent<L>, s: &mut Scratch<L>| {
            if r.pushed {
                return a.pushed_by_obstacle();
            }
            heard_f.fill(r.foragers, &mut s.foragers);
            heard_b.fill(r.beacons, &mut s.beacons);
            a.beacon_update_heard(p, &s.foragers, &s.beacons, Some(r.own_on_air))
        };
        let target = |act: Option<BeaconAction>| act.and_then(|a| a.velocity);
        let ahead = |r: &BeaconReq| {
            heard_f.prefetch(r.foragers);
            heard_b.prefetch(r.beacons);
        };
        answer(&mut self.robots, reqs, |r| r.id, update, target, ahead, out);
    }
}
