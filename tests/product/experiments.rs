//! The experiments commands end to end: `sweep` into runs.csv (deterministic, resumable,
//! strict about bad study files), `report` and `render` producing decodable figures.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bin() -> Command {
    swarm_tests::orchestrator()
}

fn configs() -> PathBuf {
    swarm_tests::root().join("configs")
}

/// A test's scratch folder, removed when the test passes (kept for inspection when it fails).
struct Tmp(PathBuf);

impl std::ops::Deref for Tmp {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl Drop for Tmp {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

fn tmp(name: &str) -> Tmp {
    let d = std::env::temp_dir().join(format!("orch-exp-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    Tmp(d)
}

fn run(cmd: &mut Command) -> Output {
    let out = cmd.output().expect("orchestrator runs");
    assert!(
        out.status.success(),
        "{cmd:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A small study: 2 × 2 cells of 3 seeds plus 3 random-swarm runs, 21 agents, 40 s.
fn small_study(dir: &Path) -> PathBuf {
    let text = format!(
        r#"title = "small"
thesis = "test"
base = "{}"
runs = 3
seed0 = 5
duration = 40.0
metric_window = [20.0, 40.0]
set = {{ "swarm.agents" = 21, "metrics.dmin" = [[2, 3]] }}
random_baseline = true
entropy_every = 10.0
metrics = ["nav_delay_all_s", "dmin_2_3_s"]
keep = ["summary", "trips", "trace"]
keep_runs = 1
trace_every = 5

[[grid]]
name = "grid"
axes = [
  {{ key = "controller.epsilon", values = [0.01, 0.25] }},
  {{ key = "controller.rho_v", values = [0.001, 0.01] }},
]
"#,
        configs().join("symmetric.toml").display()
    );
    let p = dir.join("small.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn sweep(study: &Path, out: &Path, extra: &[&str]) -> String {
    let o = run(bin()
        .arg("sweep")
        .arg(study)
        .arg("--out")
        .arg(out)
        .args(extra));
    String::from_utf8_lossy(&o.stderr).to_string()
}

fn data_lines(p: &Path) -> Vec<String> {
    std::fs::read_to_string(p)
        .unwrap()
        .lines()
        .skip(1)
        .map(String::from)
        .collect()
}

#[test]
fn sweep_writes_one_row_per_run_and_ignores_the_job_count() {
    let d = tmp("sweep");
    let study = small_study(&d);
    sweep(&study, &d.join("a"), &["--jobs", "1"]);
    sweep(&study, &d.join("b"), &["--jobs", "2"]);
    let a = std::fs::read_to_string(d.join("a/runs.csv")).unwrap();
    let b = std::fs::read_to_string(d.join("b/runs.csv")).unwrap();
    assert_eq!(a, b, "runs.csv must not depend on --jobs");
    let mut rd = csv_rows(&a);
    let header = rd.remove(0);
    for col in [
        "key",
        "block",
        "world",
        "model",
        "seed",
        "controller.epsilon",
        "controller.rho_v",
        "nav_delay_all_s",
        "nav_delay_foragers_s",
        "dmin_2_3_s",
        "commit",
        "entropy_series",
    ] {
        assert!(
            header.iter().any(|h| h == col),
            "no column {col}: {header:?}"
        );
    }
    assert_eq!(rd.len(), 4 * 3 + 3, "cells × seeds + random baseline");
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let keys: std::collections::HashSet<&String> = rd.iter().map(|r| &r[col("key")]).collect();
    assert_eq!(keys.len(), rd.len(), "job keys are unique");
    let seeds: Vec<&str> = rd.iter().map(|r| r[col("seed")].as_str()).collect();
    assert_eq!(&seeds[..3], ["5", "6", "7"]);
    assert_eq!(rd[0][col("controller.epsilon")], "0.01");
    assert_eq!(rd[3][col("controller.rho_v")], "0.01");
    assert_eq!(rd[6][col("controller.epsilon")], "0.25");
    let random: Vec<_> = rd
        .iter()
        .filter(|r| r[col("baseline")] == "random")
        .collect();
    assert_eq!(random.len(), 3);
    for r in &rd {
        assert_eq!(r[col("agents")], "21");
        assert_eq!(r[col("model")], "particle");
        // 40 s every 10 s: t = 0, 10, 20, 30, 40
        assert_eq!(r[col("entropy_series")].split(';').count(), 5);
        let lb: f64 = r[col("lower_bound_s")].parse().unwrap();
        assert!((lb - 7.457).abs() < 0.01, "lower bound {lb}");
    }
    // Per-run files for the first seed of every cell only.
    let kept: Vec<PathBuf> = walk(&d.join("a/runs"))
        .into_iter()
        .filter(|p| p.ends_with("trace.csv"))
        .collect();
    assert_eq!(kept.len(), 4 + 1, "{kept:?}");
    assert!(kept.iter().all(|p| p.to_string_lossy().contains("seed-5")));
    assert!(d.join("a/study.toml").exists() && d.join("a/sweep.json").exists());
}

fn csv_rows(text: &str) -> Vec<Vec<String>> {
    // The test's own minimal CSV split (no field of these files contains a comma).
    text.lines()
        .map(|l| l.split(',').map(String::from).collect())
        .collect()
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        let p = e.path();
        let q = to.join(e.file_name());
        if p.is_dir() {
            copy_dir(&p, &q);
        } else {
            std::fs::copy(&p, &q).unwrap();
        }
    }
}

fn walk(d: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir(d) {
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                out.extend(walk(&p));
            } else {
                out.push(p);
            }
        }
    }
    out
}

#[test]
fn an_interrupted_sweep_resumes_and_runs_only_the_missing_jobs() {
    let d = tmp("resume");
    let study = small_study(&d);
    let full = d.join("full");
    sweep(&study, &full, &[]);
    let whole = std::fs::read(full.join("runs.csv")).unwrap();
    let total = data_lines(&full.join("runs.csv")).len();

    // Cut the file in the middle of a line, as a kill during a write would.
    let part = d.join("part");
    copy_dir(&full.join("runs"), &part.join("runs"));
    std::fs::write(part.join("runs.csv"), &whole[..whole.len() / 2]).unwrap();
    let kept = String::from_utf8_lossy(&whole[..whole.len() / 2])
        .matches('\n')
        .count()
        - 1; // header
    let log = sweep(&study, &part, &[]);
    let missing = total - kept;
    assert!(
        log.contains(&format!("{kept} already in")) && log.contains(&format!("{missing} to run")),
        "{log}"
    );
    assert!(log.contains(&format!("ran {missing} runs")), "{log}");
    let mut a = data_lines(&full.join("runs.csv"));
    let mut b = data_lines(&part.join("runs.csv"));
    assert_eq!(a, b, "the resumed file equals a fresh one, in order");
    a.sort();
    b.sort();
    assert_eq!(a, b);

    // A complete file: nothing runs again.
    let log = sweep(&study, &part, &[]);
    assert!(log.contains("0 to run"), "{log}");
    // A kept run whose files went missing is run again, and its row does not change.
    let kept_dirs: Vec<PathBuf> = walk(&part.join("runs"))
        .into_iter()
        .filter(|p| p.ends_with("config.toml"))
        .collect();
    std::fs::remove_dir_all(kept_dirs[0].parent().unwrap()).unwrap();
    let log = sweep(&study, &part, &[]);
    assert!(log.contains("1 to run"), "{log}");
    assert_eq!(
        data_lines(&part.join("runs.csv")),
        data_lines(&full.join("runs.csv"))
    );

    // --runs 1 on a fresh directory, then the full study: only the remaining seeds run.
    let quick = d.join("quick");
    sweep(&study, &quick, &["--runs", "1"]);
    assert_eq!(data_lines(&quick.join("runs.csv")).len(), 4 + 1);
    let log = sweep(&study, &quick, &[]);
    assert!(log.contains(&format!("{} to run", total - 5)), "{log}");
    assert_eq!(std::fs::read(quick.join("runs.csv")).unwrap(), whole);
}

#[test]
fn bad_study_files_fail_before_running_naming_the_key() {
    let d = tmp("bad");
    let base = configs().join("symmetric.toml");
    let head = format!(
        "title = \"bad\"\nbase = \"{}\"\nruns = 2\nduration = 20.0\n",
        base.display()
    );
    let cases: [(&str, &[&str]); 7] = [
        ("rnus = 3\n[[grid]]\nname = \"a\"\n", &["rnus"]),
        (
            "[[grid]]\nname = \"a\"\naxes = [{ key = \"controller.epsilon\", values = [] }]\n",
            &["controller.epsilon", "empty grid"],
        ),
        (
            "[[grid]]\nname = \"a\"\naxes = [{ key = \"controller.epsilon\", values = [0.1, 2.0] }]\n",
            &["controller.epsilon", "grid `a`"],
        ),
        (
            "[[grid]]\nname = \"a\"\naxes = [{ key = \"radio.rnage\", values = [0.1] }]\n",
            &["rnage"],
        ),
        ("[[grid]]\nname = \"a\"\nvaraints = []\n", &["varaints"]),
        ("", &["grid"]),
        (
            "[[grid]]\nname = \"a\"\nset = { \"swarm.agents\" = 0 }\n",
            &["swarm.agents"],
        ),
    ];
    for (i, (body, needles)) in cases.iter().enumerate() {
        let p = d.join(format!("bad{i}.toml"));
        std::fs::write(&p, format!("{head}{body}")).unwrap();
        let out_dir = d.join(format!("out{i}"));
        let o = bin()
            .arg("sweep")
            .arg(&p)
            .arg("--out")
            .arg(&out_dir)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "case {i} should fail");
        assert!(!err.contains("panicked"), "case {i} panicked: {err}");
        assert!(err.contains(&format!("bad{i}.toml")), "case {i}: {err}");
        for n in *needles {
            assert!(err.contains(n), "case {i}: `{n}` not in {err}");
        }
        assert!(!out_dir.exists(), "case {i}: nothing may be written");
    }
}

fn decode_png(p: &Path) -> (u32, u32, usize) {
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(p).unwrap()));
    let mut r = dec
        .read_info()
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let mut buf = vec![0; r.output_buffer_size()];
    let info = r.next_frame(&mut buf).unwrap();
    let px = &buf[..info.buffer_size()];
    let colours: std::collections::HashSet<&[u8]> = px.chunks(3).collect();
    (info.width, info.height, colours.len())
}

#[test]
fn report_draws_decodable_png_and_svg_figures_and_a_markdown_report() {
    let d = tmp("report");
    let study = small_study(&d);
    let out = d.join("res");
    sweep(&study, &out, &[]);
    run(bin().arg("report").arg(&out));
    let figs = walk(&out.join("figures"));
    let pngs: Vec<&PathBuf> = figs
        .iter()
        .filter(|p| p.extension().is_some_and(|e| e == "png"))
        .collect();
    let svgs: Vec<&PathBuf> = figs
        .iter()
        .filter(|p| p.extension().is_some_and(|e| e == "svg"))
        .collect();
    assert!(!pngs.is_empty() && pngs.len() == svgs.len(), "{figs:?}");
    for kind in ["-box", "-heat", "-entropy", "-dmin"] {
        assert!(
            pngs.iter().any(|p| p.to_string_lossy().contains(kind)),
            "no {kind} figure in {pngs:?}"
        );
    }
    for p in &pngs {
        let (w, h, colours) = decode_png(p);
        assert!(w >= 400 && h >= 300, "{}: {w}×{h}", p.display());
        assert!(colours > 5, "{} looks blank", p.display());
    }
    for p in &svgs {
        let s = std::fs::read_to_string(p).unwrap();
        assert!(
            s.contains("<svg") && s.trim_end().ends_with("</svg>"),
            "{}",
            p.display()
        );
        assert!(s.contains("<text"), "{} has no text", p.display());
    }
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("# small"), "{md}");
    assert!(md.contains("commit `"), "the report names the commit");
    assert!(md.contains("seeds 5–7"), "the report names the seeds");
    assert!(
        md.contains("3 runs per cell"),
        "captions give the run count"
    );
    assert!(md.contains("](figures/"), "figures are linked");
}

#[test]
fn render_draws_a_png_snapshot_and_a_gif_of_the_run() {
    let d = tmp("render");
    let run_dir = d.join("run");
    run(bin()
        .arg("sim")
        .arg(configs().join("symmetric.toml"))
        .args(["--agents", "21", "--duration", "30", "--trace-every", "5"])
        .arg("--out")
        .arg(&run_dir));
    assert!(
        run_dir.join("config.toml").exists(),
        "sim --out writes config.toml"
    );
    run(bin()
        .arg("render")
        .arg(&run_dir)
        .args(["--time", "20", "--width", "500"]));
    let png = run_dir.join("frame-20s.png");
    let (w, h, colours) = decode_png(&png);
    assert_eq!(w, 500);
    assert!(h > 300, "{h}");
    assert!(colours > 5, "the frame looks blank");
    let gif_path = d.join("anim.gif");
    run(bin()
        .arg("render")
        .arg(&run_dir)
        .args(["--gif", "--width", "400"])
        .arg("--gif-out")
        .arg(&gif_path));
    let mut opts = gif::DecodeOptions::new();
    opts.set_color_output(gif::ColorOutput::RGBA);
    let mut dec = opts
        .read_info(std::fs::File::open(&gif_path).unwrap())
        .unwrap();
    let mut frames = 0;
    while dec.read_next_frame().unwrap().is_some() {
        frames += 1;
    }
    assert_eq!(frames, 7, "t = 0, 5, …, 30 s");
    // A sweep's kept run renders the same way.
    let o = bin().arg("render").arg(d.join("missing")).output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("no trace"));
}
