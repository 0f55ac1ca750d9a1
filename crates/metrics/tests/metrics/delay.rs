//! Navigation delay (eq. 5.1-5.3) and minimum navigation delay (eq. 5.4).

use swarm_metrics::{d_min, nav_delay_all, nav_delay_foragers};

#[test]
fn nav_delay_all_is_none_without_trips() {
    assert_eq!(nav_delay_all(101, 200.0, 0), None);
    assert_eq!(nav_delay_all(0, 0.0, 0), None);
}

#[test]
fn nav_delay_all_is_agents_times_window_over_trips() {
    // 101 agents over a 200 s window with 404 trips: 101 * 200 / 404 = 50 s.
    assert_eq!(nav_delay_all(101, 200.0, 404), Some(50.0));
    // 41 agents, 150 s, 7 trips.
    let d = nav_delay_all(41, 150.0, 7).unwrap();
    assert!((d - 41.0 * 150.0 / 7.0).abs() < 1e-12);
}

#[test]
fn nav_delay_foragers_is_none_without_trips() {
    assert_eq!(nav_delay_foragers(1234.5, 0), None);
}

#[test]
fn nav_delay_foragers_is_forager_seconds_over_trips() {
    // e.g. 30 foragers for 100 s = 3000 forager-seconds, 60 trips -> 50 s per trip.
    assert_eq!(nav_delay_foragers(3000.0, 60), Some(50.0));
    assert_eq!(nav_delay_foragers(0.0, 3), Some(0.0));
}

/// Agent 0 completes trips at 10, 20, 30, 45 s; agent 1 at 5, 40 s.
fn example() -> Vec<Vec<f64>> {
    vec![vec![10.0, 20.0, 30.0, 45.0], vec![5.0, 40.0]]
}

#[test]
fn d_min_two_trips_hand_example() {
    // n = 2: agent 0 windows 30-10 = 20, 45-20 = 25; agent 1 has only 2 times -> none.
    // m = 2 -> (20 + 25) / 2.
    assert_eq!(d_min(&example(), 2, 2), Some(22.5));
    // m = 1 -> the single smallest.
    assert_eq!(d_min(&example(), 2, 1), Some(20.0));
}

#[test]
fn d_min_single_trip_windows_across_agents() {
    // n = 1: agent 0 windows 10, 10, 15; agent 1 window 35. Sorted: 10, 10, 15, 35.
    assert_eq!(d_min(&example(), 1, 2), Some(10.0));
    let three = d_min(&example(), 1, 3).unwrap();
    assert!((three - 35.0 / 3.0).abs() < 1e-12);
    assert_eq!(d_min(&example(), 1, 4), Some(17.5));
}

#[test]
fn d_min_three_trips_uses_the_only_window() {
    // n = 3: only agent 0 has a window, 45 - 10 = 35.
    assert_eq!(d_min(&example(), 3, 10), Some(35.0));
}

#[test]
fn d_min_with_fewer_candidates_than_m_averages_all() {
    // n = 2 has two candidates (20, 25); m = 20 -> mean of both.
    assert_eq!(d_min(&example(), 2, 20), Some(22.5));
}

#[test]
fn d_min_none_cases() {
    assert_eq!(d_min(&example(), 4, 10), None, "no agent has 5 trip times");
    assert_eq!(d_min(&example(), 0, 10), None, "n = 0");
    assert_eq!(d_min(&example(), 2, 0), None, "m = 0");
    assert_eq!(d_min(&[], 2, 10), None, "no agents");
    assert_eq!(d_min(&[vec![], vec![1.0]], 1, 10), None, "too few trips");
    assert_eq!(d_min(&example(), usize::MAX, 10), None, "n + 1 overflows");
}

#[test]
fn d_min_ignores_nan_windows() {
    // windows for n = 1: 1, NaN, NaN, 1 -> NaN ignored -> mean of 1 and 1.
    let t = vec![vec![0.0, 1.0, f64::NAN, 3.0, 4.0]];
    assert_eq!(d_min(&t, 1, 10), Some(1.0));
    // only NaN windows -> None.
    let t = vec![vec![0.0, f64::NAN, 5.0]];
    assert_eq!(d_min(&t, 1, 10), None);
}

#[test]
fn d_min_is_independent_of_agent_order() {
    let mut rev = example();
    rev.reverse();
    for n in 1..4 {
        for m in 1..5 {
            assert_eq!(d_min(&example(), n, m), d_min(&rev, n, m));
        }
    }
}
