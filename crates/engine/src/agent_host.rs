//! The host contract: what the one driver ([`crate::lockstep::Lockstep`]) asks of the agents,
//! wherever they run, and what they answer. An agent host is the in-process host
//! ([`crate::host::InProcessHost`]), the process fleet (`swarm-fleet`) or a test's mock; each
//! round is one call with every request of a phase, answered in request order.

use swarm_controller::step::Snapshot;
use swarm_controller::{Beacon, BeaconAction, ForagerAction, ForagerMsg, Region, Trip, MAX_LEGS};

/// What a host observed about an agent outside the phases.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HostEvent {
    /// It missed several deadlines in a row (the fleet host: `DEAD_AFTER_MISSES`; or sent nothing
    /// for a while): it is no longer waited for.
    Stalled,
    /// A stalled agent answered again (late, not dead): memory kept.
    Returned,
    /// A fresh process announced itself in the agent's slot (memory lost).
    Respawned,
    /// The agent's process ended (its supervisor reaped it): memory lost; only a fresh
    /// process takes the slot back.
    Died,
    /// Paused from outside the run (the live view's SIGSTOP of one robot): not waited for
    /// and not counted dead, memory kept, until [`HostEvent::Resumed`].
    Held,
    /// A [`HostEvent::Held`] agent goes on.
    Resumed,
}

/// Phase B request to forager `id`: its region flags and what it heard
/// (`heard[a..b]` of the round's beacon buffer).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ForagerReq {
    /// The forager's agent id.
    pub id: u32,
    /// Its compass reading (rad).
    pub compass: f64,
    /// Its region flags.
    pub region: Region,
    /// The range `(a, b)` of the beacon broadcasts it heard.
    pub heard: (u32, u32),
}

/// After phase B's move: compass and region of forager `id`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PostMoveReq {
    /// The forager's agent id.
    pub id: u32,
    /// Its compass reading after the move (rad).
    pub compass: f64,
    /// Its region flags after the move.
    pub region: Region,
}

/// Phase C request to beacon `id`: the forager broadcasts (`foragers[a..b]`) and beacon
/// broadcasts (`beacons[a..b]`) it heard, and the summed weights of its own phase-A
/// broadcast as it went on air (`own_on_air`, with the 5.9 noise: what the others compare
/// their sums with, so that 3.16 compares like with like).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BeaconReq {
    /// The beacon's agent id.
    pub id: u32,
    /// Its compass reading (rad).
    pub compass: f64,
    /// The range `(a, b)` of the forager broadcasts it heard.
    pub foragers: (u32, u32),
    /// The range `(a, b)` of the beacon broadcasts it heard.
    pub beacons: (u32, u32),
    /// The summed weights of its own phase-A broadcast as it went on air.
    pub own_on_air: f64,
    /// Dynamic worlds: an obstacle pushed this beacon aside at the start of the step (with
    /// `world.pushed_beacon = "forager"`): it switches to foraging instead of updating.
    pub pushed: bool,
}

/// What the receivers of a phase heard: for each receiver a range of `slots`, each slot
/// indexing the phase's messages on air (`air`). The driver hands the hosts slots rather
/// than copies, so a phase moves 4 bytes per delivery whatever a message's size (a beacon
/// broadcast carries every leg of a tour).
#[derive(Clone, Copy, Debug)]
pub struct Heard<'a, T> {
    /// The phase's messages on air.
    pub air: &'a [T],
    /// Indices into `air`; a request's range selects its receiver's slots.
    pub slots: &'a [u32],
}

impl<'a, T: Copy> Heard<'a, T> {
    /// The messages of `range` (a request's `(start, end)`), in the order they were heard.
    #[inline]
    pub fn get(&self, range: (u32, u32)) -> impl ExactSizeIterator<Item = T> + 'a {
        let air = self.air;
        self.slots[range.0 as usize..range.1 as usize]
            .iter()
            .map(move |&s| air[s as usize])
    }
    /// A hint that the messages of `range` will be read soon.
    #[inline]
    pub fn prefetch(&self, range: (u32, u32)) {
        for &s in &self.slots[range.0 as usize..range.1 as usize] {
            crate::par::prefetch(&self.air[s as usize]);
        }
    }
    /// The messages of `range` copied into `out` (cleared first).
    #[inline]
    pub fn fill(&self, range: (u32, u32), out: &mut Vec<T>) {
        out.clear();
        out.extend(self.get(range));
    }
}

/// The requests of phase C: the movers' post-move reports and the beacons' updates, with
/// what the beacons heard.
#[derive(Clone, Copy, Debug)]
pub struct BeaconRound<'a, const L: usize = MAX_LEGS> {
    /// The movers of phase B, reporting where they arrived (in id order).
    pub post: &'a [PostMoveReq],
    /// The beacons' update requests (in id order).
    pub reqs: &'a [BeaconReq],
    /// The foragers' broadcasts the beacons heard.
    pub heard_f: Heard<'a, ForagerMsg>,
    /// The beacons' broadcasts the beacons heard.
    pub heard_b: Heard<'a, Beacon<L>>,
}

/// A reply; `None` means the agent did not answer in time (silent and still this step).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reply<T, const L: usize = MAX_LEGS> {
    /// The agent's answer (`None`: no answer in time).
    pub out: Option<T>,
    /// The agent's snapshot after answering, if it sent one.
    pub snap: Option<Snapshot<L>>,
}

/// The agents, wherever they run. `L`: the legs of the beacon records the host is handed
/// and answers with ([`MAX_LEGS`] for the process fleet and the gateway; the in-process
/// engine picks 2 for runs without a tour).
pub trait AgentHost<const L: usize = MAX_LEGS> {
    /// Phase B: one reply per request, in order. `out` holds the previous round's replies
    /// (its buffer is kept from step to step): the host replaces them.
    fn forager_round(
        &mut self,
        step: u64,
        reqs: &[ForagerReq],
        heard: Heard<'_, Beacon<L>>,
        out: &mut Vec<Reply<ForagerAction, L>>,
    );
    /// Phase C (and the post-move report of the movers): one reply per request of `round`,
    /// in order; `post_out` (one per mover) and `out` (one per beacon) hold the previous
    /// round's replies, which the host replaces.
    fn beacon_round(
        &mut self,
        step: u64,
        round: BeaconRound<'_, L>,
        post_out: &mut Vec<Reply<Option<Trip>, L>>,
        out: &mut Vec<Reply<BeaconAction, L>>,
    );
    /// Failure injection: agent `id` is disabled (`true`) or enabled again.
    fn set_disabled(&mut self, _id: u32, _disabled: bool) {}
    /// A scheduled crash: agent `id` ends now (a process host kills the process).
    fn crash(&mut self, _id: u32) {}
    /// A scheduled respawn: agent `id` starts again as a fresh agent whose first compass
    /// reading is `compass` (the run state resets its snapshot). False if it could not.
    fn respawn(&mut self, _id: u32, _compass: f64) -> bool {
        false
    }
    /// What the host observed about agents outside the phases since the last call (stalled
    /// agents, returned ones, fresh processes).
    fn events(&mut self, _out: &mut Vec<(u32, HostEvent)>) {}
    /// The controllers themselves, when they live in this process ([`crate::InProcessHost`]):
    /// the driver then calls each agent inside its own phase loops instead of handing the
    /// host rounds of requests (the same answers, without building requests and replies).
    /// `None` (every other host): rounds.
    fn local(&mut self) -> Option<crate::host::LocalAgents<'_, L>> {
        None
    }
    /// A motor tick (worlds with bodies): wheel speeds `[left, right]` per request, in
    /// order. Hosts without a robot side answer standing still.
    fn motor_round(
        &mut self,
        _tick: u64,
        reqs: &[crate::world::MotorReq],
        out: &mut Vec<[f64; 2]>,
    ) {
        out.clear();
        out.resize(reqs.len(), [0.0, 0.0]);
    }
}
