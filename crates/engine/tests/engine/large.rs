//! The 100 000-agent world of `configs/large-100k.toml`: it forages.

use swarm_engine::config::{workspace_configs_dir, Config};
use swarm_engine::sim;

#[test]
fn the_100k_world_makes_trips_within_30_s() {
    let sets = [
        "run.duration=30".to_string(),
        "run.metric_window=[15, 30]".to_string(),
    ];
    let cfg = Config::load(&workspace_configs_dir().join("large-100k.toml"), &sets).unwrap();
    assert_eq!(cfg.swarm.agents, 100_000);
    let out = sim::run(&cfg, 0, |_| {});
    assert!(out.summary.trips > 0, "no trip in 30 s");
    assert!(
        out.summary.first_food_time_s.is_some_and(|t| t <= 30.0),
        "{:?}",
        out.summary.first_food_time_s
    );
}
