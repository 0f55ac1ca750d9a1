//! Which colliders an IR ray can reach: a uniform grid over the arena whose cells list the
//! static colliders (walls, obstacle pieces) near them, built once, and each tick's robots
//! sorted into the same cells. A robot's eight rays start on its body and reach at most
//! `reach` from its centre, so they can only meet the static colliders listed in its own
//! cell and the robots of the 3×3 cells around it: a superset of what they hit, each ray
//! keeps its nearest hit, and the readings are those of a whole-scene query.

use rapier2d::prelude::ColliderHandle;
use swarm_controller::Vec2;

/// The most cells of the grid (cells grow for a huge arena).
const MAX_CELLS: usize = 1 << 22;

/// The static part of the grid: its cells and the static colliders near each.
#[derive(Clone, Debug)]
pub(super) struct IrGrid {
    origin: Vec2,
    cell: f64,
    nx: usize,
    ny: usize,
    /// Cell c lists `statics[start[c]..start[c + 1]]`.
    start: Vec<u32>,
    statics: Vec<ColliderHandle>,
}

/// A tick's robots sorted into the grid's cells: cell c holds robots
/// `robots[start[c]..start[c + 1]]` (robot indices, ascending).
#[derive(Clone, Debug, Default)]
pub(super) struct RobotCells {
    start: Vec<u32>,
    robots: Vec<u32>,
}

impl IrGrid {
    /// A grid over an arena of half extents `half` for rays reaching `reach` from a robot's
    /// centre, robots of radius `radius`; `statics` are the static colliders with their
    /// bounding boxes (lower and upper corners).
    pub(super) fn new(
        half: Vec2,
        reach: f64,
        radius: f64,
        statics: &[(ColliderHandle, Vec2, Vec2)],
    ) -> IrGrid {
        // a robot whose rays can meet another robot is at most reach + radius from it; the
        // slack covers the rounding of the cell arithmetic
        let mut cell = (reach + radius) * 1.001 + 1e-6;
        let (mut nx, mut ny);
        loop {
            nx = (2.0 * half.x / cell).ceil() as usize + 5;
            ny = (2.0 * half.y / cell).ceil() as usize + 5;
            if nx.saturating_mul(ny) <= MAX_CELLS {
                break;
            }
            cell *= 2.0;
        }
        let origin = -half - Vec2::new(2.0 * cell, 2.0 * cell);
        let mut g = IrGrid {
            origin,
            cell,
            nx,
            ny,
            start: Vec::new(),
            statics: Vec::new(),
        };
        let mut lists: Vec<Vec<ColliderHandle>> = vec![Vec::new(); nx * ny];
        let pad = Vec2::new(reach, reach) * 1.001;
        for &(h, lo, hi) in statics {
            let (x0, y0) = g.cell_xy(lo - pad);
            let (x1, y1) = g.cell_xy(hi + pad);
            for y in y0..=y1 {
                for x in x0..=x1 {
                    lists[y * nx + x].push(h);
                }
            }
        }
        g.start.push(0);
        for l in &lists {
            g.statics.extend_from_slice(l);
            g.start.push(g.statics.len() as u32);
        }
        g
    }

    /// The cell of `p`, clamped to the grid (NaN maps to 0).
    #[inline]
    fn cell_xy(&self, p: Vec2) -> (usize, usize) {
        let x = ((p.x - self.origin.x) / self.cell).max(0.0);
        let y = ((p.y - self.origin.y) / self.cell).max(0.0);
        ((x as usize).min(self.nx - 1), (y as usize).min(self.ny - 1))
    }

    /// The static colliders a ray from a robot centred at `p` can reach.
    #[inline]
    pub(super) fn statics_near(&self, p: Vec2) -> &[ColliderHandle] {
        let (x, y) = self.cell_xy(p);
        let c = y * self.nx + x;
        &self.statics[self.start[c] as usize..self.start[c + 1] as usize]
    }

    /// Sort the robots centred at `pos` into the cells (`out`'s buffers are reused).
    pub(super) fn sort_robots(&self, pos: &[Vec2], out: &mut RobotCells) {
        let cells = self.nx * self.ny;
        out.start.clear();
        out.start.resize(cells + 1, 0);
        let cell_of: Vec<u32> = pos
            .iter()
            .map(|&p| {
                let (x, y) = self.cell_xy(p);
                (y * self.nx + x) as u32
            })
            .collect();
        for &c in &cell_of {
            out.start[c as usize + 1] += 1;
        }
        for c in 0..cells {
            out.start[c + 1] += out.start[c];
        }
        let mut cursor = out.start[..cells].to_vec();
        out.robots.clear();
        out.robots.resize(pos.len(), 0);
        for (i, &c) in cell_of.iter().enumerate() {
            out.robots[cursor[c as usize] as usize] = i as u32;
            cursor[c as usize] += 1;
        }
    }

    /// Every robot of the 3×3 cells around `p` (the robots a ray from a robot centred at
    /// `p` can reach, and some more).
    #[inline]
    pub(super) fn robots_near<'a>(
        &'a self,
        cells: &'a RobotCells,
        p: Vec2,
    ) -> impl Iterator<Item = usize> + 'a {
        let (cx, cy) = self.cell_xy(p);
        let (x0, x1) = (cx.saturating_sub(1), (cx + 1).min(self.nx - 1));
        let rows = cy.saturating_sub(1)..=(cy + 1).min(self.ny - 1);
        rows.flat_map(move |y| {
            let row = y * self.nx;
            let (a, b) = (cells.start[row + x0], cells.start[row + x1 + 1]);
            cells.robots[a as usize..b as usize]
                .iter()
                .map(|&j| j as usize)
        })
    }
}
