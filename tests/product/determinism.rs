//! The same configuration and seed give byte-identical outputs.

use swarm_engine::output;
use swarm_engine::sim;
use swarm_tests::{config, strip_timing};

fn files(cfg: &swarm_engine::config::Config) -> (String, String, String) {
    let o = sim::run(cfg, 5, |_| {});
    (
        strip_timing(&output::summary_json(std::slice::from_ref(&o.summary))),
        output::trips_csv(&o.trips),
        output::trace_csv(&o.trace, 2),
    )
}

#[test]
fn same_seed_gives_identical_summary_trips_and_trace() {
    for (world, sets) in [
        ("symmetric", vec!["run.duration=200"]),
        (
            "asymmetric",
            vec![
                "run.duration=150",
                "controller.switching=true",
                "controller.moving_beacons=true",
                "radio.n_buf=3",
                "radio.sigma_w=0.1",
                "radio.sigma_v=0.1",
                "failures.n_off=5",
            ],
        ),
    ] {
        let cfg = config(world, &sets);
        let a = files(&cfg);
        let b = files(&cfg);
        assert_eq!(a.0, b.0, "{world}: summary differs");
        assert_eq!(a.1, b.1, "{world}: trips differ");
        assert_eq!(a.2, b.2, "{world}: trace differs");
        assert!(a.1.lines().count() > 1, "{world}: no trips at all");
        assert!(a.2.lines().count() > 100, "{world}: trace too short");
    }
}

#[test]
fn different_seeds_give_different_runs() {
    let a = files(&config("symmetric", &["run.duration=100", "run.seed=1"]));
    let b = files(&config("symmetric", &["run.duration=100", "run.seed=2"]));
    assert_ne!(a.2, b.2);
}

#[test]
fn large_swarm_in_parallel_rounds_matches_itself() {
    // 6000 agents: the in-process host switches to parallel rounds above 4096 requests.
    let cfg = config(
        "no-obstacle",
        &[
            "swarm.agents=6000",
            "swarm.release_per_step=3000",
            "run.duration=12",
        ],
    );
    let a = sim::run(&cfg, 0, |_| {});
    let b = sim::run(&cfg, 0, |_| {});
    assert_eq!(output::trips_csv(&a.trips), output::trips_csv(&b.trips));
    assert_eq!(a.summary.beacons_final, b.summary.beacons_final);
    assert!(a.summary.beacons_final > 10);
}
