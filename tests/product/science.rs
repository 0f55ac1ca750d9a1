//! The readings of the thesis that this engine makes switchable, each checked on a
//! minimal case, and the new worlds (they load, run and find food on a fixed seed).

use swarm_controller::{
    Agent, BeaconMsg, ControllerParams, Evaporation, ForagerAction, ForagerMsg, Foraging, Region,
    Reversal, State, Vec2,
};
use swarm_engine::geometry::{CompassReading, Disc, Geometry, ParticleLaw, Polygon, WallLaw};
use swarm_engine::sim;
use swarm_tests::config;

const NOWHERE: Region = Region {
    in_nest: false,
    in_food: false,
    waypoints: 0,
};
const IN_FOOD: Region = Region {
    in_nest: false,
    in_food: true,
    waypoints: 0,
};

fn v(x: f64, y: f64) -> Vec2 {
    Vec2::new(x, y)
}

/// 3 × 2.5 m arena with a square obstacle [0.2, 0.6]² touching nothing.
fn box_world(law: ParticleLaw) -> Geometry {
    let o = Polygon::new(vec![v(0.2, 0.2), v(0.6, 0.2), v(0.6, 0.6), v(0.2, 0.6)]).unwrap();
    let disc = |x| Disc {
        centre: v(x, 0.0),
        radius: 0.2,
    };
    Geometry::new(v(3.0, 2.5), vec![o], disc(-1.0), disc(1.0)).with_law(law)
}

#[test]
fn author_wall_law_moves_back_when_the_mirrored_point_lies_in_an_obstacle() {
    let reflect = box_world(ParticleLaw::default());
    let author = box_world(ParticleLaw {
        wall: WallLaw::MirrorOrReverse,
        compass: CompassReading::Travel,
    });
    // from (1.3, 0.4) by (0.9, 0): the step hits the right wall x = 1.5; its mirror point
    // (0.8, 0.4) is free, so both laws end there
    let a = author.particle_move(v(1.3, 0.4), v(0.9, 0.0));
    let r = reflect.particle_move(v(1.3, 0.4), v(0.9, 0.0));
    assert!((a.pos - v(0.8, 0.4)).norm() < 1e-6, "{:?}", a.pos);
    assert!((r.pos - v(0.8, 0.4)).norm() < 1e-6, "{:?}", r.pos);
    // from (1.3, 0.6) by (1.2, −0.3): the mirror point (0.5, 0.3) lies inside the obstacle.
    // The author's law "moves the opposite direction", to (0.1, 0.9); the mirror law bounces
    // once more, off the obstacle's right face, and ends at (0.7, 0.3)
    let d = v(1.2, -0.3);
    let a = author.particle_move(v(1.3, 0.6), d);
    let r = reflect.particle_move(v(1.3, 0.6), d);
    assert!((a.pos - v(0.1, 0.9)).norm() < 1e-6, "{:?}", a.pos);
    assert!((a.dir + d.normalize()).norm() < 1e-9);
    assert!((r.pos - v(0.7, 0.3)).norm() < 1e-6, "{:?}", r.pos);
    assert_eq!(r.bounces, 2);
}

#[test]
fn displacement_compass_reads_the_chord_of_a_reflected_move_not_the_bounce() {
    let law = ParticleLaw {
        wall: WallLaw::Reflect,
        compass: CompassReading::Displacement,
    };
    // head-on into the right wall, half a step short of it: the travel direction after the
    // bounce is −x, and so is the chord (it ends behind its start)
    let g = box_world(law);
    let r = g.particle_move(v(1.4, -0.8), v(0.2, 0.0));
    assert!((r.pos - v(1.4, -0.8)).norm() < 1e-6);
    // 45° into the right wall: travel after the bounce points up-left; the chord points up
    let r = g.particle_move(v(1.4, -0.8), v(0.2, 0.2));
    assert!((r.dir - v(0.0, 1.0)).norm() < 1e-6, "{:?}", r.dir);
    let t = box_world(ParticleLaw::default()).particle_move(v(1.4, -0.8), v(0.2, 0.2));
    assert!(
        (t.dir - v(-1.0, 1.0).normalize()).norm() < 1e-6,
        "{:?}",
        t.dir
    );
}

fn beacon_with(w: [f64; 2]) -> Agent {
    let p = ControllerParams::default();
    let mut b = Agent::new(1, 0, State::Forager(Foraging::F1), 0.0);
    // hearing nobody, it becomes a beacon with zero memory; teach it weights through one
    // update from a forager that reports `w` (ρ_w = 1 copies the message)
    assert_eq!(
        b.forager_act(&p, &[], NOWHERE),
        Some(ForagerAction::BecameBeacon)
    );
    let teach = ControllerParams {
        rho_w: 1.0,
        ..Default::default()
    };
    for (s, wi) in [(Foraging::F1, w[0]), (Foraging::F2, w[1])] {
        let f = ForagerMsg {
            state: s,
            // Δ is [own leg, next leg]
            delta: [wi, 0.0],
            v: v(0.25, 0.0),
            in_region: false,
        };
        b.beacon_update(&teach, &[f], &[]);
    }
    assert_eq!(b.weights()[..2], w);
    b
}

#[test]
fn every_step_evaporation_fades_a_beacon_nobody_visits_and_on_update_keeps_it() {
    let spec = ControllerParams::default();
    let author = ControllerParams {
        evaporation: Evaporation::EveryStep,
        ..Default::default()
    };
    let mut kept = beacon_with([0.5, 0.25]);
    let mut faded = kept.clone();
    for _ in 0..100 {
        kept.beacon_update(&spec, &[], &[]);
        faded.beacon_update(&author, &[], &[]);
    }
    assert_eq!(kept.weights()[..2], [0.5, 0.25]);
    let expect = 0.99f64.powi(100);
    assert!((faded.weights()[0] - 0.5 * expect).abs() < 1e-12);
    assert!((faded.weights()[1] - 0.25 * expect).abs() < 1e-12);
}

#[test]
fn next_move_reversal_leaves_the_goal_the_way_it_came_instead_of_following_the_field() {
    // an F1 forager heading +x reaches the food; the F1 field it now follows (it is F2) points
    // +y. With the specification's reading it turns to the field at once; with "next_move" it first
    // moves −x (back the way it came), then follows the field.
    let beacons = [BeaconMsg::two([1.0, 0.0], [v(0.0, 1.0), Vec2::zeros()])];
    let run = |reversal| {
        let p = ControllerParams {
            epsilon: 0.0,
            reversal,
            ..Default::default()
        };
        let mut a = Agent::new(3, 1, State::Forager(Foraging::F1), 0.0);
        assert!(a.after_move(0.0, IN_FOOD, 2).is_some());
        let mut out = Vec::new();
        for _ in 0..2 {
            let Some(ForagerAction::Move { velocity, .. }) = a.forager_act(&p, &beacons, IN_FOOD)
            else {
                panic!("a forager hearing a beacon moves")
            };
            out.push(velocity);
            a.after_move(velocity.y.atan2(velocity.x), IN_FOOD, 2);
        }
        out
    };
    let spec = run(Reversal::Heading);
    assert!((spec[0] - v(0.0, 0.25)).norm() < 1e-12);
    let author = run(Reversal::NextMove);
    assert!((author[0] - v(-0.25, 0.0)).norm() < 1e-12);
    assert!((author[1] - v(0.0, 0.25)).norm() < 1e-12);
}

#[test]
fn the_new_worlds_load_and_their_shortest_paths_go_around_the_walls() {
    for (name, straight) in [
        ("maze", 4.8),
        ("two-routes", 2.8),
        ("arena-201", 7.21),
        ("arena-1000", 18.0),
    ] {
        let cfg = config(name, &[]);
        let lb = cfg.geometry().shortest_path_between_regions().unwrap();
        assert!(lb + 0.4 > straight, "{name}: {lb}");
    }
    // the maze's corridor winds: well over twice the straight distance
    let lb = config("maze", &[])
        .geometry()
        .shortest_path_between_regions();
    assert!(lb.unwrap() > 2.0 * 4.8);
}

#[test]
fn stall_escape_frees_a_forager_held_by_a_field_whose_weights_do_not_grow() {
    // The same beacon heard every step (as at a wall the field points into): with ε = 0 the
    // thesis's forager follows it for ever; with stall escape it turns at random once the
    // strongest weight has not grown for `stall_steps` steps.
    let trap = [BeaconMsg::two([0.0, 0.3], [Vec2::zeros(), v(1.0, 0.0)])];
    let moves = |stall_steps| {
        let p = ControllerParams {
            epsilon: 0.0,
            stall_steps,
            ..Default::default()
        };
        let mut a = Agent::new(5, 1, State::Forager(Foraging::F1), 0.0);
        (0..20)
            .filter(|_| {
                let Some(ForagerAction::Move { velocity, .. }) = a.forager_act(&p, &trap, NOWHERE)
                else {
                    panic!("a forager hearing a beacon moves")
                };
                (velocity - v(0.25, 0.0)).norm() > 1e-9
            })
            .count()
    };
    assert_eq!(moves(0), 0, "the thesis's forager never leaves the field");
    // steps 1..=4 see no growth after the first; from the 4th on every move is random
    assert!(moves(4) >= 15, "{}", moves(4));
}

#[test]
fn beacon_lottery_turns_only_a_few_of_a_crowd_hearing_no_beacon_into_beacons() {
    let crowd = |p: f64| {
        let params = ControllerParams {
            beacon_probability: p,
            ..Default::default()
        };
        (1..=100u64)
            .filter(|&id| {
                let mut a = Agent::new(9, id, State::Forager(Foraging::F1), 0.0);
                a.forager_act(&params, &[], NOWHERE) == Some(ForagerAction::BecameBeacon)
            })
            .count()
    };
    assert_eq!(
        crowd(1.0),
        100,
        "R9: all of them, as the thesis's rule says"
    );
    // binomial(100, 0.2): mean 20, sd 4; the fixed seed gives one value, tolerance ±3 sd
    let n = crowd(0.2);
    assert!((8..=32).contains(&n), "{n}");
}

const EXTENDED: [&str; 2] = [
    "controller.random_turn=\"normal\"",
    "controller.stall_steps=10",
];

fn with(extra: &[&str], base: &[&str]) -> Vec<String> {
    base.iter().chain(extra).map(|s| s.to_string()).collect()
}

/// The two gaps of the asymmetric world: above the obstacle (the short route) and below it.
const ROUTES: &str = "metrics.routes=[[-0.3, 0.15, 0.3, 1.25], [-0.3, -1.25, 0.3, -0.75]]";

/// Asymmetric world, N = 101, 600 s, seeds 1–8, route occupancy (forager-steps in the two
/// gaps over [300, 600] s, `metrics.routes`). With the thesis's defaults the short route is
/// the busier one in 5 of these 8 seeds; with persistent random turns and stall escape in all
/// 8 (tolerance: at least 7), and the median forager delay falls by more than half.
#[test]
fn persistent_turns_and_stall_escape_make_the_asymmetric_swarm_keep_the_short_route() {
    let run = |sets: &[String], seed: u64| {
        let mut s: Vec<&str> = sets.iter().map(String::as_str).collect();
        let seed = format!("run.seed={seed}");
        s.extend([
            "run.duration=600",
            "run.metric_window=[300, 600]",
            &seed,
            ROUTES,
        ]);
        let o = sim::run(&config("asymmetric", &s), 0, |_| {});
        let r = &o.summary.route_occupancy;
        (
            r[0] > r[1],
            o.summary.nav_delay_foragers_s.unwrap_or(f64::INFINITY),
        )
    };
    let tally = |sets: Vec<String>| {
        let rs: Vec<_> = (1..=8).map(|s| run(&sets, s)).collect();
        let wins = rs.iter().filter(|r| r.0).count();
        let delay = swarm_tests::median(rs.iter().map(|r| r.1).collect()).unwrap_or(f64::INFINITY);
        (wins, delay)
    };
    let (w0, d0) = tally(vec![]);
    let (w1, d1) = tally(with(&[], &EXTENDED));
    assert!(
        w1 >= 7,
        "extended: short route busier in {w1}/8 (thesis defaults: {w0}/8)"
    );
    assert!(w1 > w0, "extended {w1}/8 against defaults {w0}/8");
    assert!(d1 < 0.5 * d0, "forager delay {d1:.0} s against {d0:.0} s");
}

/// Every new world, and the demonstration world with the author's radio range: a fixed-seed
/// run with the extensions finds food, which the thesis's controller does not in the maze
/// and the arenas (all its agents end as beacons or wander).
#[test]
fn the_new_worlds_and_the_demonstration_world_find_food_with_the_extensions() {
    let author_range = ["radio.range=1.2"];
    for (name, duration, extra) in [
        ("maze", 800, &[][..]),
        ("two-routes", 300, &[][..]),
        ("arena-201", 600, &[][..]),
        ("arena-1000", 500, &author_range[..]),
        ("demonstration", 400, &author_range[..]),
    ] {
        let d = format!("run.duration={duration}");
        let w = format!("run.metric_window=[{}, {duration}]", duration / 2);
        let sets = with(
            &[&d, &w],
            &with(extra, &EXTENDED)
                .iter()
                .map(String::as_str)
                .collect::<Vec<_>>(),
        );
        let sets: Vec<&str> = sets.iter().map(String::as_str).collect();
        let o = sim::run(&config(name, &sets), 0, |_| {});
        assert!(
            o.summary.first_food_time_s.is_some() && o.summary.trips > 0,
            "{name}: no food in {duration} s ({} beacons)",
            o.summary.beacons_final
        );
    }
    // the thesis's controller: no food in the maze and the 201-agent arena, and in the
    // demonstration world (δ = 0.4) almost every agent ends as a beacon (all 101 by 3000 s)
    for name in ["maze", "arena-201"] {
        let o = sim::run(&config(name, &["run.duration=800"]), 0, |_| {});
        assert_eq!(o.summary.first_food_time_s, None, "{name}");
    }
    let o = sim::run(&config("demonstration", &["run.duration=1000"]), 0, |_| {});
    assert_eq!(o.summary.trips, 0);
    assert!(o.summary.beacons_final >= 95, "{}", o.summary.beacons_final);
}

/// `metrics.routes` counts, at the end of every step of the metric window (k0, T], the alive
/// foragers inside each rectangle: the same count as the every-step trace gives, with a
/// point on a rectangle's edge inside it and a forager inside two rectangles counted in both.
#[test]
fn route_occupancy_counts_the_foragers_inside_each_rectangle_over_the_window() {
    let rects = [
        [-0.3, 0.15, 0.3, 1.25],
        [-0.3, -1.25, 0.3, -0.75],
        [-1.5, -1.25, 0.0, 1.25],
    ];
    let sets = format!("metrics.routes={rects:?}");
    let cfg = config(
        "asymmetric",
        &["run.duration=200", "run.metric_window=[100, 200]", &sets],
    );
    let o = sim::run(&cfg, 1, |_| {});
    let mut want = [0u64; 3];
    for r in o
        .trace
        .iter()
        .filter(|r| r.time_s > 100.0 && r.time_s <= 200.0 && !r.snap.state.is_beacon())
    {
        for (c, q) in want.iter_mut().zip(&rects) {
            if r.pos.x >= q[0] && r.pos.x <= q[2] && r.pos.y >= q[1] && r.pos.y <= q[3] {
                *c += 1;
            }
        }
    }
    assert!(
        want.iter().all(|&c| c > 0),
        "{want:?}: a rectangle nobody visits tests nothing"
    );
    assert_eq!(o.summary.route_occupancy, want.to_vec());
    // without the key the summary has no such field
    let plain = sim::run(&config("asymmetric", &["run.duration=50"]), 0, |_| {});
    assert!(plain.summary.route_occupancy.is_empty());
    let json = swarm_engine::output::summary_json(std::slice::from_ref(&plain.summary));
    assert!(!json.contains("route_occupancy"));
}

/// The engine's 100 000-agent benchmark world is a foraging swarm, not a field of idle
/// beacons (it once ended with 99 995 beacons and no trip): seed 1 finds food at 2 s and
/// makes 17 trips in its first 10 s (tolerance: at least 5), with about a third of the agents
/// as beacons (checked between 20 % and 60 %).
#[test]
fn the_100k_benchmark_world_forages() {
    let o = sim::run(
        &config(
            "large-100k",
            &["run.duration=10", "run.metric_window=[0, 10]"],
        ),
        0,
        |_| {},
    );
    assert!(o.summary.first_food_time_s.is_some_and(|t| t <= 5.0));
    assert!(o.summary.trips >= 5, "{} trips", o.summary.trips);
    let beacons = o.summary.beacons_final as f64 / 100_000.0;
    assert!((0.2..0.6).contains(&beacons), "beacon fraction {beacons}");
}
