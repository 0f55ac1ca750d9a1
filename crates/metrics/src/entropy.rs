//! Hierarchic social entropy with single linkage (thesis eq. 5.5-5.8, docs/spec.md §7).
//!
//! # Non-finite coordinates
//!
//! Distances are `hypot(dx, dy)`; a distance that comes out NaN (a NaN coordinate, or two
//! points at the same infinity) is treated as `+∞`. An infinite distance never links two
//! agents for any finite `h`, so such agents stay singleton clusters forever, and
//! [`social_entropy`] is then `+∞` (H(h) > 0 for every finite h). Nothing panics.

/// Euclidean distance with NaN mapped to `+∞` (see the module docs).
fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    let d = (a[0] - b[0]).hypot(a[1] - b[1]);
    if d.is_nan() {
        f64::INFINITY
    } else {
        d
    }
}

/// One minimum-spanning-tree edge: its length and its two endpoints.
#[derive(Clone, Copy, Debug)]
struct Edge {
    len: f64,
    a: usize,
    b: usize,
}

/// Prim's algorithm on the complete Euclidean graph, O(n²) time and O(n) memory.
/// Returns the n − 1 edges sorted by length ascending ([`f64::total_cmp`], stable).
fn mst_edges(points: &[[f64; 2]]) -> Vec<Edge> {
    let n = points.len();
    if n < 2 {
        return Vec::new();
    }
    let mut in_tree = vec![false; n];
    let mut best = vec![f64::INFINITY; n];
    let mut parent = vec![0usize; n];
    in_tree[0] = true;
    for j in 1..n {
        best[j] = dist(points[0], points[j]);
    }
    let mut edges = Vec::with_capacity(n - 1);
    for _ in 1..n {
        // The closest vertex not yet in the tree; ties go to the lowest index.
        let mut next: Option<usize> = None;
        for j in 0..n {
            if in_tree[j] {
                continue;
            }
            match next {
                Some(k) if best[j].total_cmp(&best[k]).is_ge() => {}
                _ => next = Some(j),
            }
        }
        let Some(k) = next else { break };
        in_tree[k] = true;
        edges.push(Edge {
            len: best[k],
            a: parent[k],
            b: k,
        });
        for j in 0..n {
            if !in_tree[j] {
                let d = dist(points[k], points[j]);
                if d < best[j] {
                    best[j] = d;
                    parent[j] = k;
                }
            }
        }
    }
    edges.sort_by(|x, y| x.len.total_cmp(&y.len));
    edges
}

/// Union-find with path halving and union by size.
struct DisjointSets {
    parent: Vec<usize>,
    size: Vec<usize>,
}

impl DisjointSets {
    fn new(n: usize) -> Self {
        Self {
            parent: (0..n).collect(),
            size: vec![1; n],
        }
    }

    fn find(&mut self, mut x: usize) -> usize {
        while self.parent[x] != x {
            self.parent[x] = self.parent[self.parent[x]];
            x = self.parent[x];
        }
        x
    }

    /// Merges the sets of `x` and `y`; returns their sizes before the merge, or `None`
    /// if they were already one set.
    fn union(&mut self, x: usize, y: usize) -> Option<(usize, usize)> {
        let (rx, ry) = (self.find(x), self.find(y));
        if rx == ry {
            return None;
        }
        let (sx, sy) = (self.size[rx], self.size[ry]);
        let (big, small) = if sx >= sy { (rx, ry) } else { (ry, rx) };
        self.parent[small] = big;
        self.size[big] = sx + sy;
        Some((sx, sy))
    }
}

/// `s · log2(s)` for a cluster size (0 for s ≤ 1).
fn xlog2x(s: usize) -> f64 {
    if s <= 1 {
        0.0
    } else {
        let s = s as f64;
        s * s.log2()
    }
}

/// Edge lengths of the Euclidean minimum spanning tree of `points`, sorted ascending.
///
/// These are exactly the linkage distances at which single-linkage clusters merge, i.e. the
/// points where H(h) of eq. (5.5) changes. Prim's algorithm, O(n²) time, O(n) extra memory.
/// Returns an empty vector for fewer than two points. NaN distances are treated as `+∞`
/// (see the module docs), so the result never contains NaN.
pub fn mst_edge_lengths(points: &[[f64; 2]]) -> Vec<f64> {
    mst_edges(points).into_iter().map(|e| e.len).collect()
}

/// H(h), thesis eq. (5.5): the Shannon entropy (log₂, bits) of the single-linkage cluster
/// sizes at linkage distance `h`,
/// `H(A, h) = −Σ_i p_i log₂ p_i` with `p_i = |A_{c_i}| / |A|`.
///
/// Two agents are in one cluster iff they are joined by a chain of pairs at distance
/// strictly less than `h`. This is the brute-force reference: union-find over all
/// O(n²) pairs, straight from the definition.
///
/// Returns 0 for `n < 2`, NaN when `h` is NaN. Pairs at NaN/infinite distance are never
/// linked (even for `h = +∞`).
pub fn entropy_at(points: &[[f64; 2]], h: f64) -> f64 {
    if h.is_nan() {
        return f64::NAN;
    }
    let n = points.len();
    if n < 2 {
        return 0.0;
    }
    let mut sets = DisjointSets::new(n);
    for i in 0..n {
        for j in (i + 1)..n {
            if dist(points[i], points[j]) < h {
                sets.union(i, j);
            }
        }
    }
    let nf = n as f64;
    let mut entropy = 0.0;
    for i in 0..n {
        if sets.find(i) == i {
            let p = sets.size[i] as f64 / nf;
            entropy -= p * p.log2();
        }
    }
    entropy
}

/// Hierarchic social entropy, thesis eq. (5.6) with the lower limit δ_r of eq. (5.7)/(5.8):
/// `S = ∫_{δ_r}^{∞} H(h) dh`, computed exactly.
///
/// H(h) is a step function that changes only at the minimum-spanning-tree edge lengths
/// `e_1 ≤ … ≤ e_{n−1}`: below `e_1` every agent is alone (H = log₂ n); passing `e_k` merges
/// two clusters (Kruskal order); above `e_{n−1}` there is one cluster (H = 0). So
/// `S = Σ_k H_k · |[e_{k−1}, e_k) ∩ [δ_r, ∞)|`, where H_k is the entropy on that interval.
/// When clusters of sizes a and b merge, H drops by the closed form
/// `((a+b)·log₂(a+b) − a·log₂a − b·log₂b) / n`; nothing is recomputed from scratch.
///
/// Cost: O(n²) (Prim) plus a union-find pass over the n − 1 sorted edges.
///
/// * `delta_r` — the robot diameter δ_r (docs/spec.md: 0.054 m). A negative δ_r is honoured
///   literally (H = log₂ n on `[δ_r, 0]`); NaN gives NaN.
/// * Returns 0 for `n < 2` and `+∞` if some pair can never be linked (NaN or infinite
///   coordinates, see the module docs) unless `δ_r = +∞`.
pub fn social_entropy(points: &[[f64; 2]], delta_r: f64) -> f64 {
    if delta_r.is_nan() {
        return f64::NAN;
    }
    let n = points.len();
    if n < 2 {
        return 0.0;
    }
    let nf = n as f64;
    let mut sets = DisjointSets::new(n);
    let mut h = nf.log2(); // all singletons
    let mut lower = delta_r; // integration has reached h = lower
    let mut s = 0.0;
    for edge in mst_edges(points) {
        if edge.len > lower {
            // H is constant (= h) on [lower, edge.len); h > 0 here since > 1 cluster remains.
            if h > 0.0 {
                s += h * (edge.len - lower);
            }
            lower = edge.len;
        }
        if let Some((a, b)) = sets.union(edge.a, edge.b) {
            h -= (xlog2x(a + b) - xlog2x(a) - xlog2x(b)) / nf;
            h = h.max(0.0);
        }
    }
    // Beyond the largest edge there is a single cluster: H = 0 contributes nothing.
    s
}

/// Approximate maximum entropy S_max (thesis section 5.2.3, used in eq. 5.8): the largest
/// [`social_entropy`] over `samples` independent placements of `n` points.
///
/// `sample_point` draws one point (the caller supplies a sampler of uniformly random
/// free-space positions); it is called exactly `n · samples` times, in order, with `rng`,
/// so the result is a deterministic function of the RNG state.
///
/// Returns 0 when `samples == 0` (then [`normalised_entropy`] gives `None`). NaN
/// (from a NaN `delta_r`) propagates; a sampler producing NaN points gives `+∞`.
pub fn max_random_entropy<R: rand::Rng>(
    n: usize,
    samples: usize,
    delta_r: f64,
    rng: &mut R,
    mut sample_point: impl FnMut(&mut R) -> [f64; 2],
) -> f64 {
    let mut points = Vec::with_capacity(n);
    let mut best = 0.0_f64;
    for _ in 0..samples {
        points.clear();
        points.extend((0..n).map(|_| sample_point(rng)));
        let s = social_entropy(&points, delta_r);
        if s.is_nan() || s > best {
            best = s;
        }
    }
    best
}

/// Corrected (normalised) entropy, thesis eq. (5.8): `S̄ = S(A, δ_r) / S_max(A)`.
///
/// Returns `None` when `s_max <= 0` or `s_max` is NaN.
pub fn normalised_entropy(s: f64, s_max: f64) -> Option<f64> {
    if s_max > 0.0 {
        Some(s / s_max)
    } else {
        None
    }
}
