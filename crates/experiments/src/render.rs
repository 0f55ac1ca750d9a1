//! `orchestrator render RUN`: draw a trace like the thesis's Figure 5.1 — beacons as black
//! dots sized by their summed weights ω^{F1} + ω^{F2} with their two guiding velocities as
//! arrows (black: v^{F1}, which F2 foragers follow to the nest; blue: v^{F2}, which F1
//! foragers follow to the food), foragers coloured by state (green F1, yellow F2), nest
//! (red) and food (green) regions, obstacles — as one PNG at a chosen time and/or a GIF of
//! the whole run.
//!
//! Reads `trace.csv` (`time_s,agent,state,x,y,heading,w_f1,w_f2,v_f1x,v_f1y,v_f2x,v_f2y`,
//! written by `sim --out DIR --trace-every K` or kept by a sweep) and the run's
//! `config.toml` beside it.

use crate::plot::{init_fonts, pe, FONT};
use anyhow::{bail, Context, Result};
use clap::Args;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use swarm_engine::config::Config;
use swarm_engine::dynamics::GeometryReplay;
use swarm_engine::geometry::Geometry;
use swarm_engine::trace::Record;

/// The arguments of `orchestrator render`.
#[derive(Args, Debug)]
pub struct RenderArgs {
    /// A run directory holding trace.csv and config.toml (`sim --out DIR --trace-every K`,
    /// or a sweep's kept run under results/STUDY/runs/), or a trace CSV file.
    pub run: PathBuf,
    /// The run's configuration (default: config.toml beside the trace).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Draw the snapshot nearest to this time (s, within the run) as a PNG. Without --time
    /// and --gif: the last snapshot.
    #[arg(long, value_name = "SECONDS")]
    pub time: Option<f64>,
    /// Draw the whole run as an animated GIF.
    #[arg(long)]
    pub gif: bool,
    /// Where the PNG goes (default: RUN_DIR/frame-Ts.png).
    #[arg(long, value_name = "FILE")]
    pub png_out: Option<PathBuf>,
    /// Where the GIF goes (default: RUN_DIR/run.gif).
    #[arg(long, value_name = "FILE")]
    pub gif_out: Option<PathBuf>,
    /// Image width in pixels, 200 to 8192 (the height follows the arena's aspect ratio and
    /// must stay within 8192).
    #[arg(long, value_name = "PX", default_value_t = 800)]
    pub width: u32,
    /// GIF frames per second, 1 to 100.
    #[arg(long, value_name = "N", default_value_t = 10)]
    pub fps: u32,
    /// GIF: draw every K-th snapshot of the trace only (K >= 1; at most 5000 frames and
    /// 4 × 10⁹ pixels in all).
    #[arg(long, value_name = "K", default_value_t = 1)]
    pub frame_every: usize,
    /// Draw every beacon's radio range δ as a faint circle.
    #[arg(long)]
    pub ranges: bool,
}

/// A snapshot: its time and agents (one trace row each).
pub type Frame = (f64, Vec<Record>);

/// Read a trace CSV into snapshots, in time order (each row checked against `cfg`).
pub fn read_trace(path: &Path, cfg: &Config) -> Result<Vec<Frame>> {
    let mut frames: Vec<Frame> = Vec::new();
    swarm_engine::trace::for_each_record(path, cfg, |a| match frames.last_mut() {
        Some((t, v)) if (*t - a.time_s).abs() < 1e-9 => v.push(a),
        _ => frames.push((a.time_s, vec![a])),
    })?;
    Ok(frames)
}

fn disc(c: [f64; 2], r: f64) -> Vec<(f64, f64)> {
    (0..64)
        .map(|i| {
            let a = i as f64 / 64.0 * std::f64::consts::TAU;
            (c[0] + r * a.cos(), c[1] + r * a.sin())
        })
        .collect()
}

const F1_COLOUR: RGBColor = RGBColor(40, 170, 40);
const F2_COLOUR: RGBColor = RGBColor(235, 185, 0);
const V1_COLOUR: RGBColor = RGBColor(0, 0, 0);
const V2_COLOUR: RGBColor = RGBColor(30, 90, 230);
/// Tours (`world.waypoints`): the foragers of legs 3 and 4 and the regions R_2, R_3.
const F3_COLOUR: RGBColor = RGBColor(0, 160, 170);
const F4_COLOUR: RGBColor = RGBColor(140, 90, 40);

/// A forager's colour by its state in trace.csv (F1, F2, F3, F4).
fn forager_colour(state: &str) -> RGBColor {
    match state {
        "F2" => F2_COLOUR,
        "F3" => F3_COLOUR,
        "F4" => F4_COLOUR,
        _ => F1_COLOUR,
    }
}

/// Image size for an arena.
pub fn frame_size(cfg: &Config, width: u32) -> (u32, u32) {
    let [w, h] = cfg.world.size;
    let plot_w = width.saturating_sub(70) as f64;
    let height = ((plot_w * h / w) as u32).saturating_add(110);
    (width, height)
}

/// The title of a snapshot at `t` s with `beacons` beacons (`count`: the agents in a state).
fn frame_title(legs: usize, t: f64, beacons: usize, count: impl Fn(&str) -> usize) -> String {
    if legs > 2 {
        // a tour: leg j heads for R_j (R_K = the nest S)
        let mut t = format!(
            "t = {} s   ·   {} beacons",
            crate::plot::fmt_tick(t),
            beacons
        );
        for j in 1..=legs {
            let to = match j {
                1 => "T".to_string(),
                j if j == legs => "S".to_string(),
                j => format!("R{j}"),
            };
            t.push_str(&format!(
                "   ·   {} F{j} (to {to})",
                count(&format!("F{j}"))
            ));
        }
        t
    } else {
        format!(
            "t = {} s   ·   {} beacons   ·   {} F1 (to food)   ·   {} F2 (to nest)",
            crate::plot::fmt_tick(t),
            beacons,
            count("F1"),
            count("F2")
        )
    }
}

type ArenaChart<'a, DB> = ChartContext<
    'a,
    DB,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// The nest, food and waypoint regions: discs with their names.
fn draw_regions<DB: DrawingBackend>(
    chart: &mut ArenaChart<'_, DB>,
    geo: &Geometry,
    legs: usize,
) -> Result<()> {
    let food_name = if legs > 2 { "food T = R1" } else { "food T" };
    let mut regions = vec![
        (&geo.nest, RGBColor(220, 40, 40), "nest S".to_string()),
        (&geo.food, RGBColor(40, 170, 40), food_name.to_string()),
    ];
    for (i, d) in geo.waypoints.iter().enumerate() {
        let col = [F2_COLOUR, F3_COLOUR][i.min(1)];
        regions.push((d, col, format!("R{}", i + 2)));
    }
    for (d, col, name) in regions {
        let (c, r) = ([d.centre.x, d.centre.y], d.radius);
        chart
            .draw_series(std::iter::once(Polygon::new(
                disc(c, r),
                col.mix(0.25).filled(),
            )))
            .map_err(pe)?;
        chart
            .draw_series(std::iter::once(PathElement::new(
                {
                    let mut p = disc(c, r);
                    p.push(p[0]);
                    p
                },
                col.stroke_width(2),
            )))
            .map_err(pe)?;
        chart
            .draw_series(std::iter::once(Text::new(
                name.clone(),
                (c[0] - r, c[1] + r * 1.15),
                (FONT, 12).into_font().color(&col),
            )))
            .map_err(pe)?;
    }
    Ok(())
}

/// The beacons' guiding velocities as arrows, the longest `arrow_len` long.
fn draw_velocities<DB: DrawingBackend>(
    chart: &mut ArenaChart<'_, DB>,
    beacons: &[&Record],
    arrow_len: f64,
) -> Result<()> {
    let vmax = beacons
        .iter()
        .flat_map(|b| [b.v_f1x.hypot(b.v_f1y), b.v_f2x.hypot(b.v_f2y)])
        .fold(0.0f64, f64::max);
    if vmax > 0.0 {
        for (col, sel) in [
            (
                V1_COLOUR,
                (|b: &Record| (b.v_f1x, b.v_f1y)) as fn(&Record) -> (f64, f64),
            ),
            (V2_COLOUR, |b: &Record| (b.v_f2x, b.v_f2y)),
        ] {
            let mut paths = Vec::new();
            for b in beacons {
                let (vx, vy) = sel(b);
                let n = vx.hypot(vy);
                if n <= vmax * 1e-3 {
                    continue;
                }
                let l = arrow_len * n / vmax;
                let (ux, uy) = (vx / n, vy / n);
                let tip = (b.x + ux * l, b.y + uy * l);
                paths.push(PathElement::new(vec![(b.x, b.y), tip], col.stroke_width(1)));
                let hl = (l * 0.3).min(arrow_len * 0.25);
                for s in [-1.0f64, 1.0] {
                    let a = uy.atan2(ux) + std::f64::consts::PI - s * 0.45;
                    paths.push(PathElement::new(
                        vec![tip, (tip.0 + hl * a.cos(), tip.1 + hl * a.sin())],
                        col.stroke_width(1),
                    ));
                }
            }
            chart.draw_series(paths).map_err(pe)?;
        }
    }
    Ok(())
}

/// The legend's entries: label, colour, line (else dot).
fn legend_entries(legs: usize) -> Vec<(&'static str, RGBColor, bool)> {
    let mut legend: Vec<(&str, RGBColor, bool)> = Vec::new();
    if legs > 2 {
        // a tour (short labels: up to four foraging states); arrows for the first two legs
        legend.push(("beacon (size: Σ_j ω^Fj)", BLACK, false));
        legend.push(("F1", F1_COLOUR, false));
        legend.push(("F2", F2_COLOUR, false));
        legend.push(("F3", F3_COLOUR, false));
        if legs > 3 {
            legend.push(("F4", F4_COLOUR, false));
        }
        legend.push(("v^F1", V1_COLOUR, true));
        legend.push(("v^F2", V2_COLOUR, true));
    } else {
        legend.push(("beacon (dot size: ω^F1 + ω^F2)", BLACK, false));
        legend.push(("forager F1", F1_COLOUR, false));
        legend.push(("forager F2", F2_COLOUR, false));
        legend.push(("v^F1 (guides F2 to the nest)", V1_COLOUR, true));
        legend.push(("v^F2 (guides F1 to the food)", V2_COLOUR, true));
    }
    legend
}

/// Draw one snapshot.
pub fn draw_frame<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    cfg: &Config,
    geo: &Geometry,
    frame: &Frame,
    ranges: bool,
) -> Result<()> {
    let (t, agents) = frame;
    root.fill(&WHITE).map_err(pe)?;
    let beacons: Vec<&Record> = agents.iter().filter(|a| a.is_beacon()).collect();
    let count = |s: &str| agents.iter().filter(|a| a.state == s).count();
    let legs = cfg.controller.legs;
    let title = frame_title(legs, *t, beacons.len(), count);
    let area = root.titled(&title, (FONT, 17)).map_err(pe)?;
    let (_, ah) = area.dim_in_pixel();
    let (area, strip) = area.split_vertically(ah.saturating_sub(26));
    let [w, h] = cfg.world.size;
    let mut chart = ChartBuilder::on(&area)
        .margin(8)
        .margin_right(16)
        .x_label_area_size(34)
        .y_label_area_size(44)
        .build_cartesian_2d(-w / 2.0..w / 2.0, -h / 2.0..h / 2.0)
        .map_err(pe)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .label_style((FONT, 12))
        .axis_desc_style((FONT, 13))
        .draw()
        .map_err(pe)?;
    // the regions and obstacles as they were at `t` (dynamic worlds change them)
    draw_regions(&mut chart, geo, legs)?;
    for o in &geo.obstacles {
        let pts: Vec<(f64, f64)> = o.pts.iter().map(|p| (p.x, p.y)).collect();
        chart
            .draw_series(std::iter::once(Polygon::new(
                pts,
                RGBColor(150, 150, 150).filled(),
            )))
            .map_err(pe)?;
    }
    if ranges {
        let d = cfg.radio.range;
        chart
            .draw_series(beacons.iter().map(|b| {
                let mut p = disc([b.x, b.y], d);
                p.push(p[0]);
                PathElement::new(p, RGBColor(0, 0, 0).mix(0.08).stroke_width(1))
            }))
            .map_err(pe)?;
    }
    // Guiding velocities, scaled so that the longest in this snapshot is 0.15 m.
    draw_velocities(&mut chart, &beacons, 0.15 * w.min(h) / 2.5)?;
    let wmax = beacons
        .iter()
        .map(|b| b.weight_sum())
        .fold(0.0f64, f64::max);
    chart
        .draw_series(beacons.iter().map(|b| {
            let rel = if wmax > 0.0 {
                (b.weight_sum() / wmax).sqrt()
            } else {
                0.0
            };
            Circle::new((b.x, b.y), 2 + (rel * 7.0).round() as u32, BLACK.filled())
        }))
        .map_err(pe)?;
    chart
        .draw_series(
            agents
                .iter()
                .filter(|a| !a.is_beacon() && !a.is_dead())
                .map(|a| Circle::new((a.x, a.y), 3, forager_colour(&a.state).filled())),
        )
        .map_err(pe)?;
    // agents that left the run: a grey cross where their body stopped
    chart
        .draw_series(
            agents
                .iter()
                .filter(|a| a.is_dead())
                .map(|a| Cross::new((a.x, a.y), 4, RGBColor(120, 120, 120).stroke_width(2))),
        )
        .map_err(pe)?;
    // Legend, in the strip below the plot.
    let legend = legend_entries(legs);
    let font = TextStyle::from((FONT, 12).into_font());
    let mut x = 50i32;
    let y = 12i32;
    for (label, col, line) in legend {
        if line {
            strip
                .draw(&PathElement::new(
                    vec![(x - 6, y), (x + 8, y)],
                    col.stroke_width(2),
                ))
                .map_err(pe)?;
        } else {
            strip
                .draw(&Circle::new((x, y), 4, col.filled()))
                .map_err(pe)?;
        }
        strip
            .draw(&Text::new(label, (x + 12, y - 7), font.clone()))
            .map_err(pe)?;
        let (tw, _) = strip.estimate_text_size(label, &font).map_err(pe)?;
        x += tw as i32 + 36;
    }
    Ok(())
}

fn nearest(frames: &[Frame], t: f64) -> usize {
    let mut best = 0;
    for (i, f) in frames.iter().enumerate() {
        if (f.0 - t).abs() < (frames[best].0 - t).abs() {
            best = i;
        }
    }
    best
}

/// Render a PNG of the snapshot nearest `t`.
pub fn render_png(
    cfg: &Config,
    frames: &[Frame],
    t: f64,
    out: &Path,
    width: u32,
    ranges: bool,
) -> Result<f64> {
    init_fonts()?;
    let f = &frames[nearest(frames, t)];
    let root = BitMapBackend::new(out, frame_size(cfg, width)).into_drawing_area();
    draw_frame(&root, cfg, GeometryReplay::new(cfg).at(f.0), f, ranges)?;
    root.present().map_err(pe)?;
    Ok(f.0)
}

/// Render every `every`-th snapshot into an animated GIF.
pub fn render_gif(
    cfg: &Config,
    frames: &[Frame],
    out: &Path,
    width: u32,
    fps: u32,
    every: usize,
    ranges: bool,
) -> Result<usize> {
    init_fonts()?;
    let delay = (1000 / fps.max(1)).max(10);
    let root = BitMapBackend::gif(out, frame_size(cfg, width), delay)
        .map_err(pe)?
        .into_drawing_area();
    let total = frames.len().div_ceil(every.max(1));
    let bar = if total >= 50 {
        indicatif::ProgressBar::new(total as u64)
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} frames  eta {eta}")
            .unwrap_or(indicatif::ProgressStyle::default_bar()),
    );
    let mut n = 0;
    let mut geo = GeometryReplay::new(cfg);
    for f in frames.iter().step_by(every.max(1)) {
        draw_frame(&root, cfg, geo.at(f.0), f, ranges)?;
        root.present().map_err(pe)?;
        n += 1;
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(n)
}

/// Widest (and tallest) image render draws, in pixels.
pub const MAX_PX: u32 = 8192;
/// Narrowest image (the legend and axes need it).
pub const MIN_WIDTH: u32 = 200;
/// GIF frame rates: the format stores delays in hundredths of a second.
pub const MAX_FPS: u32 = 100;
/// The most frames of one GIF.
pub const MAX_GIF_FRAMES: usize = 5000;
/// The most pixels of one GIF, all frames together (drawing and encoding time).
pub const MAX_GIF_PIXELS: u64 = 4_000_000_000;

/// Refuse flags that would draw nothing sensible or allocate without bound, naming the flag.
fn check_args(args: &RenderArgs, cfg: &Config) -> Result<()> {
    if !(MIN_WIDTH..=MAX_PX).contains(&args.width) {
        bail!(
            "--width {}: must be {MIN_WIDTH} to {MAX_PX} pixels",
            args.width
        );
    }
    let (w, h) = frame_size(cfg, args.width);
    let [aw, ah] = cfg.world.size;
    if h > MAX_PX || (h as f64) < 110.0 + 20.0 {
        bail!(
            "--width {}: the arena's aspect ratio ({aw} m × {ah} m, world.size) gives a {w}×{h} \
             px image; its plot must be 20 to {MAX_PX} px high (choose another --width)",
            args.width
        );
    }
    if args.gif && !(1..=MAX_FPS).contains(&args.fps) {
        bail!(
            "--fps {}: must be 1 to {MAX_FPS} (GIF delays are hundredths of a second)",
            args.fps
        );
    }
    if args.frame_every == 0 {
        bail!("--frame-every 0: must be at least 1 (1 = every snapshot)");
    }
    if let Some(t) = args.time {
        let end = cfg.run.duration;
        if !(t.is_finite() && (0.0..=end).contains(&t)) {
            bail!("--time {t}: outside the run (0 to {end} s)");
        }
    }
    Ok(())
}

/// Draw the run's trace as asked: a PNG snapshot and/or a GIF.
pub fn run(args: RenderArgs) -> Result<()> {
    let (trace, dir) = if args.run.is_dir() {
        (args.run.join("trace.csv"), args.run.clone())
    } else {
        (
            args.run.clone(),
            args.run.parent().unwrap_or(Path::new(".")).to_path_buf(),
        )
    };
    if !trace.exists() {
        bail!(
            "{}: no trace; run `orchestrator sim CONFIG --out DIR --trace-every K` (or keep \
             traces in a sweep) first",
            trace.display()
        );
    }
    let cfg_path = args
        .config
        .clone()
        .unwrap_or_else(|| dir.join("config.toml"));
    let cfg = Config::load(&cfg_path, &[]).with_context(|| {
        format!(
            "the run's configuration (give it with --config FILE if it is not {})",
            cfg_path.display()
        )
    })?;
    check_args(&args, &cfg)?;
    let frames = read_trace(&trace, &cfg)?;
    if args.gif {
        let n = frames.len().div_ceil(args.frame_every);
        let (w, h) = frame_size(&cfg, args.width);
        if n > MAX_GIF_FRAMES || n as u64 * w as u64 * h as u64 > MAX_GIF_PIXELS {
            bail!(
                "--gif: {n} frames of {w}×{h} px (the trace has {} snapshots, --frame-every {}); \
                 at most {MAX_GIF_FRAMES} frames and {MAX_GIF_PIXELS:.0e} pixels in all: give \
                 --frame-every {} or more, or a smaller --width",
                frames.len(),
                args.frame_every,
                frames.len().div_ceil(MAX_GIF_FRAMES).max(
                    ((frames.len() as u64 * w as u64 * h as u64).div_ceil(MAX_GIF_PIXELS)) as usize
                )
            );
        }
    }
    if args.time.is_some() || !args.gif {
        let t = args.time.unwrap_or(frames[frames.len() - 1].0);
        let t_shown = frames[nearest(&frames, t)].0;
        let out = args
            .png_out
            .clone()
            .unwrap_or_else(|| dir.join(format!("frame-{}s.png", crate::plot::fmt_tick(t_shown))));
        render_png(&cfg, &frames, t, &out, args.width, args.ranges)?;
        eprintln!("wrote {} (t = {} s)", out.display(), t_shown);
    }
    if args.gif {
        let out = args.gif_out.clone().unwrap_or_else(|| dir.join("run.gif"));
        let n = render_gif(
            &cfg,
            &frames,
            &out,
            args.width,
            args.fps,
            args.frame_every,
            args.ranges,
        )?;
        eprintln!("wrote {} ({n} frames)", out.display());
    }
    Ok(())
}
