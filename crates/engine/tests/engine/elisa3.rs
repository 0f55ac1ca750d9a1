//! Behaviour of the Elisa-3 world: sensors, collisions, determinism, configuration errors.

use rand::{Rng, SeedableRng};
use std::f64::consts::{FRAC_PI_2, PI};
use swarm_controller::reflex::{Reflex, ReflexParams};
use swarm_controller::seeding::SwarmRng;
use swarm_controller::Vec2;
use swarm_engine::elisa3::{Elisa3Error, Elisa3Params, Elisa3World, SPEC_IR_TABLE};
use swarm_engine::geometry::{point_segment_distance, Disc, Geometry, Polygon};

fn v(x: f64, y: f64) -> Vec2 {
    Vec2::new(x, y)
}

fn disc(x: f64, y: f64) -> Disc {
    Disc {
        centre: v(x, y),
        radius: 0.2,
    }
}

/// The 3 × 2.5 m arena, no obstacle, nest (−1, 0), food (1, 0).
fn open_world() -> Geometry {
    Geometry::new(v(3.0, 2.5), vec![], disc(-1.0, 0.0), disc(1.0, 0.0))
}

fn symmetric_world() -> Geometry {
    let o = Polygon::new(vec![
        v(-0.3, -0.45),
        v(-0.3, 0.45),
        v(0.3, 0.45),
        v(0.3, -0.45),
    ])
    .unwrap();
    Geometry::new(v(3.0, 2.5), vec![o], disc(-1.0, 0.0), disc(1.0, 0.0))
}

fn quiet() -> Elisa3Params {
    Elisa3Params {
        sensor_noise: false,
        ..Default::default()
    }
}

/// Distance from `p` to the nearest wall or obstacle edge.
fn wall_distance(g: &Geometry, p: Vec2) -> f64 {
    g.segments()
        .iter()
        .map(|s| point_segment_distance(p, s))
        .fold(f64::INFINITY, f64::min)
}

const R: f64 = 0.027;
const SR: f64 = 0.024;
const HX: f64 = 1.5;

#[test]
fn sensor_reads_the_table_value_for_a_wall_at_each_table_distance_without_noise() {
    let mut w = Elisa3World::new(&open_world(), 1, &quiet(), 1).unwrap();
    // ps0 looks at the right wall x = 1.5 from a gap d (sensor to wall)
    for (d, expect) in [
        (0.005, 868.0),
        (0.01, 552.0),
        (0.02, 169.0),
        (0.04, 41.0),
        (0.06, 10.0),
    ] {
        w.set_pose(0, v(HX - SR - d, 0.0), 0.0).unwrap();
        let ir = w.read_ir(0, 0);
        // single-precision ray casts: |Δd| < 1e-6 m, slope < 31 000 per m
        assert!(
            (ir[0] - expect).abs() < 0.05,
            "d = {d}: ps0 = {} vs {expect}",
            ir[0]
        );
        assert!((w.ir_ranges(0)[0] - d).abs() < 1e-6);
        // ps1 and ps7 see the wall symmetrically at 45°, ps2…ps6 look away from it
        assert!((ir[1] - ir[7]).abs() < 0.05, "{ir:?}");
        assert_eq!(ir[2..7], [0.0; 5], "{ir:?}");
    }
    // halfway between table points: linear interpolation
    w.set_pose(0, v(HX - SR - 0.015, 0.0), 0.0).unwrap();
    assert!((w.read_ir(0, 0)[0] - (552.0 + 169.0) / 2.0).abs() < 0.05);
    // beyond 6 cm: 0
    for d in [0.0601, 0.07, 0.5] {
        w.set_pose(0, v(HX - SR - d, 0.0), 0.0).unwrap();
        assert_eq!(w.read_ir(0, 0), [0.0; 8], "d = {d}");
    }
}

#[test]
fn sensor_noise_stays_within_three_sigma_and_has_the_table_spread() {
    let mut w = Elisa3World::new(&open_world(), 1, &Elisa3Params::default(), 7).unwrap();
    for p in SPEC_IR_TABLE.iter().skip(1) {
        w.set_pose(0, v(HX - SR - p.distance, 0.0), 0.0).unwrap();
        let n = 4000;
        let xs: Vec<f64> = (0..n).map(|t| w.read_ir(0, t)[0]).collect();
        let sd = p.noise * p.value;
        for &x in &xs {
            // 4000 draws: |z| < 4.5 always in practice (P ≈ 3e-2 over the whole test)
            assert!(
                (x - p.value).abs() <= 4.5 * sd + 0.05,
                "d = {}: {x}",
                p.distance
            );
        }
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        // mean within 4 standard errors, spread within 10 %
        assert!(
            (mean - p.value).abs() < 4.0 * sd / (n as f64).sqrt() + 0.05,
            "{mean}"
        );
        assert!(
            (var.sqrt() / sd - 1.0).abs() < 0.1,
            "sd {} vs {sd}",
            var.sqrt()
        );
        // 3-sigma band holds for ≥ 99 % of the readings
        let inside = xs
            .iter()
            .filter(|&&x| (x - p.value).abs() <= 3.0 * sd)
            .count();
        assert!(inside as f64 >= 0.99 * n as f64, "{inside}");
    }
    // the same (tick, robot) always gives the same reading
    assert_eq!(w.read_ir(0, 42), w.read_ir(0, 42));
}

#[test]
fn ps0_sees_a_wall_ahead_and_ps2_a_wall_to_the_right() {
    let mut w = Elisa3World::new(&open_world(), 1, &quiet(), 1).unwrap();
    // facing +x, 2 cm from the right wall: only ps0 (and ps1/ps7 at 45°, 2.8 cm) see it
    w.set_pose(0, v(HX - SR - 0.02, 0.0), 0.0).unwrap();
    let ir = w.read_ir(0, 0);
    assert!((ir[0] - 169.0).abs() < 0.05);
    // ps1/ps7 see it 3.8 cm away along their rays: just below the trigger threshold
    assert!(
        ir[1] > 40.0 && ir[1] < 50.0 && (ir[1] - ir[7]).abs() < 0.05,
        "{ir:?}"
    );
    assert_eq!(ir[2..7], [0.0; 5]);
    // facing +y: the right wall is on the robot's right, so ps2 (heading − 90°) sees it
    w.set_pose(0, v(HX - SR - 0.02, 0.0), FRAC_PI_2).unwrap();
    let ir = w.read_ir(0, 0);
    assert!((ir[2] - 169.0).abs() < 0.05, "{ir:?}");
    assert_eq!([ir[0], ir[4], ir[5], ir[6], ir[7]], [0.0; 5]);
    // facing −y: it is on the left, ps6
    w.set_pose(0, v(HX - SR - 0.02, 0.0), -FRAC_PI_2).unwrap();
    let ir = w.read_ir(0, 0);
    assert!((ir[6] - 169.0).abs() < 0.05 && ir[2] == 0.0, "{ir:?}");
}

#[test]
fn sensors_see_other_robots_and_obstacles_but_not_their_own_body() {
    let mut w = Elisa3World::new(&symmetric_world(), 2, &quiet(), 1).unwrap();
    // robot 1 two body radii + 1 cm ahead of robot 0: ps0 of robot 0 reads the 1 cm... plus
    // the 3 mm between the sensor and the body edge
    w.set_pose(0, v(-1.0, 0.5), 0.0).unwrap();
    w.set_pose(1, v(-1.0 + 2.0 * R + 0.01, 0.5), 0.0).unwrap();
    let d = w.ir_ranges(0)[0];
    assert!((d - (0.01 + R - SR)).abs() < 1e-6, "{d}");
    assert!(w.ir_ranges(1)[4] < 0.02);
    // robot 0 alone in the open reads nothing: its own body is excluded
    w.set_pose(1, v(-1.0, -0.8), 0.0).unwrap();
    assert_eq!(w.read_ir(0, 0), [0.0; 8]);
    // the obstacle's left edge x = −0.3, 3 cm from ps0
    w.set_pose(0, v(-0.3 - SR - 0.03, 0.0), 0.0).unwrap();
    assert!((w.read_ir(0, 0)[0] - 76.0).abs() < 0.05);
}

/// A new random wheel command for every robot, each wheel uniform in ±0.6 m/s.
fn random_wheels(w: &mut Elisa3World, rng: &mut SwarmRng) {
    for i in 0..w.len() {
        let (a, b) = (rng.random_range(-0.6..0.6), rng.random_range(-0.6..0.6));
        w.set_wheels(i, a, b);
    }
}

#[test]
fn fast_ir_path_matches_rapier_scene_ray_casts_and_read_ir_all_in_one_two_and_three_regions() {
    let g = symmetric_world();
    for regions in [1, 2, 3] {
        let p = Elisa3Params {
            regions,
            ..Default::default()
        };
        let mut w = Elisa3World::new(&g, 101, &p, 3).unwrap();
        let mut rng = SwarmRng::seed_from_u64(5);
        let mut all = Vec::new();
        let mut seen = 0;
        for t in 0..400u64 {
            if t % 16 == 0 {
                random_wheels(&mut w, &mut rng);
            }
            w.step();
            if t % 20 == 0 {
                w.read_ir_all(t, &mut all);
                for (i, all_i) in all.iter().enumerate() {
                    let (fast, slow) = (w.ir_ranges(i), w.ir_ranges_reference(i));
                    for k in 0..8 {
                        assert!(
                            fast[k] == slow[k] || (fast[k] - slow[k]).abs() < 1e-6,
                            "{regions} regions, tick {t} robot {i} ps{k}: {} vs {}",
                            fast[k],
                            slow[k]
                        );
                        seen += fast[k].is_finite() as usize;
                    }
                    assert_eq!(*all_i, w.read_ir(i, t));
                }
            }
        }
        assert!(
            seen > 100,
            "{regions} regions: only {seen} rays hit anything"
        );
    }
}

/// Drives robot 0 with constant wheels for `ticks`, returning the least wall distance of its
/// centre seen after any tick.
fn drive_into(g: &Geometry, start: Vec2, heading: f64, ticks: usize) -> f64 {
    let mut w = Elisa3World::new(g, 1, &quiet(), 1).unwrap();
    w.set_pose(0, start, heading).unwrap();
    w.set_wheels(0, 0.6, 0.6);
    let mut least = f64::INFINITY;
    for _ in 0..ticks {
        w.step();
        let p = w.position(0);
        assert!(g.is_free(p), "left the free space at {p:?}");
        least = least.min(wall_distance(g, p));
    }
    least
}

/// The engine's tolerance for a body driven against a wall: rapier's slop (0.005 × the
/// length unit 0.054 m = 0.27 mm) plus what one 62.5 ms tick of pushing at full speed leaves
/// before the next correction; 1 mm bounds it.
const WALL_TOL: f64 = 1e-3;

#[test]
fn full_speed_robot_never_passes_through_a_wall() {
    let g = symmetric_world();
    for (start, heading, what) in [
        (v(1.2, 0.0), 0.0, "right wall head-on"),
        (v(1.2, 0.9), FRAC_PI_2 * 0.5, "top-right corner diagonally"),
        (v(-1.2, -0.9), -2.5, "bottom-left corner at an angle"),
        (v(-0.8, 0.1), 0.0, "obstacle edge head-on"),
        (v(0.0, 0.9), -FRAC_PI_2 + 0.3, "obstacle top at an angle"),
    ] {
        let least = drive_into(&g, start, heading, 100);
        assert!(
            least >= R - WALL_TOL,
            "{what}: centre {least} m from the wall"
        );
        assert!(least < R + 0.01, "{what}: never reached the wall ({least})");
    }
}

#[test]
fn full_speed_robot_does_not_tunnel_through_a_thin_non_convex_obstacle() {
    // a U of 1 cm thick arms, open to the left; the robot drives into its bottom arm
    let u = Polygon::new(vec![
        v(-0.3, -0.3),
        v(0.3, -0.3),
        v(0.3, 0.3),
        v(-0.3, 0.3),
        v(-0.3, 0.29),
        v(0.29, 0.29),
        v(0.29, -0.29),
        v(-0.3, -0.29),
    ])
    .unwrap();
    let g = Geometry::new(v(3.0, 2.5), vec![u], disc(-1.0, 0.0), disc(1.0, 0.0));
    for (start, heading) in [
        (v(0.0, -0.6), FRAC_PI_2),
        (v(0.0, 0.0), -FRAC_PI_2),
        (v(0.0, 0.0), 0.0),
    ] {
        let least = drive_into(&g, start, heading, 100);
        assert!(least >= R - WALL_TOL, "{start:?}: {least}");
    }
}

#[test]
fn reflex_with_algorithm_6_turns_away_before_touching_the_wall() {
    let g = open_world();
    for incidence in [0.0f64, 20.0, 40.0, 60.0, -30.0] {
        let mut w = Elisa3World::new(&g, 1, &quiet(), 1).unwrap();
        let heading = incidence.to_radians();
        w.set_pose(0, v(1.0, 0.0), heading).unwrap();
        let mut reflex = Reflex::new(ReflexParams {
            dt: w.params().physics_dt,
            ..Default::default()
        });
        let mut least = f64::INFINITY;
        let mut fired = 0;
        let mut xs = Vec::new();
        // the commanded heading points into the right wall the whole time
        for t in 0..100 {
            let ir = w.read_ir(0, t);
            let [l, r] = reflex.tick(heading, w.compass(0), &ir, true);
            fired += reflex.avoidance().is_some() as usize;
            w.set_wheels(0, l, r);
            w.step();
            least = least.min(wall_distance(&g, w.position(0)));
            xs.push(w.position(0).x);
        }
        // never closer than 5 mm to touching (centre ≥ radius + 5 mm from every wall)
        assert!(least > R + 0.005, "incidence {incidence}°: {least}");
        // Algorithm 6 did it: the robot came within sensing range and turned
        assert!(
            fired > 0 && least < R + 0.04,
            "incidence {incidence}°: {least}, {fired}"
        );
        // and it ends moving along or away from the wall, not into it
        let n = xs.len();
        assert!(
            xs[n - 1] - xs[n - 11] < 1e-3,
            "incidence {incidence}°: {:?}",
            &xs[n - 11..]
        );
    }
}

/// Robots overlap by at most this (m) in the head-on tests: rapier's slop (0.27 mm) plus
/// the solver's residual in one tick at a closing speed of 1.2 m/s.
const ROBOT_TOL: f64 = 1e-3;

#[test]
fn two_robots_driven_head_on_do_not_overlap_beyond_the_engine_tolerance() {
    let g = open_world();
    for (gap, offset, what) in [
        (0.4, 0.0, "far apart, centred"),
        (0.4, 0.02, "far apart, glancing"),
        (0.001, 0.0, "1 mm apart from a standstill"),
        (0.03, 0.0, "3 cm apart from a standstill"),
    ] {
        let mut w = Elisa3World::new(&g, 2, &quiet(), 1).unwrap();
        w.set_pose(0, v(-(R + gap / 2.0), 0.0), 0.0).unwrap();
        w.set_pose(1, v(R + gap / 2.0, offset), PI).unwrap();
        w.set_wheels(0, 0.6, 0.6);
        w.set_wheels(1, 0.6, 0.6);
        let mut least = f64::INFINITY;
        for _ in 0..60 {
            w.step();
            least = least.min((w.position(0) - w.position(1)).norm());
        }
        assert!(
            least >= 2.0 * R - ROBOT_TOL,
            "{what}: centres {least} m apart"
        );
        assert!(least < 2.0 * R + 0.005, "{what}: never met ({least})");
    }
}

#[test]
fn a_disabled_robot_is_an_immovable_obstacle() {
    let g = open_world();
    let mut w = Elisa3World::new(&g, 2, &quiet(), 1).unwrap();
    w.set_pose(0, v(0.0, 0.0), 0.0).unwrap();
    w.set_pose(1, v(0.3, 0.0), PI).unwrap();
    w.set_enabled(0, false);
    w.set_wheels(0, 0.6, -0.6); // ignored while disabled
    w.set_wheels(1, 0.6, 0.6);
    let before = w.pose(0);
    for _ in 0..60 {
        w.step();
        assert_eq!(w.pose(0), before);
        assert!((w.position(1) - before.0).norm() >= 2.0 * R - ROBOT_TOL);
    }
    // re-enabled (with robot 1 moved away), it spins on the spot with its wheels:
    // ω = (r − l)/track = −1.2/0.0408 rad/s for one tick
    w.set_pose(1, v(0.5, 0.5), 0.0).unwrap();
    w.set_enabled(0, true);
    w.step();
    let turn = -1.2 / 0.0408 * w.params().physics_dt;
    assert!(
        (w.compass(0) - turn).abs() < 1e-4,
        "{} vs {turn}",
        w.compass(0)
    );
    assert!((w.position(0) - before.0).norm() < 1e-6);
}

#[test]
fn robots_disabled_at_the_start_stay_put_until_released_two_per_second() {
    let g = symmetric_world();
    let mut w = Elisa3World::new(&g, 101, &Elisa3Params::default(), 4).unwrap();
    let start: Vec<_> = (0..w.len()).map(|i| w.pose(i)).collect();
    for i in 2..w.len() {
        w.set_enabled(i, false);
    }
    let mut rng = SwarmRng::seed_from_u64(8);
    let mut released = 2;
    for t in 0..820u64 {
        if t % 16 == 0 && t > 0 && released < w.len() {
            for i in released..(released + 2).min(w.len()) {
                w.set_enabled(i, true);
            }
            released = (released + 2).min(w.len());
        }
        for i in 0..w.len() {
            w.set_wheels(i, rng.random_range(-0.6..0.6), rng.random_range(-0.6..0.6));
        }
        w.step();
        for (i, s) in start.iter().enumerate().skip(released) {
            assert_eq!(w.pose(i), *s, "robot {i} moved before its release");
            assert!(!w.is_enabled(i));
        }
    }
    assert_eq!(released, 101);
    // the released ones did move
    assert!((w.position(0) - start[0].0).norm() > 0.01);
}

/// A run of `ticks` with the reflex steering random headings (new one every 16 ticks); the
/// final poses, bit for bit.
fn run(seed: u64, ticks: u64) -> Vec<(u64, u64, u64)> {
    let g = symmetric_world();
    let mut w = Elisa3World::new(&g, 101, &Elisa3Params::default(), seed).unwrap();
    let mut rng = SwarmRng::seed_from_u64(99);
    let rp = ReflexParams {
        dt: w.params().physics_dt,
        ..Default::default()
    };
    let mut reflex: Vec<Reflex> = (0..w.len()).map(|_| Reflex::new(rp.clone())).collect();
    let mut target = vec![0.0; w.len()];
    let mut ir = Vec::new();
    for t in 0..ticks {
        if t % 16 == 0 {
            for x in target.iter_mut() {
                *x = rng.random_range(-PI..PI);
            }
        }
        w.read_ir_all(t, &mut ir);
        for i in 0..w.len() {
            let [l, r] = reflex[i].tick(target[i], w.compass(i), &ir[i], true);
            w.set_wheels(i, l, r);
        }
        w.step();
    }
    (0..w.len())
        .map(|i| {
            let (p, h) = w.pose(i);
            (p.x.to_bits(), p.y.to_bits(), h.to_bits())
        })
        .collect()
}

#[test]
fn same_seed_and_commands_give_identical_poses_after_1000_ticks() {
    let a = run(11, 1000);
    assert_eq!(a, run(11, 1000));
    // the seed drives the sensor noise, which the reflex reacts to
    assert_ne!(a, run(12, 1000));
}

#[test]
fn formation_is_a_square_grid_centred_on_the_nest_facing_plus_x() {
    let p = Elisa3Params::default();
    let w = Elisa3World::new(&symmetric_world(), 9, &p, 1).unwrap();
    let mut c = Vec2::zeros();
    for i in 0..9 {
        let (q, h) = w.pose(i);
        assert_eq!(h, 0.0);
        c += q;
        let rel = (q - v(-1.0, 0.0)) / p.formation_spacing;
        assert!((rel.x - rel.x.round()).abs() < 1e-5 && (rel.y - rel.y.round()).abs() < 1e-5);
        assert!(rel.x.abs() < 1.01 && rel.y.abs() < 1.01);
    }
    assert!((c / 9.0 - v(-1.0, 0.0)).norm() < 1e-6);
    // 101 robots fit in the symmetric world
    assert_eq!(
        Elisa3World::new(&symmetric_world(), 101, &p, 1)
            .unwrap()
            .len(),
        101
    );
}

#[test]
fn formation_that_does_not_fit_at_the_nest_is_an_error() {
    // nest 10 cm from the left wall: an 11 × 10 formation sticks out
    let g = Geometry::new(v(3.0, 2.5), vec![], disc(-1.4, 0.0), disc(1.0, 0.0));
    match Elisa3World::new(&g, 101, &Elisa3Params::default(), 1) {
        Err(Elisa3Error::FormationDoesNotFit { slot, x, .. }) => {
            assert_eq!(slot, 0);
            assert!(x < -1.5 + R);
        }
        Err(e) => panic!("wrong error {e}"),
        Ok(_) => panic!("accepted"),
    }
    // the nest next to an obstacle: a slot overlaps it
    let o = Polygon::new(vec![
        v(-0.9, -0.1),
        v(-0.9, 0.1),
        v(-0.7, 0.1),
        v(-0.7, -0.1),
    ])
    .unwrap();
    let g = Geometry::new(v(3.0, 2.5), vec![o], disc(-1.0, 0.0), disc(1.0, 0.0));
    assert!(matches!(
        Elisa3World::new(&g, 25, &Elisa3Params::default(), 1),
        Err(Elisa3Error::FormationDoesNotFit { .. })
    ));
    // a single robot fits
    assert!(Elisa3World::new(&g, 1, &Elisa3Params::default(), 1).is_ok());
}

#[test]
fn too_many_robots_for_the_arena_is_an_error() {
    let e = Elisa3World::new(&open_world(), 10_000, &Elisa3Params::default(), 1).err();
    assert!(
        matches!(
            e,
            Some(Elisa3Error::TooManyRobots {
                n: 10_000,
                cols: 100,
                ..
            })
        ),
        "{e:?}"
    );
    // its message names the numbers
    let msg = e.unwrap().to_string();
    assert!(msg.contains("10000") && msg.contains("100 × 100"), "{msg}");
}

#[test]
fn invalid_parameters_and_bad_obstacles_are_errors_not_panics() {
    let p = Elisa3Params {
        mass: f64::NAN,
        ..Default::default()
    };
    assert!(matches!(
        Elisa3World::new(&open_world(), 4, &p, 1),
        Err(Elisa3Error::InvalidParam { key: "mass", .. })
    ));
    // a τ the physics step does not divide is rejected by validate
    let p = Elisa3Params::default();
    assert_eq!(p.validate(0.1)[0].0, "physics_dt");
    assert!(p.validate(1.0).is_empty());
    // a degenerate obstacle built around Polygon::new's checks
    let flat = Polygon {
        pts: vec![v(0.0, 0.0), v(0.5, 0.0), v(1.0, 0.0)],
    };
    let g = Geometry::new(v(3.0, 2.5), vec![flat], disc(-1.0, 0.0), disc(1.0, 0.0));
    assert_eq!(
        Elisa3World::new(&g, 1, &Elisa3Params::default(), 1).err(),
        Some(Elisa3Error::BadObstacle { index: 0 })
    );
    // placing a robot in a wall, or with NaN, is refused
    let mut w = Elisa3World::new(&open_world(), 1, &Elisa3Params::default(), 1).unwrap();
    assert!(w.set_pose(0, v(1.49, 0.0), 0.0).is_err());
    assert!(w.set_pose(0, v(f64::NAN, 0.0), 0.0).is_err());
    // non-finite wheel speeds count as 0; large ones are clamped
    w.set_wheels(0, f64::NAN, 9.0);
    assert_eq!(w.wheels(0), [0.0, 0.6]);
}

#[test]
fn the_world_can_move_between_threads() {
    fn send_sync<T: Send + Sync>() {}
    send_sync::<Elisa3World>();
    send_sync::<Reflex>();
}

/// Poses and IR readings, bit for bit, of 300 robots (enough for the world's parallel IR
/// scan) driven by seeded random wheel commands for 120 ticks on a pool of `threads`, the
/// physics in `regions` regions; also how many readings were above zero and how many times a
/// robot was found in another region than the tick before.
fn crowd_on(threads: usize, regions: usize) -> (Vec<u64>, usize, usize) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let o = Polygon::new(vec![v(0.5, -0.5), v(0.5, 0.5), v(1.0, 0.5), v(1.0, -0.5)]).unwrap();
        let g = Geometry::new(v(6.0, 5.0), vec![o], disc(-1.0, 0.0), disc(2.0, 0.0));
        let p = Elisa3Params {
            regions,
            ..Default::default()
        };
        let mut w = Elisa3World::new(&g, 300, &p, 9).unwrap();
        let mut rng = SwarmRng::seed_from_u64(11);
        let (mut out, mut lit, mut moved) = (Vec::new(), 0, 0);
        let mut ir = Vec::new();
        let mut was: Vec<usize> = (0..w.len()).map(|i| w.physics_region(i)).collect();
        for t in 0..120u64 {
            if t % 16 == 0 {
                random_wheels(&mut w, &mut rng);
            }
            w.step();
            for (i, r) in was.iter_mut().enumerate() {
                moved += usize::from(w.physics_region(i) != *r);
                *r = w.physics_region(i);
            }
            w.read_ir_all(t, &mut ir);
            lit += ir.iter().flatten().filter(|&&x| x > 0.0).count();
            out.extend(ir.iter().flatten().map(|x| x.to_bits()));
        }
        for i in 0..w.len() {
            let (p, h) = w.pose(i);
            out.extend([p.x.to_bits(), p.y.to_bits(), h.to_bits()]);
        }
        (out, lit, moved)
    })
}

#[test]
fn a_crowd_moves_and_senses_the_same_on_one_two_and_four_threads() {
    let (one, lit, _) = crowd_on(1, 1);
    // the robots met each other and the walls: many rays saw something
    assert!(lit > 1000, "{lit} readings above zero");
    for threads in [2, 4] {
        assert!(crowd_on(threads, 1).0 == one, "{threads} threads");
    }
}

#[test]
fn a_crowd_in_two_and_three_physics_regions_is_the_same_run_on_one_two_and_four_threads() {
    for regions in [2, 3] {
        let (one, lit, moved) = crowd_on(1, regions);
        assert!(lit > 1000, "{regions} regions: {lit} readings above zero");
        // the robots leave the start formation's strips: bodies change worlds
        assert!(
            moved > 10,
            "{regions} regions: {moved} moves between regions"
        );
        for threads in [2, 4] {
            assert!(
                crowd_on(threads, regions).0 == one,
                "{regions} regions, {threads} threads"
            );
        }
    }
}

#[test]
fn a_robot_crossing_a_cut_between_regions_moves_exactly_as_in_one_world() {
    let g = open_world();
    let track = |regions: usize| {
        let p = Elisa3Params { regions, ..quiet() };
        // one robot: the arena is cut evenly, at x = 0
        let mut w = Elisa3World::new(&g, 1, &p, 1).unwrap();
        w.set_pose(0, v(-0.5, 0.1), 0.2).unwrap();
        w.set_wheels(0, 0.3, 0.302);
        let mut poses = Vec::new();
        let mut regions_seen = vec![w.physics_region(0)];
        for _ in 0..80 {
            w.step();
            let (p, h) = w.pose(0);
            poses.push([p.x.to_bits(), p.y.to_bits(), h.to_bits()]);
            regions_seen.push(w.physics_region(0));
        }
        regions_seen.dedup();
        (poses, regions_seen, w.position(0))
    };
    let (one, _, _) = track(1);
    let (two, seen, end) = track(2);
    assert!(
        end.x > 0.5,
        "the robot drove across x = 0: ended at {end:?}"
    );
    assert_eq!(seen, vec![0, 1], "it left region 0 for region 1 once");
    assert!(
        one == two,
        "the same poses, bit for bit, in one world and in two regions"
    );
}

#[test]
fn two_robots_driven_head_on_across_a_cut_meet_and_do_not_overlap() {
    let g = open_world();
    let p = Elisa3Params {
        regions: 2,
        ..quiet()
    };
    for (gap, offset, what) in [
        (0.4, 0.0, "far apart, centred"),
        (0.4, 0.02, "far apart, glancing"),
        (0.001, 0.0, "1 mm apart from a standstill"),
        (0.03, 0.0, "3 cm apart from a standstill"),
    ] {
        let mut w = Elisa3World::new(&g, 2, &p, 1).unwrap();
        w.set_pose(0, v(-(R + gap / 2.0), 0.0), 0.0).unwrap();
        w.set_pose(1, v(R + gap / 2.0, offset), PI).unwrap();
        w.set_wheels(0, 0.6, 0.6);
        w.set_wheels(1, 0.6, 0.6);
        let mut least = f64::INFINITY;
        w.step();
        // the first tick cut the arena between them (at the right robot's x)
        assert_eq!(
            (w.physics_region(0), w.physics_region(1)),
            (0, 1),
            "{what}: one robot in each region"
        );
        for _ in 0..60 {
            least = least.min((w.position(0) - w.position(1)).norm());
            w.step();
        }
        assert!(
            least >= 2.0 * R - ROBOT_TOL,
            "{what}: centres {least} m apart"
        );
        assert!(least < 2.0 * R + 0.005, "{what}: never met ({least})");
        assert!(
            w.position(0).x < w.position(1).x,
            "{what}: neither passed through the other"
        );
    }
}
