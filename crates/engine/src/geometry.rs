//! Planar geometry of a world: the arena (a rectangle centred on the origin), obstacles
//! (simple polygons), the nest and food discs; segment queries through a uniform grid; the
//! mirror law; free-space sampling; and the shortest obstacle-free path (visibility graph).

use rand::Rng;
use swarm_controller::{Region, Vec2};

/// A segment from `a` to `b`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Segment {
    /// Start point (m).
    pub a: Vec2,
    /// End point (m).
    pub b: Vec2,
}

#[inline]
fn cross(a: Vec2, b: Vec2) -> f64 {
    a.x * b.y - a.y * b.x
}

/// Where the segment `p → p + d` meets segment `s`: the parameter t ∈ [0, 1] along `d`,
/// or `None` (parallel segments never count as a hit).
#[inline]
pub fn segment_hit(p: Vec2, d: Vec2, s: &Segment) -> Option<f64> {
    let e = s.b - s.a;
    let den = cross(d, e);
    if den.abs() < 1e-300 {
        return None;
    }
    let ap = s.a - p;
    let t = cross(ap, e) / den;
    let u = cross(ap, d) / den;
    ((0.0..=1.0).contains(&t) && (-1e-12..=1.0 + 1e-12).contains(&u)).then_some(t)
}

/// Do the closed segments `p1p2` and `q1q2` properly cross (interiors intersect at one point)?
pub fn segments_cross(p1: Vec2, p2: Vec2, q1: Vec2, q2: Vec2) -> bool {
    let d1 = cross(q2 - q1, p1 - q1);
    let d2 = cross(q2 - q1, p2 - q1);
    let d3 = cross(p2 - p1, q1 - p1);
    let d4 = cross(p2 - p1, q2 - p1);
    ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0))
        && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0))
}

fn on_segment(p: Vec2, a: Vec2, b: Vec2) -> bool {
    cross(b - a, p - a).abs() <= 1e-12 * (1.0 + (b - a).norm()) && (p - a).dot(&(p - b)) <= 0.0
}

/// Do the closed segments intersect at all (touching included)?
pub fn segments_intersect(p1: Vec2, p2: Vec2, q1: Vec2, q2: Vec2) -> bool {
    segments_cross(p1, p2, q1, q2)
        || on_segment(p1, q1, q2)
        || on_segment(p2, q1, q2)
        || on_segment(q1, p1, p2)
        || on_segment(q2, p1, p2)
}

/// A simple polygon (vertices in either orientation, not repeated at the end).
#[derive(Clone, Debug, PartialEq)]
pub struct Polygon {
    /// The vertices (m), in order.
    pub pts: Vec<Vec2>,
}

/// Why a polygon is rejected.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PolygonError {
    /// Fewer than 3 vertices (the count given).
    #[error("a polygon needs at least 3 vertices, got {0}")]
    TooFewVertices(usize),
    /// More than [`MAX_POLYGON_VERTICES`] vertices (the count given).
    #[error("a polygon has at most {MAX_POLYGON_VERTICES} vertices (the simplicity check is O(n²)), got {0}")]
    TooManyVertices(usize),
    /// A vertex (its index) has a coordinate that is not finite.
    #[error("vertex {0} is not finite")]
    NotFinite(usize),
    /// (Almost) zero area (the area, m²).
    #[error("the polygon is degenerate (area {0:e} m²)")]
    Degenerate(f64),
    /// Two edges (their indices) intersect.
    #[error("the polygon is not simple: edges {0} and {1} intersect")]
    NotSimple(usize, usize),
}

impl Polygon {
    /// A polygon from its vertices, checked to be finite, non-degenerate and simple.
    pub fn new(pts: Vec<Vec2>) -> Result<Polygon, PolygonError> {
        let n = pts.len();
        if n < 3 {
            return Err(PolygonError::TooFewVertices(n));
        }
        if n > MAX_POLYGON_VERTICES {
            return Err(PolygonError::TooManyVertices(n));
        }
        if let Some(i) = pts
            .iter()
            .position(|p| !(p.x.is_finite() && p.y.is_finite()))
        {
            return Err(PolygonError::NotFinite(i));
        }
        let poly = Polygon { pts };
        let area = poly.signed_area().abs();
        if area < 1e-9 {
            return Err(PolygonError::Degenerate(area));
        }
        for i in 0..n {
            for j in i + 1..n {
                let adjacent = j == i + 1 || (i == 0 && j == n - 1);
                let (a, b) = (poly.pts[i], poly.pts[(i + 1) % n]);
                let (c, d) = (poly.pts[j], poly.pts[(j + 1) % n]);
                let bad = if adjacent {
                    // adjacent edges may only share their common vertex: reject folding back
                    let (shared, other_i, other_j) = if j == i + 1 { (b, a, d) } else { (a, b, c) };
                    cross(other_i - shared, other_j - shared).abs() < 1e-15
                        && (other_i - shared).dot(&(other_j - shared)) > 0.0
                } else {
                    segments_intersect(a, b, c, d)
                };
                if bad {
                    return Err(PolygonError::NotSimple(i, j));
                }
            }
        }
        Ok(poly)
    }

    /// Signed area (m², shoelace formula): positive when the vertices run counter-clockwise.
    pub fn signed_area(&self) -> f64 {
        let n = self.pts.len();
        (0..n)
            .map(|i| cross(self.pts[i], self.pts[(i + 1) % n]))
            .sum::<f64>()
            * 0.5
    }

    /// Edges as segments.
    pub fn edges(&self) -> impl Iterator<Item = Segment> + '_ {
        let n = self.pts.len();
        (0..n).map(move |i| Segment {
            a: self.pts[i],
            b: self.pts[(i + 1) % n],
        })
    }

    /// Is `p` strictly inside (even-odd rule; points on the boundary may go either way)?
    pub fn contains(&self, p: Vec2) -> bool {
        let n = self.pts.len();
        let mut inside = false;
        let mut j = n - 1;
        for i in 0..n {
            let (a, b) = (self.pts[i], self.pts[j]);
            if (a.y > p.y) != (b.y > p.y) && p.x < (b.x - a.x) * (p.y - a.y) / (b.y - a.y) + a.x {
                inside = !inside;
            }
            j = i;
        }
        inside
    }

    /// Distance from `p` to the polygon's boundary.
    pub fn boundary_distance(&self, p: Vec2) -> f64 {
        self.edges()
            .map(|s| point_segment_distance(p, &s))
            .fold(f64::INFINITY, f64::min)
    }

    /// Axis-aligned bounding box: (lower-left, upper-right) corners.
    pub fn bbox(&self) -> (Vec2, Vec2) {
        let mut lo = Vec2::new(f64::INFINITY, f64::INFINITY);
        let mut hi = -lo;
        for p in &self.pts {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        (lo, hi)
    }
}

/// The point of segment `s` nearest to `p`.
pub fn closest_point_on_segment(p: Vec2, s: &Segment) -> Vec2 {
    let e = s.b - s.a;
    let l2 = e.norm_squared();
    let t = if l2 > 0.0 {
        ((p - s.a).dot(&e) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    s.a + e * t
}

/// Distance from `p` to segment `s`.
pub fn point_segment_distance(p: Vec2, s: &Segment) -> f64 {
    (closest_point_on_segment(p, s) - p).norm()
}

/// A disc region (nest S or food T).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Disc {
    /// Centre (m).
    pub centre: Vec2,
    /// Radius (m).
    pub radius: f64,
}

impl Disc {
    /// Is `p` inside the disc (boundary included)?
    #[inline(always)]
    pub fn contains(&self, p: Vec2) -> bool {
        (p - self.centre).norm_squared() <= self.radius * self.radius
    }
}

/// The static geometry of a world.
#[derive(Clone, Debug)]
pub struct Geometry {
    /// Half extents: the arena spans [−hx, hx] × [−hy, hy].
    pub half: Vec2,
    /// The obstacles.
    pub obstacles: Vec<Polygon>,
    /// The nest S (R_0).
    pub nest: Disc,
    /// The food T (R_1).
    pub food: Disc,
    /// Tours between waypoints: the regions R_2, R_3, … visited after the food
    /// (empty: the thesis's two regions).
    pub waypoints: Vec<Disc>,
    /// All walls: the 4 arena sides, then every obstacle edge.
    segments: Vec<Segment>,
    grid: SegmentGrid,
    /// What a particle does at a wall and what its compass reads (see [`ParticleLaw`]).
    pub law: ParticleLaw,
}

/// Uniform grid of segment indices for fast "which walls can this move hit" queries.
#[derive(Clone, Debug)]
struct SegmentGrid {
    origin: Vec2,
    cell: f64,
    nx: usize,
    ny: usize,
    /// CSR layout: cell c holds `items[start[c]..start[c+1]]`.
    start: Vec<u32>,
    items: Vec<u32>,
    /// Obstacles whose bounding box meets cell c: `obs_items[obs_start[c]..obs_start[c+1]]`.
    obs_start: Vec<u32>,
    obs_items: Vec<u32>,
    /// Cell c and its eight neighbours hold no segment and meet no obstacle's bounding box:
    /// a move shorter than a cell that starts in c meets nothing (see [`Geometry::open_move`]).
    open: Vec<bool>,
}

impl SegmentGrid {
    fn new(half: Vec2, segments: &[Segment], obstacles: &[Polygon], cell: f64) -> SegmentGrid {
        let origin = -half - Vec2::new(cell, cell);
        let nx = ((2.0 * half.x) / cell).ceil() as usize + 3;
        let ny = ((2.0 * half.y) / cell).ceil() as usize + 3;
        let mut lists: Vec<Vec<u32>> = vec![Vec::new(); nx * ny];
        for (k, s) in segments.iter().enumerate() {
            let lo = s.a.inf(&s.b);
            let hi = s.a.sup(&s.b);
            let (x0, y0) = cell_of(origin, cell, nx, ny, lo);
            let (x1, y1) = cell_of(origin, cell, nx, ny, hi);
            for y in y0..=y1 {
                for x in x0..=x1 {
                    // conservative: keep the cell if the segment passes within a cell diagonal
                    let c = origin + Vec2::new((x as f64 + 0.5) * cell, (y as f64 + 0.5) * cell);
                    if point_segment_distance(c, s) <= cell * 0.75 {
                        lists[y * nx + x].push(k as u32);
                    }
                }
            }
        }
        let mut start = Vec::with_capacity(nx * ny + 1);
        let mut items = Vec::new();
        start.push(0);
        for l in &lists {
            items.extend_from_slice(l);
            start.push(items.len() as u32);
        }
        let mut obs_lists: Vec<Vec<u32>> = vec![Vec::new(); nx * ny];
        for (k, o) in obstacles.iter().enumerate() {
            let (lo, hi) = o.bbox();
            let (x0, y0) = cell_of(origin, cell, nx, ny, lo);
            let (x1, y1) = cell_of(origin, cell, nx, ny, hi);
            for y in y0..=y1 {
                for x in x0..=x1 {
                    obs_lists[y * nx + x].push(k as u32);
                }
            }
        }
        let mut obs_start = Vec::with_capacity(nx * ny + 1);
        let mut obs_items = Vec::new();
        obs_start.push(0);
        for l in &obs_lists {
            obs_items.extend_from_slice(l);
            obs_start.push(obs_items.len() as u32);
        }
        let empty = |c: usize| start[c] == start[c + 1] && obs_start[c] == obs_start[c + 1];
        let mut open = vec![false; nx * ny];
        for y in 1..ny.saturating_sub(1) {
            for x in 1..nx.saturating_sub(1) {
                open[y * nx + x] =
                    (y - 1..=y + 1).all(|yy| (x - 1..=x + 1).all(|xx| empty(yy * nx + xx)));
            }
        }
        SegmentGrid {
            origin,
            cell,
            nx,
            ny,
            start,
            items,
            obs_start,
            obs_items,
            open,
        }
    }
}

#[inline]
fn cell_of(origin: Vec2, cell: f64, nx: usize, ny: usize, p: Vec2) -> (usize, usize) {
    // truncation is floor for the non-negative values kept (NaN maps to 0)
    let x = (p.x - origin.x) / cell;
    let y = (p.y - origin.y) / cell;
    (
        (x.max(0.0) as usize).min(nx - 1),
        (y.max(0.0) as usize).min(ny - 1),
    )
}

/// The outcome of a move under the mirror law.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MoveResult {
    /// End position of the move (m).
    pub pos: Vec2,
    /// Direction of travel at the end of the move (unit vector; the compass reads its angle).
    pub dir: Vec2,
    /// Number of reflections.
    pub bounces: u32,
}

/// The most draws [`Geometry::sample_free`] makes before it gives up.
pub const MAX_SAMPLE_ATTEMPTS: u32 = 1_000_000;
/// The draws [`Geometry::sample_disc`] makes before it falls back to the disc's centre.
pub const MAX_DISC_ATTEMPTS: u32 = 10_000;
/// The least free fraction of the arena, and of the nest disc, that a configuration may
/// have (estimated on a grid, see [`Geometry::arena_free_fraction`]): below it rejection
/// sampling of start positions and of the entropy normalisation S_max is too likely to fail.
pub const MIN_FREE_FRACTION: f64 = 1e-3;
/// Side of the grid on which free fractions are estimated (128² = 16 384 points).
pub const FREE_GRID: usize = 128;
/// The most vertices of one obstacle polygon (the simplicity check is O(n²)).
pub const MAX_POLYGON_VERTICES: usize = 1000;

/// Gap kept between an agent and a wall after a reflection (m).
const SKIN: f64 = 1e-9;
const MAX_BOUNCES: u32 = 32;

impl Geometry {
    /// Build the geometry. Inputs are assumed validated (see `config`).
    pub fn new(size: Vec2, obstacles: Vec<Polygon>, nest: Disc, food: Disc) -> Geometry {
        let half = size * 0.5;
        let c = [
            Vec2::new(-half.x, -half.y),
            Vec2::new(half.x, -half.y),
            Vec2::new(half.x, half.y),
            Vec2::new(-half.x, half.y),
        ];
        let mut segments: Vec<Segment> = (0..4)
            .map(|i| Segment {
                a: c[i],
                b: c[(i + 1) % 4],
            })
            .collect();
        for o in &obstacles {
            segments.extend(o.edges());
        }
        let cell = 0.5_f64.max(size.x.max(size.y) / 512.0);
        let grid = SegmentGrid::new(half, &segments, &obstacles, cell);
        Geometry {
            half,
            obstacles,
            nest,
            food,
            waypoints: Vec::new(),
            segments,
            grid,
            law: ParticleLaw::default(),
        }
    }

    /// Tours: the regions R_2, R_3, … after the food (validated by `config`).
    pub fn with_waypoints(mut self, waypoints: Vec<Disc>) -> Geometry {
        self.waypoints = waypoints;
        self
    }

    /// Width and height of the arena (m).
    pub fn size(&self) -> Vec2 {
        self.half * 2.0
    }

    /// All walls: the 4 arena sides, then every obstacle edge.
    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }

    /// Strictly inside the arena?
    #[inline]
    pub fn in_arena(&self, p: Vec2) -> bool {
        p.x > -self.half.x && p.x < self.half.x && p.y > -self.half.y && p.y < self.half.y
    }

    /// Inside the arena and outside every obstacle?
    pub fn is_free(&self, p: Vec2) -> bool {
        if !self.in_arena(p) {
            return false;
        }
        let g = &self.grid;
        let (x, y) = cell_of(g.origin, g.cell, g.nx, g.ny, p);
        let c = y * g.nx + x;
        !g.obs_items[g.obs_start[c] as usize..g.obs_start[c + 1] as usize]
            .iter()
            .any(|&k| self.obstacles[k as usize].contains(p))
    }

    /// The region flags at `p`.
    #[inline(always)]
    pub fn region(&self, p: Vec2) -> Region {
        let mut waypoints = 0u8;
        for (i, d) in self.waypoints.iter().enumerate() {
            if d.contains(p) {
                waypoints |= 1 << i;
            }
        }
        Region {
            in_nest: self.nest.contains(p),
            in_food: self.food.contains(p),
            waypoints,
        }
    }

    /// Calls `f` with every segment index that may meet the box [lo, hi] (maybe repeated).
    #[inline]
    fn for_candidates(&self, lo: Vec2, hi: Vec2, mut f: impl FnMut(usize)) {
        let g = &self.grid;
        let (x0, y0) = cell_of(g.origin, g.cell, g.nx, g.ny, lo);
        let (x1, y1) = cell_of(g.origin, g.cell, g.nx, g.ny, hi);
        for y in y0..=y1 {
            for x in x0..=x1 {
                let c = y * g.nx + x;
                for &k in &g.items[g.start[c] as usize..g.start[c + 1] as usize] {
                    f(k as usize);
                }
            }
        }
    }

    /// The first wall hit by `p → p + d`, skipping segment `skip`: (t, segment index).
    fn first_hit(&self, p: Vec2, d: Vec2, skip: Option<usize>) -> Option<(f64, usize)> {
        let end = p + d;
        let mut best: Option<(f64, usize)> = None;
        self.for_candidates(p.inf(&end), p.sup(&end), |k| {
            if Some(k) == skip {
                return;
            }
            if let Some(t) = segment_hit(p, d, &self.segments[k]) {
                let better = match best {
                    None => true,
                    Some((bt, bk)) => t < bt || (t == bt && k < bk),
                };
                if better {
                    best = Some((t, k));
                }
            }
        });
        best
    }

    /// Does the straight move `p → p + d` hit any wall?
    pub fn blocked(&self, p: Vec2, d: Vec2) -> bool {
        if self.open_move(p, d).is_some() {
            return false;
        }
        self.first_hit(p, d, None).is_some() || !self.is_free(p + d)
    }

    /// The end `p + d` of a move that meets nothing, known without a segment query: `d` is
    /// shorter than ¾ of a grid cell on both axes and starts in an open cell (no segment and
    /// no obstacle in it or its eight neighbours, see `SegmentGrid::open`), and the end is in
    /// the arena. Every cell the move's bounding box touches is then one of those nine (¾
    /// leaves room for the rounding of the cell arithmetic), so
    /// [`Geometry::first_hit`] has no candidate and [`Geometry::is_free`] no obstacle to
    /// test: the answer is the one the full query gives. `None`: ask the full query.
    #[inline]
    fn open_move(&self, p: Vec2, d: Vec2) -> Option<Vec2> {
        let g = &self.grid;
        let reach = 0.75 * g.cell;
        if !(d.x.abs() < reach && d.y.abs() < reach) {
            return None;
        }
        let (x, y) = cell_of(g.origin, g.cell, g.nx, g.ny, p);
        if !g.open[y * g.nx + x] {
            return None;
        }
        let end = p + d;
        self.in_arena(end).then_some(end)
    }

    /// Move from `p` by displacement `d` under the mirror law (docs/spec.md §6): the rest of
    /// the step is reflected off every surface hit, repeatedly; the agent always ends in the
    /// free space (if numerical trouble would put it elsewhere, it stays at its last safe
    /// point).
    pub fn mirror_move(&self, p: Vec2, d: Vec2) -> MoveResult {
        let len = d.norm();
        if len.is_nan() || len <= 0.0 || !len.is_finite() {
            return MoveResult {
                pos: p,
                dir: Vec2::new(1.0, 0.0),
                bounces: 0,
            };
        }
        if let Some(end) = self.open_move(p, d) {
            // the loop below, which finds no hit and a free end: `rest` stays `d`
            return MoveResult {
                pos: end,
                dir: d.normalize(),
                bounces: 0,
            };
        }
        let mut pos = p;
        let mut rest = d;
        let mut skip = None;
        let mut bounces = 0;
        loop {
            match self.first_hit(pos, rest, skip) {
                None => {
                    let end = pos + rest;
                    if self.is_free(end) {
                        pos = end;
                    }
                    break;
                }
                Some((t, k)) => {
                    let s = self.segments[k];
                    let e = (s.b - s.a).normalize();
                    let n = Vec2::new(-e.y, e.x);
                    // the side we came from
                    let side = if n.dot(&rest) > 0.0 { -n } else { n };
                    let hit = pos + rest * t + (side - rest / rest.norm()) * SKIN;
                    if self.is_free(hit) {
                        pos = hit;
                    }
                    let remaining = rest * (1.0 - t);
                    rest = remaining - n * (2.0 * remaining.dot(&n));
                    skip = Some(k);
                    bounces += 1;
                    if bounces >= MAX_BOUNCES || rest.norm() < 1e-15 {
                        break;
                    }
                }
            }
        }
        let dir = if rest.norm() > 0.0 {
            rest.normalize()
        } else {
            d / len
        };
        MoveResult { pos, dir, bounces }
    }

    /// A uniformly random point of the free space (rejection sampling, at most
    /// [`MAX_SAMPLE_ATTEMPTS`] draws; then the nest centre, which validation keeps free).
    /// A validated configuration has at least [`MIN_FREE_FRACTION`] of its arena free, so
    /// the fallback has probability below `(1 − 10⁻³)^(10⁶)` ≈ e⁻¹⁰⁰⁰.
    pub fn sample_free<R: Rng>(&self, rng: &mut R) -> Vec2 {
        for _ in 0..MAX_SAMPLE_ATTEMPTS {
            let p = Vec2::new(
                rng.random_range(-self.half.x..self.half.x),
                rng.random_range(-self.half.y..self.half.y),
            );
            if self.is_free(p) {
                return p;
            }
        }
        self.nest.centre
    }

    /// The free fraction of the arena, estimated on a fixed [`FREE_GRID`] × [`FREE_GRID`]
    /// grid of cell centres (deterministic; O(FREE_GRID²) point queries).
    pub fn arena_free_fraction(&self) -> f64 {
        let (lo, size) = (-self.half, self.half * 2.0);
        let g = FREE_GRID;
        let free = (0..g * g)
            .filter(|&i| {
                let p = lo
                    + Vec2::new(
                        size.x * ((i % g) as f64 + 0.5) / g as f64,
                        size.y * ((i / g) as f64 + 0.5) / g as f64,
                    );
                self.is_free(p)
            })
            .count();
        free as f64 / (g * g) as f64
    }

    /// The free fraction of a disc (grid points of its bounding square that fall in the
    /// disc; same grid as [`Geometry::arena_free_fraction`]).
    pub fn disc_free_fraction(&self, disc: &Disc) -> f64 {
        let g = FREE_GRID;
        let (mut inside, mut free) = (0usize, 0usize);
        for i in 0..g * g {
            let u = ((i % g) as f64 + 0.5) / g as f64 * 2.0 - 1.0;
            let v = ((i / g) as f64 + 0.5) / g as f64 * 2.0 - 1.0;
            if u * u + v * v > 1.0 {
                continue;
            }
            inside += 1;
            if self.is_free(disc.centre + Vec2::new(u, v) * disc.radius) {
                free += 1;
            }
        }
        free as f64 / inside.max(1) as f64
    }

    /// A uniformly random free point of a disc.
    pub fn sample_disc<R: Rng>(&self, disc: &Disc, rng: &mut R) -> Vec2 {
        for _ in 0..MAX_DISC_ATTEMPTS {
            let r = disc.radius * rng.random::<f64>().sqrt();
            let a = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            let p = disc.centre + Vec2::new(a.cos(), a.sin()) * r;
            if self.is_free(p) {
                return p;
            }
        }
        disc.centre
    }

    /// Is the straight segment a→b free of walls and obstacle interiors?
    fn visible(&self, a: Vec2, b: Vec2) -> bool {
        if self.segments.iter().any(|s| segments_cross(a, b, s.a, s.b)) {
            return false;
        }
        // a chord through an obstacle between two of its vertices crosses no edge
        let samples = 8;
        let g = &self.grid;
        (1..samples).all(|i| {
            let q = a + (b - a) * (i as f64 / samples as f64);
            let (x, y) = cell_of(g.origin, g.cell, g.nx, g.ny, q);
            let c = y * g.nx + x;
            self.in_arena(q)
                && !g.obs_items[g.obs_start[c] as usize..g.obs_start[c + 1] as usize]
                    .iter()
                    .map(|&k| &self.obstacles[k as usize])
                    .any(|o| o.contains(q) && o.boundary_distance(q) > 1e-9)
        })
    }

    /// Length of the shortest obstacle-free path between the centres of the nest and the
    /// food (visibility graph over obstacle vertices, searched by A* with the straight-line
    /// distance as heuristic; edges are tested lazily). `None` if none exists.
    ///
    /// Only tangent edges are tested for visibility: a shortest path bends at an obstacle
    /// vertex v only if both of v's polygon neighbours lie on one side of the line from the
    /// previous node to v (otherwise the line runs on into the obstacle and the path could
    /// be shortened), so such v are skipped without the O(segments) visibility test. Round
    /// obstacles with many vertices then cost O(V²) cheap tests instead of O(V³).
    pub fn shortest_path_centres(&self) -> Option<f64> {
        let mut nodes = vec![self.nest.centre, self.food.centre];
        // polygon neighbours (previous, next) of each obstacle vertex
        let mut nbrs: Vec<Option<(Vec2, Vec2)>> = vec![None, None];
        for o in &self.obstacles {
            let m = o.pts.len();
            for (i, &p) in o.pts.iter().enumerate() {
                if self.in_arena(p) {
                    nodes.push(p);
                    nbrs.push(Some((o.pts[(i + m - 1) % m], o.pts[(i + 1) % m])));
                }
            }
        }
        let tangent = |u: Vec2, v: usize| match nbrs[v] {
            None => true,
            Some((a, b)) => {
                let d = nodes[v] - u;
                let (ca, cb) = (cross(d, a - nodes[v]), cross(d, b - nodes[v]));
                !((ca > 0.0 && cb < 0.0) || (ca < 0.0 && cb > 0.0))
            }
        };
        let n = nodes.len();
        let goal = nodes[1];
        let h: Vec<f64> = nodes.iter().map(|p| (goal - p).norm()).collect();
        let mut dist = vec![f64::INFINITY; n];
        let mut done = vec![false; n];
        dist[0] = 0.0;
        for _ in 0..n {
            let mut u = usize::MAX;
            for i in 0..n {
                if !done[i]
                    && dist[i].is_finite()
                    && (u == usize::MAX || dist[i] + h[i] < dist[u] + h[u])
                {
                    u = i;
                }
            }
            if u == usize::MAX {
                break;
            }
            done[u] = true;
            if u == 1 {
                return Some(dist[1]);
            }
            for v in 0..n {
                if done[v] {
                    continue;
                }
                let nd = dist[u] + (nodes[v] - nodes[u]).norm();
                if nd < dist[v] && tangent(nodes[u], v) && self.visible(nodes[u], nodes[v]) {
                    dist[v] = nd;
                }
            }
        }
        None
    }

    /// The lower bound of docs/spec.md §7: the shortest obstacle-free path between the two region
    /// discs (centre path minus both radii), in metres.
    pub fn shortest_path_between_regions(&self) -> Option<f64> {
        self.shortest_path_centres()
            .map(|d| (d - self.nest.radius - self.food.radius).max(0.0))
    }
}

/// What a particle does when its step meets a wall (`world.wall`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WallLaw {
    /// The mirror law of 5.1.2 applied to every surface the step meets, repeatedly (docs/spec.md §6).
    #[default]
    Reflect,
    /// The thesis author's particle code (`domain.py`, `obstacle_avoidance`): mirror the end
    /// point once about the first wall hit; when that point is not free (or the reflected leg
    /// crosses another wall), "move the opposite direction" (p − d); when that is blocked too,
    /// stay.
    MirrorOrReverse,
}

/// What a particle's compass reads after a move (`world.compass`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CompassReading {
    /// The direction of travel at the end of the move (after the last reflection).
    #[default]
    Travel,
    /// The direction of the displacement from the start to the end point of the move (the
    /// author's Webots supervisor: `move = pt[1] − pt[0]`); unchanged when it did not move.
    Displacement,
}

/// The particle world's wall law and compass reading.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ParticleLaw {
    /// What a particle does at a wall.
    pub wall: WallLaw,
    /// What the compass reads after a move.
    pub compass: CompassReading,
}

impl Geometry {
    /// This geometry with particle law `law`.
    pub fn with_law(mut self, law: ParticleLaw) -> Geometry {
        self.law = law;
        self
    }

    /// A particle's move from `p` by `d` under this geometry's [`ParticleLaw`]; with the
    /// default law exactly [`Geometry::mirror_move`].
    pub fn particle_move(&self, p: Vec2, d: Vec2) -> MoveResult {
        let mut r = match self.law.wall {
            WallLaw::Reflect => self.mirror_move(p, d),
            WallLaw::MirrorOrReverse => self.mirror_or_reverse_move(p, d),
        };
        if self.law.compass == CompassReading::Displacement {
            let moved = r.pos - p;
            let n = moved.norm();
            if n > 1e-12 && n.is_finite() {
                r.dir = moved / n;
            }
        }
        r
    }

    /// [`WallLaw::MirrorOrReverse`]: one mirror of the end point about the first wall hit,
    /// else the opposite move, else stay.
    pub fn mirror_or_reverse_move(&self, p: Vec2, d: Vec2) -> MoveResult {
        let len = d.norm();
        if len.is_nan() || len <= 0.0 || !len.is_finite() {
            return self.mirror_move(p, d);
        }
        let back = MoveResult {
            pos: p,
            dir: -d / len,
            bounces: 1,
        };
        if let Some(end) = self.open_move(p, d) {
            return MoveResult {
                pos: end,
                dir: d / len,
                bounces: 0,
            };
        }
        let Some((t, k)) = self.first_hit(p, d, None) else {
            if self.is_free(p + d) {
                return MoveResult {
                    pos: p + d,
                    dir: d / len,
                    bounces: 0,
                };
            }
            return back;
        };
        let s = self.segments[k];
        let e = (s.b - s.a).normalize();
        let n = Vec2::new(-e.y, e.x);
        let hit = p + d * t;
        let remaining = d * (1.0 - t);
        let reflected = remaining - n * (2.0 * remaining.dot(&n));
        let end = hit + reflected;
        // the reflected leg, started a hair off the wall on the side we came from
        let side = if n.dot(&d) > 0.0 { -n } else { n };
        let start = hit + side * SKIN;
        if self.is_free(end)
            && self.is_free(start)
            && self.first_hit(start, end - start, Some(k)).is_none()
        {
            let dir = if reflected.norm() > 0.0 {
                reflected.normalize()
            } else {
                -d / len
            };
            return MoveResult {
                pos: end,
                dir,
                bounces: 1,
            };
        }
        if !self.blocked(p, -d) {
            return MoveResult {
                pos: p - d,
                dir: -d / len,
                bounces: 1,
            };
        }
        back
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn v(x: f64, y: f64) -> Vec2 {
        Vec2::new(x, y)
    }

    fn square(cx: f64, cy: f64, h: f64) -> Polygon {
        Polygon::new(vec![
            v(cx - h, cy - h),
            v(cx + h, cy - h),
            v(cx + h, cy + h),
            v(cx - h, cy + h),
        ])
        .unwrap()
    }

    fn symmetric() -> Geometry {
        let o = Polygon::new(vec![
            v(-0.3, -0.45),
            v(-0.3, 0.45),
            v(0.3, 0.45),
            v(0.3, -0.45),
        ])
        .unwrap();
        Geometry::new(
            v(3.0, 2.5),
            vec![o],
            Disc {
                centre: v(-1.0, 0.0),
                radius: 0.2,
            },
            Disc {
                centre: v(1.0, 0.0),
                radius: 0.2,
            },
        )
    }

    #[test]
    fn polygon_validation_rejects_bowtie_and_degenerate() {
        assert!(matches!(
            Polygon::new(vec![v(0.0, 0.0), v(2.0, 2.0), v(2.0, 0.0), v(0.0, 1.0)]),
            Err(PolygonError::NotSimple(..))
        ));
        assert!(matches!(
            Polygon::new(vec![v(0.0, 0.0), v(1.0, 0.0), v(2.0, 0.0)]),
            Err(PolygonError::Degenerate(_))
        ));
        assert!(matches!(
            Polygon::new(vec![v(0.0, 0.0), v(1.0, 0.0)]),
            Err(PolygonError::TooFewVertices(2))
        ));
        assert!(Polygon::new(vec![
            v(0.0, 0.0),
            v(2.0, 0.0),
            v(1.0, 0.5),
            v(2.0, 1.0),
            v(0.0, 1.0)
        ])
        .is_ok());
    }

    #[test]
    fn mirror_law_reflects_angle_of_incidence_off_a_wall() {
        let g = symmetric();
        // towards the right wall x = 1.5 at 45°, from (1.3, 0): hits at (1.5, 0.2)
        let r = g.mirror_move(v(1.3, 0.0), v(0.3, 0.3));
        assert_eq!(r.bounces, 1);
        assert!((r.pos - v(1.4, 0.3)).norm() < 1e-6, "{:?}", r.pos);
        assert!((r.dir - v(-1.0, 1.0).normalize()).norm() < 1e-9);
    }

    #[test]
    fn mirror_law_handles_a_corner_with_two_bounces() {
        let g = symmetric();
        let r = g.mirror_move(v(1.4, 1.15), v(0.2, 0.2));
        assert_eq!(r.bounces, 2);
        assert!((r.pos - v(1.4, 1.15)).norm() < 1e-6, "{:?}", r.pos);
        assert!((r.dir - v(-1.0, -1.0).normalize()).norm() < 1e-9);
    }

    #[test]
    fn mirror_law_reflects_off_obstacle_edge() {
        let g = symmetric();
        let r = g.mirror_move(v(-0.5, 0.0), v(0.3, 0.0));
        assert!((r.pos - v(-0.4, 0.0)).norm() < 1e-6);
        assert!((r.dir - v(-1.0, 0.0)).norm() < 1e-9);
    }

    #[test]
    fn symmetric_world_lower_bound_is_1_864_m() {
        let d = symmetric().shortest_path_between_regions().unwrap();
        assert!((d - 1.8644).abs() < 1e-3, "{d}");
    }

    #[test]
    fn open_world_shortest_path_is_straight() {
        let g = Geometry::new(
            v(3.0, 2.5),
            vec![],
            Disc {
                centre: v(-1.0, 0.0),
                radius: 0.2,
            },
            Disc {
                centre: v(1.0, 0.0),
                radius: 0.2,
            },
        );
        assert!((g.shortest_path_between_regions().unwrap() - 1.6).abs() < 1e-12);
    }

    #[test]
    fn nonconvex_obstacle_path_goes_around_it() {
        // a U-shaped obstacle opening to the left, nest inside the U
        let u = Polygon::new(vec![
            v(-0.6, -0.6),
            v(0.6, -0.6),
            v(0.6, 0.6),
            v(-0.6, 0.6),
            v(-0.6, 0.4),
            v(0.4, 0.4),
            v(0.4, -0.4),
            v(-0.6, -0.4),
        ])
        .unwrap();
        let g = Geometry::new(
            v(3.0, 2.5),
            vec![u],
            Disc {
                centre: v(0.0, 0.0),
                radius: 0.1,
            },
            Disc {
                centre: v(1.0, 0.0),
                radius: 0.1,
            },
        );
        let d = g.shortest_path_centres().unwrap();
        let expect =
            (v(-0.6, 0.4) - v(0.0, 0.0)).norm() + 0.2 + 1.2 + (v(1.0, 0.0) - v(0.6, 0.6)).norm();
        assert!((d - expect).abs() < 1e-9, "{d} vs {expect}");
    }

    #[test]
    fn the_lower_bound_around_a_1000_vertex_disc_is_the_tangent_and_arc_path() {
        let (r, d, n) = (0.9, 1.3, 1000);
        let disc = Polygon::new(
            (0..n)
                .map(|i| {
                    let a = i as f64 / n as f64 * std::f64::consts::TAU;
                    v(r * a.cos(), r * a.sin())
                })
                .collect(),
        )
        .unwrap();
        let g = Geometry::new(
            v(3.0, 2.5),
            vec![disc],
            Disc {
                centre: v(-d, 0.0),
                radius: 0.1,
            },
            Disc {
                centre: v(d, 0.0),
                radius: 0.1,
            },
        );
        let expect =
            2.0 * (d * d - r * r).sqrt() + r * (std::f64::consts::PI - 2.0 * (r / d).acos());
        // the inscribed polygon is shorter than the circle by ≈ R·Θ·(2π/n)²/24 ≈ 2e-6 m
        let got = g.shortest_path_centres().unwrap();
        assert!((got - expect).abs() < 1e-5, "{got} vs {expect}");
    }

    #[test]
    fn sampling_a_world_without_free_space_gives_up_after_bounded_attempts() {
        // an obstacle over the whole arena (validation refuses it; sampling must still end)
        let g = Geometry::new(
            v(1.0, 1.0),
            vec![square(0.0, 0.0, 1.0)],
            Disc {
                centre: v(0.1, 0.1),
                radius: 0.05,
            },
            Disc {
                centre: v(-0.1, -0.1),
                radius: 0.05,
            },
        );
        let mut rng = <rand_pcg::Pcg64 as rand::SeedableRng>::seed_from_u64(1);
        assert_eq!(g.sample_free(&mut rng), g.nest.centre);
        assert_eq!(g.sample_disc(&g.nest, &mut rng), g.nest.centre);
        assert_eq!(g.arena_free_fraction(), 0.0);
        assert_eq!(g.disc_free_fraction(&g.nest), 0.0);
    }

    #[test]
    fn a_polygon_with_too_many_vertices_is_refused_before_the_quadratic_check() {
        let n = MAX_POLYGON_VERTICES + 1;
        let pts = (0..n)
            .map(|i| {
                let a = i as f64 / n as f64 * std::f64::consts::TAU;
                v(a.cos(), a.sin())
            })
            .collect();
        assert_eq!(Polygon::new(pts), Err(PolygonError::TooManyVertices(n)));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]
        #[test]
        fn mirror_move_never_leaves_free_space(
            x in -1.49f64..1.49, y in -1.24f64..1.24, a in -3.2f64..3.2, len in 0.0f64..3.0,
            which in 0usize..3
        ) {
            let g = match which {
                0 => symmetric(),
                1 => Geometry::new(v(3.0, 2.5), vec![square(0.0, 0.0, 0.3), square(0.8, 0.6, 0.2),
                        Polygon::new(vec![v(-1.0, 0.5), v(-0.2, 1.0), v(-0.9, 1.1)]).unwrap()],
                        Disc { centre: v(-1.0, 0.0), radius: 0.2 }, Disc { centre: v(1.0, 0.0), radius: 0.2 }),
                _ => Geometry::new(v(0.3, 0.3), vec![], Disc { centre: v(0.0, 0.0), radius: 0.05 },
                        Disc { centre: v(0.1, 0.1), radius: 0.02 }),
            };
            let p = v(x * g.half.x / 1.5, y * g.half.y / 1.25);
            prop_assume!(g.is_free(p));
            let r = g.mirror_move(p, v(a.cos(), a.sin()) * len);
            prop_assert!(g.is_free(r.pos), "ended at {:?}", r.pos);
            prop_assert!((r.dir.norm() - 1.0).abs() < 1e-9);
        }
    }
}
