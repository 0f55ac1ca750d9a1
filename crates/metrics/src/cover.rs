//! Cover time of a random walk on a grid polygon (thesis chapter 4, Theorem 1 of Wagner et
//! al. \[91\]).
//!
//! A *grid polygon* of size n is a connected set of n unit squares (cells); two cells are
//! connected when they share an edge. Under Assumption 2 of the thesis an exploring forager
//! performs a random walk whose every position covers the cell it is in (Remark 1), so the
//! *cover time* is the first step at which every cell has held the walker.
//!
//! * [`GridPolygon`]: the cells, their adjacency, [`GridPolygon::cell_of`] a point.
//! * [`GridPolygon::resistance`]: the electrical resistance ρ_ij between two cells of the
//!   polygon cut from a sheet of unit sheet resistance, approximated by the cell network
//!   (a unit resistor between the centres of adjacent cells), and its maximum ρ.
//! * [`GridPolygon::theorem1`]: Theorem 1's bounds 4nρ/r² ≤ E\[T\] ≤ 8nρ·ln n / r² and the
//!   variance bound (2.10) 2¹²·nρ/r².
//! * [`exact_cover_time`]: the exact expected cover time of the simple random walk on the
//!   cell graph (a Markov chain), by dynamic programming over visited sets (n ≤
//!   [`MAX_EXACT_CELLS`]).
//! * [`graph_walk_cover_steps`]: one simulated cover time of that chain (seeded by the caller).
//! * [`cover_steps`]: the cover time of any walk given as a step function (the continuous
//!   fixed-step walk with the particle world's mirror law lives with the world, in
//!   `orchestrator cover`).

use rand::Rng;
use std::collections::BTreeMap;

/// The most cells [`exact_cover_time`] accepts (its table has 2ⁿ·n entries).
pub const MAX_EXACT_CELLS: usize = 16;

/// Why a set of cells is not a grid polygon.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum GridError {
    /// No cells.
    Empty,
    /// A cell listed twice.
    Duplicate((i32, i32)),
    /// The cells are not connected through shared edges.
    Disconnected,
}

impl std::fmt::Display for GridError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            GridError::Empty => write!(f, "a grid polygon needs at least one cell"),
            GridError::Duplicate(c) => write!(f, "cell {c:?} is listed twice"),
            GridError::Disconnected => write!(f, "the cells are not connected through edges"),
        }
    }
}

impl std::error::Error for GridError {}

/// A connected set of unit cells; cell `(i, j)` is the square [i, i+1) × [j, j+1).
#[derive(Clone, Debug, PartialEq)]
pub struct GridPolygon {
    cells: Vec<(i32, i32)>,
    index: BTreeMap<(i32, i32), usize>,
    adj: Vec<Vec<usize>>,
}

/// Theorem 1's bounds for one polygon and covering radius r (in cell sides).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Theorem1 {
    /// n, the number of cells.
    pub n: usize,
    /// ρ = max_ij ρ_ij, the largest resistance between two cells (ohms, unit sheet).
    pub rho: f64,
    /// 4nρ/r² (Lemma 2: the largest commute time), the lower bound of E\[T\].
    pub lower: f64,
    /// 8nρ·ln n / r², the upper bound of E\[T\].
    pub upper: f64,
    /// 2¹²·nρ/r², the upper bound (2.10) of Var\[T\].
    pub variance: f64,
}

impl GridPolygon {
    /// The polygon of `cells` (any order; kept in that order, cell k is `cells[k]`).
    pub fn new(cells: Vec<(i32, i32)>) -> Result<GridPolygon, GridError> {
        if cells.is_empty() {
            return Err(GridError::Empty);
        }
        let mut index = BTreeMap::new();
        for (k, &c) in cells.iter().enumerate() {
            if index.insert(c, k).is_some() {
                return Err(GridError::Duplicate(c));
            }
        }
        let adj: Vec<Vec<usize>> = cells
            .iter()
            .map(|&(i, j)| {
                [(i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)]
                    .iter()
                    .filter_map(|c| index.get(c).copied())
                    .collect()
            })
            .collect();
        let g = GridPolygon { cells, index, adj };
        let mut seen = vec![false; g.len()];
        let mut stack = vec![0];
        seen[0] = true;
        while let Some(v) = stack.pop() {
            for &u in &g.adj[v] {
                if !seen[u] {
                    seen[u] = true;
                    stack.push(u);
                }
            }
        }
        if seen.iter().all(|&s| s) {
            Ok(g)
        } else {
            Err(GridError::Disconnected)
        }
    }

    /// The a × b rectangle of cells (0..a) × (0..b), row by row; `None` for an empty one.
    pub fn rectangle(a: u32, b: u32) -> Option<GridPolygon> {
        let cells = (0..b as i32)
            .flat_map(|j| (0..a as i32).map(move |i| (i, j)))
            .collect();
        GridPolygon::new(cells).ok()
    }

    /// n, the number of cells.
    pub fn len(&self) -> usize {
        self.cells.len()
    }

    /// Never true (a grid polygon has a cell).
    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }

    /// The cells, in their order.
    pub fn cells(&self) -> &[(i32, i32)] {
        &self.cells
    }

    /// The cells sharing an edge with cell `k`.
    pub fn neighbours(&self, k: usize) -> &[usize] {
        &self.adj[k]
    }

    /// Number of edges of the cell graph.
    pub fn edges(&self) -> usize {
        self.adj.iter().map(Vec::len).sum::<usize>() / 2
    }

    /// The cell holding point (x, y), in cell units; `None` outside the polygon or for a
    /// non-finite point.
    pub fn cell_of(&self, x: f64, y: f64) -> Option<usize> {
        if !(x.is_finite() && y.is_finite()) {
            return None;
        }
        let (i, j) = (x.floor(), y.floor());
        if i.abs() > i32::MAX as f64 || j.abs() > i32::MAX as f64 {
            return None;
        }
        self.index.get(&(i as i32, j as i32)).copied()
    }

    /// The bounding box of the cells: (min corner, max corner), in cell units.
    pub fn bbox(&self) -> ((i32, i32), (i32, i32)) {
        let lo = self
            .cells
            .iter()
            .fold((i32::MAX, i32::MAX), |a, c| (a.0.min(c.0), a.1.min(c.1)));
        let hi = self.cells.iter().fold((i32::MIN, i32::MIN), |a, c| {
            (a.0.max(c.0 + 1), a.1.max(c.1 + 1))
        });
        (lo, hi)
    }

    /// The effective resistance between every pair of cells of the cell network (a unit
    /// resistor between adjacent cells), as an n × n row-major matrix: R_ij = X_ii + X_jj −
    /// 2X_ij with X the inverse of the Laplacian grounded at cell 0.
    pub fn resistance(&self) -> Vec<f64> {
        let n = self.len();
        let mut r = vec![0.0; n * n];
        if n == 1 {
            return r;
        }
        let m = n - 1;
        // reduced Laplacian over cells 1..n
        let mut a = vec![0.0; m * m];
        for v in 1..n {
            a[(v - 1) * m + (v - 1)] = self.adj[v].len() as f64;
            for &u in &self.adj[v] {
                if u > 0 {
                    a[(v - 1) * m + (u - 1)] -= 1.0;
                }
            }
        }
        let mut x = vec![0.0; m * m];
        for i in 0..m {
            x[i * m + i] = 1.0;
        }
        solve(&mut a, &mut x, m, m);
        let xg = |i: usize, j: usize| {
            if i == 0 || j == 0 {
                0.0
            } else {
                x[(i - 1) * m + (j - 1)]
            }
        };
        for i in 0..n {
            for j in 0..n {
                r[i * n + j] = xg(i, i) + xg(j, j) - 2.0 * xg(i, j);
            }
        }
        r
    }

    /// ρ = max_ij ρ_ij.
    pub fn max_resistance(&self) -> f64 {
        self.resistance().into_iter().fold(0.0, f64::max)
    }

    /// Theorem 1's bounds for covering radius `r` (cell sides).
    pub fn theorem1(&self, r: f64) -> Theorem1 {
        let n = self.len();
        let rho = self.max_resistance();
        let nr = n as f64 * rho / (r * r);
        Theorem1 {
            n,
            rho,
            lower: 4.0 * nr,
            upper: 8.0 * nr * (n as f64).ln(),
            variance: 4096.0 * nr,
        }
    }
}

/// Solve A·X = B in place (A m × m, B m × k, row-major) by Gaussian elimination with partial
/// pivoting; X is left in `b`. A must be invertible (a grounded connected Laplacian is).
fn solve(a: &mut [f64], b: &mut [f64], m: usize, k: usize) {
    for c in 0..m {
        let p = (c..m)
            .max_by(|&i, &j| a[i * m + c].abs().total_cmp(&a[j * m + c].abs()))
            .unwrap_or(c);
        if p != c {
            for j in 0..m {
                a.swap(c * m + j, p * m + j);
            }
            for j in 0..k {
                b.swap(c * k + j, p * k + j);
            }
        }
        let d = a[c * m + c];
        if d == 0.0 {
            continue;
        }
        for i in c + 1..m {
            let f = a[i * m + c] / d;
            if f == 0.0 {
                continue;
            }
            for j in c..m {
                a[i * m + j] -= f * a[c * m + j];
            }
            for j in 0..k {
                b[i * k + j] -= f * b[c * k + j];
            }
        }
    }
    for c in (0..m).rev() {
        let d = a[c * m + c];
        for j in 0..k {
            let mut s = b[c * k + j];
            for i in c + 1..m {
                s -= a[c * m + i] * b[i * k + j];
            }
            b[c * k + j] = if d == 0.0 { 0.0 } else { s / d };
        }
    }
}

/// The exact expected cover time (in steps) of the simple random walk on the cell graph of
/// `g` started in cell `start` (each step moves to a uniformly chosen edge neighbour).
/// E(S, v), the expected remaining time with visited set S at v, solves for every S one
/// linear system E(S, v) = 1 + Σ_u P(v, u)·E(S ∪ {u}, u) over v ∈ S, from the full set down.
/// `None` for more than [`MAX_EXACT_CELLS`] cells or a bad start; 0 for one cell.
pub fn exact_cover_time(g: &GridPolygon, start: usize) -> Option<f64> {
    let n = g.len();
    if n > MAX_EXACT_CELLS || start >= n {
        return None;
    }
    let full = (1usize << n) - 1;
    let mut e = vec![0.0f64; (full + 1) * n];
    let mut members = Vec::with_capacity(n);
    let mut slot = vec![0usize; n];
    for s in (1..full).rev() {
        members.clear();
        members.extend((0..n).filter(|&v| s >> v & 1 == 1));
        let m = members.len();
        for (k, &v) in members.iter().enumerate() {
            slot[v] = k;
        }
        let mut a = vec![0.0; m * m];
        let mut b = vec![0.0; m];
        for (k, &v) in members.iter().enumerate() {
            a[k * m + k] = 1.0;
            b[k] = 1.0;
            let p = 1.0 / g.adj[v].len() as f64;
            for &u in &g.adj[v] {
                if s >> u & 1 == 1 {
                    a[k * m + slot[u]] -= p;
                } else {
                    b[k] += p * e[(s | 1 << u) * n + u];
                }
            }
        }
        solve(&mut a, &mut b, m, 1);
        for (k, &v) in members.iter().enumerate() {
            e[s * n + v] = b[k];
        }
    }
    Some(e[(1 << start) * n + start])
}

/// One cover time (in steps) of the simple random walk on the cell graph from `start`, or
/// `None` if it does not cover within `max_steps` (or `start` is not a cell).
pub fn graph_walk_cover_steps<R: Rng>(
    g: &GridPolygon,
    start: usize,
    max_steps: u64,
    rng: &mut R,
) -> Option<u64> {
    if start >= g.len() {
        return None;
    }
    let mut v = start;
    cover_steps(g, start, max_steps, || {
        let nb = &g.adj[v];
        v = nb[rng.random_range(0..nb.len())];
        Some(v)
    })
}

/// The cover time of a walk: the first step k at which every cell has held the walker,
/// which starts in cell `start` and whose k-th position is in the cell `step()` returns
/// (`None`: outside every cell, covers nothing). `None` if not covered within `max_steps`.
pub fn cover_steps(
    g: &GridPolygon,
    start: usize,
    max_steps: u64,
    mut step: impl FnMut() -> Option<usize>,
) -> Option<u64> {
    let n = g.len();
    let mut seen = vec![false; n];
    let mut left = n;
    if let Some(s) = seen.get_mut(start) {
        *s = true;
        left -= 1;
    }
    if left == 0 {
        return Some(0);
    }
    for k in 1..=max_steps {
        if let Some(c) = step() {
            if c < n && !seen[c] {
                seen[c] = true;
                left -= 1;
                if left == 0 {
                    return Some(k);
                }
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn a_path_of_cells_has_the_series_resistance_and_its_exact_cover_time() {
        // a 1 × 5 strip is a path: R(end, end) = 4 Ω; from an end the cover time is the
        // hitting time of the other end, (n − 1)² = 16 steps
        let g = GridPolygon::rectangle(5, 1).unwrap();
        let r = g.resistance();
        assert!((r[4] - 4.0).abs() < 1e-12, "{}", r[4]);
        assert!((g.max_resistance() - 4.0).abs() < 1e-12);
        assert!((exact_cover_time(&g, 0).unwrap() - 16.0).abs() < 1e-9);
    }

    #[test]
    fn a_square_of_four_cells_is_a_cycle_with_known_cover_time() {
        // the 2 × 2 square is the 4-cycle: opposite corners R = 1 Ω, cover time n(n−1)/2 = 6
        let g = GridPolygon::rectangle(2, 2).unwrap();
        assert!((g.max_resistance() - 1.0).abs() < 1e-12);
        assert!((exact_cover_time(&g, 0).unwrap() - 6.0).abs() < 1e-9);
    }

    #[test]
    fn bad_cell_sets_are_refused() {
        assert_eq!(GridPolygon::new(vec![]), Err(GridError::Empty));
        assert_eq!(
            GridPolygon::new(vec![(0, 0), (0, 0)]),
            Err(GridError::Duplicate((0, 0)))
        );
        assert_eq!(
            GridPolygon::new(vec![(0, 0), (1, 1)]),
            Err(GridError::Disconnected)
        );
        let g = GridPolygon::rectangle(3, 1).unwrap();
        assert_eq!(g.cell_of(2.5, 0.5), Some(2));
        assert_eq!(g.cell_of(3.0, 0.5), None);
        assert_eq!(g.cell_of(f64::NAN, 0.5), None);
    }

    #[test]
    fn simulated_cover_time_of_a_small_polygon_matches_the_exact_expectation() {
        // an L-shaped polygon of 7 cells; 4000 walks on a fixed seed. Tolerance: 4 standard
        // errors of the mean (the sample standard deviation / √4000).
        let g =
            GridPolygon::new(vec![(0, 0), (1, 0), (2, 0), (0, 1), (0, 2), (1, 2), (1, 1)]).unwrap();
        let exact = exact_cover_time(&g, 0).unwrap();
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(13);
        let runs = 4000;
        let t: Vec<f64> = (0..runs)
            .map(|_| graph_walk_cover_steps(&g, 0, 1_000_000, &mut rng).unwrap() as f64)
            .collect();
        let mean = t.iter().sum::<f64>() / runs as f64;
        let var = t.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (runs - 1) as f64;
        let se = (var / runs as f64).sqrt();
        assert!(
            (mean - exact).abs() < 4.0 * se,
            "simulated {mean} vs exact {exact} (se {se})"
        );
    }
}
