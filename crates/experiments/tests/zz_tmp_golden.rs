//! TEMPORARY golden harness for the refactor (to be deleted): the original sources
//! (/tmp/orig) against the library, on the same inputs.
#![allow(dead_code, unused_imports, missing_docs, clippy::all)]
use std::path::{Path, PathBuf};
#[path = "/tmp/orig/cover.rs"]
mod cover;
#[path = "/tmp/orig/plot.rs"]
mod plot;
#[path = "/tmp/orig/render.rs"]
mod render;
#[path = "/tmp/orig/report.rs"]
mod report;
#[path = "/tmp/orig/stats.rs"]
mod stats;
#[path = "/tmp/orig/study.rs"]
mod study;
#[path = "/tmp/orig/sweep.rs"]
mod sweep;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let p = e.path();
        let q = to.join(e.file_name());
        if p.is_dir() {
            copy_dir(&p, &q);
        } else {
            std::fs::copy(&p, &q).unwrap();
        }
    }
}

fn traces(d: &Path, out: &mut Vec<PathBuf>) {
    let Ok(rd) = std::fs::read_dir(d) else { return };
    let mut v: Vec<_> = rd.map(|e| e.unwrap().path()).collect();
    v.sort();
    for p in v {
        if p.is_dir() {
            traces(&p, out);
        } else if p.file_name().unwrap() == "trace.csv" {
            out.push(p.parent().unwrap().to_path_buf());
        }
    }
}

fn studies(dir: &Path) -> Vec<(String, PathBuf)> {
    let c = root().join("configs");
    let a = format!(
        r#"title = "small A"
thesis = "test"
description = "three dims, reference, random"
base = "{sym}"
worlds = ["{sym}", "{noob}"]
runs = 3
seed0 = 5
duration = 400.0
metric_window = [200.0, 400.0]
set = {{ "metrics.dmin" = [[2, 3], [1, 2]] }}
random_baseline = true
reference = "ref"
entropy_every = 10.0
metrics = ["nav_delay_all_s", "dmin_2_3_s", "dmin_1_2_s", "first_food_time_s", "beacons_final"]
keep = ["summary", "trips", "trace"]
keep_runs = 1
trace_every = 40

[[grid]]
name = "grid"
title = "eps x rho"
set = {{ "controller.rho_v" = 0.01 }}
axes = [
  {{ key = "controller.epsilon", values = [0.25, 1.0], label = "ε" }},
  {{ key = "swarm.agents", values = [11, 17] }},
  {{ key = "controller.rho_w", values = [0.001, 0.01] }},
]

[[grid]]
name = "ref"
set = {{ "swarm.agents" = 11 }}

[[grid]]
name = "var"
variant_label = "ctl"
variants = [ {{ name = "thesis" }}, {{ name = "ext", set = {{ "controller.stall_steps" = 10 }} }} ]
axes = [ {{ key = "swarm.agents", values = [11, 17] }} ]
"#,
        sym = c.join("symmetric.toml").display(),
        noob = c.join("no-obstacle.toml").display()
    );
    let b = format!(
        r#"title = "small B"
base = "{asym}"
models = ["particle"]
runs = {{ particle = 2 }}
seed0 = 1
duration = 600.0
set = {{ "swarm.agents" = 15, "metrics.routes" = [[-0.3, 0.15, 0.3, 1.25], [-0.3, -1.25, 0.3, -0.75]], "metrics.dmin" = [[2, 2]] }}
metrics = ["route_share", "nav_delay_foragers_s", "dmin_2_2_s"]

[[grid]]
name = "readings"
variant_label = "reading"
variants = [ {{ name = "SPEC" }}, {{ name = "eps", set = {{ "controller.epsilon" = 1.0 }} }} ]

[[grid]]
name = "random"
title = "random swarm"
baseline = "random"
variants = [ {{ name = "uniform" }} ]
"#,
        asym = c.join("asymmetric.toml").display()
    );
    let t = format!(
        r#"title = "small tours"
base = "{tour}"
worlds = ["{tour}", "{cross}"]
runs = 2
seed0 = 1
duration = 900.0
random_baseline = true
entropy_every = 30.0
metrics = ["tours_in_window", "nav_delay_foragers_s"]
keep = ["trace"]
keep_runs = 1
trace_every = 20

[[grid]]
name = "swarm"
axes = [{{ key = "controller.epsilon", values = [0.5, 1.0] }}]
"#,
        tour = c.join("tour.toml").display(),
        cross = c.join("tour-crossing.toml").display()
    );
    let mut v = Vec::new();
    for (n, s) in [("a", a), ("b", b), ("t", t)] {
        let p = dir.join(format!("{n}.toml"));
        std::fs::write(&p, s).unwrap();
        v.push((n.to_string(), p));
    }
    v
}

macro_rules! stage {
    ($sweep:path, $report:path, $render:path, $work:expr, $input:expr, $dir:expr, $fill:expr) => {{
        use $render as rd;
        use $report as rp;
        use $sweep as sw;
        let work: &Path = $work;
        let input: &Path = $input;
        for (name, study) in studies($dir) {
            let sout = work.join("sweep").join(&name);
            sw::run(sw::SweepArgs {
                study: study.clone(),
                out: Some(sout.clone()),
                jobs: Some(2),
                runs: None,
                models: vec![],
                fresh: true,
                dry_run: false,
            })
            .unwrap();
            let inp = input.join(&name);
            if $fill {
                let _ = std::fs::remove_dir_all(&inp);
                copy_dir(&sout, &inp);
            }
            for (k, metrics) in [
                ("default", vec![]),
                (
                    "custom",
                    vec![
                        "trips_in_window".to_string(),
                        "convergence_time_s".into(),
                        "dmin_2_3_s".into(),
                    ],
                ),
            ] {
                rp::run(rp::ReportArgs {
                    dir: inp.clone(),
                    out: Some(work.join("report").join(&name).join(k)),
                    metrics,
                })
                .unwrap();
            }
            let mut ts = Vec::new();
            traces(&inp.join("runs"), &mut ts);
            for (i, tdir) in ts.iter().enumerate() {
                let rdir = work.join("render").join(&name);
                std::fs::create_dir_all(&rdir).unwrap();
                rd::run(rd::RenderArgs {
                    run: tdir.clone(),
                    config: None,
                    time: Some(150.0),
                    gif: i % 3 == 0,
                    png_out: Some(rdir.join(format!("{i}.png"))),
                    gif_out: Some(rdir.join(format!("{i}.gif"))),
                    width: 500,
                    fps: 10,
                    frame_every: 2,
                    ranges: i % 2 == 0,
                })
                .unwrap();
            }
        }
    }};
}

#[test]
#[ignore]
fn golden() {
    let base = PathBuf::from(std::env::var("GOLDEN_DIR").unwrap());
    let _ = std::fs::remove_dir_all(&base);
    std::fs::create_dir_all(base.join("studies")).unwrap();
    let input = base.join("input");
    stage!(
        crate::sweep,
        crate::report,
        crate::render,
        &base.join("old"),
        &input,
        &base.join("studies"),
        true
    );
    stage!(
        swarm_experiments::sweep,
        swarm_experiments::report,
        swarm_experiments::render,
        &base.join("new"),
        &input,
        &base.join("studies"),
        false
    );
}
