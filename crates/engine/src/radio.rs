//! The radio: who hears whom within range δ (a uniform grid, so a step is O(N)), the
//! listening buffer n_buf, and the communication noise of (5.9). Walls do not block radio.

use rand::Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use swarm_controller::seeding::{rng_for, Stream};
use swarm_controller::{Beacon, ForagerMsg, Vec2};

/// A uniform grid over sender positions, rebuilt every phase (counting sort, no per-cell
/// allocation). Queries visit the 3×3 cells around a point when the cell size is ≥ δ.
/// The senders are kept in cell order, so a query scans one contiguous run of candidates
/// per row of cells.
#[derive(Clone, Debug, Default)]
pub struct NeighbourGrid {
    origin: Vec2,
    inv_cell: f64,
    nx: usize,
    ny: usize,
    /// The last column and row, as floats (the clamp of a cell coordinate).
    max_x: f64,
    max_y: f64,
    /// The range of the last build and the cells a query at that range reaches.
    range: f64,
    reach: usize,
    start: Vec<u32>,
    /// Sender slots in cell order, with their positions (for cache-friendly scans).
    slots: Vec<(Vec2, u32)>,
    cursor: Vec<u32>,
    /// The cell of each point of the last build.
    cell_of: Vec<u32>,
}

impl NeighbourGrid {
    /// Rebuild over `points` (slot k at `points[k]`) for queries of radius `range` in an
    /// arena of half extents `half`.
    pub fn build(&mut self, half: Vec2, range: f64, points: &[Vec2]) {
        let cell = range.max(1e-6);
        // cap the grid size for huge arenas with a tiny range
        let max_cells = 1usize << 22;
        let mut cell_size = cell;
        loop {
            let nx = (((2.0 * half.x) / cell_size).ceil() as usize).saturating_add(2);
            let ny = (((2.0 * half.y) / cell_size).ceil() as usize).saturating_add(2);
            if nx.saturating_mul(ny) <= max_cells {
                self.nx = nx;
                self.ny = ny;
                break;
            }
            cell_size *= 2.0;
        }
        self.origin = -half - Vec2::new(cell_size, cell_size) * 0.5;
        self.inv_cell = 1.0 / cell_size;
        (self.max_x, self.max_y) = ((self.nx - 1) as f64, (self.ny - 1) as f64);
        self.range = range;
        self.reach = Self::reach_of(range, self.inv_cell);
        let cells = self.nx * self.ny;
        // each point's cell once (on all cores for large sets), then a counting sort
        let mut cell_of = std::mem::take(&mut self.cell_of);
        let me = &*self;
        if points.len() >= crate::par::PARALLEL_FROM {
            let cell = |&p: &Vec2| me.cell_index(p) as u32;
            points.par_iter().map(cell).collect_into_vec(&mut cell_of);
        } else {
            cell_of.clear();
            cell_of.extend(points.iter().map(|&p| me.cell_index(p) as u32));
        }
        self.cell_of = cell_of;
        self.start.clear();
        self.start.resize(cells + 1, 0);
        for &c in &self.cell_of {
            self.start[c as usize + 1] += 1;
        }
        for c in 0..cells {
            self.start[c + 1] += self.start[c];
        }
        self.cursor.clear();
        self.cursor.extend_from_slice(&self.start[..cells]);
        self.slots.clear();
        self.slots.resize(points.len(), (Vec2::zeros(), 0));
        for (k, (p, &c)) in points.iter().zip(&self.cell_of).enumerate() {
            let at = self.cursor[c as usize] as usize;
            self.slots[at] = (*p, k as u32);
            self.cursor[c as usize] += 1;
        }
    }

    /// The cells a query of radius `range` reaches on each side of its own.
    #[inline]
    fn reach_of(range: f64, inv_cell: f64) -> usize {
        (range * inv_cell).ceil() as usize
    }

    #[inline(always)]
    fn cell_xy(&self, p: Vec2) -> (usize, usize) {
        // truncation is floor for the non-negative values kept (NaN maps to 0); clamped
        // before the conversion, which then needs no saturation (the grid has < 2^22 cells)
        let x = (p.x - self.origin.x) * self.inv_cell;
        let y = (p.y - self.origin.y) * self.inv_cell;
        (
            x.max(0.0).min(self.max_x) as u32 as usize,
            y.max(0.0).min(self.max_y) as u32 as usize,
        )
    }

    #[inline]
    fn cell_index(&self, p: Vec2) -> usize {
        let (x, y) = self.cell_xy(p);
        y * self.nx + x
    }

    /// The cells of a query around `p`: columns `x0..=x1` of rows `y0..=y1`.
    #[inline(always)]
    fn row_bounds(&self, p: Vec2, range: f64) -> (usize, usize, usize, usize) {
        let (cx, cy) = self.cell_xy(p);
        let reach = if range == self.range {
            self.reach
        } else {
            Self::reach_of(range, self.inv_cell)
        };
        let (x0, x1) = (cx.saturating_sub(reach), (cx + reach).min(self.nx - 1));
        let (y0, y1) = (cy.saturating_sub(reach), (cy + reach).min(self.ny - 1));
        (x0, x1, y0, y1)
    }

    /// Calls `f` with the candidates of each row of cells within `range` of `p` (a
    /// contiguous run of `slots` per row), row by row.
    #[inline]
    fn for_rows(&self, p: Vec2, range: f64, mut f: impl FnMut(&[(Vec2, u32)])) {
        let (x0, x1, y0, y1) = self.row_bounds(p, range);
        let span = x1 + 1 - x0;
        let mut row = y0 * self.nx + x0;
        for _ in y0..=y1 {
            let (a, b) = (self.start[row] as usize, self.start[row + span] as usize);
            f(&self.slots[a..b]);
            row += self.nx;
        }
    }

    /// Calls `f(slot)` for every point within `range` of `p` (‖x_a − x_b‖ ≤ δ), in a fixed
    /// order (cell by cell, then build order).
    #[inline]
    pub fn for_each_within(&self, p: Vec2, range: f64, mut f: impl FnMut(u32)) {
        let r2 = range * range;
        self.for_rows(p, range, |row| {
            for &(q, k) in row {
                if (q - p).norm_squared() <= r2 {
                    f(k);
                }
            }
        });
    }

    /// The candidates of a query around `p`: the first cell, the cells per row and the
    /// rows of the block, and how many points they hold.
    #[inline(always)]
    fn block(&self, p: Vec2, range: f64) -> (usize, usize, usize, usize) {
        let (x0, x1, y0, y1) = self.row_bounds(p, range);
        let (span, nx, start) = (x1 + 1 - x0, self.nx, &self.start[..]);
        let (first, rows) = (y0 * nx + x0, y1 + 1 - y0);
        let mut total = 0;
        for r in 0..rows {
            let c = first + r * nx;
            total += (start[c + span] - start[c]) as usize;
        }
        (first, span, rows, total)
    }

    /// Writes to `dst` (at least as long as the block's points) the slot of every point
    /// of the block within `range` of `p`; returns how many. Branch-free: each candidate
    /// is written and kept only when in range, so the scan does not pay a mispredicted
    /// branch per candidate.
    #[inline(always)]
    fn scan(&self, p: Vec2, range: f64, block: (usize, usize, usize), dst: &mut [u32]) -> usize {
        let (first, span, rows) = block;
        let (px, py, r2) = (p.x, p.y, range * range);
        let start = &self.start[..];
        let mut kept = 0;
        for r in 0..rows {
            let c = first + r * self.nx;
            let row = &self.slots[start[c] as usize..start[c + span] as usize];
            for &(q, k) in row {
                // ‖q − p‖² as nalgebra's norm_squared sums it: x² + y²
                let (dx, dy) = (q.x - px, q.y - py);
                if let Some(d) = dst.get_mut(kept) {
                    *d = k;
                }
                kept += usize::from(dx * dx + dy * dy <= r2);
            }
        }
        kept
    }

    /// Appends to `out` the slot of every point within `range` of `p`, in the order of
    /// [`NeighbourGrid::for_each_within`].
    #[inline]
    pub fn append_within(&self, p: Vec2, range: f64, out: &mut Vec<u32>) {
        let (first, span, rows, total) = self.block(p, range);
        let len = out.len();
        out.resize(len + total, 0);
        let kept = self.scan(p, range, (first, span, rows), &mut out[len..]);
        out.truncate(len + kept);
    }

    /// The slot of every point within `range` of `p`, in the order of
    /// [`NeighbourGrid::for_each_within`], written to the start of `buf` (which only
    /// grows: a buffer kept from query to query is not cleared for each); returns how many.
    #[inline]
    pub fn within(&self, p: Vec2, range: f64, buf: &mut Vec<u32>) -> usize {
        let (first, span, rows, total) = self.block(p, range);
        if buf.len() < total {
            buf.resize(total, 0);
        }
        self.scan(p, range, (first, span, rows), buf)
    }
}

/// The radio's noise and buffer settings for one run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RadioParams {
    /// δ, the one-hop broadcast range (m).
    pub range: f64,
    /// n_buf: the most forager messages a beacon takes in one step (`None`: unlimited).
    pub n_buf: Option<u32>,
    /// σ_ω of the multiplicative weight noise (5.9); 0 = off.
    pub sigma_w: f64,
    /// σ_v of the angular velocity noise (rad, 5.9); 0 = off.
    pub sigma_v: f64,
    /// The tour's K (`controller.legs`; 2: the thesis): how many per-leg fields a beacon
    /// broadcast carries.
    pub legs: usize,
}

/// ω̃ = ω·|μ|, μ ~ N(1, σ_ω²) (5.9).
#[inline]
fn perturb_weight<R: Rng>(w: f64, sigma: f64, rng: &mut R) -> f64 {
    match Normal::new(1.0, sigma) {
        Ok(d) => w * d.sample(rng).abs(),
        Err(_) => w,
    }
}

/// A vector keeps its length; its angle gets + N(0, σ_v²) (5.9).
#[inline]
fn perturb_vector<R: Rng>(v: Vec2, sigma: f64, rng: &mut R) -> Vec2 {
    match Normal::new(0.0, sigma) {
        Ok(d) => {
            let a: f64 = d.sample(rng);
            let (s, c) = a.sin_cos();
            Vec2::new(c * v.x - s * v.y, s * v.x + c * v.y)
        }
        Err(_) => v,
    }
}

impl RadioParams {
    /// Whether either message noise (σ_ω or σ_v) is on.
    pub fn noisy(&self) -> bool {
        self.sigma_w > 0.0 || self.sigma_v > 0.0
    }

    /// The beacon broadcast as it goes on air in `step` from `sender` (perturbed once per
    /// broadcast, so every receiver hears the same values).
    pub fn on_air_beacon<const L: usize>(
        &self,
        seed: u64,
        step: u64,
        sender: u32,
        m: Beacon<L>,
    ) -> Beacon<L> {
        if !self.noisy() {
            return m;
        }
        let mut rng = rng_for(seed, Stream::RadioNoise, step * 2, sender as u64);
        let mut out = m;
        for i in 0..self.legs.min(L) {
            if self.sigma_w > 0.0 {
                out.w[i] = perturb_weight(m.w[i], self.sigma_w, &mut rng);
            }
            if self.sigma_v > 0.0 {
                out.v[i] = perturb_vector(m.v[i], self.sigma_v, &mut rng);
            }
        }
        out
    }

    /// The forager broadcast as it goes on air.
    pub fn on_air_forager(&self, seed: u64, step: u64, sender: u32, m: ForagerMsg) -> ForagerMsg {
        if !self.noisy() {
            return m;
        }
        let mut rng = rng_for(seed, Stream::RadioNoise, step * 2 + 1, sender as u64);
        let mut out = m;
        if self.sigma_w > 0.0 {
            // Δ is [own leg, next leg]; the draws go in leg order (the last leg's next is
            // leg 1), so a two-region run perturbs Δ^{F1} first whatever the state
            let order = if m.state.idx() + 1 >= self.legs {
                [1, 0]
            } else {
                [0, 1]
            };
            for i in order {
                out.delta[i] = perturb_weight(m.delta[i], self.sigma_w, &mut rng);
            }
        }
        if self.sigma_v > 0.0 {
            out.v = perturb_vector(m.v, self.sigma_v, &mut rng);
        }
        out
    }

    /// Apply the listening buffer to what `receiver` heard in `step`: at most n_buf
    /// messages, a uniformly random subset (kept in arrival order) when more arrived.
    /// Returns how many were dropped.
    pub fn limit_buffer<T: Copy>(
        &self,
        seed: u64,
        step: u64,
        receiver: u32,
        heard: &mut Vec<T>,
    ) -> usize {
        let Some(cap) = self.n_buf.map(|c| c as usize) else {
            return 0;
        };
        let n = heard.len();
        if n <= cap {
            return 0;
        }
        let mut rng = rng_for(seed, Stream::RadioBuffer, step, receiver as u64);
        let mut idx: Vec<usize> = (0..n).collect();
        for i in 0..cap {
            let j = rng.random_range(i..n);
            idx.swap(i, j);
        }
        let mut keep = idx[..cap].to_vec();
        keep.sort_unstable();
        let kept: Vec<T> = keep.iter().map(|&i| heard[i]).collect();
        *heard = kept;
        n - cap
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use swarm_controller::BeaconMsg;

    #[test]
    fn grid_finds_exactly_the_points_within_range() {
        use rand::SeedableRng;
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
        let half = Vec2::new(1.5, 1.25);
        let pts: Vec<Vec2> = (0..500)
            .map(|_| Vec2::new(rng.random_range(-1.5..1.5), rng.random_range(-1.25..1.25)))
            .collect();
        let mut g = NeighbourGrid::default();
        g.build(half, 0.4, &pts);
        for p in pts.iter().take(50) {
            let mut got = Vec::new();
            g.for_each_within(*p, 0.4, |k| got.push(k));
            let mut appended = vec![7];
            g.append_within(*p, 0.4, &mut appended);
            assert_eq!(appended[1..], got[..], "append_within keeps the scan order");
            got.sort();
            let want: Vec<u32> = (0..pts.len() as u32)
                .filter(|&k| (pts[k as usize] - p).norm() <= 0.4)
                .collect();
            assert_eq!(got, want);
        }
    }

    #[test]
    fn buffer_keeps_n_buf_messages_reproducibly() {
        let r = RadioParams {
            range: 0.4,
            n_buf: Some(3),
            sigma_w: 0.0,
            sigma_v: 0.0,
            legs: 2,
        };
        let mut a: Vec<u32> = (0..10).collect();
        let mut b = a.clone();
        assert_eq!(r.limit_buffer(1, 5, 2, &mut a), 7);
        r.limit_buffer(1, 5, 2, &mut b);
        assert_eq!(a, b);
        assert_eq!(a.len(), 3);
        assert!(a.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn noise_keeps_vector_length_and_scales_weights_by_abs_normal() {
        let r = RadioParams {
            range: 0.4,
            n_buf: None,
            sigma_w: 0.1,
            sigma_v: 0.5,
            legs: 2,
        };
        let m = BeaconMsg::two([1.0, 2.0], [Vec2::new(0.3, 0.4), Vec2::new(-1.0, 0.0)]);
        let mut mean = 0.0;
        for s in 0..2000 {
            let p = r.on_air_beacon(7, s, 1, m);
            assert!((p.v[0].norm() - 0.5).abs() < 1e-12);
            assert!(p.w[0] >= 0.0);
            mean += p.w[0] / 2000.0;
        }
        // E|μ| ≈ 1 for σ = 0.1; tolerance 3σ/√n ≈ 0.007
        assert!((mean - 1.0).abs() < 0.01, "{mean}");
        let quiet = RadioParams {
            sigma_w: 0.0,
            sigma_v: 0.0,
            ..r
        };
        assert_eq!(quiet.on_air_beacon(7, 0, 1, m), m);
    }
}
