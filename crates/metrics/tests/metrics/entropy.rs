//! Hierarchic social entropy (eq. 5.5-5.8) and the minimum spanning tree.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use swarm_metrics::{
    entropy_at, max_random_entropy, mst_edge_lengths, normalised_entropy, social_entropy,
};

/// Robot diameter δ_r (Elisa-3, docs/spec.md §7).
const DELTA_R: f64 = 0.054;

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// |a - b| <= 1e-9 * max(|a|, |b|), with an absolute floor of 1e-12 for values near 0.
fn assert_close(a: f64, b: f64, what: &str) {
    let tol = 1e-9 * a.abs().max(b.abs()) + 1e-12;
    assert!((a - b).abs() <= tol, "{what}: {a} vs {b} (tol {tol})");
}

/// Entropy in bits of a partition given by its cluster sizes.
fn h_of_sizes(sizes: &[usize]) -> f64 {
    let n: usize = sizes.iter().sum();
    sizes
        .iter()
        .map(|&s| {
            let p = s as f64 / n as f64;
            -p * p.log2()
        })
        .sum()
}

/// S from the brute-force H: H(h) only changes at pairwise distances, so it is constant
/// between consecutive sorted distinct breakpoints {δ_r} ∪ {d_ij ≥ δ_r}; evaluate it at
/// each midpoint and sum H · width. Beyond the largest distance H must be 0.
fn brute_social_entropy(points: &[[f64; 2]], delta_r: f64) -> f64 {
    let mut breaks = vec![delta_r];
    for i in 0..points.len() {
        for j in (i + 1)..points.len() {
            let d = dist(points[i], points[j]);
            if d >= delta_r {
                breaks.push(d);
            }
        }
    }
    breaks.sort_by(f64::total_cmp);
    breaks.dedup();
    let top = *breaks.last().unwrap();
    assert_eq!(
        entropy_at(points, top + 1.0),
        0.0,
        "one cluster beyond the largest distance"
    );
    breaks
        .windows(2)
        .map(|w| entropy_at(points, 0.5 * (w[0] + w[1])) * (w[1] - w[0]))
        .sum()
}

/// Brute-force Kruskal over all pairs: the accepted edge lengths, ascending.
fn brute_kruskal(points: &[[f64; 2]]) -> Vec<f64> {
    let n = points.len();
    let mut pairs = Vec::new();
    for i in 0..n {
        for j in (i + 1)..n {
            pairs.push((dist(points[i], points[j]), i, j));
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut label: Vec<usize> = (0..n).collect();
    let mut out = Vec::new();
    for (d, i, j) in pairs {
        let (li, lj) = (label[i], label[j]);
        if li != lj {
            for l in label.iter_mut() {
                if *l == lj {
                    *l = li;
                }
            }
            out.push(d);
        }
    }
    out
}

/// Random point set: continuous in [0, 1]^2, or (every third set) on a coarse integer
/// grid to force duplicate points and tied distances.
fn random_set(rng: &mut Pcg64, case: usize) -> Vec<[f64; 2]> {
    let n = rng.random_range(2..=30);
    (0..n)
        .map(|_| {
            if case.is_multiple_of(3) {
                [rng.random_range(0..4) as f64, rng.random_range(0..4) as f64]
            } else {
                [rng.random_range(0.0..1.0), rng.random_range(0.0..1.0)]
            }
        })
        .collect()
}

#[test]
fn two_points_at_unit_distance() {
    let p = [[0.0, 0.0], [1.0, 0.0]];
    assert_eq!(mst_edge_lengths(&p), vec![1.0]);
    assert_eq!(entropy_at(&p, 0.5), 1.0);
    assert_eq!(entropy_at(&p, 1.0), 1.0, "linkage is strict: d < h");
    assert_eq!(entropy_at(&p, 1.0 + 1e-12), 0.0);
    // H = 1 bit on [δ_r, 1), 0 beyond.
    assert_close(social_entropy(&p, DELTA_R), 1.0 * (1.0 - DELTA_R), "S");
}

#[test]
fn three_collinear_points_at_0_1_3() {
    let p = [[0.0, 0.0], [1.0, 0.0], [3.0, 0.0]];
    assert_eq!(mst_edge_lengths(&p), vec![1.0, 2.0]);
    let h3 = 3f64.log2();
    let h21 = h_of_sizes(&[2, 1]);
    assert_close(h21, h3 - 2.0 / 3.0, "H for sizes {2,1}");
    assert_close(entropy_at(&p, 0.5), h3, "H below 1");
    assert_close(entropy_at(&p, 1.5), h21, "H on [1, 2)");
    assert_close(entropy_at(&p, 2.0), h21, "H at 2 (strict)");
    assert_eq!(entropy_at(&p, 2.5), 0.0);
    // S = log2(3)·(1 − δ_r) + H{2,1}·(2 − 1).
    let expected = h3 * (1.0 - DELTA_R) + h21;
    assert_close(social_entropy(&p, DELTA_R), expected, "S");
    // δ_r inside the second interval clips it.
    assert_close(social_entropy(&p, 1.25), h21 * 0.75, "S clipped at 1.25");
    // δ_r beyond the largest edge: nothing left to integrate.
    assert_eq!(social_entropy(&p, 2.0), 0.0);
    assert_eq!(social_entropy(&p, 10.0), 0.0);
}

#[test]
fn identical_points_merge_at_distance_zero() {
    let p = [[0.3, 0.7]; 3];
    assert_eq!(mst_edge_lengths(&p), vec![0.0, 0.0]);
    assert_close(entropy_at(&p, 0.0), 3f64.log2(), "nothing is closer than 0");
    assert_eq!(entropy_at(&p, 1e-300), 0.0);
    assert_eq!(social_entropy(&p, DELTA_R), 0.0);
    assert_eq!(social_entropy(&p, 0.0), 0.0);
    // A negative lower limit is honoured literally: H = log2 3 on [-1, 0).
    assert_close(social_entropy(&p, -1.0), 3f64.log2(), "S from -1");
}

#[test]
fn duplicate_pair_plus_one_point() {
    // sizes {2,1} from h = 0+, one cluster beyond 1.
    let p = [[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]];
    let expected = h_of_sizes(&[2, 1]) * (1.0 - DELTA_R);
    assert_close(social_entropy(&p, DELTA_R), expected, "S");
}

#[test]
fn zero_and_one_point_give_zero() {
    let empty: [[f64; 2]; 0] = [];
    assert!(mst_edge_lengths(&empty).is_empty());
    assert!(mst_edge_lengths(&[[1.0, 2.0]]).is_empty());
    assert_eq!(entropy_at(&empty, 1.0), 0.0);
    assert_eq!(entropy_at(&[[1.0, 2.0]], 1.0), 0.0);
    assert_eq!(social_entropy(&empty, DELTA_R), 0.0);
    assert_eq!(social_entropy(&[[1.0, 2.0]], DELTA_R), 0.0);
}

#[test]
fn four_corners_of_unit_square() {
    // MST: three edges of length 1; all merges happen at h = 1.
    let p = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]];
    assert_eq!(mst_edge_lengths(&p), vec![1.0, 1.0, 1.0]);
    assert_eq!(entropy_at(&p, 1.0), 2.0);
    assert_eq!(entropy_at(&p, 1.01), 0.0);
    assert_close(social_entropy(&p, DELTA_R), 2.0 * (1.0 - DELTA_R), "S");
}

#[test]
fn nan_and_infinite_inputs_do_not_panic() {
    let nan_pt = [[0.0, 0.0], [1.0, 0.0], [f64::NAN, 0.0]];
    let lengths = mst_edge_lengths(&nan_pt);
    assert_eq!(
        lengths,
        vec![1.0, f64::INFINITY],
        "NaN distance treated as +inf"
    );
    // The NaN agent is never linked: H({2,1}) for every h > 1.
    assert_close(
        entropy_at(&nan_pt, 1e9),
        h_of_sizes(&[2, 1]),
        "H with NaN agent",
    );
    assert_close(
        entropy_at(&nan_pt, f64::INFINITY),
        h_of_sizes(&[2, 1]),
        "H at +inf",
    );
    assert_eq!(social_entropy(&nan_pt, DELTA_R), f64::INFINITY);
    assert_eq!(social_entropy(&nan_pt, f64::INFINITY), 0.0);

    let inf_pts = [[f64::INFINITY, 0.0], [f64::INFINITY, 0.0]];
    assert_eq!(mst_edge_lengths(&inf_pts), vec![f64::INFINITY]);
    assert_eq!(social_entropy(&inf_pts, DELTA_R), f64::INFINITY);

    let p = [[0.0, 0.0], [1.0, 0.0]];
    assert!(social_entropy(&p, f64::NAN).is_nan());
    assert!(entropy_at(&p, f64::NAN).is_nan());
    assert_eq!(social_entropy(&p, f64::NEG_INFINITY), f64::INFINITY);
}

#[test]
fn social_entropy_matches_brute_force_integration() {
    // 300 fixed-seed random sets of 2..=30 points; relative tolerance 1e-9.
    let mut rng = Pcg64::seed_from_u64(0x5eed_0001);
    for case in 0..300 {
        let points = random_set(&mut rng, case);
        let delta_r = match case % 5 {
            0 => DELTA_R,
            1 => 0.0,
            2 => rng.random_range(0.0..0.3),
            3 => rng.random_range(0.0..2.0),
            _ => 1.0, // equals grid distances on the integer sets
        };
        let fast = social_entropy(&points, delta_r);
        let brute = brute_social_entropy(&points, delta_r);
        assert_close(
            fast,
            brute,
            &format!("case {case}: n = {}, δ_r = {delta_r}", points.len()),
        );
    }
}

#[test]
fn mst_lengths_match_brute_force_kruskal() {
    let mut rng = Pcg64::seed_from_u64(0x5eed_0002);
    for case in 0..300 {
        let points = random_set(&mut rng, case);
        let prim = mst_edge_lengths(&points);
        assert_eq!(prim.len(), points.len() - 1);
        assert!(prim.windows(2).all(|w| w[0] <= w[1]), "sorted ascending");
        assert_eq!(prim, brute_kruskal(&points), "case {case}");
    }
}

#[test]
fn entropy_is_bounded_by_log2_n() {
    // H(h) ∈ [0, log2 n] and non-increasing in h.
    let mut rng = Pcg64::seed_from_u64(0x5eed_0003);
    for case in 0..50 {
        let points = random_set(&mut rng, case);
        let max = (points.len() as f64).log2();
        let mut last = f64::INFINITY;
        for k in 0..40 {
            let h = k as f64 * 0.05;
            let e = entropy_at(&points, h);
            assert!((0.0..=max + 1e-12).contains(&e), "case {case} h {h}: {e}");
            assert!(e <= last + 1e-12, "non-increasing");
            last = e;
        }
    }
}

#[test]
fn social_entropy_large_swarm_is_finite_and_bounded() {
    // 1000 points in a 2 m × 1 m box: 0 < S <= log2(n) · (largest edge − δ_r).
    let mut rng = Pcg64::seed_from_u64(0x5eed_0004);
    let points: Vec<[f64; 2]> = (0..1000)
        .map(|_| [rng.random_range(0.0..2.0), rng.random_range(0.0..1.0)])
        .collect();
    let s = social_entropy(&points, DELTA_R);
    let top = *mst_edge_lengths(&points).last().unwrap();
    assert!(s > 0.0 && s <= 1000f64.log2() * (top - DELTA_R), "S = {s}");
}

fn uniform_box(rng: &mut Pcg64) -> [f64; 2] {
    [rng.random_range(0.0..2.0), rng.random_range(0.0..1.0)]
}

#[test]
fn max_random_entropy_is_deterministic_for_a_seed() {
    let a = max_random_entropy(20, 50, DELTA_R, &mut Pcg64::seed_from_u64(7), uniform_box);
    let b = max_random_entropy(20, 50, DELTA_R, &mut Pcg64::seed_from_u64(7), uniform_box);
    assert_eq!(a.to_bits(), b.to_bits());
    assert!(a > 0.0);
}

#[test]
fn max_random_entropy_is_the_max_over_the_samples() {
    let (n, samples) = (15, 40);
    let mut rng = Pcg64::seed_from_u64(11);
    let mut replay = rng.clone();
    let s_max = max_random_entropy(n, samples, DELTA_R, &mut rng, uniform_box);
    // Replay the same draws: n points per sample, in order.
    let each: Vec<f64> = (0..samples)
        .map(|_| {
            let pts: Vec<[f64; 2]> = (0..n).map(|_| uniform_box(&mut replay)).collect();
            social_entropy(&pts, DELTA_R)
        })
        .collect();
    assert!(each.iter().all(|&s| s_max >= s));
    assert!(each.contains(&s_max));
    // The caller's RNG advanced by exactly n * samples draws.
    assert_eq!(rng.random::<u64>(), replay.random::<u64>());
}

#[test]
fn max_random_entropy_degenerate_cases() {
    let mut rng = Pcg64::seed_from_u64(3);
    assert_eq!(
        max_random_entropy(20, 0, DELTA_R, &mut rng, uniform_box),
        0.0
    );
    assert_eq!(
        max_random_entropy(1, 10, DELTA_R, &mut rng, uniform_box),
        0.0
    );
    assert_eq!(
        max_random_entropy(0, 10, DELTA_R, &mut rng, uniform_box),
        0.0
    );
    assert!(max_random_entropy(5, 3, f64::NAN, &mut rng, uniform_box).is_nan());
}

#[test]
fn normalised_entropy_divides_by_s_max() {
    assert_eq!(normalised_entropy(1.5, 3.0), Some(0.5));
    assert_eq!(normalised_entropy(0.0, 3.0), Some(0.0));
    assert_eq!(normalised_entropy(1.0, 0.0), None);
    assert_eq!(normalised_entropy(1.0, -2.0), None);
    assert_eq!(normalised_entropy(1.0, f64::NAN), None);
}

#[test]
fn normalised_entropy_of_a_tight_cluster_is_small() {
    // 20 agents packed at δ_r spacing on a line vs random placements in a 2 m × 1 m box.
    let mut rng = Pcg64::seed_from_u64(21);
    let s_max = max_random_entropy(20, 200, DELTA_R, &mut rng, uniform_box);
    let line: Vec<[f64; 2]> = (0..20).map(|i| [i as f64 * 0.06, 0.5]).collect();
    let s = social_entropy(&line, DELTA_R);
    // All MST edges are 0.06: S = log2(20) · (0.06 − 0.054).
    assert_close(s, 20f64.log2() * (0.06 - DELTA_R), "line S");
    let bar = normalised_entropy(s, s_max).unwrap();
    assert!(bar > 0.0 && bar < 0.1, "S̄ = {bar}");
}
