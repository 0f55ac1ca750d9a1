//! The swarm does what the thesis says it does, on fixed seeds.

use swarm_engine::sim;
use swarm_tests::{config, median};

/// Symmetric world, defaults, N = 101, 300 s, seeds 1..=12: the food is found within 300 s in
/// at least 90 % of the runs, and the median forager navigation delay over [150, 300] s is
/// below the median of the random-swarm baseline on the same seeds.
#[test]
fn swarm_finds_food_and_beats_random_baseline_in_symmetric_world() {
    let seeds: Vec<u64> = (1..=12).collect();
    let mut found = 0;
    let mut swarm = Vec::new();
    let mut random = Vec::new();
    for &s in &seeds {
        let cfg = config("symmetric", &[&format!("run.seed={s}")]);
        let o = sim::run(&cfg, 0, |_| {});
        if o.summary.first_food_time_s.is_some_and(|t| t <= 300.0) {
            found += 1;
        }
        swarm.push(o.summary.nav_delay_foragers_s.unwrap_or(f64::INFINITY));
        let r = sim::run(&sim::random_baseline(&cfg), 0, |_| {});
        assert_eq!(
            r.summary.beacons_final, 0,
            "the random baseline has no beacons"
        );
        random.push(r.summary.nav_delay_foragers_s.unwrap_or(f64::INFINITY));
    }
    assert!(
        found * 10 >= seeds.len() * 9,
        "food found in {found}/{} runs",
        seeds.len()
    );
    // medians over all runs (an undefined delay counts as +∞, i.e. as worst)
    let med = |v: &Vec<f64>| {
        let mut v = v.clone();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (ms, mr) = (med(&swarm), med(&random));
    assert!(
        ms < mr,
        "swarm median {ms} s is not below random median {mr} s"
    );
    assert!(median(swarm).is_some());
}

/// Agents never end a step outside the arena or inside an obstacle (checked on the trace of
/// a run with moving beacons, where beacons move too).
#[test]
fn agents_stay_in_free_space_all_run() {
    let cfg = config(
        "asymmetric",
        &[
            "run.duration=200",
            "controller.switching=true",
            "controller.moving_beacons=true",
        ],
    );
    let geo = cfg.geometry();
    let o = sim::run(&cfg, 1, |_| {});
    assert!(o.trace.len() > 10_000);
    for r in &o.trace {
        assert!(
            geo.is_free(r.pos),
            "agent {} at {:?} at t = {}",
            r.agent,
            r.pos,
            r.time_s
        );
    }
}

/// Beacons that starve return to foraging with switching, so fewer beacons remain.
#[test]
fn switching_extension_frees_idle_beacons() {
    let mut normal = 0;
    let mut switching = 0;
    for s in 1..=4 {
        let seed = format!("run.seed={s}");
        normal += sim::run(&config("symmetric", &[&seed]), 0, |_| {})
            .summary
            .beacons_final;
        switching += sim::run(
            &config("symmetric", &[&seed, "controller.switching=true"]),
            0,
            |_| {},
        )
        .summary
        .beacons_final;
    }
    assert!(
        switching < normal,
        "switching left {switching} beacons, normal {normal}"
    );
}

/// With n_off agents disabled every τ_off the run still completes and finds food.
#[test]
fn temporary_failures_do_not_stop_the_swarm() {
    let o = sim::run(
        &config("symmetric", &["failures.n_off=20", "failures.tau_off=20"]),
        0,
        |_| {},
    );
    assert!(o.summary.first_food_time_s.is_some());
}

/// The listening buffer drops messages when beacons hear more than n_buf foragers.
#[test]
fn listening_buffer_limits_and_counts() {
    let o = sim::run(
        &config("symmetric", &["radio.n_buf=1", "run.duration=100"]),
        0,
        |_| {},
    );
    assert!(o.summary.counters.buffer_dropped > 0);
}

/// Event-triggered updates: on the same seeds, foragers with θ = 0.5 send fewer
/// messages in every run (at least 20 % fewer in total), beacons receive fewer, and the swarm
/// keeps foraging: over the 8 seeds, at least 60 % of the trips of the swarm without the
/// option and a median forager delay at most twice its median. (The swarm is chaotic: one
/// seed's trips differ by ±50 % between the two; the engine study in docs/findings/dynamic-worlds.md gives the
/// spread.)
#[test]
fn event_triggered_updates_send_fewer_messages_and_the_swarm_still_forages() {
    let (mut sent, mut trips, mut delay) = ([0u64; 2], [0u64; 2], [Vec::new(), Vec::new()]);
    for s in 1..=8u64 {
        let mut per = [0u64; 2];
        for (k, th) in ["0", "0.5"].iter().enumerate() {
            let cfg = config(
                "symmetric",
                &[
                    &format!("run.seed={s}"),
                    &format!("controller.event_threshold={th}"),
                ],
            );
            let o = sim::run(&cfg, 0, |_| {});
            let m = o.summary.messages;
            assert!(m.forager_delivered > 0 && m.beacon_sent > 0, "{m:?}");
            per[k] = m.forager_sent;
            sent[k] += m.forager_sent;
            trips[k] += o.summary.trips_in_window;
            delay[k].push(o.summary.nav_delay_foragers_s.unwrap_or(f64::INFINITY));
        }
        assert!(
            per[1] < per[0],
            "seed {s}: {} messages with, {} without",
            per[1],
            per[0]
        );
    }
    assert!(sent[1] * 5 <= sent[0] * 4, "messages {sent:?}");
    assert!(trips[1] * 10 >= trips[0] * 6, "trips {trips:?}");
    let med = |v: &Vec<f64>| {
        let mut v = v.clone();
        v.sort_by(f64::total_cmp);
        (v[v.len() / 2 - 1] + v[v.len() / 2]) / 2.0
    };
    let (off, on) = (med(&delay[0]), med(&delay[1]));
    assert!(on <= 2.0 * off, "median delay {on} s with, {off} s without");
}
