//! The `[lab]` section: the shipped lab config loads; bad keys are named in the error.

use swarm_engine::config::Config;
use swarm_hardware::lab::LabConfig;

fn load(sets: &[&str]) -> Result<LabConfig, String> {
    let path = swarm_engine::config::workspace_configs_dir().join("lab-elisa3.toml");
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let cfg = Config::load(&path, &sets).map_err(|e| e.to_string())?;
    LabConfig::of(&cfg, "lab-elisa3.toml").map_err(|e| e.to_string())
}

#[test]
fn the_shipped_lab_config_maps_20_agents_to_20_robots() {
    let lab = load(&[]).unwrap();
    assert_eq!(lab.addresses.len(), 20);
    assert_eq!(lab.speed_units(0.6), 127);
    assert_eq!(lab.speed_units(-0.6), -127);
    assert_eq!(lab.speed_units(f64::NAN), 0);
    assert_eq!(lab.speed_units(5.0), 127);
}

#[test]
fn lab_errors_name_the_key() {
    let e = load(&["lab.adresses=[1]"]).unwrap_err();
    assert!(e.contains("lab") && e.contains("unknown field"), "{e}");
    let e = load(&["lab.addresses=[1, 2]"]).unwrap_err();
    assert!(
        e.contains("`lab.addresses`") && e.contains("swarm.agents = 20"),
        "{e}"
    );
    let e = load(&["lab.emulator.drop=1.5"]).unwrap_err();
    assert!(e.contains("`lab.emulator.drop`"), "{e}");
    let e = load(&["lab.time_scale=0"]).unwrap_err();
    assert!(e.contains("`lab.time_scale`"), "{e}");
    let e = load(&["lab.pose_listen=nowhere"]).unwrap_err();
    assert!(e.contains("`lab.pose_listen`"), "{e}");
    let e = load(&["world.model=particle"]).unwrap_err();
    assert!(e.contains("`world.model`"), "{e}");
}

/// The motor rate is `elisa3.physics_dt`'s: it may be as fast as the base station refreshes
/// every robot (250/⌈N/4⌉ Hz: 50 Hz for 20 robots), not faster.
#[test]
fn the_motor_rate_may_reach_the_base_stations_rate_and_no_more() {
    assert!(
        load(&["elisa3.physics_dt=0.02"]).is_ok(),
        "50 Hz for 20 robots"
    );
    let e = load(&["elisa3.physics_dt=0.01"]).unwrap_err();
    assert!(
        e.contains("`elisa3.physics_dt`") && e.contains("50 Hz"),
        "{e}"
    );
    // 100 robots: 10 Hz, so the default 16 Hz is refused and 0.1 s accepted
    let addresses: Vec<String> = (1..=100).map(|a| a.to_string()).collect();
    let roster = format!("lab.addresses=[{}]", addresses.join(","));
    let e = load(&["swarm.agents=100", &roster]).unwrap_err();
    assert!(e.contains("`elisa3.physics_dt`"), "{e}");
    assert!(load(&["swarm.agents=100", &roster, "elisa3.physics_dt=0.1"]).is_ok());
}
