//! The control step of docs/spec.md §3 written as one plain loop over the agents, with none
//! of the driver's machinery: no run state, no chunks, no threads, no requests or replies,
//! no snapshots, no prefetching. It calls the same controller, particle world and radio
//! grid as [`swarm_engine::Lockstep`], in the same order, so it gives the same trips.
//!
//! It exists to measure one thing: how much of a step's time the driver adds to the work
//! that the controller, the world and the radio must do anyway. The `engine-floor` bench
//! times both on one thread; the tests check that the two give the same run, so the
//! comparison is between two computations of the same thing.
//!
//! It covers what the large benchmark world uses and no more: the particle world, releases,
//! an unlimited noiseless radio and still beacons. [`PlainStep::new`] refuses any other
//! configuration, naming what it does not cover.

use swarm_controller::{Agent, Beacon, ControllerParams, ForagerAction, ForagerMsg, Vec2};
use swarm_engine::config::{Config, WorldModel};
use swarm_engine::radio::NeighbourGrid;
use swarm_engine::release_step;
use swarm_engine::sim::build_start_with;
use swarm_engine::world::{MotorReq, World};

/// A run of the plain loop: the world, the agents and the buffers of the phases.
pub struct PlainStep<const L: usize> {
    world: Box<dyn World>,
    agents: Vec<Agent<L>>,
    params: ControllerParams,
    range: f64,
    tau: f64,
    release_per_step: u32,
    step: u64,
    bgrid: NeighbourGrid,
    fgrid: NeighbourGrid,
    beacon_ids: Vec<u32>,
    beacon_pos: Vec<Vec2>,
    beacon_air: Vec<Beacon<L>>,
    moves: Vec<(u32, Vec2)>,
    forager_pos: Vec<Vec2>,
    forager_air: Vec<ForagerMsg>,
    slots: Vec<u32>,
    heard_b: Vec<Beacon<L>>,
    heard_f: Vec<ForagerMsg>,
    /// The trips so far: agent and arrival time (s), in the order the run state keeps them.
    pub trips: Vec<(u32, f64)>,
}

impl<const L: usize> PlainStep<L> {
    /// The start of `cfg`'s run (the same world and agents as `sim`), or what of `cfg` the
    /// plain loop does not cover.
    pub fn new(cfg: &Config) -> Result<PlainStep<L>, String> {
        let radio = &cfg.radio;
        let not_covered = [
            (cfg.failures.n_off > 0, "failures.n_off > 0"),
            (!cfg.failures.crash.is_empty(), "failures.crash"),
            (!cfg.events.is_empty(), "[[events]]"),
            (radio.n_buf.is_some(), "radio.n_buf"),
            (radio.sigma_w > 0.0 || radio.sigma_v > 0.0, "radio noise"),
            (cfg.controller.moving_beacons, "controller.moving_beacons"),
            (
                cfg.world.model != WorldModel::Particle,
                "world.model other than \"particle\"",
            ),
        ];
        if let Some((_, what)) = not_covered.iter().find(|(on, _)| *on) {
            return Err(format!("the plain step does not cover {what}"));
        }
        let (world, agents) = build_start_with::<L>(cfg).map_err(|e| e.to_string())?;
        if world.poses().is_none() {
            return Err("the plain step needs a world that keeps its poses as slices".into());
        }
        Ok(PlainStep {
            world,
            agents,
            params: cfg.controller.clone(),
            range: radio.range,
            tau: cfg.run.tau,
            release_per_step: cfg.swarm.release_per_step,
            step: 0,
            bgrid: NeighbourGrid::default(),
            fgrid: NeighbourGrid::default(),
            beacon_ids: Vec::new(),
            beacon_pos: Vec::new(),
            beacon_air: Vec::new(),
            moves: Vec::new(),
            forager_pos: Vec::new(),
            forager_air: Vec::new(),
            slots: Vec::new(),
            heard_b: Vec::new(),
            heard_f: Vec::new(),
            trips: Vec::new(),
        })
    }

    /// One control step: phases A, B and C.
    pub fn step(&mut self) {
        let (k, range, half) = (self.step, self.range, self.world.geometry().half);
        let released = |i: usize| release_step(i, self.release_per_step) <= k;
        // phase A: every released beacon's broadcast goes on air
        self.beacon_ids.clear();
        self.beacon_pos.clear();
        self.beacon_air.clear();
        let (pos, _) = self.world.poses().expect("a particle world");
        for (i, a) in self.agents.iter().enumerate() {
            if let Some(m) = a.beacon_broadcast().filter(|_| released(i)) {
                self.beacon_ids.push(i as u32);
                self.beacon_pos.push(pos[i]);
                self.beacon_air.push(m);
            }
        }
        self.bgrid.build(half, range, &self.beacon_pos);
        // phase B: every released forager hears the beacons within δ and acts; its
        // broadcast goes on air from where it stands
        self.moves.clear();
        self.forager_pos.clear();
        self.forager_air.clear();
        let geo = self.world.geometry();
        for (i, a) in self.agents.iter_mut().enumerate() {
            if a.state().is_beacon() || !released(i) {
                continue;
            }
            let heard = self.bgrid.within(pos[i], range, &mut self.slots);
            self.heard_b.clear();
            let air = &self.beacon_air;
            self.heard_b
                .extend(self.slots[..heard].iter().map(|&s| air[s as usize]));
            let act = a.forager_act(&self.params, &self.heard_b, geo.region(pos[i]));
            if let Some(ForagerAction::Move {
                velocity,
                broadcast,
            }) = act
            {
                self.moves.push((i as u32, velocity));
                if let Some(m) = broadcast {
                    self.forager_pos.push(pos[i]);
                    self.forager_air.push(m);
                }
            }
        }
        let mut no_motors = |_: u64, _: &[MotorReq], _: &mut Vec<[f64; 2]>| {};
        self.world
            .move_foragers(&self.moves, self.tau, &mut no_motors);
        // phase C: the movers report, then every beacon of phase A hears the movers'
        // broadcasts within δ and updates
        self.fgrid.build(half, range, &self.forager_pos);
        let (geo, legs) = (self.world.geometry(), self.params.legs);
        let (pos, compass) = self.world.poses().expect("a particle world");
        let t_end = (k + 1) as f64 * self.tau;
        for &(i, _) in &self.moves {
            let at = i as usize;
            let a = &mut self.agents[at];
            if a.after_move(compass[at], geo.region(pos[at]), legs)
                .is_some()
            {
                self.trips.push((i, t_end));
            }
        }
        for (slot, &id) in self.beacon_ids.iter().enumerate() {
            let heard = self
                .fgrid
                .within(self.beacon_pos[slot], range, &mut self.slots);
            self.heard_f.clear();
            let air = &self.forager_air;
            self.heard_f
                .extend(self.slots[..heard].iter().map(|&s| air[s as usize]));
            let own = self.beacon_air[slot].weight_sum();
            self.agents[id as usize].beacon_update_heard(
                &self.params,
                &self.heard_f,
                &[],
                Some(own),
            );
        }
        self.step += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use swarm_controller::MAX_LEGS;
    use swarm_engine::config::workspace_configs_dir;
    use swarm_engine::sim;

    /// `cfg`'s trips from the plain loop, with beacon records of `L` legs.
    fn plain_trips<const L: usize>(cfg: &Config) -> Result<Vec<(u32, f64)>, String> {
        let mut p = PlainStep::<L>::new(cfg)?;
        for _ in 0..cfg.steps() {
            p.step();
        }
        Ok(p.trips)
    }

    #[test]
    fn the_plain_step_gives_every_covered_configuration_the_trips_of_sim() {
        let mut covered = Vec::new();
        let mut total = 0;
        let mut paths: Vec<_> = std::fs::read_dir(workspace_configs_dir())
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "toml"))
            .collect();
        paths.sort();
        for path in paths {
            let mut cfg = Config::load(&path, &[]).unwrap();
            // at most 300 000 agent-steps (the test build is not optimised)
            let steps = (300_000 / cfg.swarm.agents as u64).clamp(10, cfg.steps());
            let sets = [
                format!("run.duration={}", steps as f64 * cfg.run.tau),
                format!("run.metric_window=[0, {}]", steps as f64 * cfg.run.tau),
            ];
            cfg = Config::load(&path, &sets).unwrap();
            let plain = if cfg.controller.legs <= 2 {
                plain_trips::<2>(&cfg)
            } else {
                plain_trips::<MAX_LEGS>(&cfg)
            };
            let Ok(plain) = plain else { continue };
            let from_sim: Vec<(u32, f64)> = sim::run(&cfg, 0, |_| {})
                .trips
                .iter()
                .map(|t| (t.agent, t.time_s))
                .collect();
            assert_eq!(plain, from_sim, "{}", path.display());
            total += plain.len();
            covered.push(path.file_name().unwrap().to_string_lossy().to_string());
        }
        // the thesis's worlds and the large one, at least; and the runs forage
        assert!(covered.len() >= 6, "covered only {covered:?}");
        for name in ["symmetric.toml", "asymmetric.toml", "large-100k.toml"] {
            assert!(
                covered.iter().any(|c| c == name),
                "{name} not covered: {covered:?}"
            );
        }
        assert!(total > 100, "{total} trips in all over {covered:?}");
    }

    #[test]
    fn the_plain_step_names_what_it_does_not_cover() {
        let path = workspace_configs_dir().join("symmetric.toml");
        for (set, named) in [
            ("radio.n_buf=10", "radio.n_buf"),
            ("radio.sigma_w=0.1", "radio noise"),
            ("failures.n_off=5", "failures.n_off"),
            ("world.model=\"elisa3\"", "world.model"),
        ] {
            let cfg = Config::load(&path, &[set.to_string()]).unwrap();
            let err = PlainStep::<2>::new(&cfg).err().unwrap_or_default();
            assert!(err.contains(named), "{set}: {err:?}");
        }
    }
}
