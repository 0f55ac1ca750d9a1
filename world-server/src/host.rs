//! The in-process agent host: the controllers live in this process and are called directly
//! (in parallel for large swarms; every agent owns its generator, so the result does not
//! depend on the thread count).

use crate::lockstep::{AgentHost, AgentSnapshot, BeaconReq, ForagerReq, PostMoveReq, Reply};
use rayon::prelude::*;
use swarm_agent::{
    Agent, BeaconAction, BeaconMsg, ControllerParams, ForagerAction, ForagerMsg, Trip,
};

/// Below this many requests a round runs on one thread.
const PARALLEL_FROM: usize = 4096;

pub struct InProcessHost {
    pub params: ControllerParams,
    pub agents: Vec<Agent>,
}

/// Mutable references to `agents[id]` for increasing, unique `ids`.
fn pick(agents: &mut [Agent], ids: impl Iterator<Item = u32>) -> Vec<&mut Agent> {
    let mut out = Vec::new();
    let mut rest = agents;
    let mut base = 0usize;
    for id in ids {
        let id = id as usize;
        let (_, tail) = std::mem::take(&mut rest).split_at_mut(id - base);
        let (a, tail) = tail
            .split_first_mut()
            .expect("request ids are unique and in range");
        out.push(a);
        rest = tail;
        base = id + 1;
    }
    out
}

impl AgentHost for InProcessHost {
    fn forager_round(
        &mut self,
        _step: u64,
        reqs: &[ForagerReq],
        heard: &[BeaconMsg],
        out: &mut Vec<Reply<ForagerAction>>,
    ) {
        let p = &self.params;
        let mut agents = pick(&mut self.agents, reqs.iter().map(|r| r.id));
        let f = |(r, a): (&ForagerReq, &mut &mut Agent)| {
            let act = a.forager_act(p, &heard[r.heard.0 as usize..r.heard.1 as usize], r.region);
            Reply {
                out: act,
                snap: Some(AgentSnapshot::of(a)),
            }
        };
        if reqs.len() >= PARALLEL_FROM {
            reqs.par_iter()
                .zip(agents.par_iter_mut())
                .map(f)
                .collect_into_vec(out);
        } else {
            out.extend(reqs.iter().zip(agents.iter_mut()).map(f));
        }
    }

    fn beacon_round(
        &mut self,
        _step: u64,
        post: &[PostMoveReq],
        reqs: &[BeaconReq],
        heard_f: &[ForagerMsg],
        heard_b: &[BeaconMsg],
        post_out: &mut Vec<Reply<Option<Trip>>>,
        out: &mut Vec<Reply<BeaconAction>>,
    ) {
        let p = &self.params;
        {
            let mut agents = pick(&mut self.agents, post.iter().map(|r| r.id));
            let f = |(r, a): (&PostMoveReq, &mut &mut Agent)| {
                let trip = a.after_move(r.compass, r.region);
                Reply {
                    out: Some(trip),
                    snap: Some(AgentSnapshot::of(a)),
                }
            };
            if post.len() >= PARALLEL_FROM {
                post.par_iter()
                    .zip(agents.par_iter_mut())
                    .map(f)
                    .collect_into_vec(post_out);
            } else {
                post_out.extend(post.iter().zip(agents.iter_mut()).map(f));
            }
        }
        let mut agents = pick(&mut self.agents, reqs.iter().map(|r| r.id));
        let f = |(r, a): (&BeaconReq, &mut &mut Agent)| {
            let act = a.beacon_update(
                p,
                &heard_f[r.foragers.0 as usize..r.foragers.1 as usize],
                &heard_b[r.beacons.0 as usize..r.beacons.1 as usize],
            );
            Reply {
                out: act,
                snap: Some(AgentSnapshot::of(a)),
            }
        };
        if reqs.len() >= PARALLEL_FROM {
            reqs.par_iter()
                .zip(agents.par_iter_mut())
                .map(f)
                .collect_into_vec(out);
        } else {
            out.extend(reqs.iter().zip(agents.iter_mut()).map(f));
        }
    }
}
