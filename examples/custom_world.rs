//! A world of your own: the particle world, but every robot's compass reads `BIAS` radians
//! off. The controller, the radio and the driver are the engine's; only the world changes.
//! Prints the trips of the thesis's swarm with a true compass and with the biased one.
//!
//! `cargo run --release -p swarm-examples --example custom_world`

use swarm_controller::step::Snapshot;
use swarm_controller::Vec2;
use swarm_engine::config::{workspace_configs_dir, Config};
use swarm_engine::geometry::Geometry;
use swarm_engine::sim;
use swarm_engine::world::{MotorFn, ParticleWorld, World};
use swarm_engine::InProcessHost;
use swarm_engine::{initial_poses, Lockstep};

/// The compass error (rad).
const BIAS: f64 = 0.3;

/// The particle world with a biased compass: positions and moves are the particle world's.
struct BiasedCompass(ParticleWorld);

impl World for BiasedCompass {
    fn geometry(&self) -> &Geometry {
        self.0.geometry()
    }
    fn len(&self) -> usize {
        self.0.len()
    }
    fn position(&self, i: usize) -> Vec2 {
        self.0.position(i)
    }
    fn compass(&self, i: usize) -> f64 {
        self.0.compass(i) + BIAS
    }
    fn move_foragers(&mut self, moves: &[(u32, Vec2)], tau: f64, motor: &mut MotorFn) {
        self.0.move_foragers(moves, tau, motor)
    }
    fn move_beacon(&mut self, i: usize, velocity: Vec2, tau: f64) -> bool {
        self.0.move_beacon(i, velocity, tau)
    }
}

/// One run of `cfg` in `world` through the engine's driver and in-process host.
fn run(cfg: &Config, world: Box<dyn World>) -> u64 {
    let headings: Vec<f64> = (0..world.len()).map(|i| world.compass(i)).collect();
    let agents = sim::initial_agents(cfg, &headings);
    let snaps = agents.iter().map(Snapshot::of).collect();
    let mut host = InProcessHost::new(cfg, agents);
    let mut ls = Lockstep::new(cfg, world, snaps, 0);
    while ls.rs.step < ls.rs.steps {
        ls.step(&mut host);
    }
    sim::summarise(cfg, &ls).trips
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let cfg = Config::load(&workspace_configs_dir().join("symmetric.toml"), &[])?;
    let (pos, head) = initial_poses(&cfg);
    let true_compass = ParticleWorld::new(cfg.geometry(), pos.clone(), head.clone());
    let biased = BiasedCompass(ParticleWorld::new(cfg.geometry(), pos, head));
    println!(
        "true compass:       {} trips",
        run(&cfg, Box::new(true_compass))
    );
    println!(
        "compass {BIAS} rad off: {} trips",
        run(&cfg, Box::new(biased))
    );
    Ok(())
}
