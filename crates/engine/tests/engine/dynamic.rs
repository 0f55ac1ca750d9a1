//! Dynamic worlds (`[[events]]`) on the in-process engine: the swarm after the food
//! moves, foragers round an obstacle added over their path, pushed beacons, config errors.
//! Fixed seeds; each tolerance is stated where it is asserted.

use swarm_controller::{Foraging, Vec2};
use swarm_engine::config::{Config, ConfigError};
use swarm_engine::geometry::Polygon;
use swarm_engine::sim;

const SYMMETRIC: &str = r#"
[world]
size = [3.0, 2.5]
nest = [-1.0, 0.0]
food = [1.0, 0.0]
obstacles = [[[-0.3, -0.45], [-0.3, 0.45], [0.3, 0.45], [0.3, -0.45]]]
"#;

const OPEN: &str = r#"
[world]
size = [3.0, 2.5]
nest = [-1.0, 0.0]
food = [1.0, 0.0]
"#;

/// The extended controller (normal turns, stall escape): the thesis defaults
/// rarely find a moved food within a few hundred seconds (docs/findings/dynamic-worlds.md).
const EXTENDED: &str = "[controller]\nrandom_turn = \"normal\"\nstall_steps = 10\n";

fn load(world: &str, extra: &str, sets: &[&str]) -> Result<Config, ConfigError> {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Config::from_toml_str(&format!("{world}{extra}"), "dyn.toml", &sets)
}

#[test]
fn after_the_food_moves_trips_to_the_new_place_resume_within_60_s_in_most_seeds() {
    // food jumps 0.8 m sideways at 250 s; measured over seeds 1–20 (debug engine): the 5th
    // food arrival after the move came 1–39 s later in all 20. Asserted: in ≥ 9 of seeds 1–10
    // within 60 s.
    let extra = format!(
        "{EXTENDED}[run]\nduration = 320.0\n[[events]]\nat = 250.0\nkind = \"move_food\"\nto = [1.0, 0.8]\n"
    );
    let mut ok = 0;
    let mut seen = Vec::new();
    for seed in 1..=10u64 {
        let cfg = load(SYMMETRIC, &extra, &[&format!("run.seed={seed}")]).unwrap();
        let out = sim::run(&cfg, 0, |_| {});
        let arrivals: Vec<f64> = out
            .trips
            .iter()
            .filter(|t| t.to == Foraging::F2 && t.time_s > 250.0)
            .map(|t| t.time_s - 250.0)
            .collect();
        let t5 = arrivals.get(4).copied();
        seen.push(t5);
        if t5.is_some_and(|t| t <= 60.0) {
            ok += 1;
        }
        let e = &out.summary.events;
        assert_eq!(e.len(), 1, "seed {seed}: one applied event");
        assert_eq!(e[0].time_s, 250.0);
        assert!(
            e[0].trips_before > 0,
            "seed {seed}: the swarm foraged before"
        );
    }
    assert!(
        ok >= 9,
        "5th arrival at the new food after the move: {seen:?}"
    );
}

#[test]
fn foragers_route_round_an_obstacle_added_over_their_path_and_no_robot_is_inside_it() {
    // a 0.4 × 0.6 m box on the straight nest–food line at 200 s; measured over seeds 1–12:
    // 14–61 trips in the 50 s after it in every seed. Asserted: trips after it in every one of
    // seeds 1–6, and no robot inside the box at any step after it.
    let boxed = [[-0.2, -0.3], [0.2, -0.3], [0.2, 0.3], [-0.2, 0.3]];
    let extra = format!(
        "{EXTENDED}[run]\nduration = 260.0\n[[events]]\nat = 200.0\nkind = \"add_obstacle\"\n\
         polygon = {boxed:?}\n"
    );
    let poly = Polygon::new(boxed.iter().map(|p| Vec2::new(p[0], p[1])).collect()).unwrap();
    for seed in 1..=6u64 {
        let cfg = load(OPEN, &extra, &[&format!("run.seed={seed}")]).unwrap();
        let out = sim::run(&cfg, 1, |_| {});
        // the trace row at 200 s is written before the step-200 event applies: the robots
        // inside the box then are the ones pushed out
        let poly = &poly;
        let inside = |t: f64| {
            out.trace
                .iter()
                .filter(|r| r.time_s == t && poly.contains(r.pos))
                .count() as u64
        };
        let e = &out.summary.events[0];
        assert_eq!(e.pushed_agents, inside(200.0), "seed {seed}");
        let later: Vec<_> = out
            .trace
            .iter()
            .filter(|r| r.time_s > 200.0 && poly.contains(r.pos))
            .map(|r| (r.time_s, r.agent))
            .collect();
        assert!(later.is_empty(), "seed {seed}: robots inside: {later:?}");
        assert!(e.trips_after > 0, "seed {seed}: no trip after the obstacle");
    }
}

#[test]
fn a_pushed_beacon_switches_to_foraging_only_with_pushed_beacon_forager() {
    // an obstacle over the nest centre at 2 s covers the first beacon (agent 0, at the centre)
    let extra = "[swarm]\nagents = 6\n[run]\nduration = 4.0\n[[events]]\nat = 2.0\n\
                 kind = \"add_obstacle\"\npolygon = [[-1.05, -0.05], [-0.95, -0.05], \
                 [-0.95, 0.05], [-1.05, 0.05]]\n";
    for (mode, switches) in [("stays", false), ("forager", true)] {
        let cfg = load(OPEN, extra, &[&format!("world.pushed_beacon=\"{mode}\"")]).unwrap();
        let out = sim::run(&cfg, 1, |_| {});
        let e = &out.summary.events[0];
        assert!(e.pushed_beacons >= 1, "{mode}: {e:?}");
        let at3 = out
            .trace
            .iter()
            .find(|r| r.time_s == 3.0 && r.agent == 0)
            .unwrap();
        assert_eq!(
            !at3.snap.state.is_beacon(),
            switches,
            "{mode}: {:?}",
            at3.snap
        );
        assert!(
            (at3.pos - Vec2::new(-1.0, 0.0)).norm() > 0.04,
            "{mode}: the beacon was pushed out of the obstacle: {:?}",
            at3.pos
        );
    }
}

#[test]
fn a_food_path_moves_the_food_at_its_speed_and_reverses_at_the_end() {
    // the food moves 0.5 m up at 0.01 m/s from 10 s, then back: at 40 s it is 0.3 m up, at
    // 70 s 0.4 m (0.6 m travelled, 0.1 m back); trips are counted at the moving disc
    let extra = "[swarm]\nagents = 4\n[run]\nduration = 70.0\n[[events]]\nat = 10.0\n\
                 kind = \"food_path\"\npath = [[1.0, 0.5]]\nspeed = 0.01\nend = \"reverse\"\n";
    let cfg = load(OPEN, extra, &[]).unwrap();
    let (world, agents) = sim::build_start(&cfg).unwrap();
    let snaps = agents
        .iter()
        .map(swarm_controller::step::Snapshot::of)
        .collect();
    let mut host = swarm_engine::InProcessHost::new(&cfg, agents);
    let mut ls = swarm_engine::Lockstep::new(&cfg, world, snaps, 0);
    for (until, y) in [(41u64, 0.3), (71, 0.4)] {
        while ls.rs.step < until {
            ls.step(&mut host);
        }
        let c = ls.world.geometry().food.centre;
        assert!((c - Vec2::new(1.0, y)).norm() < 1e-9, "step {until}: {c:?}");
    }
}

#[test]
fn event_config_errors_name_the_key() {
    let cases: &[(&str, &str)] = &[
        (
            "[[events]]\nat = 10.0\nkind = \"move_food\"\n",
            "events[0].to",
        ),
        (
            "[[events]]\nat = 10.0\nkind = \"move_food\"\nto = [1.0, 0.5]\nspeed = 1.0\n",
            "events[0].speed",
        ),
        (
            "[[events]]\nat = 10.0\nkind = \"move_food\"\nto = [9.0, 0.5]\n",
            "events[0].to",
        ),
        (
            "[[events]]\nat = 10.0\nkind = \"remove_obstacle\"\nobstacle = 1\n",
            "events[0].obstacle",
        ),
        (
            "[[events]]\nat = 10.0\nkind = \"remove_obstacle\"\nobstacle = 0\n\
             [[events]]\nat = 20.0\nkind = \"obstacle_path\"\nobstacle = 0\npath = [[0.1, 0.0]]\n\
             speed = 0.1\n",
            "events[1].obstacle",
        ),
        (
            "[[events]]\nat = 20.0\nkind = \"move_nest\"\nto = [-1.0, 0.5]\n\
             [[events]]\nat = 10.0\nkind = \"move_nest\"\nto = [-1.0, 0.5]\n",
            "events[1].at",
        ),
        (
            "[[events]]\nat = 900.0\nkind = \"move_nest\"\nto = [-1.0, 0.5]\n",
            "events[0].at",
        ),
        (
            "[[events]]\nat = 10.0\nkind = \"food_path\"\npath = [[1.0, 0.5]]\nspeed = 0.0\n",
            "events[0].speed",
        ),
        (
            "[[events]]\nat = 10.0\nkind = \"food_path\"\npath = [[1.0, 0.5], [1.0, 7.0]]\n\
             speed = 0.1\n",
            "events[0].path[1]",
        ),
        (
            "[[events]]\nat = 10.0\nkind = \"add_obstacle\"\npolygon = [[0, 0], [1, 0]]\n",
            "events[0].polygon",
        ),
    ];
    for (extra, key) in cases {
        let e = load(SYMMETRIC, extra, &[]).unwrap_err();
        assert_eq!(e.file, "dyn.toml");
        assert_eq!(&e.key, key, "{extra}: {e}");
    }
    // unknown keys and kinds are refused, naming the entry
    let e = load(
        SYMMETRIC,
        "[[events]]\nat = 1.0\nkind = \"move_food\"\nto = [1.0, 0.5]\nwhere = 1\n",
        &[],
    )
    .unwrap_err();
    assert!(
        e.key.starts_with("events[0]") && e.rule.contains("unknown field"),
        "{e}"
    );
    let e = load(
        SYMMETRIC,
        "[[events]]\nat = 1.0\nkind = \"teleport\"\n",
        &[],
    )
    .unwrap_err();
    assert!(e.key.starts_with("events[0]"), "{e}");
    // the Elisa-3 world refuses events
    let e = load(
        SYMMETRIC,
        "[[events]]\nat = 1.0\nkind = \"move_food\"\nto = [1.0, 0.5]\n",
        &["world.model=\"elisa3\""],
    )
    .unwrap_err();
    assert_eq!(e.key, "events", "{e}");
    // an obstacle added by an event can be moved and removed by its id
    load(
        SYMMETRIC,
        "[[events]]\nat = 1.0\nkind = \"add_obstacle\"\npolygon = [[0.5, 0.5], [0.7, 0.5], [0.7, 0.7]]\n\
         [[events]]\nat = 2.0\nkind = \"obstacle_path\"\nobstacle = 1\npath = [[0.0, -0.2]]\nspeed = 0.1\n\
         [[events]]\nat = 3.0\nkind = \"remove_obstacle\"\nobstacle = 1\n",
        &[],
    )
    .unwrap();
}

#[test]
fn the_geometry_replay_draws_the_world_as_the_run_changed_it() {
    // food jumps at 10 s, an obstacle is added at 20 s, the nest walks 0.1 m/s from 30 s
    let extra = "[run]\nduration = 60.0\n\
        [[events]]\nat = 10.0\nkind = \"move_food\"\nto = [1.0, 0.8]\n\
        [[events]]\nat = 20.0\nkind = \"add_obstacle\"\npolygon = [[0.8, -1.0], [0.8, -0.8], [1.0, -0.8], [1.0, -1.0]]\n\
        [[events]]\nat = 30.0\nkind = \"nest_path\"\npath = [[-1.0, 1.0]]\nspeed = 0.1\n";
    let cfg = load(SYMMETRIC, extra, &[]).unwrap();
    let mut r = swarm_engine::dynamics::GeometryReplay::new(&cfg);
    assert!(r.is_dynamic());
    let food = |g: &swarm_engine::geometry::Geometry| [g.food.centre.x, g.food.centre.y];
    assert_eq!(food(r.at(9.0)), [1.0, 0.0], "before the move");
    assert_eq!(r.at(9.0).obstacles.len(), 1);
    assert_eq!(food(r.at(10.0)), [1.0, 0.8], "from the event's step on");
    assert_eq!(r.at(25.0).obstacles.len(), 2, "the added obstacle");
    let n = r.at(35.0).nest.centre;
    assert!(
        (n - Vec2::new(-1.0, 0.5)).norm() < 0.011,
        "5 s at 0.1 m/s: {n:?}"
    );
    // an earlier time replays from the start
    assert_eq!(food(r.at(5.0)), [1.0, 0.0]);
    assert_eq!(r.at(5.0).obstacles.len(), 1);
    // the replay ends where the run's own world ends
    let out = sim::run(&cfg, 0, |_| {});
    assert_eq!(out.summary.events.len(), 3);
    let g = r.at(60.0);
    assert!(
        (g.nest.centre - Vec2::new(-1.0, 1.0)).norm() < 1e-9,
        "the path's end"
    );
    assert_eq!(food(g), [1.0, 0.8]);
}

#[test]
fn a_world_without_events_replays_as_its_configuration() {
    let cfg = load(SYMMETRIC, "", &[]).unwrap();
    let mut r = swarm_engine::dynamics::GeometryReplay::new(&cfg);
    assert!(!r.is_dynamic());
    assert_eq!(r.at(1e9).obstacles.len(), 1);
    assert_eq!(r.at(f64::NAN).food.centre, Vec2::new(1.0, 0.0));
}
