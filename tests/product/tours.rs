//! Tours between waypoints (thesis 6.2) in the in-process engine.

use swarm_engine::config::Config;
use swarm_engine::output;
use swarm_engine::sim;
use swarm_tests::{root, strip_timing, SMALL_TOUR};

fn files(cfg: &Config) -> (String, String, String) {
    let o = sim::run(cfg, 5, |_| {});
    (
        strip_timing(&output::summary_json(std::slice::from_ref(&o.summary))),
        output::trips_csv(&o.trips),
        output::trace_csv(&o.trace, cfg.controller.legs),
    )
}

#[test]
fn a_two_region_tour_spelled_out_reproduces_the_default_run_byte_for_byte() {
    let text = std::fs::read_to_string(root().join("configs/symmetric.toml")).unwrap();
    let food = "food = [1.0, 0.0]";
    assert!(
        text.contains(food),
        "configs/symmetric.toml changed its food line"
    );
    let tour = text.replacen(food, "waypoints = [[1.0, 0.0]]", 1);
    for sets in [
        vec!["run.duration=200"],
        // the per-leg paths of the extensions and the radio noise
        vec![
            "run.duration=150",
            "controller.switching=true",
            "controller.moving_beacons=true",
            "controller.double_update=\"mirrored\"",
            "radio.sigma_w=0.1",
            "radio.sigma_v=0.1",
        ],
    ] {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        let a = Config::from_toml_str(&text, "symmetric.toml", &sets).unwrap();
        let b = Config::from_toml_str(&tour, "tour.toml", &sets).unwrap();
        assert_eq!(b.controller.legs, 2);
        let (fa, fb) = (files(&a), files(&b));
        assert!(
            fa.1.lines().count() > 10,
            "{sets:?}: too few trips to compare"
        );
        assert_eq!(fa.1, fb.1, "{sets:?}: trips differ");
        assert_eq!(fa.2, fb.2, "{sets:?}: traces differ");
        assert_eq!(fa.0, fb.0, "{sets:?}: summaries differ");
        assert!(
            !fb.0.contains("tours"),
            "a two-region summary has no tours field"
        );
    }
}

#[test]
fn a_three_waypoint_tour_completes_tours_in_order() {
    let cfg = Config::from_toml_str(SMALL_TOUR, "small-tour.toml", &[]).unwrap();
    assert_eq!(cfg.controller.legs, 3);
    let o = sim::run(&cfg, 0, |_| {});
    // every agent's legs come in the order 1, 2, 3, 1, 2, 3, …, starting with leg 1
    let n = cfg.swarm.agents as usize;
    let mut next = vec![0usize; n];
    let mut closing = 0;
    for t in &o.trips {
        let a = t.agent as usize;
        assert_eq!(
            t.from.idx(),
            next[a],
            "agent {a} at {} s: leg out of order",
            t.time_s
        );
        assert_eq!(
            t.to.idx(),
            (t.from.idx() + 1) % 3,
            "agent {a}: a trip skips a leg"
        );
        next[a] = t.to.idx();
        closing += usize::from(t.to.idx() == 0);
    }
    let tours = o
        .summary
        .tours
        .expect("a three-region summary counts tours");
    assert!(tours > 0, "no tour completed in {} trips", o.trips.len());
    // each leg 3 closes a tour of legs done in order
    assert_eq!(tours, closing as u64);
    let in_window = o.summary.tours_in_window.unwrap();
    assert!(in_window > 0 && in_window <= tours);
    // trips.csv names the legs
    let csv = output::trips_csv(&o.trips);
    assert!(
        csv.contains(",F2,F3\n") && csv.contains(",F3,F1\n"),
        "{csv}"
    );
}

#[test]
fn a_tour_whose_paths_cross_completes_tours_over_both_diagonals() {
    // configs/tour-crossing.toml: S (bottom left) → T (top right) → R2 (bottom right) → R3
    // (top left) → S; legs 1 and 3 are the diagonals, crossing at the centre. Extended
    // controller (normal turns, stall escape), 400 s. Seeds 1–4 give 36–95 tours (26–82 in
    // [200, 400] s); the bound asked is 10 in the window per seed.
    for seed in 1..=4 {
        let cfg = swarm_tests::config(
            "tour-crossing",
            &[
                &format!("run.seed={seed}"),
                "run.duration=400",
                "run.metric_window=[200.0, 400.0]",
                "controller.random_turn=\"normal\"",
                "controller.stall_steps=10",
            ],
        );
        assert_eq!(cfg.controller.legs, 4);
        let o = sim::run(&cfg, 2, |_| {});
        let n = cfg.swarm.agents as usize;
        let mut next = vec![0usize; n];
        for t in &o.trips {
            let a = t.agent as usize;
            assert_eq!(
                t.from.idx(),
                next[a],
                "seed {seed}: agent {a} leg out of order"
            );
            next[a] = t.to.idx();
        }
        let w = o.summary.tours_in_window.unwrap();
        assert!(w >= 10, "seed {seed}: {w} tours in the window");
        // both diagonals are travelled: foragers of leg 1 and of leg 3 pass the centre
        for leg in ["F1", "F3"] {
            let near = o
                .trace
                .iter()
                .filter(|r| r.snap.state.name() == leg && r.pos.norm() < 0.25)
                .count();
            assert!(
                near > 20,
                "seed {seed}: {near} {leg} samples near the crossing"
            );
        }
        // trace.csv carries every leg's beacon memory: legs 3 and 4 after the first twelve
        // columns, and the beacons do store weights of those legs
        let csv = output::trace_csv(&o.trace, cfg.controller.legs);
        let mut lines = csv.lines();
        assert_eq!(
            lines.next(),
            Some(
                "time_s,agent,state,x,y,heading,w_f1,w_f2,v_f1x,v_f1y,v_f2x,v_f2y,\
                 w_f3,v_f3x,v_f3y,w_f4,v_f4x,v_f4y"
            )
        );
        for col in [12, 15] {
            let stored = lines
                .clone()
                .filter(|l| l.split(',').nth(2) == Some("B"))
                .filter(|l| l.split(',').nth(col).and_then(|w| w.parse::<f64>().ok()) > Some(0.0))
                .count();
            assert!(
                stored > 0,
                "seed {seed}: no beacon stores a weight in column {col}"
            );
        }
        assert!(lines.all(|l| l.split(',').count() == 18));
    }
}
