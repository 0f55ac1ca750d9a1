//! The orchestrator binary: bad input fails with a message naming the file and key, and
//! `--jobs` does not change results.

use swarm_tests::{orchestrator, strip_timing};

/// `orchestrator ARGS` fails, without a panic, with every one of `needles` on stderr.
pub(crate) fn fails_with(args: &[&str], needles: &[&str]) {
    let out = orchestrator().args(args).output().expect("runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{args:?} should fail");
    assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    for n in needles {
        assert!(err.contains(n), "{args:?}: `{n}` not in: {err}");
    }
}

#[test]
fn bad_configs_fail_before_running_naming_file_and_key() {
    let dir = std::env::temp_dir().join(format!("swarm-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "[world]\nsize = [3.0, 2.5]\nnest = [-1.0, 0.0]\nfood = [1.0, 0.0]\n[radio]\nrange = 0.4\nbogus = 1\n").unwrap();
    let bad_s = bad.to_str().unwrap();
    fails_with(&["sim", bad_s], &["bad.toml", "radio", "unknown field"]);
    fails_with(
        &[
            "sim",
            "configs/symmetric.toml",
            "--set",
            "controller.rho_w=2",
        ],
        &["symmetric.toml", "controller.rho_w", "[0, 1]"],
    );
    fails_with(
        &["sim", "configs/symmetric.toml", "--set", "radio.range=0"],
        &["radio.range"],
    );
    fails_with(
        &[
            "sim",
            "configs/symmetric.toml",
            "--set",
            "world.nest=[0.0, 0.0]",
        ],
        &["world.nest", "obstacle"],
    );
    fails_with(
        &["sim", "configs/symmetric.toml", "--set", "novalue"],
        &["novalue", "dotted.key=value"],
    );
    fails_with(
        &["sim", "configs/symmetric.toml", "--set", "swarm.agents=-5"],
        &["swarm.agents"],
    );
    fails_with(
        &["sim", "configs/symmetric.toml", "--dmin", "2"],
        &["--dmin"],
    );
    fails_with(
        &["sim", "does/not/exist.toml"],
        &["does/not/exist.toml", "cannot read"],
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn multi_run_outputs_are_identical_for_one_and_two_jobs() {
    let base = std::env::temp_dir().join(format!("swarm-jobs-{}", std::process::id()));
    let mut outs = Vec::new();
    for jobs in ["1", "2"] {
        let dir = base.join(jobs);
        let st = orchestrator()
            .args([
                "sim",
                "configs/symmetric.toml",
                "--duration",
                "120",
                "--runs",
                "4",
                "--jobs",
                jobs,
                "--trace-every",
                "10",
                "--out",
            ])
            .arg(&dir)
            .output()
            .expect("runs");
        assert!(
            st.status.success(),
            "{}",
            String::from_utf8_lossy(&st.stderr)
        );
        let summary = strip_timing(&std::fs::read_to_string(dir.join("summary.json")).unwrap());
        let runs = std::fs::read_to_string(dir.join("runs.csv")).unwrap();
        let trace = std::fs::read_to_string(dir.join("trace-3.csv")).unwrap();
        let trips = std::fs::read_to_string(dir.join("trips-2.csv")).unwrap();
        assert_eq!(runs.lines().count(), 5);
        outs.push((summary, runs, trace, trips));
    }
    assert_eq!(outs[0], outs[1]);
    std::fs::remove_dir_all(&base).ok();
}

#[test]
fn single_run_writes_documented_files_and_summary_keys() {
    let dir = std::env::temp_dir().join(format!("swarm-one-{}", std::process::id()));
    let st = orchestrator()
        .args([
            "sim",
            "configs/no-obstacle.toml",
            "--duration",
            "60",
            "--trace-every",
            "20",
            "--out",
        ])
        .arg(&dir)
        .output()
        .expect("runs");
    assert!(st.status.success());
    let stdout = String::from_utf8_lossy(&st.stdout);
    assert!(stdout.contains("lower bound"), "{stdout}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    let o = &v[0];
    for key in [
        "seed",
        "agents",
        "duration_s",
        "trips",
        "first_food_time_s",
        "convergence_time_s",
        "nav_delay_all_s",
        "nav_delay_foragers_s",
        "beacons_final",
        "entropy_final",
        "lower_bound_s",
    ] {
        assert!(o.get(key).is_some(), "summary.json lacks {key}");
    }
    assert_eq!(o["lower_bound_s"].as_f64().unwrap(), 1.6 / 0.25);
    let trips = std::fs::read_to_string(dir.join("trips.csv")).unwrap();
    assert!(trips.starts_with("agent,time_s,from,to\n"));
    let trace = std::fs::read_to_string(dir.join("trace.csv")).unwrap();
    assert!(trace.starts_with("time_s,agent,state,x,y,heading,w_f1,w_f2,v_f1x,v_f1y,v_f2x,v_f2y\n"));
    // t = 0, 20, 40, 60
    let times: std::collections::BTreeSet<&str> = trace
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    assert_eq!(
        times.into_iter().collect::<Vec<_>>(),
        vec!["0", "20", "40", "60"]
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// The README's first command (`cargo run --release -p orchestrator -- run …`) works only if
/// cargo knows which of the package's binaries to run: the package names its default.
#[test]
fn the_readme_main_command_picks_the_orchestrator_binary() {
    let readme = std::fs::read_to_string(swarm_tests::root().join("README.md")).unwrap();
    let first_block = readme.split("```").nth(1).expect("a code block");
    assert!(
        first_block.contains("cargo run --release -p orchestrator -- run configs/"),
        "the README's first screen changed: {first_block}"
    );
    let manifest =
        std::fs::read_to_string(swarm_tests::root().join("apps/orchestrator/Cargo.toml")).unwrap();
    let bins = manifest.matches("[[bin]]").count()
        + std::fs::read_dir(swarm_tests::root().join("apps/orchestrator/src/bin"))
            .map(|d| d.count())
            .unwrap_or(0);
    assert!(
        bins <= 1 || manifest.contains("default-run = \"orchestrator\""),
        "orchestrator has {bins} binaries and no default-run: `cargo run -p orchestrator` fails"
    );
}
