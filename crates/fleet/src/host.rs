//! The process-fleet agent host: every agent is its own process, reached over the run's table
//! (`swarm-protocol`). The world-server drives the same [`Lockstep`](swarm_engine::Lockstep) phases
//! as the in-process engine; this host turns each request into a downlink frame, waits for
//! the uplinks until the phase deadline, and maps them back. An agent that misses the
//! deadline is silent and still for that step; its late answer is discarded. Every uplink is
//! attributed to the service it arrived on, validated, and rejected (and counted) when bad.

use std::time::{Duration, Instant};
use swarm_controller::step::Snapshot;
use swarm_controller::{BeaconAction, BeaconMsg, ForagerAction, ForagerMsg, State, Trip};
use swarm_engine::Counters;
use swarm_engine::{AgentHost, BeaconRound, ForagerReq, Heard, HostEvent, Reply};
use swarm_ipc::codec::*;
use swarm_ipc::{
    downlink_flags, kind, phase, BeaconWire, DownlinkHeader, ForagerWire, UplinkFrame,
    WorldTransport,
};

/// Consecutive missed deadlines after which an agent counts as dead and is no longer waited for.
pub const DEAD_AFTER_MISSES: u32 = 3;

/// Starts a fresh process for an agent slot (the orchestrator does it); returns its pid.
pub type Spawner = Box<dyn FnMut(u32) -> Option<u32> + Send>;

/// Notices that an agent's process ended: `(slot, generation)`, from the orchestrator's
/// control channel (it reaped the process, or the host daemon that ran it did).
pub type DeathNotices = std::sync::mpsc::Receiver<(u32, u32)>;

/// One entry of a slot's life as the world saw it (`fleet.json`'s `slots[i].events`).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SlotEvent {
    /// Wall clock, seconds since the Unix epoch (comparable with the orchestrator's log).
    pub at_unix_s: f64,
    /// The run's step when the world saw it.
    pub step: u64,
    /// `death_noticed` (the orchestrator said the process ended), `crashed` (a scheduled
    /// crash), `stalled` (missed deadlines), `returned` (a stalled process answered again),
    /// `respawn_admitted` (a fresh process's HELLO took the slot).
    pub event: &'static str,
    /// The generation of the process concerned, if known.
    pub generation: Option<u32>,
}

/// Seconds since the Unix epoch.
pub fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// The [`AgentHost`] of the process fleet: one agent process per slot, over the run's table.
pub struct FleetHost {
    /// The world side of the links to every agent (the run's table).
    pub link: WorldTransport,
    /// How long a phase waits for the uplinks.
    pub deadline: Duration,
    /// Process ids of the agents (for pause failures: SIGSTOP / SIGCONT).
    pub pids: Vec<Option<u32>>,
    /// Counters this host keeps itself (rejected uplinks), added to the run's.
    pub counters: Counters,
    misses: Vec<u32>,
    /// Not waited for: stalled (may return) or crashed (only a fresh process returns).
    dead: Vec<bool>,
    crashed: Vec<bool>,
    events: Vec<(u32, HostEvent)>,
    /// Scheduled respawns: who starts the fresh process, and how long to wait for its HELLO.
    pub spawner: Option<Spawner>,
    /// How long to wait for a respawned process's HELLO.
    pub respawn_timeout: Duration,
    /// The orchestrator is at the other end of the control channel: the signals this
    /// process cannot send (a far host's agents) are asked of it (`{"signal":..}`).
    pub ask_orchestrator: bool,
    bw: Vec<BeaconWire>,
    fw: Vec<ForagerWire>,
    answers: Vec<Option<UplinkFrame>>,
    /// The tour's K (`controller.legs`; 2: the thesis): which leg a reported switch ended.
    pub legs: usize,
    /// Where the orchestrator's death notices arrive (none: deaths are found by deadlines).
    notices: Option<DeathNotices>,
    /// A fresh process's HELLO arrived in the middle of a step: not sent to or waited for
    /// until the step ends (its `Respawned` event is applied at the next step's start).
    fresh: Vec<bool>,
    /// Each slot's life as the world saw it.
    pub log: Vec<Vec<SlotEvent>>,
    /// The step the host was last asked about (for the log).
    step: u64,
    /// Answer the post-move reports that cannot switch an agent (outside its goal region)
    /// from its last snapshot and hand them over with its next frame
    /// ([`downlink_flags::QUIET_MOVE`]), instead of a frame and a wake-up of their own
    /// (most movers, most steps). Off: every mover gets a `POST_MOVE` frame.
    pub skip_quiet_moves: bool,
    /// Post-move reports answered that way.
    pub quiet_moves: u64,
    /// Each agent's snapshot as of its last answered frame; `None` while a frame is
    /// unanswered, rejected or late (then its next report gets a frame of its own).
    last: Vec<Option<Snapshot>>,
    /// A report answered for the agent and not yet handed over: (compass, region bits).
    quiet: Vec<Option<(f64, u8)>>,
    /// Events from outside the run (the live view pausing one robot), taken with the
    /// host's own.
    pub outside: Option<std::sync::mpsc::Receiver<(u32, HostEvent)>>,
}

impl FleetHost {
    /// A host on `link` with phase deadline `deadline`; `pids` are the agents' process ids.
    pub fn new(link: WorldTransport, deadline: Duration, pids: Vec<Option<u32>>) -> FleetHost {
        let n = link.n_agents();
        FleetHost {
            link,
            deadline,
            pids,
            counters: Counters::default(),
            misses: vec![0; n],
            dead: vec![false; n],
            crashed: vec![false; n],
            events: Vec::new(),
            spawner: None,
            respawn_timeout: Duration::from_secs(10),
            ask_orchestrator: false,
            bw: Vec::new(),
            fw: Vec::new(),
            answers: vec![None; n],
            legs: 2,
            notices: None,
            fresh: vec![false; n],
            log: vec![Vec::new(); n],
            step: 0,
            skip_quiet_moves: true,
            quiet_moves: 0,
            last: vec![None; n],
            quiet: vec![None; n],
            outside: None,
        }
    }

    /// Take the orchestrator's notices that agents' processes ended from `notices` (the
    /// world-server also rings the transport's doorbell for each, so that a phase waiting
    /// for such an agent stops waiting at once).
    pub fn set_death_notices(&mut self, notices: DeathNotices) {
        self.notices = Some(notices);
    }

    fn note(&mut self, i: usize, event: &'static str, generation: Option<u32>) {
        self.log[i].push(SlotEvent {
            at_unix_s: unix_now(),
            step: self.step,
            event,
            generation,
        });
    }

    /// The death notices that arrived: each slot whose current process ended is dead now
    /// (not sent to, not waited for; only a fresh process takes it back) and gets a
    /// [`HostEvent::Died`]. A notice for an older generation than the slot's admitted
    /// process is stale (the slot was respawned already) and ignored. Returns whether any
    /// slot died.
    pub fn take_death_notices(&mut self) -> bool {
        let Some(rx) = &self.notices else {
            return false;
        };
        let notices: Vec<(u32, u32)> = rx.try_iter().collect();
        let mut any = false;
        for (slot, generation) in notices {
            let i = slot as usize;
            if i >= self.dead.len() {
                tracing::warn!(agent = slot, "a death notice for no such agent: ignored");
                continue;
            }
            let current = self.link.agent_generation(i);
            if current.is_some_and(|g| g > generation) || (self.dead[i] && self.crashed[i]) {
                continue;
            }
            tracing::info!(agent = slot, generation, "the agent's process ended");
            self.note(i, "death_noticed", Some(generation));
            self.dead[i] = true;
            self.crashed[i] = true;
            self.fresh[i] = false;
            self.pids[i] = None;
            self.forget(i);
            self.events.push((slot, HostEvent::Died));
            any = true;
        }
        any
    }

    /// A fresh process announced itself in slot `i` while the world waited for the slot:
    /// it cannot answer this step's frames; it takes part from the next step on.
    fn hello_mid_step(&mut self, i: usize) {
        self.note(i, "respawn_admitted", self.link.agent_generation(i));
        self.misses[i] = 0;
        self.forget(i);
        self.dead[i] = true;
        self.crashed[i] = false;
        self.fresh[i] = true;
        self.events.push((i as u32, HostEvent::Respawned));
    }

    /// A fresh process's HELLO in slot `i`, taken by a driver of its own (the realtime
    /// clock): the slot is the fresh process's from now on.
    pub fn fresh_process(&mut self, i: usize) {
        self.note(i, "respawn_admitted", self.link.agent_generation(i));
        self.dead[i] = false;
        self.crashed[i] = false;
        self.fresh[i] = false;
        self.misses[i] = 0;
        self.forget(i);
    }

    /// A fresh process (or none) in slot `i`: nothing known of it, nothing owed to it.
    fn forget(&mut self, i: usize) {
        self.last[i] = None;
        self.quiet[i] = None;
    }

    /// Is agent `id` counted dead now?
    pub fn is_dead(&self, id: usize) -> bool {
        self.dead[id]
    }

    fn header(step: u64, ph: u8, compass: f64, region: u8) -> DownlinkHeader {
        let mut h = DownlinkHeader::new(step, ph);
        h.compass = compass;
        h.region = region;
        h.flags = downlink_flags::RELEASED | downlink_flags::ENABLED;
        h
    }

    fn send(
        &mut self,
        id: u32,
        h: &DownlinkHeader,
        beacons: &[BeaconMsg],
        foragers: &[ForagerMsg],
    ) {
        let i = id as usize;
        if self.dead[i] {
            return;
        }
        let mut h = *h;
        if let Some((compass, region)) = self.quiet[i].take() {
            h.flags |= downlink_flags::QUIET_MOVE;
            h.moved_compass = compass;
            h.moved_region = region;
        }
        if h.phase != phase::MOTOR {
            // what the agent is now is known again once it answers (a motor tick changes
            // nothing of it)
            self.last[i] = None;
        }
        self.bw.clear();
        self.bw.extend(beacons.iter().map(beacon_to_wire));
        self.fw.clear();
        self.fw.extend(foragers.iter().map(forager_to_wire));
        if let Err(e) = self.link.send_frame(i, &h, &self.bw, &self.fw) {
            tracing::warn!(agent = id, error = %e, "sending a frame failed");
        }
    }

    /// Collect the answers of `ids` to this step's `phases` until the deadline into
    /// `self.answers`; late answers to earlier phases are discarded, HELLOs re-admit a dead
    /// agent (a respawned process).
    fn collect(&mut self, step: u64, phases: &[u8], ids: &[u32]) {
        self.step = step;
        self.take_death_notices();
        let until = Instant::now() + self.deadline;
        let mut waiting: Vec<usize> = ids
            .iter()
            .map(|&i| i as usize)
            .filter(|&i| !self.dead[i])
            .collect();
        for &i in ids {
            self.answers[i as usize] = None;
        }
        // an agent whose answer was rejected is alive: it misses the step but is not dead
        let mut rejected = Vec::new();
        while !waiting.is_empty() {
            let left = until.saturating_duration_since(Instant::now());
            let g = match self.link.gather(&waiting, left) {
                Ok(g) => g,
                Err(e) => {
                    tracing::warn!(error = %e, "gathering uplinks failed");
                    break;
                }
            };
            let mut again = Vec::new();
            for (agent, answer) in g.answers {
                if answer.is_err() {
                    rejected.push(agent);
                }
                match answer {
                    Ok(up) if up.run_step == step && phases.contains(&up.phase) => {
                        self.answers[agent] = Some(up)
                    }
                    Ok(up) => {
                        if up.kind == kind::HELLO {
                            // a fresh process in a slot we wait for: its memory is gone,
                            // and it cannot answer a frame sent before it existed
                            self.hello_mid_step(agent);
                        } else {
                            again.push(agent);
                        }
                    }
                    Err(reason) => {
                        self.counters.rejected_messages += 1;
                        tracing::warn!(agent, reason = reason.name(), "uplink rejected");
                    }
                }
            }
            if Instant::now() >= until
                || (g.missing.is_empty() && again.is_empty())
                || self.link.stopped()
            {
                break;
            }
            waiting = again;
            waiting.extend(g.missing.iter().copied());
            if g.rang || self.notices.is_some() {
                // an agent whose process ended is not waited for any more
                self.take_death_notices();
                waiting.retain(|&a| !self.dead[a]);
            }
            waiting.sort_unstable();
            waiting.dedup();
        }
        for &i in ids {
            let i = i as usize;
            if self.dead[i] {
                continue;
            }
            if self.answers[i].is_some() || rejected.contains(&i) {
                self.misses[i] = 0;
            } else {
                self.misses[i] += 1;
                if self.misses[i] >= DEAD_AFTER_MISSES {
                    self.dead[i] = true;
                    self.note(i, "stalled", self.link.agent_generation(i));
                    self.events.push((i as u32, HostEvent::Stalled));
                }
            }
        }
    }

    /// Between steps: a stalled agent that sent anything has returned (memory kept); a
    /// HELLO in a dead slot is a fresh process (memory lost).
    pub fn poll_stalled(&mut self) {
        for i in 0..self.dead.len() {
            if self.fresh[i] {
                // its HELLO came mid-step: it takes part from now on
                self.fresh[i] = false;
                self.dead[i] = false;
                self.misses[i] = 0;
                continue;
            }
            if !self.dead[i] {
                continue;
            }
            while let Ok(Some(up)) = self.link.try_recv_from(i) {
                let ev = if up.kind == kind::HELLO {
                    self.forget(i);
                    self.note(i, "respawn_admitted", self.link.agent_generation(i));
                    HostEvent::Respawned
                } else if self.crashed[i] {
                    continue;
                } else {
                    self.note(i, "returned", self.link.agent_generation(i));
                    HostEvent::Returned
                };
                self.dead[i] = false;
                self.crashed[i] = false;
                self.misses[i] = 0;
                self.events.push((i as u32, ev));
                break;
            }
        }
    }

    /// Signal agent `id`'s process: the one whose HELLO proved the slot (so a respawned
    /// process is reached, and a reused pid never), else the pid known from its spawn,
    /// checked to still be that slot's agent. A process that is not this machine's agent
    /// of the run (another host runs the slot: `--hosts`) is signalled by the orchestrator,
    /// when there is one to ask ([`FleetHost::ask_orchestrator`]). Returns whether a
    /// signal was sent (or asked for).
    fn signal(&self, id: u32, sig: libc::c_int) -> bool {
        let i = id as usize;
        let here = if self.link.agent_pid(i).is_some() {
            self.link.signal_agent(i, sig)
        } else {
            match self.pids.get(i) {
                Some(Some(pid)) => {
                    swarm_ipc::process::signal_agent_process(*pid, self.link.run().as_str(), i, sig)
                }
                _ => false,
            }
        };
        if here || !self.ask_orchestrator {
            return here;
        }
        match swarm_ipc::control::Sig::of(sig) {
            Some(sig) => {
                tracing::debug!(
                    agent = id,
                    ?sig,
                    "not a process of this machine: asking the orchestrator"
                );
                crate::control::ask(&swarm_ipc::control::Control::Signal { signal: id, sig })
            }
            None => false,
        }
    }

    /// Tell every agent to exit, then close the transport (removing the run's files).
    pub fn shutdown(mut self) -> bool {
        if swarm_ipc::process::orchestrator_gone() {
            // the agents are being ended with the orchestrator: nobody would read the frames
            return self.link.shutdown();
        }
        let mut h = DownlinkHeader::new(u64::MAX, phase::CONTROL);
        h.flags = downlink_flags::SHUTDOWN;
        for i in 0..self.link.n_agents() {
            let _ = self.link.send_frame(i, &h, &[], &[]);
        }
        // give agents a moment to read it before the services go
        std::thread::sleep(Duration::from_millis(50));
        self.link.shutdown()
    }
}

impl AgentHost for FleetHost {
    fn forager_round(
        &mut self,
        step: u64,
        reqs: &[ForagerReq],
        heard: Heard<'_, BeaconMsg>,
        out: &mut Vec<Reply<ForagerAction>>,
    ) {
        out.clear();
        let mut beacons = Vec::new();
        for r in reqs {
            let h = Self::header(
                step,
                phase::FORAGER_ACT,
                r.compass,
                region_to_wire(r.region),
            );
            heard.fill(r.heard, &mut beacons);
            self.send(r.id, &h, &beacons, &[]);
        }
        let ids: Vec<u32> = reqs.iter().map(|r| r.id).collect();
        self.collect(step, &[phase::FORAGER_ACT], &ids);
        for r in reqs {
            let up = self.answers[r.id as usize].take();
            let reply = match up {
                None => Reply {
                    out: None,
                    snap: None,
                },
                Some(up) => Reply {
                    out: decode_forager_action(&up),
                    snap: decode_snapshot(&up),
                },
            };
            self.last[r.id as usize] = reply.snap;
            out.push(reply);
        }
    }

    fn beacon_round(
        &mut self,
        step: u64,
        round: BeaconRound<'_>,
        post_out: &mut Vec<Reply<Option<Trip>>>,
        out: &mut Vec<Reply<BeaconAction>>,
    ) {
        let BeaconRound {
            post,
            reqs,
            heard_f,
            heard_b,
        } = round;
        post_out.clear();
        out.clear();
        let (mut beacons, mut foragers) = (Vec::new(), Vec::new());
        // the movers' reports answered here (see `skip_quiet_moves`), by request index
        let mut answered: Vec<Option<Snapshot>> = vec![None; post.len()];
        for (j, r) in post.iter().enumerate() {
            let i = r.id as usize;
            let region = region_to_wire(r.region);
            if self.skip_quiet_moves && !self.dead[i] && self.quiet[i].is_none() {
                let snap =
                    self.last[i].and_then(|s| s.after_quiet_move(r.compass, r.region, self.legs));
                if let Some(snap) = snap {
                    self.quiet[i] = Some((r.compass, region));
                    self.last[i] = Some(snap);
                    self.quiet_moves += 1;
                    answered[j] = Some(snap);
                    continue;
                }
            }
            let h = Self::header(step, phase::POST_MOVE, r.compass, region);
            self.send(r.id, &h, &[], &[]);
        }
        for r in reqs {
            let mut h = Self::header(step, phase::BEACON_UPDATE, r.compass, 0);
            h.own_on_air = r.own_on_air;
            if r.pushed {
                h.flags |= downlink_flags::PUSHED;
            }
            heard_b.fill(r.beacons, &mut beacons);
            heard_f.fill(r.foragers, &mut foragers);
            self.send(r.id, &h, &beacons, &foragers);
        }
        // one deadline for both kinds of answers (they come from disjoint agents)
        let all: Vec<u32> = post
            .iter()
            .zip(&answered)
            .filter(|(_, a)| a.is_none())
            .map(|(r, _)| r.id)
            .chain(reqs.iter().map(|r| r.id))
            .collect();
        self.collect(step, &[phase::POST_MOVE, phase::BEACON_UPDATE], &all);
        let answers: Vec<Option<UplinkFrame>> = all
            .iter()
            .map(|&i| self.answers[i as usize].take())
            .collect();
        let mut answers = answers.into_iter();
        for (r, quiet) in post.iter().zip(answered) {
            let id = r.id;
            if let Some(snap) = quiet {
                post_out.push(Reply {
                    out: Some(None),
                    snap: Some(snap),
                });
                continue;
            }
            let up = answers.next().flatten();
            let reply = match up {
                None => Reply {
                    out: None,
                    snap: None,
                },
                Some(up) => {
                    let snap = decode_snapshot(&up);
                    // the trip a forager that switched into `snap.state` made; a beacon
                    // makes none (the world rejects the claim)
                    let trip = claims_trip(&up).then(|| match snap.map(|s| s.state) {
                        Some(State::Forager(to)) => {
                            trip_from(State::Forager(to.prev(self.legs)), self.legs)
                        }
                        _ => None,
                    });
                    let trip = match trip {
                        Some(None) => {
                            self.counters.rejected_messages += 1;
                            tracing::warn!(agent = id, "a trip from a non-forager: rejected");
                            None
                        }
                        Some(t) => t,
                        None => None,
                    };
                    Reply {
                        out: Some(trip),
                        snap,
                    }
                }
            };
            self.last[id as usize] = reply.snap;
            post_out.push(reply);
        }
        for (r, up) in reqs.iter().zip(answers) {
            let reply = match up {
                None => Reply {
                    out: None,
                    snap: None,
                },
                Some(up) => Reply {
                    out: decode_beacon_action(&up),
                    snap: decode_snapshot(&up),
                },
            };
            self.last[r.id as usize] = reply.snap;
            out.push(reply);
        }
    }

    /// A motor tick: each robot gets its compass and IR readings and answers wheel speeds
    /// from its own motor loop (a missing or rejected answer stands the robot still).
    fn motor_round(
        &mut self,
        tick: u64,
        reqs: &[swarm_engine::world::MotorReq],
        out: &mut Vec<[f64; 2]>,
    ) {
        for r in reqs {
            let mut h = Self::header(tick, phase::MOTOR, r.compass, 0);
            h.ir = r.ir;
            self.send(r.id, &h, &[], &[]);
        }
        let ids: Vec<u32> = reqs.iter().map(|r| r.id).collect();
        self.collect(tick, &[phase::MOTOR], &ids);
        out.clear();
        for r in reqs {
            out.push(
                self.answers[r.id as usize]
                    .take()
                    .map(|up| up.velocity)
                    .unwrap_or([0.0, 0.0]),
            );
        }
    }

    fn set_disabled(&mut self, id: u32, disabled: bool) {
        self.signal(
            id,
            if disabled {
                libc::SIGSTOP
            } else {
                libc::SIGCONT
            },
        );
    }

    /// A scheduled crash: SIGKILL the agent's process; it is no longer waited for.
    fn crash(&mut self, id: u32) {
        self.signal(id, libc::SIGKILL);
        let i = id as usize;
        self.note(i, "crashed", self.link.agent_generation(i));
        self.dead[i] = true;
        self.crashed[i] = true;
        self.pids[i] = None;
        self.forget(i);
    }

    /// A scheduled respawn: the spawner starts a fresh process; wait for its HELLO.
    fn respawn(&mut self, id: u32, _compass: f64) -> bool {
        // the killed process's ports still hold its slots until its node is cleaned up
        if let Err(e) = self.link.cleanup_dead_nodes() {
            tracing::warn!(error = %e, "cleaning up dead nodes failed");
        }
        let Some(pid) = self.spawner.as_mut().and_then(|s| s(id)) else {
            return false;
        };
        let i = id as usize;
        self.pids[i] = Some(pid);
        self.forget(i);
        let until = Instant::now() + self.respawn_timeout;
        while Instant::now() < until {
            match self.link.try_recv_from(i) {
                Ok(Some(up)) if up.kind == kind::HELLO => {
                    self.dead[i] = false;
                    self.crashed[i] = false;
                    self.fresh[i] = false;
                    self.misses[i] = 0;
                    self.note(i, "respawn_admitted", self.link.agent_generation(i));
                    return true;
                }
                Ok(_) | Err(_) => std::thread::sleep(Duration::from_millis(2)),
            }
        }
        tracing::warn!(agent = id, "the respawned process did not announce itself");
        false
    }

    fn events(&mut self, out: &mut Vec<(u32, HostEvent)>) {
        self.take_death_notices();
        self.poll_stalled();
        out.append(&mut self.events);
        if let Some(rx) = &self.outside {
            out.extend(
                rx.try_iter()
                    .filter(|&(i, _)| (i as usize) < self.dead.len()),
            );
        }
    }
}
