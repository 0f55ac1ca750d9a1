//! Large worlds: the 100 000-agent world of `configs/large-100k.toml` forages, and a world
//! large enough for the driver's and the particle world's parallel paths gives the same run
//! on one, two and four threads.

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

/// The summary (without its wall-clock block) and every trip, bit for bit, of a run of
/// 6000 agents (above the engine's parallel threshold, so the driver's phases and the
/// particle moves are cut into chunks on all threads) on a pool of `threads`.
fn large_run_on(threads: usize) -> (String, Vec<(u32, u64)>) {
    let sets: Vec<String> = [
        "swarm.agents=6000",
        "swarm.release_per_step=6000",
        "swarm.start=\"uniform\"",
        "run.duration=40",
        "run.metric_window=[20, 40]",
        "controller.random_turn=\"normal\"",
        "controller.beacon_probability=0.2",
        "controller.stall_steps=10",
        "radio.n_buf=5",
        "radio.sigma_w=0.1",
        // the O(n²) end-of-run metrics would cost more than the run
        "metrics.entropy_max_agents=1000",
        "metrics.dmin=[]",
    ]
    .map(String::from)
    .to_vec();
    let cfg = Config::load(&workspace_configs_dir().join("arena-1000.toml"), &sets).unwrap();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let out = pool.install(|| sim::run(&cfg, 0, |_| {}));
    let mut summary = serde_json::to_value(&out.summary).unwrap();
    summary.as_object_mut().unwrap().remove("timing");
    let trips = out
        .trips
        .iter()
        .map(|t| (t.agent, t.time_s.to_bits()))
        .collect();
    (summary.to_string(), trips)
}

#[test]
fn a_large_run_is_the_same_on_one_two_and_four_threads() {
    let one = large_run_on(1);
    assert!(!one.1.is_empty(), "the run makes trips: {}", one.0);
    for threads in [2, 4] {
        assert!(large_run_on(threads) == one, "{threads} threads");
    }
}
