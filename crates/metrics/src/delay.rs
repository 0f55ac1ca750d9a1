//! Navigation delay (thesis eq. 5.1-5.4, docs/spec.md §7).

/// Average navigation delay over all agents, thesis eq. (5.3):
/// `d(k0, T) = |A| · (T − k0)·τ / trips`, with `trips` counted as in eq. (5.1)/(5.2).
///
/// * `agents` — |A|, the number of agents in the swarm.
/// * `window_s` — the measurement window `(T − k0)·τ` in seconds.
/// * `trips` — the number of completed trips of all agents inside the window (eq. 5.2).
///
/// Returns `None` when `trips == 0` (the delay is unbounded). The value is computed in
/// `f64` as given; a negative or non-finite `window_s` is passed through, not rejected.
pub fn nav_delay_all(agents: usize, window_s: f64, trips: u64) -> Option<f64> {
    if trips == 0 {
        return None;
    }
    Some(agents as f64 * window_s / trips as f64)
}

/// Average navigation delay of the foraging agents only, thesis eq. (5.3) with
/// `A` replaced by the forager set `A^s` (docs/spec.md §7): `(Σ_k |F(k)|·τ) / trips`.
///
/// * `forager_seconds` — `Σ_k |F(k)|·τ`, the number of foragers summed over the steps of
///   the window, times the step length τ (i.e. forager-seconds).
/// * `trips` — completed trips (eq. 5.1/5.2) inside the window.
///
/// Returns `None` when `trips == 0`.
pub fn nav_delay_foragers(forager_seconds: f64, trips: u64) -> Option<f64> {
    if trips == 0 {
        return None;
    }
    Some(forager_seconds / trips as f64)
}

/// Minimum navigation delay `d_min(n, m)`, thesis eq. (5.4) and docs/spec.md §7.
///
/// `trip_times[a]` holds agent `a`'s trip completion times `t_1 < t_2 < …` (seconds, in
/// increasing order). For every agent and every index `i`, the window `t_{i+n} − t_i` (the
/// time the agent took for `n` consecutive trips) is a candidate. The result is the mean of
/// the `m` smallest candidates over all agents (thesis: `n ∈ {2, 3}`, `m ∈ {10, 20}`).
///
/// Edge cases (none of them panic):
/// * `None` when `n == 0`, `m == 0`, or no agent has at least `n + 1` trip times
///   (no candidate window exists).
/// * If fewer than `m` (but at least one) candidates exist, the mean of **all** of them is
///   returned.
/// * Windows are taken positionally; the times are not re-sorted, so unsorted input yields
///   windows that may be negative. Windows that are NaN are ignored; infinite ones are
///   kept (and sort last).
/// * Candidates are ordered with [`f64::total_cmp`], so the result is deterministic.
pub fn d_min(trip_times: &[Vec<f64>], n: usize, m: usize) -> Option<f64> {
    if n == 0 || m == 0 {
        return None;
    }
    let width = n.checked_add(1)?;
    let mut windows: Vec<f64> = trip_times
        .iter()
        .flat_map(|times| times.windows(width).map(|w| w[n] - w[0]))
        .filter(|d| !d.is_nan())
        .collect();
    if windows.is_empty() {
        return None;
    }
    windows.sort_by(f64::total_cmp);
    let take = m.min(windows.len());
    let sum: f64 = windows[..take].iter().sum();
    Some(sum / take as f64)
}
