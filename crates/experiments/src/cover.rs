//! `orchestrator cover`: the cover time of the exploring swarm against Theorem 1 (thesis
//! chapter 4).
//!
//! On grid polygons (unit cells; squares a × a and 2 × k strips) it measures, by simulation
//! with seeded generators:
//! * the fixed-step walk of Assumption 2 — a forager with ε = 1 and uniform turns: every
//!   step of length `--step` (cell sides) in a uniformly random direction, walls reflected by
//!   the particle world's mirror law ([`Geometry::particle_move`]);
//! * the simple random walk on the cell graph (the Markov chain of the discrete analogue),
//!   with its exact expectation by dynamic programming for n ≤ 16 cells;
//!
//! and writes, per polygon, n, ρ (the largest cell-to-cell resistance), Theorem 1's bounds
//! 4nρ/r² ≤ E\[T\] ≤ 8nρ ln n / r² and the variance bound 2¹² nρ / r² (with r = the step),
//! the mean, variance and standard error of each walk's cover time, into `cover.csv`,
//! `cover.md` and one figure per family (`cover-FAMILY.svg/png`).

use crate::plot::{self, colour, fmt_tick, pe, Figure, Ticked, FONT};
use anyhow::{bail, Context, Result};
use clap::Args;
use plotters::coord::Shift;
use plotters::prelude::*;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use std::fmt::Write as _;
use std::path::PathBuf;
use swarm_controller::seeding::{derive_seed, Stream, SwarmRng};
use swarm_controller::Vec2;
use swarm_engine::geometry::{Disc, Geometry, Polygon};
use swarm_metrics::cover::{self, GridPolygon, Theorem1};

/// The arguments of `orchestrator cover`.
#[derive(Args, Debug)]
pub struct CoverArgs {
    /// Largest side of the a × a squares (a = 2 … this) and of the 2 × k strips (k = 4 …
    /// 4 × this).
    #[arg(long, default_value_t = 10)]
    pub max_side: u32,
    /// Walks per polygon and walker (each gives one cover time).
    #[arg(long, default_value_t = 2000)]
    pub runs: u32,
    /// Step length of the fixed-step walk, in cell sides (v0·τ / cell side); also the r of
    /// Theorem 1's bounds. Must be in (0, 1].
    #[arg(long, default_value_t = 1.0)]
    pub step: f64,
    /// Seed of every generator (one stream per polygon and walker).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output directory (cover.csv, cover.md, cover-FAMILY.svg/png).
    #[arg(long, default_value = "results/cover")]
    pub out: PathBuf,
}

/// One polygon of the study.
struct Case {
    family: &'static str,
    label: String,
    poly: GridPolygon,
}

/// Sample mean, variance (n − 1) and standard error of the mean.
#[derive(Clone, Copy, Debug)]
struct Moments {
    mean: f64,
    var: f64,
    se: f64,
}

fn moments(x: &[f64]) -> Moments {
    let n = x.len().max(1) as f64;
    let mean = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    Moments {
        mean,
        var,
        se: (var / n).sqrt(),
    }
}

/// The result for one polygon.
struct Row {
    family: &'static str,
    label: String,
    bounds: Theorem1,
    walk: Moments,
    graph: Moments,
    exact: Option<f64>,
    unfinished: u32,
}

/// The particle world's geometry of `g`: the bounding box of the cells as the arena
/// (centred on the origin), every missing cell an obstacle; and the offset from cell
/// coordinates to world coordinates.
fn geometry_of(g: &GridPolygon) -> Result<(Geometry, Vec2)> {
    let ((x0, y0), (x1, y1)) = g.bbox();
    let size = Vec2::new((x1 - x0) as f64, (y1 - y0) as f64);
    let shift = Vec2::new(x0 as f64, y0 as f64) + size * 0.5;
    let mut obstacles = Vec::new();
    for i in x0..x1 {
        for j in y0..y1 {
            if g.cell_of(i as f64 + 0.5, j as f64 + 0.5).is_none() {
                let c = Vec2::new(i as f64, j as f64) - shift;
                let square = vec![
                    c,
                    c + Vec2::new(1.0, 0.0),
                    c + Vec2::new(1.0, 1.0),
                    c + Vec2::new(0.0, 1.0),
                ];
                obstacles.push(Polygon::new(square).map_err(|e| anyhow::anyhow!("{e}"))?);
            }
        }
    }
    let nowhere = Disc {
        centre: Vec2::new(2.0 * size.x + 10.0, 0.0),
        radius: 0.0,
    };
    Ok((Geometry::new(size, obstacles, nowhere, nowhere), shift))
}

/// Cover times of the fixed-step walk with the mirror law, from the centre of cell 0.
fn fixed_step_walks(
    g: &GridPolygon,
    step: f64,
    runs: u32,
    max: u64,
    rng: &mut SwarmRng,
) -> Result<(Vec<f64>, u32)> {
    let (geo, shift) = geometry_of(g)?;
    let (c0x, c0y) = g.cells()[0];
    let start = Vec2::new(c0x as f64 + 0.5, c0y as f64 + 0.5) - shift;
    let mut out = Vec::with_capacity(runs as usize);
    let mut unfinished = 0;
    for _ in 0..runs {
        let mut p = start;
        let t = cover::cover_steps(g, 0, max, || {
            let a = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            p = geo.particle_move(p, Vec2::new(a.cos(), a.sin()) * step).pos;
            let q = p + shift;
            g.cell_of(q.x, q.y)
        });
        match t {
            Some(t) => out.push(t as f64),
            None => unfinished += 1,
        }
    }
    Ok((out, unfinished))
}

fn cases(max_side: u32) -> Vec<Case> {
    let mut v = Vec::new();
    for a in 2..=max_side {
        if let Some(poly) = GridPolygon::rectangle(a, a) {
            v.push(Case {
                family: "square",
                label: format!("{a}x{a}"),
                poly,
            });
        }
    }
    let mut k = 4;
    while k <= 4 * max_side {
        if let Some(poly) = GridPolygon::rectangle(k, 2) {
            v.push(Case {
                family: "strip",
                label: format!("{k}x2"),
                poly,
            });
        }
        k = if k < 8 { k + 2 } else { k * 3 / 2 };
    }
    v
}

/// Measure the cover times of every polygon and write cover.csv, cover.md and the figures.
pub fn run(a: CoverArgs) -> Result<()> {
    if !(a.step > 0.0 && a.step <= 1.0) {
        bail!("--step: must be in (0, 1] cell sides (got {})", a.step);
    }
    if a.runs < 2 {
        bail!(
            "--runs: at least 2 walks are needed for a variance (got {})",
            a.runs
        );
    }
    if !(2..=40).contains(&a.max_side) {
        bail!("--max-side: must be in 2 ..= 40 (got {})", a.max_side);
    }
    let cases = cases(a.max_side);
    let t0 = std::time::Instant::now();
    let rows: Vec<Row> = cases
        .par_iter()
        .enumerate()
        .map(|(k, c)| -> Result<Row> {
            let bounds = c.poly.theorem1(a.step);
            // generous cap: 50 × the upper bound (a walk that does not cover is reported)
            let max = (50.0 * bounds.upper.max(100.0)) as u64;
            let mut rng = SwarmRng::seed_from_u64(derive_seed(
                a.seed,
                Stream::Metrics,
                1 << 40 | k as u64,
                0,
            ));
            let (walk, unfinished) = fixed_step_walks(&c.poly, a.step, a.runs, max, &mut rng)?;
            let mut rng = SwarmRng::seed_from_u64(derive_seed(
                a.seed,
                Stream::Metrics,
                1 << 40 | k as u64,
                1,
            ));
            let graph: Vec<f64> = (0..a.runs)
                .filter_map(|_| cover::graph_walk_cover_steps(&c.poly, 0, max, &mut rng))
                .map(|t| t as f64)
                .collect();
            Ok(Row {
                family: c.family,
                label: c.label.clone(),
                bounds,
                walk: moments(&walk),
                graph: moments(&graph),
                exact: cover::exact_cover_time(&c.poly, 0),
                unfinished: unfinished + a.runs - graph.len() as u32,
            })
        })
        .collect::<Result<_>>()?;
    let wall = t0.elapsed().as_secs_f64();
    std::fs::create_dir_all(&a.out).with_context(|| format!("{}", a.out.display()))?;
    write_tables(&a, &rows, wall)?;
    for family in ["square", "strip"] {
        let fig = CoverFigure {
            title: format!("Cover time vs polygon size ({family}s), against Theorem 1"),
            subtitle: format!(
                "fixed-step walk, step {} cell, mirror law; {} walks per polygon, seed {}",
                a.step, a.runs, a.seed
            ),
            rows: rows.iter().filter(|r| r.family == family).collect(),
        };
        plot::save(&fig, &a.out.join(format!("cover-{family}")))?;
    }
    println!(
        "{} polygons, {} walks each, in {wall:.1} s: {}",
        rows.len(),
        a.runs,
        a.out.display()
    );
    Ok(())
}

fn write_tables(a: &CoverArgs, rows: &[Row], wall: f64) -> Result<()> {
    let mut csv = String::from(
        "family,polygon,n,rho,lower,upper,var_bound,walk_mean,walk_var,walk_se,graph_mean,graph_var,graph_se,graph_exact,unfinished\n",
    );
    let mut md = format!(
        "# Cover time against Theorem 1\n\n`orchestrator cover --max-side {} --runs {} --step {} --seed {}` \
         ({wall:.1} s). Cells of side 1; the walk starts at the centre of cell (0, 0); \
         bounds with r = {} (the step).\n\n\
         | polygon | n | ρ | 4nρ/r² | E[T] walk ± se | 8nρ ln n/r² | T/upper | Var[T] walk | 2¹²nρ/r² | E[T] graph (exact) |\n\
         |---|---|---|---|---|---|---|---|---|---|\n",
        a.max_side, a.runs, a.step, a.seed, a.step
    );
    for r in rows {
        let b = &r.bounds;
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.family,
            r.label,
            b.n,
            b.rho,
            b.lower,
            b.upper,
            b.variance,
            r.walk.mean,
            r.walk.var,
            r.walk.se,
            r.graph.mean,
            r.graph.var,
            r.graph.se,
            r.exact.map(|e| e.to_string()).unwrap_or_default(),
            r.unfinished
        );
        let _ = writeln!(
            md,
            "| {} | {} | {:.3} | {:.0} | {:.0} ± {:.0} | {:.0} | {:.2} | {:.3e} | {:.3e} | {:.1}{} |",
            r.label,
            b.n,
            b.rho,
            b.lower,
            r.walk.mean,
            r.walk.se,
            b.upper,
            r.walk.mean / b.upper,
            r.walk.var,
            b.variance,
            r.graph.mean,
            r.exact.map(|e| format!(" ({e:.1})")).unwrap_or_default()
        );
    }
    std::fs::write(a.out.join("cover.csv"), csv)?;
    std::fs::write(a.out.join("cover.md"), md)?;
    Ok(())
}

/// A named, coloured polyline.
type Series = (&'static str, RGBColor, Vec<(f64, f64)>);

/// Cover time against n on log–log axes: the walks' means (± 2 se) and the two bounds.
struct CoverFigure<'a> {
    title: String,
    subtitle: String,
    rows: Vec<&'a Row>,
}

impl Figure for CoverFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (900, 560)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        root.fill(&WHITE).map_err(pe)?;
        let (top, area) = root.split_vertically(56);
        top.draw_text(
            &self.title,
            &(FONT, 18).into_font().style(FontStyle::Bold).color(&BLACK),
            (12, 6),
        )
        .map_err(pe)?;
        top.draw_text(
            &self.subtitle,
            &(FONT, 13).into_font().color(&BLACK),
            (12, 32),
        )
        .map_err(pe)?;
        let l = |x: f64| x.max(1e-9).log10();
        let xs: Vec<f64> = self.rows.iter().map(|r| r.bounds.n as f64).collect();
        let mut ys: Vec<f64> = Vec::new();
        for r in &self.rows {
            ys.extend([r.bounds.lower, r.bounds.upper, r.walk.mean, r.graph.mean]);
        }
        let (x0, x1) = (l(fold(&xs, f64::min)) - 0.05, l(fold(&xs, f64::max)) + 0.05);
        let (y0, y1) = (l(fold(&ys, f64::min)) - 0.1, l(fold(&ys, f64::max)) + 0.1);
        let ticks = plot::log_ticks;
        let mut chart = ChartBuilder::on(&area)
            .margin(12)
            .margin_right(24)
            .x_label_area_size(50)
            .y_label_area_size(80)
            .build_cartesian_2d(
                Ticked::new(x0, x1, ticks(x0, x1)),
                Ticked::new(y0, y1, ticks(y0, y1)),
            )
            .map_err(pe)?;
        chart
            .configure_mesh()
            .light_line_style(WHITE)
            .bold_line_style(RGBColor(225, 225, 225))
            .x_label_formatter(&|x| fmt_tick(10f64.powf(*x)))
            .y_label_formatter(&|y| fmt_tick(10f64.powf(*y)))
            .x_desc("n (cells)")
            .y_desc("cover time (steps)")
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 15))
            .draw()
            .map_err(pe)?;
        let line = |f: &dyn Fn(&Row) -> f64| -> Vec<(f64, f64)> {
            self.rows
                .iter()
                .map(|r| (l(r.bounds.n as f64), l(f(r))))
                .collect()
        };
        let series: [Series; 4] = [
            ("upper 8nρ ln n / r²", colour(3), line(&|r| r.bounds.upper)),
            ("lower 4nρ / r²", colour(2), line(&|r| r.bounds.lower)),
            ("E[T], fixed-step walk", colour(0), line(&|r| r.walk.mean)),
            (
                "E[T], walk on the cell graph",
                colour(1),
                line(&|r| r.graph.mean),
            ),
        ];
        for (i, (name, col, pts)) in series.into_iter().enumerate() {
            let style = col.stroke_width(2);
            let s = chart
                .draw_series(LineSeries::new(pts.clone(), style))
                .map_err(pe)?;
            s.label(name).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], col.stroke_width(2))
            });
            if i >= 2 {
                chart
                    .draw_series(pts.iter().map(|&p| Circle::new(p, 3, col.filled())))
                    .map_err(pe)?;
            }
        }
        let bars: Vec<(f64, f64, f64)> = self
            .rows
            .iter()
            .map(|r| {
                let (m, s) = (r.walk.mean, 2.0 * r.walk.se);
                (l(r.bounds.n as f64), l(m - s), l(m + s))
            })
            .collect();
        chart
            .draw_series(bars.iter().map(|&(x, a, b)| {
                PathElement::new(vec![(x, a), (x, b)], colour(0).stroke_width(1))
            }))
            .map_err(pe)?;
        let exact: Vec<(f64, f64)> = self
            .rows
            .iter()
            .filter_map(|r| r.exact.map(|e| (l(r.bounds.n as f64), l(e))))
            .collect();
        chart
            .draw_series(
                exact
                    .iter()
                    .map(|&p| Cross::new(p, 6, BLACK.stroke_width(2))),
            )
            .map_err(pe)?
            .label("exact E[T] on the cell graph (DP)")
            .legend(|(x, y)| Cross::new((x + 9, y), 5, BLACK.stroke_width(2)));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.9))
            .border_style(RGBColor(200, 200, 200))
            .label_font((FONT, 13))
            .draw()
            .map_err(pe)?;
        Ok(())
    }
}

fn fold(v: &[f64], f: fn(f64, f64) -> f64) -> f64 {
    v.iter()
        .copied()
        .filter(|x| x.is_finite() && *x > 0.0)
        .reduce(f)
        .unwrap_or(1.0)
}
