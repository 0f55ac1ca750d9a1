//! The Elisa-3 world in the engine and in the fleet.

use swarm_engine::{output, sim};
use swarm_tests::{config, orchestrator_ok, strip_timing};

/// 101 robots for 400 s in the symmetric world: no robot ever leaves the arena or enters an
/// obstacle, and the swarm finds the food in most seeds. Seen here: food found in 6 of 6
/// seeds (first food 73–155 s); the test demands at least 4 of 6.
#[test]
fn elisa3_swarm_stays_in_free_space_and_finds_food() {
    let mut found = 0;
    for seed in 1..=6 {
        let cfg = config("symmetric-elisa3", &[&format!("run.seed={seed}")]);
        let geo = cfg.geometry();
        let o = sim::run(&cfg, 10, |_| {});
        for r in &o.trace {
            assert!(
                geo.is_free(r.pos),
                "seed {seed}: robot {} at {:?} at t = {}",
                r.agent,
                r.pos,
                r.time_s
            );
        }
        if o.summary.first_food_time_s.is_some() {
            found += 1;
        }
    }
    assert!(found >= 4, "food found in only {found}/6 seeds");
}

#[test]
fn elisa3_same_seed_gives_the_same_trace_in_process() {
    let cfg = config("symmetric-elisa3", &["run.duration=60", "swarm.agents=40"]);
    let a = sim::run(&cfg, 2, |_| {});
    let b = sim::run(&cfg, 2, |_| {});
    assert_eq!(
        output::trace_csv(&a.trace, 2),
        output::trace_csv(&b.trace, 2)
    );
    assert_eq!(output::trips_csv(&a.trips), output::trips_csv(&b.trips));
}

/// The fleet's world-server steps the same world as `sim`, with one physics region and with
/// two (`elisa3.regions`, the strips stepped in parallel): the same trace and summary.
#[test]
fn elisa3_fleet_gives_the_same_run_as_in_process_with_one_and_two_physics_regions() {
    for regions in [1, 2] {
        let dir =
            std::env::temp_dir().join(format!("swarm-elisa-{}-{regions}", std::process::id()));
        let set = format!("elisa3.regions={regions}");
        let args = [
            "configs/symmetric-elisa3.toml",
            "--agents",
            "20",
            "--duration",
            "40",
            "--trace-every",
            "2",
            "--set",
            &set,
        ];
        for cmd in ["sim", "run"] {
            orchestrator_ok(cmd, &args, &dir.join(cmd));
        }
        let read = |c: &str, f: &str| std::fs::read_to_string(dir.join(c).join(f)).unwrap();
        assert!(
            read("sim", "trace.csv") == read("run", "trace.csv"),
            "{regions} region(s): Elisa-3 traces differ between sim and run"
        );
        assert_eq!(
            strip_timing(&read("sim", "summary.json")),
            strip_timing(&read("run", "summary.json")),
            "{regions} region(s)"
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}

#[test]
fn elisa3_config_errors_name_the_key() {
    use swarm_engine::config::Config;
    let path = swarm_tests::root().join("configs/symmetric-elisa3.toml");
    let load = |set: &str| Config::load(&path, &[set.to_string()]).unwrap_err();
    assert_eq!(load("elisa3.physics_dt=0.064").key, "elisa3.physics_dt");
    assert_eq!(load("elisa3.regions=0").key, "elisa3.regions");
    assert_eq!(load("elisa3.regions=65").key, "elisa3.regions");
    assert_eq!(load("swarm.agents=100000").key, "swarm.agents");
    let e = load("world.nest=[-1.45, 0.0]");
    assert!(e.key == "world.nest", "{e}");
}
