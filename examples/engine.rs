//! The in-process engine as a library: load a world, change a parameter, run ten seeds and
//! print what they found.
//!
//! `cargo run --release -p swarm-examples --example engine`

use swarm_engine::config::{workspace_configs_dir, Config};
use swarm_engine::sim;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = workspace_configs_dir().join("symmetric.toml");
    // the same overrides as the command line's --set (unknown keys are refused)
    let base = Config::load(&path, &["controller.epsilon=0.05".into()])?;
    for seed in 1..=10 {
        let mut cfg = base.clone();
        cfg.run.seed = seed;
        let out = sim::try_run(&cfg, 0, |_step| {})?;
        let s = &out.summary;
        println!(
            "seed {seed:2}: {:4} trips, first food at {:>6} s, {} beacons at the end",
            s.trips,
            s.first_food_time_s
                .map_or("-".into(), |t| format!("{t:.1}")),
            s.beacons_final
        );
    }
    Ok(())
}
