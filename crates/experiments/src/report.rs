//! `orchestrator report results/<study>`: the study's figures (SVG and PNG under
//! `figures/`) and `report.md`, from `runs.csv`, `study.toml` and `sweep.json`.
//!
//! For every block and every world × model (and every value of a third swept dimension):
//! - a box plot of each of the study's `metrics` against the first swept dimension (colours:
//!   the second), with the lower bound, the random swarm and the study's reference block
//!   drawn as reference lines;
//! - for two swept dimensions, a heat map of the medians;
//! - `d_min` metrics as bars of medians with quartile error bars;
//! - when the runs kept it, the forager entropy over time (median and quartile band).
//!
//! A run without trips has an infinite navigation delay; it is counted as ∞ (marked above
//! its box), never dropped.

use crate::plot::{self, BandFigure, BarFigure, BoxFigure, HeatFigure, LineKind, RefLine};
use crate::stats::{box_stats, fmt_num};
use crate::study::{
    self, key_symbol, metric_label, parse_dmin_column, Block, StudyFile, RANDOM_BLOCK,
};
use crate::sweep::{code_commit, read_rows, SweepLog};
use anyhow::{bail, Context, Result};
use clap::Args;
use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The arguments of `orchestrator report`.
#[derive(Args, Debug)]
pub struct ReportArgs {
    /// A study's results directory (runs.csv, study.toml), e.g. results/5.3-parameters.
    pub dir: PathBuf,
    /// Write figures/ and report.md here instead of into the results directory.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Metrics to plot instead of the study's `metrics` (comma-separated columns of
    /// runs.csv, e.g. nav_delay_all_s,nav_delay_foragers_s,dmin_2_20_s).
    #[arg(long, value_name = "LIST", value_delimiter = ',')]
    pub metrics: Vec<String>,
}

type Row = HashMap<String, String>;

/// Metrics whose undefined value means "never" (no trip): counted as ∞.
fn infinite_when_missing(col: &str) -> bool {
    col.starts_with("nav_delay")
        || col.starts_with("dmin_")
        || col == "first_food_time_s"
        || col == "convergence_time_s"
}

fn value(row: &Row, col: &str) -> Option<f64> {
    match row.get(col).map(|s| s.trim()) {
        Some("") | None => infinite_when_missing(col).then_some(f64::INFINITY),
        Some(s) => s.parse().ok(),
    }
}

fn get<'a>(row: &'a Row, col: &str) -> &'a str {
    row.get(col).map(|s| s.as_str()).unwrap_or("")
}

/// A swept dimension of a block: the variants, or an axis.
#[derive(Clone, Debug)]
struct Dim {
    label: String,
    /// runs.csv column (None: the `variant` column).
    column: Option<String>,
    categories: Vec<String>,
}

impl Dim {
    fn of(&self, row: &Row) -> String {
        get(row, self.column.as_deref().unwrap_or("variant")).to_string()
    }
    fn is_agents(&self) -> bool {
        self.column.as_deref() == Some("swarm.agents")
    }
}

fn dims(b: &Block) -> Vec<Dim> {
    let mut d = Vec::new();
    if !b.variants.is_empty() {
        d.push(Dim {
            label: b.variant_label.clone().unwrap_or_else(|| "variant".into()),
            column: None,
            categories: b.variants.iter().map(|v| v.name.clone()).collect(),
        });
    }
    for a in &b.axes {
        let label = match a.unit() {
            Some(u) => format!("{} ({u})", a.label()),
            None => a.label(),
        };
        d.push(Dim {
            label,
            column: Some(a.column()),
            categories: a.value_texts(),
        });
    }
    d
}

/// The study's blocks as the sweep ran them (with the random-baseline block).
fn blocks(sf: &StudyFile, rows: &[Row]) -> Vec<Block> {
    let mut b = sf.grid.clone();
    if sf.random_baseline {
        let mut agents: Vec<u32> = rows
            .iter()
            .filter(|r| get(r, "block") == RANDOM_BLOCK)
            .filter_map(|r| get(r, "swarm.agents").parse().ok())
            .collect();
        agents.sort_unstable();
        agents.dedup();
        b.push(study::random_baseline_block(&agents));
    }
    b
}

fn seeds_text(rows: &[&Row]) -> String {
    let mut s: Vec<u64> = rows
        .iter()
        .filter_map(|r| get(r, "seed").parse().ok())
        .collect();
    s.sort_unstable();
    s.dedup();
    match (s.first(), s.last()) {
        (Some(a), Some(b)) if s.len() as u64 == b - a + 1 => format!("seeds {a}–{b}"),
        (Some(_), Some(_)) => format!(
            "seeds {}",
            s.iter()
                .map(|x| x.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
        _ => "no seeds".into(),
    }
}

fn runs_text(counts: &[usize]) -> String {
    let lo = counts.iter().min().copied().unwrap_or(0);
    let hi = counts.iter().max().copied().unwrap_or(0);
    if lo == hi {
        format!("{lo} runs per cell")
    } else {
        format!("{lo}–{hi} runs per cell")
    }
}

fn slug(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Median of a metric over rows (∞ counted).
fn median(rows: &[&Row], col: &str) -> Option<f64> {
    let v: Vec<f64> = rows.iter().filter_map(|r| value(r, col)).collect();
    box_stats(&v).map(|b| b.median)
}

/// Context for reference lines of one facet.
struct Refs<'a> {
    random: Vec<&'a Row>,
    reference: Vec<&'a Row>,
    lower_bound_s: Option<f64>,
}

impl Refs<'_> {
    /// Reference lines for metric `col` over a figure whose categories are `x` (a dim) and
    /// whose rows have the agent counts `agents`.
    fn lines(&self, col: &str, x: Option<&Dim>, agents: &[String]) -> Vec<RefLine> {
        let mut out = Vec::new();
        let delay = col.starts_with("nav_delay") || col.starts_with("dmin_");
        if delay {
            if let Some(lb) = self.lower_bound_s {
                let (n, what) = match parse_dmin_column(col) {
                    Some((n, _)) => (n as f64, format!("lower bound {n} × {} s", fmt_num(lb))),
                    None => (1.0, format!("lower bound {} s", fmt_num(lb))),
                };
                out.push(RefLine {
                    label: what,
                    y: n * lb,
                    kind: LineKind::LowerBound,
                    category: None,
                });
            }
        }
        for (kind, rows, name) in [
            (LineKind::Random, &self.random, "random swarm"),
            (LineKind::Reference, &self.reference, "reference"),
        ] {
            if rows.is_empty() {
                continue;
            }
            let by_agents = |a: &str| -> Vec<&Row> {
                rows.iter()
                    .copied()
                    .filter(|r| get(r, "agents") == a)
                    .collect()
            };
            match x {
                Some(d) if d.is_agents() => {
                    for (i, a) in d.categories.iter().enumerate() {
                        let rs = by_agents(a);
                        if let Some(m) = median(&rs, col) {
                            out.push(RefLine {
                                label: format!("{name} (median)"),
                                y: m,
                                kind,
                                category: Some(i),
                            });
                        }
                    }
                }
                _ => {
                    for a in agents {
                        let rs = by_agents(a);
                        if let Some(m) = median(&rs, col) {
                            let label = if agents.len() > 1 {
                                format!("{name}, N = {a} (median {})", fmt_num(m))
                            } else {
                                format!("{name} (median {})", fmt_num(m))
                            };
                            out.push(RefLine {
                                label,
                                y: m,
                                kind,
                                category: None,
                            });
                        }
                    }
                }
            }
        }
        out
    }
}

/// A figure written, for report.md.
struct Written {
    path_png: String,
    path_svg: String,
    caption: String,
}

/// Write the study's figures and report.md from its results directory.
pub fn run(args: ReportArgs) -> Result<()> {
    let dir = &args.dir;
    let study_path = dir.join("study.toml");
    let sf = study::parse_study_file(&study_path).with_context(|| {
        format!(
            "{} is not a sweep's results directory (no readable study.toml)",
            dir.display()
        )
    })?;
    let (rows, bad) = read_rows(&dir.join("runs.csv"))?;
    if rows.is_empty() {
        bail!(
            "{}: no complete rows; run `orchestrator sweep` first",
            dir.join("runs.csv").display()
        );
    }
    let log: SweepLog = swarm_engine::config::read_input(&dir.join("sweep.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default();
    let out = args.out.clone().unwrap_or_else(|| dir.clone());
    let figdir = out.join("figures");
    std::fs::create_dir_all(&figdir).with_context(|| format!("creating {}", figdir.display()))?;
    let metrics = if args.metrics.is_empty() {
        sf.metrics.clone()
    } else {
        args.metrics.clone()
    };
    let blocks = blocks(&sf, &rows);
    let mut md = String::new();
    header_md(&mut md, &sf, &rows, bad, &log, dir)?;
    for b in &blocks {
        let brows: Vec<&Row> = rows.iter().filter(|r| get(r, "block") == b.name).collect();
        if brows.is_empty() {
            continue;
        }
        let written = block_report(
            &mut md,
            &BlockInput {
                sf: &sf,
                block: b,
                brows: &brows,
                all: &rows,
                metrics: &metrics,
                figdir: &figdir,
                out: &out,
            },
        )?;
        let _ = written;
    }
    let report = out.join("report.md");
    std::fs::write(&report, md).with_context(|| format!("writing {}", report.display()))?;
    eprintln!("wrote {} and {}", report.display(), figdir.display());
    Ok(())
}

fn header_md(
    md: &mut String,
    sf: &StudyFile,
    rows: &[Row],
    bad: usize,
    log: &SweepLog,
    dir: &Path,
) -> Result<()> {
    writeln!(
        md,
        "# {}{}\n",
        sf.title,
        sf.thesis
            .as_ref()
            .map(|t| format!(" (thesis §{t})"))
            .unwrap_or_default()
    )?;
    if let Some(d) = &sf.description {
        writeln!(md, "{}\n", d.trim())?;
    }
    writeln!(md, "## Setup\n")?;
    writeln!(
        md,
        "- study file: `{}` (copied to `{}`)",
        log.study,
        dir.join("study.toml").display()
    )?;
    writeln!(md, "- base configuration: `{}`", sf.base.display())?;
    if !sf.worlds.is_empty() {
        writeln!(
            md,
            "- worlds: {}",
            sf.worlds
                .iter()
                .map(|w| format!("`{}`", w.display()))
                .collect::<Vec<_>>()
                .join(", ")
        )?;
    }
    let mut models: Vec<&str> = rows.iter().map(|r| get(r, "model")).collect();
    models.sort_unstable();
    models.dedup();
    writeln!(md, "- world models in the results: {}", models.join(", "))?;
    let [k0, t] = sf.metric_window.unwrap_or([sf.duration / 2.0, sf.duration]);
    writeln!(
        md,
        "- duration {} s, metric window [{k0}, {t}] s",
        sf.duration
    )?;
    let runs = match &sf.runs {
        study::Runs::All(n) => format!("{n}"),
        study::Runs::PerModel(m) => m
            .iter()
            .map(|(k, v)| format!("{k} {v}"))
            .collect::<Vec<_>>()
            .join(", "),
    };
    writeln!(
        md,
        "- runs per cell in the study: {runs} (seeds from {}); rows in runs.csv: {}{}",
        sf.seed0,
        rows.len(),
        if bad > 0 {
            format!(" ({bad} incomplete rows ignored)")
        } else {
            String::new()
        }
    )?;
    if !sf.set.is_empty() {
        writeln!(md, "- set for every run: `{}`", inline(&sf.set))?;
    }
    let mut commits: BTreeMap<&str, usize> = BTreeMap::new();
    for r in rows {
        *commits.entry(get(r, "commit")).or_default() += 1;
    }
    writeln!(
        md,
        "- code: {}",
        commits
            .iter()
            .map(|(c, n)| format!("commit `{c}` ({n} rows)"))
            .collect::<Vec<_>>()
            .join(", ")
    )?;
    if commits.len() > 1 || commits.keys().any(|c| c.ends_with("+dirty")) {
        writeln!(
            md,
            "- **warning**: the rows come from more than one state of the code; re-run with \
             `--fresh` for numbers from one commit"
        )?;
    }
    writeln!(md, "- report drawn at commit `{}`", code_commit())?;
    if !log.sessions.is_empty() {
        let ran: usize = log.sessions.iter().map(|s| s.jobs_run).sum();
        let wall: f64 = log.sessions.iter().map(|s| s.wall_s).sum();
        writeln!(
            md,
            "- sweep sessions: {} ({} runs in {:.1} s wall time in all; last on {} threads)",
            log.sessions.len(),
            ran,
            wall,
            log.sessions.last().map(|s| s.threads).unwrap_or(0)
        )?;
    }
    writeln!(
        md,
        "\nBox plots: box = quartiles, black line = median, whiskers = 1.5 IQR, dots = \
         outliers; `k×∞` above a box counts runs without a trip in the window (infinite delay). \
         Dashed grey: the lower bound (shortest path between the regions / v0); dashed red: the \
         random swarm (ε = 1, no beacons), median; dotted blue: the study's reference block, \
         median.\n"
    )?;
    Ok(())
}

fn inline(t: &toml::Table) -> String {
    t.iter()
        .map(|(k, v)| format!("{k} = {v}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// What the report of one block reads.
struct BlockInput<'a> {
    sf: &'a StudyFile,
    block: &'a Block,
    /// The block's rows.
    brows: &'a [&'a Row],
    /// Every row of runs.csv (for the random-swarm and reference lines).
    all: &'a [Row],
    metrics: &'a [String],
    figdir: &'a Path,
    out: &'a Path,
}

fn block_report(md: &mut String, inp: &BlockInput) -> Result<Vec<Written>> {
    let b = inp.block;
    let ds: Vec<Dim> = dims(b);
    let swept: Vec<Dim> = ds
        .iter()
        .filter(|d| d.categories.len() > 1)
        .cloned()
        .collect();
    block_heading_md(md, b, &ds)?;
    // Facets: world × model × values of dimensions beyond the second.
    let x = swept.first().cloned();
    let g = swept.get(1).cloned();
    let extra: Vec<Dim> = swept.iter().skip(2).cloned().collect();
    let mut written = Vec::new();
    for (world, model, ev) in &facets(inp.brows, &extra) {
        let key = (world.as_str(), model.as_str(), ev.as_slice());
        let f = Facet::new(inp, x.clone(), g.clone(), &extra, key);
        facet_report(md, &mut written, &f, inp.metrics)?;
    }
    Ok(written)
}

/// The block's heading and its fixed dimensions and settings.
fn block_heading_md(md: &mut String, b: &Block, ds: &[Dim]) -> Result<()> {
    let fixed: Vec<String> = ds
        .iter()
        .filter(|d| d.categories.len() == 1)
        .map(|d| format!("{} = {}", d.label, d.categories[0]))
        .chain(
            b.set
                .iter()
                .map(|(k, v)| format!("{} = {v}", key_symbol(k))),
        )
        .collect();
    writeln!(
        md,
        "## {}{}\n",
        b.title.clone().unwrap_or_else(|| b.name.clone()),
        if b.title.is_some() {
            format!(" (`{}`)", b.name)
        } else {
            String::new()
        }
    )?;
    if !fixed.is_empty() {
        writeln!(md, "Fixed: {}.\n", fixed.join(", "))?;
    }
    Ok(())
}

/// A facet's world, model and values of the dimensions beyond the second.
type FacetKey = (String, String, Vec<String>);

/// The facets of a block's rows, in the order of their first rows.
fn facets(brows: &[&Row], extra: &[Dim]) -> Vec<FacetKey> {
    let mut facets: Vec<FacetKey> = Vec::new();
    for r in brows {
        let f = (
            get(r, "world").to_string(),
            get(r, "model").to_string(),
            extra.iter().map(|d| d.of(r)).collect::<Vec<_>>(),
        );
        if !facets.contains(&f) {
            facets.push(f);
        }
    }
    facets
}

/// One facet of a block (a world × model × values of the dimensions beyond the second): its
/// rows, cells, reference lines and the texts its figures share.
struct Facet<'a> {
    block: &'a Block,
    figdir: &'a Path,
    out: &'a Path,
    /// The first swept dimension (categories) and the second (colours).
    x: Option<Dim>,
    g: Option<Dim>,
    frows: Vec<&'a Row>,
    refs: Refs<'a>,
    agents: Vec<String>,
    cats_x: Vec<String>,
    cats_g: Vec<String>,
    facet_name: String,
    stem_base: String,
    runs: String,
    seeds: String,
    window: [f64; 2],
    subtitle: String,
    title_base: String,
    x_label: String,
}

impl<'a> Facet<'a> {
    fn new(
        inp: &BlockInput<'a>,
        x: Option<Dim>,
        g: Option<Dim>,
        extra: &[Dim],
        (world, model, ev): (&str, &str, &[String]),
    ) -> Self {
        let (b, sf) = (inp.block, inp.sf);
        let frows: Vec<&Row> = inp
            .brows
            .iter()
            .copied()
            .filter(|r| {
                get(r, "world") == world
                    && get(r, "model") == model
                    && extra.iter().zip(ev).all(|(d, v)| &d.of(r) == v)
            })
            .collect();
        let facet_name = {
            let mut s = format!("{world}, {model}");
            for (d, v) in extra.iter().zip(ev) {
                let _ = write!(s, ", {} = {v}", d.label);
            }
            s
        };
        let stem_base = format!(
            "{}-{}-{}{}",
            slug(&b.name),
            slug(world),
            slug(model),
            ev.iter()
                .map(|v| format!("-{}", slug(v)))
                .collect::<String>()
        );
        let refs = facet_refs(inp, world, model, &frows);
        let mut agents: Vec<String> = frows.iter().map(|r| get(r, "agents").to_string()).collect();
        agents.sort_by_key(|a| a.parse::<u64>().unwrap_or(0));
        agents.dedup();
        // Cells.
        let cats_x: Vec<String> = x
            .as_ref()
            .map(|d| d.categories.clone())
            .unwrap_or_else(|| vec![String::new()]);
        let cats_g: Vec<String> = g
            .as_ref()
            .map(|d| d.categories.clone())
            .unwrap_or_else(|| vec![String::new()]);
        let x_label = x.as_ref().map(|d| d.label.clone()).unwrap_or_default();
        let mut f = Facet {
            block: b,
            figdir: inp.figdir,
            out: inp.out,
            x,
            g,
            frows,
            refs,
            agents,
            cats_x,
            cats_g,
            facet_name,
            stem_base,
            runs: String::new(),
            seeds: String::new(),
            window: sf.metric_window.unwrap_or([sf.duration / 2.0, sf.duration]),
            subtitle: String::new(),
            title_base: b.title.clone().unwrap_or_else(|| b.name.clone()),
            x_label,
        };
        let counts: Vec<usize> = f
            .cats_x
            .iter()
            .flat_map(|cx| f.cats_g.iter().map(move |cg| (cx, cg)))
            .map(|(cx, cg)| f.cell_rows(cx, cg).len())
            .filter(|&n| n > 0)
            .collect();
        f.runs = runs_text(&counts);
        f.seeds = seeds_text(&f.frows);
        let [k0, t] = f.window;
        f.subtitle = format!(
            "{} · {} ({}) · {} s, window {k0}–{t} s",
            f.facet_name, f.runs, f.seeds, sf.duration
        );
        f
    }

    /// The facet's rows of the cell x = `cx`, g = `cg`.
    fn cell_rows(&self, cx: &str, cg: &str) -> Vec<&'a Row> {
        self.frows
            .iter()
            .copied()
            .filter(|r| {
                self.x.as_ref().is_none_or(|d| d.of(r) == cx)
                    && self.g.as_ref().is_none_or(|d| d.of(r) == cg)
            })
            .collect()
    }

    /// The agent counts of the reference lines of the figure of g = `cg`.
    fn agents_for(&self, cg: &str) -> Vec<String> {
        match &self.g {
            Some(gd) if gd.is_agents() => vec![cg.to_string()],
            _ => self.agents.clone(),
        }
    }

    /// `, <g> = cg` (empty without a second dimension).
    fn g_name(&self, cg: &str) -> String {
        self.g
            .as_ref()
            .map(|d| format!(", {} = {cg}", d.label))
            .unwrap_or_default()
    }

    /// `<stem_base>[-cg]-<what>`: a figure drawn per value of g.
    fn per_g_stem(&self, cg: &str, what: &str) -> PathBuf {
        self.figdir.join(format!(
            "{}{}-{what}",
            self.stem_base,
            if self.g.is_some() {
                format!("-{}", slug(cg))
            } else {
                String::new()
            }
        ))
    }
}

/// The random-swarm and reference rows and the lower bound of a facet.
fn facet_refs<'a>(inp: &BlockInput<'a>, world: &str, model: &str, frows: &[&Row]) -> Refs<'a> {
    let (b, sf, all) = (inp.block, inp.sf, inp.all);
    Refs {
        random: if b.name == RANDOM_BLOCK || b.baseline.is_some() {
            Vec::new()
        } else {
            all.iter()
                .filter(|r| {
                    get(r, "block") == RANDOM_BLOCK
                        && get(r, "world") == world
                        && get(r, "model") == model
                })
                .collect()
        },
        reference: match &sf.reference {
            Some(rb) if rb != &b.name => all
                .iter()
                .filter(|r| {
                    get(r, "block") == rb && get(r, "world") == world && get(r, "model") == model
                })
                .collect(),
            _ => Vec::new(),
        },
        lower_bound_s: frows
            .iter()
            .find_map(|r| get(r, "lower_bound_s").parse().ok()),
    }
}

/// A facet's figures and table: per metric a box plot (and a heat map for two swept
/// dimensions), the d_min bars, the entropy over time, the table of medians.
fn facet_report(
    md: &mut String,
    written: &mut Vec<Written>,
    f: &Facet,
    metrics: &[String],
) -> Result<()> {
    writeln!(md, "### {}\n", f.facet_name)?;
    let dmin_metrics: Vec<&String> = metrics.iter().filter(|m| m.starts_with("dmin_")).collect();
    for col in metrics.iter().filter(|m| !m.starts_with("dmin_")) {
        let data = box_figure(md, written, f, col)?;
        heat_figure(md, written, f, col, &data)?;
    }
    if !dmin_metrics.is_empty() {
        // Bars: categories = x, groups = d_min pairs; one figure per value of g.
        for cg in &f.cats_g {
            dmin_figure(md, written, f, &dmin_metrics, cg)?;
        }
    }
    // Entropy over time.
    let has_entropy = f.frows.iter().any(|r| !get(r, "entropy_series").is_empty());
    if has_entropy {
        for cg in &f.cats_g {
            entropy_figure(md, written, f, cg)?;
        }
    }
    median_table_md(md, f, metrics)?;
    Ok(())
}

/// `data[x][g]`: the values of metric `col` per cell.
fn cell_values(f: &Facet, col: &str) -> Vec<Vec<Vec<f64>>> {
    f.cats_x
        .iter()
        .map(|cx| {
            f.cats_g
                .iter()
                .map(|cg| {
                    f.cell_rows(cx, cg)
                        .iter()
                        .filter_map(|r| value(r, col))
                        .collect()
                })
                .collect()
        })
        .collect()
}

/// The box plot of metric `col` against x (colours: g); returns its data.
fn box_figure(
    md: &mut String,
    written: &mut Vec<Written>,
    f: &Facet,
    col: &str,
) -> Result<Vec<Vec<Vec<f64>>>> {
    let Facet {
        g,
        facet_name,
        runs,
        seeds,
        x_label,
        ..
    } = f;
    let [k0, t] = f.window;
    let (ylabel, log) = metric_label(col);
    let data = cell_values(f, col);
    let lines = f.refs.lines(col, f.x.as_ref(), &f.agents);
    let fig = BoxFigure {
        title: format!("{}: {ylabel}", f.title_base),
        subtitle: f.subtitle.clone(),
        x_label: x_label.clone(),
        y_label: ylabel.clone(),
        categories: f.cats_x.clone(),
        groups: g
            .as_ref()
            .map(|d| {
                d.categories
                    .iter()
                    .map(|c| format!("{} = {c}", d.label))
                    .collect()
            })
            .unwrap_or_else(|| vec![String::new()]),
        data: data.clone(),
        log,
        lines: lines.clone(),
    };
    let stem = f.figdir.join(format!("{}-{}-box", f.stem_base, slug(col)));
    plot::save(&fig, &stem)?;
    let infinite: usize = data
        .iter()
        .flatten()
        .flatten()
        .filter(|v| v.is_infinite())
        .count();
    let cap = format!(
        "{ylabel} against {}{}; {facet_name}; {runs} ({seeds}), window {k0}–{t} s.{}{}",
        if x_label.is_empty() {
            "nothing (one cell)".to_string()
        } else {
            x_label.clone()
        },
        g.as_ref()
            .map(|d| format!(" (colour: {})", d.label))
            .unwrap_or_default(),
        if infinite > 0 {
            format!(" {infinite} runs without a trip are counted as ∞.")
        } else {
            String::new()
        },
        describe_lines(&lines)
    );
    emit(md, written, &stem, f.out, cap)?;
    Ok(data)
}

/// For two swept dimensions, the heat map of the medians of metric `col` (`data`: the box
/// plot's); nothing otherwise.
fn heat_figure(
    md: &mut String,
    written: &mut Vec<Written>,
    f: &Facet,
    col: &str,
    data: &[Vec<Vec<f64>>],
) -> Result<()> {
    let (Some(xd), Some(gd)) = (&f.x, &f.g) else {
        return Ok(());
    };
    let Facet {
        facet_name,
        runs,
        seeds,
        ..
    } = f;
    let (ylabel, log) = metric_label(col);
    let values: Vec<Vec<Option<f64>>> = data
        .iter()
        .map(|gs| gs.iter().map(|v| box_stats(v).map(|b| b.median)).collect())
        .collect();
    let fig = HeatFigure {
        title: format!("{}: median {ylabel}", f.title_base),
        subtitle: f.subtitle.clone(),
        x_label: xd.label.clone(),
        y_label: gd.label.clone(),
        x_categories: xd.categories.clone(),
        y_categories: gd.categories.clone(),
        values,
        log,
        value_label: "median".into(),
    };
    let stem = f.figdir.join(format!("{}-{}-heat", f.stem_base, slug(col)));
    plot::save(&fig, &stem)?;
    let cap = format!(
        "Median {ylabel} over {} × {}; {facet_name}; {runs} ({seeds}); ∞: the median run made no trip in the window.",
        xd.label, gd.label
    );
    emit(md, written, &stem, f.out, cap)
}

/// The bars of the d_min metrics (medians, quartile error bars) against x, for g = `cg`.
fn dmin_figure(
    md: &mut String,
    written: &mut Vec<Written>,
    f: &Facet,
    dmin_metrics: &[&String],
    cg: &str,
) -> Result<()> {
    let Facet {
        facet_name,
        runs,
        seeds,
        ..
    } = f;
    let data: Vec<Vec<Vec<f64>>> = f
        .cats_x
        .iter()
        .map(|cx| {
            dmin_metrics
                .iter()
                .map(|col| {
                    f.cell_rows(cx, cg)
                        .iter()
                        .filter_map(|r| value(r, col))
                        .collect()
                })
                .collect()
        })
        .collect();
    let ag = f.agents_for(cg);
    let mut lines = Vec::new();
    for col in dmin_metrics {
        lines.extend(
            f.refs
                .lines(col, f.x.as_ref(), &ag)
                .into_iter()
                .map(|mut l| {
                    l.label = format!(
                        "{}: {}",
                        metric_label(col).0.trim_end_matches(" (s)"),
                        l.label
                    );
                    l
                }),
        );
    }
    let gname = f.g_name(cg);
    let fig = BarFigure {
        title: format!("{}: minimum navigation delay{gname}", f.title_base),
        subtitle: f.subtitle.clone(),
        x_label: f.x_label.clone(),
        y_label: "d_min(n, m) (s)".into(),
        categories: f.cats_x.clone(),
        groups: dmin_metrics.iter().map(|c| metric_label(c).0).collect(),
        data,
        lines: lines.clone(),
    };
    let stem = f.per_g_stem(cg, "dmin");
    plot::save(&fig, &stem)?;
    let cap = format!(
        "Minimum navigation delay d_min(n, m) (mean of the m fastest n consecutive trips of any agent; bars: median, error bars: quartiles){gname}; {facet_name}; {runs} ({seeds}).{}",
        describe_lines(&lines)
    );
    emit(md, written, &stem, f.out, cap)
}

/// The forager entropy over time (median and quartile band) per value of x, with the random
/// swarm's, for g = `cg`; nothing when no cell kept the series.
fn entropy_figure(md: &mut String, written: &mut Vec<Written>, f: &Facet, cg: &str) -> Result<()> {
    let Facet {
        facet_name,
        runs,
        seeds,
        ..
    } = f;
    let mut series = Vec::new();
    for cx in &f.cats_x {
        let rs = f.cell_rows(cx, cg);
        if let Some(s) = entropy_series(&rs) {
            let label = match &f.x {
                Some(d) => format!("{} = {cx}", d.label),
                None => f.block.name.clone(),
            };
            series.push((label, s.0, s.1));
        }
    }
    if !f.refs.random.is_empty() {
        let ag = f.agents_for(cg);
        if ag.len() == 1 {
            let rs: Vec<&Row> = f
                .refs
                .random
                .iter()
                .copied()
                .filter(|r| get(r, "agents") == ag[0])
                .collect();
            if let Some(s) = entropy_series(&rs) {
                series.push(("random swarm".into(), s.0, s.1));
            }
        }
    }
    if series.is_empty() {
        return Ok(());
    }
    let gname = f.g_name(cg);
    let fig = BandFigure {
        title: format!("{}: forager entropy over time{gname}", f.title_base),
        subtitle: f.subtitle.clone(),
        x_label: "time (s)".into(),
        y_label: "normalised social entropy S / S_max".into(),
        series,
    };
    let stem = f.per_g_stem(cg, "entropy");
    plot::save(&fig, &stem)?;
    let cap = format!(
        "Hierarchic social entropy of the foragers (normalised by S_max of uniform placements) over time: median and quartile band{gname}; {facet_name}; {runs} ({seeds})."
    );
    emit(md, written, &stem, f.out, cap)
}

/// The table's metric columns: `metrics`, then the trips, beacons and convergence time.
fn table_columns(metrics: &[String]) -> Vec<String> {
    let mut cols: Vec<String> = metrics.to_vec();
    for c in ["trips_in_window", "beacons_final", "convergence_time_s"] {
        if !cols.iter().any(|m| m == c) {
            cols.push(c.into());
        }
    }
    cols
}

/// The table of medians [q1, q3] per cell.
fn median_table_md(md: &mut String, f: &Facet, metrics: &[String]) -> Result<()> {
    let cols = table_columns(metrics);
    writeln!(md, "Median [q1, q3] per cell:\n")?;
    let mut head = String::from("|");
    for d in f.x.iter().chain(f.g.iter()) {
        let _ = write!(head, " {} |", d.label);
    }
    let _ = write!(head, " runs |");
    for c in &cols {
        let _ = write!(head, " {} |", metric_label(c).0);
    }
    // route occupancy: in how many runs the first route was the busier one
    let routes = cols.iter().any(|c| c == "route_share");
    if routes {
        let _ = write!(head, " first route busier (runs) |");
    }
    writeln!(md, "{head}")?;
    writeln!(
        md,
        "{}",
        head.chars()
            .map(|c| if c == '|' { '|' } else { '-' })
            .collect::<String>()
    )?;
    for cx in &f.cats_x {
        for cg in &f.cats_g {
            let rs = f.cell_rows(cx, cg);
            if rs.is_empty() {
                continue;
            }
            writeln!(
                md,
                "{}",
                median_table_row(f, (cx.as_str(), cg.as_str()), &rs, &cols, routes)
            )?;
        }
    }
    writeln!(md)?;
    Ok(())
}

/// One row of the table of medians: the cell (x = `cx`, g = `cg`, rows `rs`).
fn median_table_row(
    f: &Facet,
    (cx, cg): (&str, &str),
    rs: &[&Row],
    cols: &[String],
    routes: bool,
) -> String {
    let mut line = String::from("|");
    if f.x.is_some() {
        let _ = write!(line, " {cx} |");
    }
    if f.g.is_some() {
        let _ = write!(line, " {cg} |");
    }
    let _ = write!(line, " {} |", rs.len());
    for c in cols {
        let v: Vec<f64> = rs.iter().filter_map(|r| value(r, c)).collect();
        match box_stats(&v) {
            Some(bs) => {
                let _ = write!(
                    line,
                    " {} [{}, {}] |",
                    fmt_num(bs.median),
                    fmt_num(bs.q1),
                    fmt_num(bs.q3)
                );
            }
            None => {
                let _ = write!(line, " – |");
            }
        }
    }
    if routes {
        let v: Vec<f64> = rs.iter().filter_map(|r| value(r, "route_share")).collect();
        let busier = v.iter().filter(|&&x| x > 0.5).count();
        let _ = write!(line, " {busier}/{} |", v.len());
    }
    line
}

/// Times and per-time values of the entropy series of `rows`.
fn entropy_series(rows: &[&Row]) -> Option<(Vec<f64>, Vec<Vec<f64>>)> {
    let every: f64 = rows
        .iter()
        .find_map(|r| get(r, "entropy_every_s").parse().ok())?;
    let mut per_t: Vec<Vec<f64>> = Vec::new();
    for r in rows {
        for (i, v) in get(r, "entropy_series").split(';').enumerate() {
            if per_t.len() <= i {
                per_t.push(Vec::new());
            }
            if let Ok(x) = v.parse::<f64>() {
                per_t[i].push(x);
            }
        }
    }
    if per_t.is_empty() {
        return None;
    }
    let ts = (0..per_t.len()).map(|i| i as f64 * every).collect();
    Some((ts, per_t))
}

fn describe_lines(lines: &[RefLine]) -> String {
    let mut seen: Vec<String> = Vec::new();
    for l in lines {
        let s = match l.kind {
            LineKind::LowerBound => format!("dashed grey: {}", l.label),
            LineKind::Random => format!("dashed red: {}", l.label),
            LineKind::Reference => format!("dotted blue: {}", l.label),
        };
        if !seen.contains(&s) {
            seen.push(s);
        }
    }
    if seen.is_empty() {
        String::new()
    } else {
        format!(" Lines — {}.", seen.join("; "))
    }
}

fn emit(
    md: &mut String,
    written: &mut Vec<Written>,
    stem: &Path,
    out: &Path,
    caption: String,
) -> Result<()> {
    let rel = |ext: &str| {
        stem.with_extension(ext)
            .strip_prefix(out)
            .map(|p| p.display().to_string())
            .unwrap_or_else(|_| stem.with_extension(ext).display().to_string())
    };
    let w = Written {
        path_png: rel("png"),
        path_svg: rel("svg"),
        caption,
    };
    writeln!(
        md,
        "![{}]({})\n\n*{}* ([SVG]({}))\n",
        w.caption.split(';').next().unwrap_or(""),
        w.path_png,
        w.caption,
        w.path_svg
    )?;
    written.push(w);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A study of one block `g` sweeping ε over 0.1 and 0.2 (plus `extra` study-file text).
    fn study(extra: &str) -> StudyFile {
        toml::from_str(&format!(
            "title = \"t\"\nbase = \"base.toml\"\nruns = 3\nduration = 100.0\n{extra}\n\
             [[grid]]\nname = \"g\"\naxes = [{{ key = \"controller.epsilon\", values = [0.1, 0.2] }}]\n"
        ))
        .unwrap()
    }

    fn row(fields: &[(&str, &str)]) -> Row {
        fields
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect()
    }

    /// Rows of block `g` in world `w`, model `particle`: (ε, seed, nav delay, route share).
    fn rows() -> Vec<Row> {
        [
            ("0.1", "1", "10", "0.6"),
            ("0.1", "2", "20", "0.4"),
            ("0.1", "3", "30", "0.7"),
            ("0.2", "1", "4", "0.2"),
            ("0.2", "2", "8", "0.6"),
            ("0.2", "3", "", ""),
        ]
        .iter()
        .map(|(eps, seed, delay, share)| {
            row(&[
                ("block", "g"),
                ("world", "w"),
                ("model", "particle"),
                ("agents", "21"),
                ("seed", seed),
                ("controller.epsilon", eps),
                ("nav_delay_all_s", delay),
                ("route_share", share),
            ])
        })
        .collect()
    }

    /// A scratch directory, removed when dropped.
    struct Scratch(PathBuf);

    impl Drop for Scratch {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn scratch(name: &str) -> Scratch {
        let d = std::env::temp_dir().join(format!("report-test-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(d.join("figures")).unwrap();
        Scratch(d)
    }

    /// Run `f` on the one facet of the block of `sf` over `all`.
    fn with_facet<T>(sf: &StudyFile, all: &[Row], dir: &Path, f: impl FnOnce(&Facet) -> T) -> T {
        let b = &sf.grid[0];
        let brows: Vec<&Row> = all.iter().filter(|r| get(r, "block") == b.name).collect();
        let figdir = dir.join("figures");
        let inp = BlockInput {
            sf,
            block: b,
            brows: &brows,
            all,
            metrics: &sf.metrics,
            figdir: &figdir,
            out: dir,
        };
        let ds = dims(b);
        let fs = facets(&brows, &[]);
        assert_eq!(fs, vec![("w".to_string(), "particle".to_string(), vec![])]);
        let facet = Facet::new(&inp, ds.first().cloned(), None, &[], ("w", "particle", &[]));
        f(&facet)
    }

    #[test]
    fn median_table_has_one_row_per_cell_with_median_and_quartiles() {
        let sf = study("");
        let all = rows();
        let dir = scratch("table");
        let metrics = vec!["nav_delay_all_s".to_string(), "route_share".to_string()];
        let md = with_facet(&sf, &all, &dir.0, |f| {
            let mut md = String::new();
            median_table_md(&mut md, f, &metrics).unwrap();
            md
        });
        let lines: Vec<&str> = md.lines().collect();
        assert_eq!(lines[0], "Median [q1, q3] per cell:");
        assert_eq!(
            lines[2],
            "| ε | runs | navigation delay, all agents (s) | share of route forager-steps on \
             the first route | trips in the window | beacons at the end | convergence time \
             S→T→S (s) | first route busier (runs) |"
        );
        assert!(lines[3].starts_with("|---|------|-----"), "{}", lines[3]);
        assert_eq!(lines[3].chars().count(), lines[2].chars().count());
        // ε = 0.1: delays 10, 20, 30; shares 0.4, 0.6, 0.7 (two above 0.5); no trips or
        // beacons columns in the rows (–); no convergence time (∞)
        assert_eq!(
            lines[4],
            "| 0.1 | 3 | 20 [15, 25] | 0.600 [0.500, 0.650] | – | – | ∞ [∞, ∞] | 2/3 |"
        );
        // ε = 0.2: delays 4, 8 and one run without a trip (∞); shares 0.2, 0.6 (one missing)
        assert_eq!(
            lines[5],
            "| 0.2 | 3 | 8.00 [6.00, ∞] | 0.400 [0.300, 0.500] | – | – | ∞ [∞, ∞] | 1/2 |"
        );
        assert_eq!(lines.len(), 7);
        assert_eq!(lines[6], "");
    }

    #[test]
    fn table_columns_add_trips_beacons_and_convergence_once() {
        let cols = table_columns(&["beacons_final".to_string(), "nav_delay_all_s".to_string()]);
        assert_eq!(
            cols,
            [
                "beacons_final",
                "nav_delay_all_s",
                "trips_in_window",
                "convergence_time_s"
            ]
        );
    }

    #[test]
    fn box_figure_writes_svg_and_png_and_counts_runs_without_trips() {
        let sf = study("");
        let all = rows();
        let dir = scratch("box");
        let (md, written, data) = with_facet(&sf, &all, &dir.0, |f| {
            let mut md = String::new();
            let mut written = Vec::new();
            let data = box_figure(&mut md, &mut written, f, "nav_delay_all_s").unwrap();
            (md, written, data)
        });
        assert_eq!(
            data,
            vec![
                vec![vec![10.0, 20.0, 30.0]],
                vec![vec![4.0, 8.0, f64::INFINITY]]
            ]
        );
        for ext in ["svg", "png"] {
            let p = dir
                .0
                .join(format!("figures/g-w-particle-nav_delay_all_s-box.{ext}"));
            assert!(std::fs::metadata(&p).unwrap().len() > 0, "{}", p.display());
        }
        let svg =
            std::fs::read_to_string(dir.0.join("figures/g-w-particle-nav_delay_all_s-box.svg"))
                .unwrap();
        assert!(
            svg.contains("1×∞"),
            "the run without a trip is marked above its box"
        );
        assert_eq!(written.len(), 1);
        assert_eq!(
            written[0].path_png,
            "figures/g-w-particle-nav_delay_all_s-box.png"
        );
        assert_eq!(
            written[0].path_svg,
            "figures/g-w-particle-nav_delay_all_s-box.svg"
        );
        let caption = "navigation delay, all agents (s) against ε; w, particle; 3 runs per cell \
                       (seeds 1–3), window 50–100 s. 1 runs without a trip are counted as ∞.";
        assert_eq!(written[0].caption, caption);
        assert_eq!(
            md,
            format!(
                "![navigation delay, all agents (s) against ε](figures/g-w-particle-nav_delay_all_s-box.png)\n\n\
                 *{caption}* ([SVG](figures/g-w-particle-nav_delay_all_s-box.svg))\n\n"
            )
        );
    }

    #[test]
    fn heat_figure_needs_two_swept_dimensions() {
        let sf = study("");
        let all = rows();
        let dir = scratch("heat");
        let (md, written) = with_facet(&sf, &all, &dir.0, |f| {
            let mut md = String::new();
            let mut written = Vec::new();
            let data = cell_values(f, "nav_delay_all_s");
            heat_figure(&mut md, &mut written, f, "nav_delay_all_s", &data).unwrap();
            (md, written)
        });
        assert!(md.is_empty());
        assert!(written.is_empty());
        assert_eq!(std::fs::read_dir(dir.0.join("figures")).unwrap().count(), 0);
    }

    #[test]
    fn entropy_figure_draws_the_cells_with_a_series_only() {
        let sf = study("");
        let mut all = rows();
        let dir = scratch("entropy");
        let (md, written) = with_facet(&sf, &all, &dir.0, |f| {
            let mut md = String::new();
            let mut written = Vec::new();
            entropy_figure(&mut md, &mut written, f, "").unwrap();
            (md, written)
        });
        assert!(md.is_empty() && written.is_empty(), "no series: no figure");
        for r in all
            .iter_mut()
            .filter(|r| get(r, "controller.epsilon") == "0.1")
        {
            r.insert("entropy_every_s".into(), "10".into());
            r.insert("entropy_series".into(), "0.5;0.25;0.125".into());
        }
        assert_eq!(
            entropy_series(&all.iter().take(3).collect::<Vec<_>>()),
            Some((
                vec![0.0, 10.0, 20.0],
                vec![vec![0.5; 3], vec![0.25; 3], vec![0.125; 3]]
            ))
        );
        let (md, written) = with_facet(&sf, &all, &dir.0, |f| {
            let mut md = String::new();
            let mut written = Vec::new();
            entropy_figure(&mut md, &mut written, f, "").unwrap();
            (md, written)
        });
        assert_eq!(written.len(), 1);
        assert_eq!(written[0].path_png, "figures/g-w-particle-entropy.png");
        assert!(dir.0.join("figures/g-w-particle-entropy.svg").exists());
        let svg = std::fs::read_to_string(dir.0.join("figures/g-w-particle-entropy.svg")).unwrap();
        assert!(svg.contains("ε = 0.1") && !svg.contains("ε = 0.2"));
        assert!(md.starts_with("![Hierarchic social entropy of the foragers"));
        assert!(md.contains("; w, particle; 3 runs per cell (seeds 1–3).*"));
    }

    #[test]
    fn random_swarm_rows_give_the_random_baseline_block_and_reference_lines() {
        let sf = study("random_baseline = true\nmetrics = [\"nav_delay_all_s\"]");
        let mut all = rows();
        for (agents, delay) in [("21", "50"), ("11", "70"), ("21", "60")] {
            all.push(row(&[
                ("block", RANDOM_BLOCK),
                ("world", "w"),
                ("model", "particle"),
                ("agents", agents),
                ("swarm.agents", agents),
                ("nav_delay_all_s", delay),
            ]));
        }
        let b = blocks(&sf, &all);
        assert_eq!(b.len(), 2);
        let r = &b[1];
        assert_eq!(r.name, RANDOM_BLOCK);
        assert_eq!(r.baseline, Some(study::Baseline::Random));
        assert_eq!(r.axes[0].column(), "swarm.agents");
        assert_eq!(r.axes[0].value_texts(), ["11", "21"]);
        // the block's rows all have N = 21: the random swarm's median at N = 21 is 55
        let dir = scratch("refs");
        let lines = with_facet(&sf, &all, &dir.0, |f| {
            assert_eq!(f.refs.random.len(), 3);
            assert!(f.refs.reference.is_empty());
            f.refs.lines("nav_delay_all_s", f.x.as_ref(), &f.agents)
        });
        assert_eq!(lines.len(), 1);
        assert_eq!(lines[0].label, "random swarm (median 55)");
        assert_eq!(lines[0].y, 55.0);
        assert_eq!(
            describe_lines(&lines),
            " Lines — dashed red: random swarm (median 55)."
        );
    }
}
