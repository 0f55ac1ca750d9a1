//! Figures through `plotters`: box plots, heat maps, time series with quartile bands and bar
//! charts, each drawn once into an SVG and once into a PNG. Text is set in DejaVu Sans from
//! the `dejavu` crate (through plotters' `ab_glyph` feature), so no system font library is
//! needed.
//!
//! Log-scaled axes are drawn on a linear chart of log10(value) with tick labels at 1-2-5
//! steps; categorical axes place category i at x = i.

use crate::stats::{box_stats, fmt_num, quartiles};
use anyhow::{anyhow, Result};
use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint, Ranged};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::{Path, PathBuf};

/// The font family every figure's text is set in (the embedded DejaVu Sans).
pub const FONT: &str = "sans-serif";

/// A linear f64 axis whose tick marks are exactly the given values (plotters' own key-point
/// wrapper has no label formatter for f64 ranges).
#[derive(Clone, Debug)]
pub struct Ticked {
    lo: f64,
    hi: f64,
    ticks: Vec<f64>,
}

impl Ticked {
    /// An axis over [lo, hi] (hi = lo + 1 when not above lo) with tick marks at `ticks`.
    pub fn new(lo: f64, hi: f64, ticks: Vec<f64>) -> Ticked {
        let hi = if hi > lo { hi } else { lo + 1.0 };
        Ticked { lo, hi, ticks }
    }
}

impl Ranged for Ticked {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;
    fn map(&self, v: &f64, limit: (i32, i32)) -> i32 {
        let r = (v - self.lo) / (self.hi - self.lo);
        limit.0 + (r * (limit.1 - limit.0) as f64).round() as i32
    }
    fn key_points<H: KeyPointHint>(&self, hint: H) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            Vec::new()
        } else {
            self.ticks.clone()
        }
    }
    fn range(&self) -> std::ops::Range<f64> {
        self.lo..self.hi
    }
}

/// Register the embedded font (once per process).
pub fn init_fonts() -> Result<()> {
    static ONCE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *ONCE.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular()).is_ok()
            && plotters::style::register_font(FONT, FontStyle::Bold, dejavu::sans::bold()).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(anyhow!("the embedded DejaVu font could not be loaded"))
    }
}

/// A drawing error as anyhow.
pub fn pe<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("drawing: {e}")
}

/// Something that can be drawn on any backend.
pub trait Figure {
    /// Width and height in pixels.
    fn size(&self) -> (u32, u32);
    /// Draw the figure onto `root`.
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>;
}

/// Draw `fig` into `<stem>.svg` and `<stem>.png`; returns both paths.
pub fn save<F: Figure>(fig: &F, stem: &Path) -> Result<Vec<PathBuf>> {
    init_fonts()?;
    if let Some(d) = stem.parent() {
        std::fs::create_dir_all(d)?;
    }
    let svg = stem.with_extension("svg");
    let png = stem.with_extension("png");
    {
        let root = SVGBackend::new(&svg, fig.size()).into_drawing_area();
        fig.draw(&root)?;
        root.present().map_err(pe)?;
    }
    {
        let root = BitMapBackend::new(&png, fig.size()).into_drawing_area();
        fig.draw(&root)?;
        root.present().map_err(pe)?;
    }
    Ok(vec![svg, png])
}

/// Distinguishable colours (Tableau 10).
pub const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// Colour `i` of [`PALETTE`] (cycling).
pub fn colour(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// "Nice" ticks (1-2-5 steps) covering [lo, hi].
pub fn nice_ticks(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite()) || hi <= lo {
        return vec![lo];
    }
    let raw = (hi - lo) / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let k0 = (lo / step - 1e-9).ceil() as i64;
    let mut out = Vec::new();
    let mut k = k0;
    loop {
        let t = k as f64 * step;
        if t > hi + step * 1e-9 {
            break;
        }
        // Round away the binary noise (0.6000000000000001 → 0.6).
        let digits = (-(step.log10().floor()) as i32 + 1).clamp(0, 15);
        let p = 10f64.powi(digits);
        out.push((t * p).round() / p);
        k += 1;
    }
    out
}

/// A tick label: an integer when whole, else up to 3 decimals without trailing zeros.
pub fn fmt_tick(x: f64) -> String {
    if (x - x.round()).abs() < 1e-9 {
        return format!("{:.0}", x.round());
    }
    let s = format!("{x:.3}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// Ticks at 1, 2, 5 × 10^k within [10^lo, 10^hi], as log10 values (thinned to 1, 10, 100 …
/// when the range spans many decades; linear nice ticks when it spans too little).
pub fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let t = log_ticks_125(lo, hi);
    if t.len() >= 3 {
        return t;
    }
    nice_ticks(10f64.powf(lo), 10f64.powf(hi), 5)
        .into_iter()
        .filter(|v| *v > 0.0)
        .map(|v| v.log10())
        .collect()
}

fn log_ticks_125(lo: f64, hi: f64) -> Vec<f64> {
    let mut out = Vec::new();
    let mults: &[f64] = if hi - lo > 3.5 {
        &[1.0]
    } else {
        &[1.0, 2.0, 5.0]
    };
    let mut k = lo.floor() as i32;
    while (k as f64) <= hi {
        for m in mults {
            let v = m.log10() + k as f64;
            if v >= lo - 1e-9 && v <= hi + 1e-9 {
                out.push(v);
            }
        }
        k += 1;
    }
    out
}

/// A value axis: linear or log10.
#[derive(Clone, Copy, Debug)]
pub struct ValueAxis {
    /// Whether the axis is log10-scaled.
    pub log: bool,
    /// Lower end, in chart coordinates (log10 of the value on log axes).
    pub lo: f64,
    /// Upper end, in chart coordinates (log10 of the value on log axes).
    pub hi: f64,
}

impl ValueAxis {
    /// An axis covering `values` (finite ones; non-positive ignored on log axes).
    pub fn covering(values: impl IntoIterator<Item = f64>, log: bool, from_zero: bool) -> Self {
        // (the top keeps room for the legend and the ∞ marks)
        let vals: Vec<f64> = values
            .into_iter()
            .filter(|v| v.is_finite() && (!log || *v > 0.0))
            .collect();
        let (mut lo, mut hi) = vals
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        if !lo.is_finite() {
            (lo, hi) = if log { (1.0, 1000.0) } else { (0.0, 1.0) };
        }
        if log {
            let (l, h) = (lo.log10(), hi.log10());
            let pad = ((h - l) * 0.06).max(0.05);
            ValueAxis {
                log,
                lo: l - pad,
                hi: h + pad * 1.6,
            }
        } else {
            if from_zero && lo > 0.0 {
                lo = 0.0;
            }
            if hi <= lo {
                hi = lo + 1.0;
            }
            let pad = (hi - lo) * 0.06;
            ValueAxis {
                log,
                lo: if from_zero && lo == 0.0 {
                    0.0
                } else {
                    lo - pad
                },
                hi: hi + pad * 1.6,
            }
        }
    }
    /// Chart coordinate of a value (clamped into the axis; ∞ goes to the top).
    pub fn t(&self, v: f64) -> f64 {
        let x = if v == f64::INFINITY {
            self.hi
        } else if self.log {
            if v > 0.0 {
                v.log10()
            } else {
                self.lo
            }
        } else {
            v
        };
        x.clamp(self.lo, self.hi)
    }
    /// Tick positions in chart coordinates (1-2-5 steps).
    pub fn ticks(&self) -> Vec<f64> {
        if self.log {
            log_ticks(self.lo, self.hi)
        } else {
            nice_ticks(self.lo, self.hi, 8)
        }
    }
    /// The tick label of chart coordinate `x` (the value, on log axes 10^x).
    pub fn label(&self, x: f64) -> String {
        if self.log {
            let v = 10f64.powf(x);
            // 3 significant digits, shown without binary noise.
            let mag = 10f64.powf(v.log10().floor() - 2.0);
            fmt_tick((v / mag).round() * mag)
        } else {
            fmt_tick(x)
        }
    }
}

/// How a reference line is drawn.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LineKind {
    /// The lower bound (shortest path over v0): dashed grey.
    LowerBound,
    /// The random swarm's median: dashed red.
    Random,
    /// The reference block's median: dotted blue.
    Reference,
}

impl LineKind {
    /// Dash and gap lengths in pixels.
    fn dash(self) -> (u32, u32) {
        match self {
            LineKind::LowerBound => (8, 5),
            LineKind::Random => (14, 6),
            LineKind::Reference => (3, 4),
        }
    }
    fn colour(self) -> RGBColor {
        match self {
            LineKind::LowerBound => RGBColor(60, 60, 60),
            LineKind::Random => RGBColor(200, 30, 30),
            LineKind::Reference => RGBColor(30, 80, 200),
        }
    }
}

/// How a legend entry is marked.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Mark {
    /// A filled square (box and bar groups).
    Swatch(RGBColor),
    /// A line (time series).
    Line(RGBColor),
    /// A reference line's dash.
    Ref(LineKind),
}

/// Legend entries of a figure.
pub type Legend = Vec<(String, Mark)>;

/// Width in pixels of a legend column (0 when there is nothing to show).
pub fn legend_width(entries: &Legend) -> u32 {
    if entries.is_empty() {
        return 0;
    }
    let chars = entries
        .iter()
        .map(|(l, _)| l.chars().count())
        .max()
        .unwrap_or(0) as u32;
    (chars * 7 + 50).clamp(120, 420)
}

fn label_chars(labels: &[String]) -> u32 {
    labels.iter().map(|l| l.chars().count()).max().unwrap_or(0) as u32
}

/// Split off the legend column on the right and draw the legend into it.
fn with_legend<DB: DrawingBackend>(
    area: DrawingArea<DB, Shift>,
    entries: &Legend,
) -> Result<DrawingArea<DB, Shift>> {
    let lw = legend_width(entries);
    if lw == 0 {
        return Ok(area);
    }
    let (w, _) = area.dim_in_pixel();
    let (main, side) = area.split_horizontally(w.saturating_sub(lw));
    let font = TextStyle::from((FONT, 13).into_font());
    for (i, (label, mark)) in entries.iter().enumerate() {
        let y = 30 + 20 * i as i32;
        let x = 8;
        match *mark {
            Mark::Swatch(c) => side
                .draw(&Rectangle::new(
                    [(x, y - 5), (x + 18, y + 5)],
                    c.mix(0.6).filled(),
                ))
                .map_err(pe)?,
            Mark::Line(c) => side
                .draw(&PathElement::new(
                    vec![(x, y), (x + 18, y)],
                    c.stroke_width(2),
                ))
                .map_err(pe)?,
            Mark::Ref(k) => {
                let (dash, gap) = k.dash();
                let mut x0 = x;
                while x0 < x + 18 {
                    let x1 = (x0 + dash as i32).min(x + 18);
                    side.draw(&PathElement::new(
                        vec![(x0, y), (x1, y)],
                        k.colour().stroke_width(2),
                    ))
                    .map_err(pe)?;
                    x0 = x1 + gap as i32;
                }
            }
        }
        side.draw(&Text::new(label.clone(), (x + 26, y - 8), font.clone()))
            .map_err(pe)?;
    }
    Ok(main)
}

fn ref_legend(lines: &[RefLine]) -> Legend {
    let mut out: Legend = Vec::new();
    for l in lines {
        if l.y.is_finite() && !out.iter().any(|(s, _)| s == &l.label) {
            out.push((l.label.clone(), Mark::Ref(l.kind)));
        }
    }
    out
}

/// A horizontal reference line, over the whole plot or over one category.
#[derive(Clone, Debug)]
pub struct RefLine {
    /// Its legend label.
    pub label: String,
    /// Its value.
    pub y: f64,
    /// How it is drawn.
    pub kind: LineKind,
    /// The category it spans (`None`: the whole plot).
    pub category: Option<usize>,
}

/// Box plots of values per category (x) and group (colour).
pub struct BoxFigure {
    /// The figure's title.
    pub title: String,
    /// A subtitle under it (empty: none).
    pub subtitle: String,
    /// x axis label.
    pub x_label: String,
    /// y axis label.
    pub y_label: String,
    /// The x categories' labels.
    pub categories: Vec<String>,
    /// Group names (one legend entry each; a single unnamed group shows no legend).
    pub groups: Vec<String>,
    /// `data[category][group]`: the values (∞ for runs without trips).
    pub data: Vec<Vec<Vec<f64>>>,
    /// Whether the value axis is log-scaled.
    pub log: bool,
    /// Reference lines.
    pub lines: Vec<RefLine>,
}

fn titled<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    subtitle: &str,
) -> Result<DrawingArea<DB, Shift>> {
    root.fill(&WHITE).map_err(pe)?;
    let a = root
        .titled(title, (FONT, 20).into_font().style(FontStyle::Bold))
        .map_err(pe)?;
    if subtitle.is_empty() {
        Ok(a)
    } else {
        a.titled(
            subtitle,
            (FONT, 14).into_font().color(&RGBColor(70, 70, 70)),
        )
        .map_err(pe)
    }
}

fn with_unit_free(categories: &[String], x: f64) -> String {
    let i = x.round();
    if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < categories.len() {
        categories[i as usize].clone()
    } else {
        String::new()
    }
}

impl BoxFigure {
    fn legend(&self) -> Legend {
        let mut l: Legend = Vec::new();
        if self.groups.len() > 1 {
            for (g, name) in self.groups.iter().enumerate() {
                l.push((name.clone(), Mark::Swatch(colour(g))));
            }
        }
        l.extend(ref_legend(&self.lines));
        l
    }
}

impl Figure for BoxFigure {
    fn size(&self) -> (u32, u32) {
        let n = self.categories.len() * self.groups.len().max(1);
        let by_labels = self.categories.len() as u32 * (label_chars(&self.categories) * 8 + 12);
        (
            (260 + (42 * n as u32).max(by_labels)).clamp(560, 1600) + legend_width(&self.legend()),
            520,
        )
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let area = titled(root, &self.title, &self.subtitle)?;
        let area = with_legend(area, &self.legend())?;
        let nc = self.categories.len().max(1);
        let ng = self.groups.len().max(1);
        let stats: Vec<Vec<_>> = self
            .data
            .iter()
            .map(|gs| gs.iter().map(|v| box_stats(v)).collect())
            .collect();
        let mut span: Vec<f64> = Vec::new();
        for b in stats.iter().flatten().flatten() {
            span.extend([b.q1, b.median, b.q3, b.whisker_lo, b.whisker_hi]);
            span.extend(b.outliers.iter().copied());
        }
        span.extend(self.lines.iter().map(|l| l.y));
        let ax = ValueAxis::covering(span, self.log, !self.log);
        let xs: Vec<f64> = (0..nc).map(|i| i as f64).collect();
        let mut chart = ChartBuilder::on(&area)
            .margin(12)
            .margin_right(20)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d(
                Ticked::new(-0.5, nc as f64 - 0.5, xs),
                Ticked::new(ax.lo, ax.hi, ax.ticks()),
            )
            .map_err(pe)?;
        let cats = self.categories.clone();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .light_line_style(WHITE)
            .bold_line_style(RGBColor(225, 225, 225))
            .x_label_formatter(&|x| with_unit_free(&cats, *x))
            .y_label_formatter(&|y| ax.label(*y))
            .x_desc(self.x_label.as_str())
            .y_desc(self.y_label.as_str())
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 15))
            .draw()
            .map_err(pe)?;
        for g in 0..ng {
            draw_box_group(&mut chart, &stats, g, ng, &ax)?;
        }
        draw_ref_lines(&mut chart, &self.lines, &ax, nc)?;
        Ok(())
    }
}

/// The boxes, whiskers, outliers and `k×∞` marks of group `g` of `ng` (`stats[c][g]`).
fn draw_box_group<DB: DrawingBackend>(
    chart: &mut CatChart<'_, DB>,
    stats: &[Vec<Option<crate::stats::BoxStats>>],
    g: usize,
    ng: usize,
    ax: &ValueAxis,
) -> Result<()> {
    let slot = 0.8 / ng as f64;
    let hw = slot * 0.38;
    let top = ax.hi - (ax.hi - ax.lo) * 0.06;
    let col = if ng == 1 { colour(0) } else { colour(g) };
    let mut rects = Vec::new();
    let mut paths = Vec::new();
    let mut meds = Vec::new();
    let mut dots = Vec::new();
    let mut infs = Vec::new();
    for (c, row) in stats.iter().enumerate() {
        let Some(Some(b)) = row.get(g) else { continue };
        let x = c as f64 + (g as f64 - (ng as f64 - 1.0) / 2.0) * slot;
        rects.push(Rectangle::new(
            [(x - hw, ax.t(b.q1)), (x + hw, ax.t(b.q3))],
            col.mix(0.35).filled(),
        ));
        rects.push(Rectangle::new(
            [(x - hw, ax.t(b.q1)), (x + hw, ax.t(b.q3))],
            col.stroke_width(1),
        ));
        meds.push(PathElement::new(
            vec![(x - hw, ax.t(b.median)), (x + hw, ax.t(b.median))],
            BLACK.stroke_width(2),
        ));
        if b.whisker_lo.is_finite() {
            paths.push(PathElement::new(
                vec![(x, ax.t(b.q1)), (x, ax.t(b.whisker_lo))],
                col.stroke_width(1),
            ));
            paths.push(PathElement::new(
                vec![
                    (x - hw / 2.0, ax.t(b.whisker_lo)),
                    (x + hw / 2.0, ax.t(b.whisker_lo)),
                ],
                col.stroke_width(1),
            ));
        }
        if b.whisker_hi.is_finite() && b.q3.is_finite() {
            paths.push(PathElement::new(
                vec![(x, ax.t(b.q3)), (x, ax.t(b.whisker_hi))],
                col.stroke_width(1),
            ));
            paths.push(PathElement::new(
                vec![
                    (x - hw / 2.0, ax.t(b.whisker_hi)),
                    (x + hw / 2.0, ax.t(b.whisker_hi)),
                ],
                col.stroke_width(1),
            ));
        }
        for &o in &b.outliers {
            dots.push(Circle::new((x, ax.t(o)), 2, col.stroke_width(1)));
        }
        if b.infinite > 0 {
            infs.push((x, b.infinite));
        }
    }
    chart.draw_series(rects).map_err(pe)?;
    chart.draw_series(paths).map_err(pe)?;
    chart.draw_series(meds).map_err(pe)?;
    chart.draw_series(dots).map_err(pe)?;
    let style = TextStyle::from((FONT, 12).into_font())
        .pos(Pos::new(HPos::Center, VPos::Bottom))
        .color(&col);
    for (x, k) in infs {
        chart
            .draw_series(std::iter::once(TriangleMarker::new(
                (x, top),
                5,
                col.filled(),
            )))
            .map_err(pe)?;
        chart
            .draw_series(std::iter::once(Text::new(
                format!("{k}×∞"),
                (x, top + (ax.hi - ax.lo) * 0.02),
                style.clone(),
            )))
            .map_err(pe)?;
    }
    Ok(())
}

type CatChart<'a, DB> = ChartContext<'a, DB, Cartesian2d<Ticked, Ticked>>;

fn draw_ref_lines<DB: DrawingBackend>(
    chart: &mut CatChart<'_, DB>,
    lines: &[RefLine],
    ax: &ValueAxis,
    nc: usize,
) -> Result<()> {
    for l in lines {
        if !l.y.is_finite() || (ax.log && l.y <= 0.0) {
            continue;
        }
        let y = ax.t(l.y);
        let (x0, x1) = match l.category {
            Some(c) => (c as f64 - 0.45, c as f64 + 0.45),
            None => (-0.5, nc as f64 - 0.5),
        };
        let col = l.kind.colour();
        let style = col.stroke_width(2);
        let pts = vec![(x0, y), (x1, y)];
        let (dash, gap) = l.kind.dash();
        chart
            .draw_series(DashedLineSeries::new(pts, dash, gap, style))
            .map_err(pe)?;
    }
    Ok(())
}

/// A heat map of one value per cell (medians), with the value printed in each cell.
pub struct HeatFigure {
    /// The figure's title.
    pub title: String,
    /// A subtitle under it (empty: none).
    pub subtitle: String,
    /// x axis label.
    pub x_label: String,
    /// y axis label.
    pub y_label: String,
    /// The x categories' labels.
    pub x_categories: Vec<String>,
    /// The y categories' labels.
    pub y_categories: Vec<String>,
    /// `values[x][y]` (None: no run; ∞: median run made no trip).
    pub values: Vec<Vec<Option<f64>>>,
    /// Whether the colour scale is log-scaled.
    pub log: bool,
    /// Caption of the colour bar.
    pub value_label: String,
}

impl Figure for HeatFigure {
    fn size(&self) -> (u32, u32) {
        let nx = self.x_categories.len() as u32;
        let ny = self.y_categories.len() as u32;
        ((300 + 90 * nx).max(620), (220 + 62 * ny).max(460))
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let area = titled(root, &self.title, &self.subtitle)?;
        let (w, _) = area.dim_in_pixel();
        let (main, bar) = area.split_horizontally(w.saturating_sub(120));
        let nx = self.x_categories.len().max(1);
        let ny = self.y_categories.len().max(1);
        let vals: Vec<f64> = self
            .values
            .iter()
            .flatten()
            .flatten()
            .copied()
            .filter(|v| v.is_finite() && (!self.log || *v > 0.0))
            .collect();
        let tr = |v: f64| if self.log { v.log10() } else { v };
        let (mut lo, mut hi) = vals
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |a, &v| {
                (a.0.min(tr(v)), a.1.max(tr(v)))
            });
        if !lo.is_finite() {
            (lo, hi) = (0.0, 1.0);
        }
        if hi - lo < 1e-9 {
            hi = lo + 1e-3;
        }
        let xs: Vec<f64> = (0..nx).map(|i| i as f64).collect();
        let ys: Vec<f64> = (0..ny).map(|i| i as f64).collect();
        let mut chart = ChartBuilder::on(&main)
            .margin(12)
            .x_label_area_size(50)
            .y_label_area_size(80)
            .build_cartesian_2d(
                Ticked::new(-0.5, nx as f64 - 0.5, xs),
                Ticked::new(-0.5, ny as f64 - 0.5, ys),
            )
            .map_err(pe)?;
        let xc = self.x_categories.clone();
        let yc = self.y_categories.clone();
        chart
            .configure_mesh()
            .disable_mesh()
            .x_label_formatter(&|x| with_unit_free(&xc, *x))
            .y_label_formatter(&|y| with_unit_free(&yc, *y))
            .x_desc(self.x_label.as_str())
            .y_desc(self.y_label.as_str())
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 15))
            .draw()
            .map_err(pe)?;
        let norm = |v: f64| ((tr(v) - lo) / (hi - lo)).clamp(0.0, 1.0);
        for (x, col) in self.values.iter().enumerate() {
            for (y, v) in col.iter().enumerate() {
                let (fill, text, dark): (RGBColor, String, bool) = match v {
                    None => (RGBColor(255, 255, 255), "–".into(), false),
                    Some(v) if !v.is_finite() => (RGBColor(200, 200, 200), "∞".into(), false),
                    Some(v) => {
                        let h = norm(*v);
                        (ViridisRGB::get_color(h), fmt_num(*v), h < 0.6)
                    }
                };
                let (x, y) = (x as f64, y as f64);
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(x - 0.5, y - 0.5), (x + 0.5, y + 0.5)],
                        fill.filled(),
                    )))
                    .map_err(pe)?;
                let tc = if dark { WHITE } else { BLACK };
                let style = TextStyle::from((FONT, 14).into_font())
                    .pos(Pos::new(HPos::Center, VPos::Center))
                    .color(&tc);
                chart
                    .draw_series(std::iter::once(Text::new(text, (x, y), style)))
                    .map_err(pe)?;
            }
        }
        // Colour bar.
        let ax = ValueAxis {
            log: self.log,
            lo,
            hi,
        };
        let mut cb = ChartBuilder::on(&bar)
            .margin_top(12)
            .margin_bottom(62)
            .margin_right(8)
            .y_label_area_size(60)
            .caption(self.value_label.as_str(), (FONT, 13))
            .build_cartesian_2d(
                Ticked::new(0.0, 1.0, vec![]),
                Ticked::new(lo, hi, ax.ticks()),
            )
            .map_err(pe)?;
        cb.configure_mesh()
            .disable_mesh()
            .disable_x_axis()
            .y_label_formatter(&|y| ax.label(*y))
            .label_style((FONT, 12))
            .draw()
            .map_err(pe)?;
        let steps = 60;
        cb.draw_series((0..steps).map(|i| {
            let a = lo + (hi - lo) * i as f64 / steps as f64;
            let b = lo + (hi - lo) * (i + 1) as f64 / steps as f64;
            Rectangle::new(
                [(0.0, a), (1.0, b)],
                ViridisRGB::get_color((i as f64 + 0.5) / steps as f64).filled(),
            )
        }))
        .map_err(pe)?;
        Ok(())
    }
}

/// (time, [q1, median, q3]).
type TimedQuartiles = (f64, [f64; 3]);

/// Time series: median line and quartile band per series.
pub struct BandFigure {
    /// The figure's title.
    pub title: String,
    /// A subtitle under it (empty: none).
    pub subtitle: String,
    /// x axis label.
    pub x_label: String,
    /// y axis label.
    pub y_label: String,
    /// (label, times, per time: the values over runs).
    pub series: Vec<(String, Vec<f64>, Vec<Vec<f64>>)>,
}

impl BandFigure {
    fn legend(&self) -> Legend {
        self.series
            .iter()
            .enumerate()
            .map(|(i, (l, _, _))| (l.clone(), Mark::Line(colour(i))))
            .collect()
    }
}

impl Figure for BandFigure {
    fn size(&self) -> (u32, u32) {
        (760 + legend_width(&self.legend()), 520)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let area = titled(root, &self.title, &self.subtitle)?;
        let area = with_legend(area, &self.legend())?;
        let mut qs: Vec<(String, Vec<TimedQuartiles>)> = Vec::new();
        let mut tmax: f64 = 1.0;
        let mut ymax: f64 = 0.0;
        for (label, ts, vals) in &self.series {
            let pts: Vec<(f64, [f64; 3])> = ts
                .iter()
                .zip(vals)
                .filter_map(|(t, v)| quartiles(v).map(|q| (*t, q)))
                .filter(|(_, q)| q.iter().all(|x| x.is_finite()))
                .collect();
            for (t, q) in &pts {
                tmax = tmax.max(*t);
                ymax = ymax.max(q[2]);
            }
            qs.push((label.clone(), pts));
        }
        let yhi = (ymax * 1.1).max(0.1);
        let mut chart = ChartBuilder::on(&area)
            .margin(12)
            .margin_right(20)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d(
                Ticked::new(0.0, tmax, nice_ticks(0.0, tmax, 10)),
                Ticked::new(0.0, yhi, nice_ticks(0.0, yhi, 8)),
            )
            .map_err(pe)?;
        chart
            .configure_mesh()
            .light_line_style(WHITE)
            .bold_line_style(RGBColor(225, 225, 225))
            .x_label_formatter(&|x| fmt_tick(*x))
            .y_label_formatter(&|y| fmt_tick(*y))
            .x_desc(self.x_label.as_str())
            .y_desc(self.y_label.as_str())
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 15))
            .draw()
            .map_err(pe)?;
        for (i, (_, pts)) in qs.iter().enumerate() {
            if pts.is_empty() {
                continue;
            }
            let col = colour(i);
            let mut poly: Vec<(f64, f64)> = pts.iter().map(|(t, q)| (*t, q[0])).collect();
            poly.extend(pts.iter().rev().map(|(t, q)| (*t, q[2])));
            chart
                .draw_series(std::iter::once(Polygon::new(poly, col.mix(0.18).filled())))
                .map_err(pe)?;
            chart
                .draw_series(LineSeries::new(
                    pts.iter().map(|(t, q)| (*t, q[1])),
                    col.stroke_width(2),
                ))
                .map_err(pe)?;
        }
        Ok(())
    }
}

/// Bars of medians with quartile error bars per category and group.
pub struct BarFigure {
    /// The figure's title.
    pub title: String,
    /// A subtitle under it (empty: none).
    pub subtitle: String,
    /// x axis label.
    pub x_label: String,
    /// y axis label.
    pub y_label: String,
    /// The x categories' labels.
    pub categories: Vec<String>,
    /// Group names (one colour and legend entry each).
    pub groups: Vec<String>,
    /// `data[category][group]`: the values over runs.
    pub data: Vec<Vec<Vec<f64>>>,
    /// Reference lines.
    pub lines: Vec<RefLine>,
}

impl BarFigure {
    fn legend(&self) -> Legend {
        let mut l: Legend = self
            .groups
            .iter()
            .enumerate()
            .map(|(g, n)| (n.clone(), Mark::Swatch(colour(g))))
            .collect();
        l.extend(ref_legend(&self.lines));
        l
    }
}

impl Figure for BarFigure {
    fn size(&self) -> (u32, u32) {
        let n = self.categories.len() * self.groups.len().max(1);
        let by_labels = self.categories.len() as u32 * (label_chars(&self.categories) * 8 + 12);
        (
            (260 + (40 * n as u32).max(by_labels)).clamp(560, 1600) + legend_width(&self.legend()),
            520,
        )
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let area = titled(root, &self.title, &self.subtitle)?;
        let area = with_legend(area, &self.legend())?;
        let nc = self.categories.len().max(1);
        let ng = self.groups.len().max(1);
        let q: Vec<Vec<Option<[f64; 3]>>> = self
            .data
            .iter()
            .map(|gs| gs.iter().map(|v| quartiles(v)).collect())
            .collect();
        let mut span: Vec<f64> = q.iter().flatten().flatten().flat_map(|x| *x).collect();
        span.extend(self.lines.iter().map(|l| l.y));
        let ax = ValueAxis::covering(span, false, true);
        let xs: Vec<f64> = (0..nc).map(|i| i as f64).collect();
        let mut chart = ChartBuilder::on(&area)
            .margin(12)
            .margin_right(20)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d(
                Ticked::new(-0.5, nc as f64 - 0.5, xs),
                Ticked::new(ax.lo, ax.hi, ax.ticks()),
            )
            .map_err(pe)?;
        let cats = self.categories.clone();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .light_line_style(WHITE)
            .bold_line_style(RGBColor(225, 225, 225))
            .x_label_formatter(&|x| with_unit_free(&cats, *x))
            .y_label_formatter(&|y| ax.label(*y))
            .x_desc(self.x_label.as_str())
            .y_desc(self.y_label.as_str())
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 15))
            .draw()
            .map_err(pe)?;
        let slot = 0.8 / ng as f64;
        let hw = slot * 0.42;
        for g in 0..ng {
            let col = colour(g);
            let mut bars = Vec::new();
            let mut errs = Vec::new();
            let mut infs = Vec::new();
            for (c, row) in q.iter().enumerate() {
                let Some(Some(qq)) = row.get(g) else { continue };
                let x = c as f64 + (g as f64 - (ng as f64 - 1.0) / 2.0) * slot;
                let n_inf = self.data[c][g].iter().filter(|v| v.is_infinite()).count();
                if n_inf > 0 {
                    infs.push((x, n_inf));
                }
                if !qq[1].is_finite() {
                    // The median run never made n consecutive trips: an open bar to the top.
                    bars.push(Rectangle::new(
                        [(x - hw, ax.t(0.0)), (x + hw, ax.hi)],
                        col.stroke_width(1),
                    ));
                    continue;
                }
                let qq = [qq[0], qq[1], if qq[2].is_finite() { qq[2] } else { ax.hi }];
                bars.push(Rectangle::new(
                    [(x - hw, ax.t(0.0)), (x + hw, ax.t(qq[1]))],
                    col.mix(0.75).filled(),
                ));
                errs.push(PathElement::new(
                    vec![(x, ax.t(qq[0])), (x, ax.t(qq[2]))],
                    BLACK.stroke_width(1),
                ));
                for v in [qq[0], qq[2]] {
                    errs.push(PathElement::new(
                        vec![(x - hw / 3.0, ax.t(v)), (x + hw / 3.0, ax.t(v))],
                        BLACK.stroke_width(1),
                    ));
                }
            }
            chart.draw_series(bars).map_err(pe)?;
            chart.draw_series(errs).map_err(pe)?;
            let style = TextStyle::from((FONT, 12).into_font())
                .pos(Pos::new(HPos::Center, VPos::Bottom))
                .color(&col);
            let top = ax.hi - (ax.hi - ax.lo) * 0.015;
            chart
                .draw_series(
                    infs.into_iter()
                        .map(|(x, k)| Text::new(format!("{k}×∞"), (x, top), style.clone())),
                )
                .map_err(pe)?;
        }
        draw_ref_lines(&mut chart, &self.lines, &ax, nc)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_nice() {
        assert_eq!(nice_ticks(0.0, 1.0, 5), vec![0.0, 0.2, 0.4, 0.6, 0.8, 1.0]);
        assert_eq!(nice_ticks(3.0, 420.0, 8), vec![100.0, 200.0, 300.0, 400.0]);
        let t = log_ticks(0.5, 2.5);
        let v: Vec<i64> = t.iter().map(|x| 10f64.powf(*x).round() as i64).collect();
        assert_eq!(v, vec![5, 10, 20, 50, 100, 200]);
    }
}
