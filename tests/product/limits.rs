//! Inputs that could hang or exhaust the machine are refused, quickly, with a message
//! naming the key (file and key) or the flag. Each test runs the binary and kills it if it
//! has not finished after a generous timeout (no timed assertion: it just must not hang).

use std::io::Read as _;
use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

/// Kill a command still running after this long (a hang, not a slow machine).
const HANG: Duration = Duration::from_secs(120);

use swarm_tests::{root, Scratch};

/// A scratch folder of this test run, created empty and removed when the test ends (kept
/// when it fails, to look at).
fn tmp(name: &str) -> Scratch {
    Scratch::created("orch-limits", name)
}

/// Run the orchestrator with `args` (from the workspace root); kill it after [`HANG`].
/// Returns (success, stderr).
fn orchestrator(args: &[&str]) -> (bool, String) {
    let mut cmd = swarm_tests::orchestrator();
    cmd.args(args);
    finish(cmd, args)
}

/// Run `cmd` (the orchestrator with `args`) from the workspace root; kill it after [`HANG`].
fn finish(mut cmd: std::process::Command, args: &[&str]) -> (bool, String) {
    let mut child = cmd
        .current_dir(root())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the orchestrator starts");
    let mut stderr = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = stderr.read_to_string(&mut s);
        s
    });
    let t0 = Instant::now();
    let status = loop {
        if let Some(st) = child.try_wait().expect("waiting for the orchestrator") {
            break st;
        }
        if t0.elapsed() > HANG {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{args:?} did not finish within {HANG:?}: it hangs");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    (status.success(), reader.join().unwrap())
}

/// The command fails, without a panic, and its message contains every needle.
fn refused(args: &[&str], needles: &[&str]) {
    let (ok, err) = orchestrator(args);
    assert!(!ok, "{args:?} should be refused");
    assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    for n in needles {
        assert!(err.contains(n), "{args:?}: `{n}` not in: {err}");
    }
}

/// A configuration file: the symmetric world's [world] replaced by `world`.
fn world_file(dir: &Path, name: &str, world: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, format!("[world]\n{world}\n")).unwrap();
    p.display().to_string()
}

fn circle(cx: f64, cy: f64, r: f64, n: usize) -> String {
    let pts: Vec<String> = (0..n)
        .map(|i| {
            let a = i as f64 / n as f64 * std::f64::consts::TAU;
            format!("[{}, {}]", cx + r * a.cos(), cy + r * a.sin())
        })
        .collect();
    format!("[{}]", pts.join(", "))
}

#[test]
fn a_nest_disc_almost_covered_by_an_obstacle_is_refused_naming_the_key() {
    let d = tmp("nest");
    // a block over the nest with a 2 mm slit from its left side to the nest centre
    let f = world_file(
        &d,
        "slit.toml",
        "size = [3.0, 2.5]\nnest = [-1.0, 0.0]\nfood = [1.0, 0.0]\nobstacles = [[[-1.4, -0.4], \
         [-0.6, -0.4], [-0.6, 0.4], [-1.4, 0.4], [-1.4, 0.001], [-0.99, 0.001], [-0.99, -0.001], \
         [-1.4, -0.001]]]",
    );
    refused(&["sim", &f], &["slit.toml", "`world.nest`", "nest disc"]);
}

#[test]
fn obstacles_leaving_almost_no_free_space_are_refused_naming_the_key() {
    let d = tmp("free");
    // one polygon over the whole arena but a 2 cm slit through the nest and the food
    let f = world_file(
        &d,
        "full.toml",
        "size = [30.0, 25.0]\nnest = [-1.0, 0.0]\nfood = [1.0, 0.0]\nregion_radius = 0.01\n\
         obstacles = [[[-16, -13], [16, -13], [16, 13], [-16, 13], [-16, 0.01], [1.02, 0.01], \
         [1.02, -0.01], [-16, -0.01]]]",
    );
    refused(
        &["sim", &f],
        &["full.toml", "`world.obstacles`", "of the arena free"],
    );
}

#[test]
fn obstacles_with_thousands_of_vertices_are_refused_naming_the_key() {
    let d = tmp("vertices");
    let base = "size = [3.0, 2.5]\nnest = [-1.0, 0.0]\nfood = [1.0, 0.0]\n";
    let one = world_file(
        &d,
        "one.toml",
        &format!("{base}obstacles = [{}]", circle(0.0, 0.0, 0.5, 1001)),
    );
    refused(
        &["sim", &one],
        &["one.toml", "`world.obstacles[0]`", "1001"],
    );
    let many = world_file(
        &d,
        "many.toml",
        &format!(
            "{base}obstacles = [{}, {}, {}]",
            circle(0.0, 0.8, 0.3, 700),
            circle(0.0, 0.0, 0.3, 700),
            circle(0.0, -0.8, 0.3, 700)
        ),
    );
    refused(
        &["sim", &many],
        &["many.toml", "`world.obstacles`", "2100 vertices"],
    );
}

#[test]
fn round_obstacles_with_a_thousand_vertices_run_quickly() {
    // the lower bound over a 1000-vertex disc (O(V³) before tangent pruning: minutes)
    let d = tmp("round");
    let f = world_file(
        &d,
        "round.toml",
        &format!(
            "size = [3.0, 2.5]\nnest = [-1.2, 0.0]\nfood = [1.2, 0.0]\nobstacles = [{}]",
            circle(0.0, 0.0, 0.8, 1000)
        ),
    );
    let (ok, err) = orchestrator(&["sim", &f, "--agents", "3", "--duration", "2"]);
    assert!(ok, "{err}");
}

#[test]
fn an_obstacle_outside_the_arena_is_refused_naming_the_key() {
    refused(
        &[
            "sim",
            "configs/symmetric.toml",
            "--set",
            "world.obstacles=[[[5, 5], [6, 5], [6, 6]]]",
        ],
        &[
            "symmetric.toml",
            "`world.obstacles[0]`",
            "outside the arena",
        ],
    );
}

#[test]
fn agents_near_2_pow_32_are_refused_naming_the_key() {
    refused(
        &["sim", "configs/symmetric.toml", "--agents", "4294967295"],
        &["symmetric.toml", "`swarm.agents`", "at most 1000000"],
    );
}

#[test]
fn a_run_of_1e15_steps_is_refused_naming_the_key() {
    refused(
        &["sim", "configs/symmetric.toml", "--duration", "1e15"],
        &["symmetric.toml", "`run.duration`", "control steps"],
    );
    refused(
        &["sim", "configs/symmetric.toml", "--set", "run.tau=1e-12"],
        &["symmetric.toml", "`run.duration`", "control steps"],
    );
}

#[test]
fn a_duration_that_is_not_a_whole_number_of_steps_is_refused_naming_the_key() {
    refused(
        &["sim", "configs/symmetric.toml", "--duration", "10.5"],
        &["`run.duration`", "whole number of control periods"],
    );
}

#[test]
fn nan_and_infinite_floats_are_refused_naming_the_key() {
    for (set, key) in [
        ("run.tau=nan", "`run.tau`"),
        ("run.duration=inf", "`run.duration`"),
        ("world.size=[inf, 2.5]", "`world.size`"),
        ("radio.range=nan", "`radio.range`"),
        ("controller.v0=inf", "`controller.v0`"),
    ] {
        refused(&["sim", "configs/symmetric.toml", "--set", set], &[key]);
    }
    refused(
        &["sim", "configs/symmetric.toml", "--duration", "inf"],
        &["`run.duration`"],
    );
}

#[test]
fn entropy_work_beyond_the_limit_is_refused_naming_the_key() {
    refused(
        &[
            "sim",
            "configs/symmetric.toml",
            "--set",
            "metrics.entropy_samples=1000000",
        ],
        &["`metrics.entropy_samples`", "at most 1000"],
    );
    refused(
        &[
            "sim",
            "configs/symmetric.toml",
            "--set",
            "metrics.entropy_max_agents=4000000000",
        ],
        &["`metrics.entropy_max_agents`"],
    );
    refused(
        &[
            "sim",
            "configs/symmetric.toml",
            "--agents",
            "20000",
            "--set",
            "metrics.entropy_max_agents=20000",
            "--set",
            "metrics.entropy_samples=1000",
        ],
        &["`metrics.entropy_samples`", "point pairs"],
    );
}

#[test]
fn elisa3_physics_ticks_beyond_the_limit_are_refused_naming_the_key() {
    // 2^-20 s divides τ = 1 s exactly: 1 048 576 ticks per step
    refused(
        &[
            "sim",
            "configs/symmetric-elisa3.toml",
            "--set",
            "elisa3.physics_dt=0.00000095367431640625",
        ],
        &["`elisa3.physics_dt`", "ticks per control step"],
    );
}

#[test]
fn sim_refuses_1e8_runs_naming_the_flag() {
    refused(
        &["sim", "configs/symmetric.toml", "--runs", "100000000"],
        &["--runs 100000000", "at most 10000"],
    );
}

/// Seeds are TOML integers (2^63 - 1 at most, since every run's configuration is written back
/// as TOML): a larger `--seed`, and a batch of runs whose last seed passes it, are refused.
#[test]
fn seeds_past_2_pow_63_are_refused_naming_the_flag() {
    refused(
        &[
            "sim",
            "configs/symmetric.toml",
            "--seed",
            "18446744073709551615",
        ],
        &["--seed", "0..=9223372036854775807"],
    );
    refused(
        &[
            "sim",
            "configs/symmetric.toml",
            "--seed",
            "9223372036854775807",
            "--runs",
            "2",
        ],
        &["--runs 2", "largest seed"],
    );
}

/// `run --world gateway` checks the `[lab]` section before it starts anything, and names the
/// user's file (the gateway itself reads the run folder's copy).
#[test]
fn a_bad_lab_section_is_refused_naming_the_users_file_and_key() {
    refused(
        &[
            "run",
            "configs/lab-elisa3.toml",
            "--world",
            "gateway",
            "--set",
            "lab.time_scale=0",
        ],
        &["configs/lab-elisa3.toml: `lab.time_scale`"],
    );
    refused(
        &["run", "configs/symmetric.toml", "--world", "gateway"],
        &["configs/symmetric.toml: `lab`"],
    );
}

/// `--kill-rounds 0` would silently kill nobody.
#[test]
fn run_refuses_zero_kill_rounds_naming_the_flag() {
    refused(
        &[
            "run",
            "configs/symmetric.toml",
            "--kill",
            "2",
            "--kill-rounds",
            "0",
        ],
        &["--kill-rounds must be at least 1"],
    );
}

#[test]
fn sim_refuses_a_million_worker_threads_naming_the_flag() {
    refused(
        &[
            "sim",
            "configs/symmetric.toml",
            "--runs",
            "2",
            "--jobs",
            "1000000",
        ],
        &["--jobs 1000000", "at most 1024"],
    );
}

#[test]
fn sim_refuses_a_trace_beyond_the_limit_naming_the_flag() {
    refused(
        &[
            "sim",
            "configs/symmetric.toml",
            "--agents",
            "100000",
            "--duration",
            "1000",
            "--trace-every",
            "1",
        ],
        &["--trace-every 1", "trace rows"],
    );
    // many runs each with a modest trace add up
    refused(
        &[
            "sim",
            "configs/symmetric.toml",
            "--runs",
            "10000",
            "--duration",
            "300",
            "--trace-every",
            "1",
        ],
        &["--trace-every 1", "10000 runs"],
    );
}

fn study_file(dir: &Path, duration: f64, body: &str) -> String {
    let p = dir.join("big.toml");
    let base = root().join("configs").join("symmetric.toml");
    std::fs::write(
        &p,
        format!(
            "title = \"big\"\nbase = \"{}\"\nruns = 1000\nduration = {duration:?}\n{body}",
            base.display()
        ),
    )
    .unwrap();
    p.display().to_string()
}

#[test]
fn a_sweep_grid_of_1e12_jobs_is_refused_before_expansion_also_with_dry_run() {
    let d = tmp("sweep");
    let values = |scale: f64| {
        (0..1000)
            .map(|i| format!("{}", i as f64 * scale))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let f = study_file(
        &d,
        20.0,
        &format!(
            "[[grid]]\nname = \"huge\"\naxes = [{{ key = \"controller.epsilon\", values = [{}] }}, \
             {{ key = \"controller.rho_w\", values = [{}] }}, {{ key = \"controller.rho_v\", \
             values = [{}] }}]\n",
            values(1e-3),
            values(1e-3),
            values(1e-3)
        ),
    );
    let out = d.join("out").display().to_string();
    for dry in [true, false] {
        let mut args = vec!["sweep", f.as_str(), "--out", out.as_str()];
        if dry {
            args.push("--dry-run");
        }
        refused(&args, &["big.toml", "`grid[0]`", "1.000e12 jobs", "huge"]);
    }
    assert!(!d.join("out").exists(), "nothing may be written");
}

#[test]
fn a_sweep_whose_entropy_trace_would_not_fit_is_refused_naming_the_key() {
    let d = tmp("sweep-trace");
    let f = study_file(
        &d,
        1000.0,
        "entropy_every = 1.0\n[[grid]]\nname = \"long\"\nset = { \"swarm.agents\" = 100000 }\n",
    );
    refused(
        &["sweep", &f, "--dry-run"],
        &["big.toml", "`entropy_every`", "trace rows"],
    );
}

#[test]
fn sweep_refuses_a_million_worker_threads_naming_the_flag() {
    refused(
        &[
            "sweep",
            "experiments/5.3-parameters.toml",
            "--dry-run",
            "--jobs",
            "1000000",
        ],
        &["--jobs 1000000"],
    );
}

/// A run directory with `config.toml` (symmetric world, 20 s) and a hand-written trace of
/// one agent at `snapshots` times 0, 1, 2, … s.
fn render_dir(name: &str, snapshots: usize) -> Scratch {
    let d = tmp(name);
    let cfg = std::fs::read_to_string(root().join("configs").join("symmetric.toml")).unwrap();
    std::fs::write(d.join("config.toml"), cfg).unwrap();
    let mut t = String::from("time_s,agent,state,x,y,heading,w_f1,w_f2,v_f1x,v_f1y,v_f2x,v_f2y\n");
    for k in 0..snapshots {
        t.push_str(&format!("{k},0,F1,-1.0,0.0,0,0,0,0,0,0,0\n"));
    }
    std::fs::write(d.join("trace.csv"), t).unwrap();
    d
}

#[test]
fn render_refuses_a_zero_width() {
    let d = render_dir("w0", 3);
    let run = d.display().to_string();
    refused(&["render", &run, "--width", "0"], &["--width 0"]);
    refused(
        &["render", &run, "--width", "1000000"],
        &["--width 1000000", "8192"],
    );
    assert!(!d.join("frame-2s.png").exists());
}

/// `render` and `view` read a trace through one checked reader: a row the engine cannot
/// have written (here a NaN position) is refused with its row number, and nothing is drawn.
#[test]
fn render_and_view_refuse_a_trace_row_with_a_nan_position_naming_the_row() {
    let d = render_dir("nan", 3);
    let t = std::fs::read_to_string(d.join("trace.csv")).unwrap();
    std::fs::write(d.join("trace.csv"), t.replace("2,0,F1,-1.0", "2,0,F1,NaN")).unwrap();
    let run = d.display().to_string();
    refused(&["render", &run], &["trace.csv: row 4", "`x` is NaN"]);
    refused(
        &["view", &run, "--view", "127.0.0.1:0"],
        &["trace.csv: row 4", "`x` is NaN"],
    );
    assert!(!d.join("frame-2s.png").exists());
}

#[test]
fn render_refuses_an_arena_too_tall_to_draw_naming_the_flag() {
    let d = render_dir("tall", 3);
    let cfg = "[world]\nsize = [0.5, 2.5]\nnest = [0.0, -1.0]\nfood = [0.0, 1.0]\n";
    std::fs::write(d.join("config.toml"), cfg).unwrap();
    let run = d.display().to_string();
    refused(
        &["render", &run, "--width", "2000"],
        &["--width 2000", "world.size"],
    );
}

#[test]
fn render_refuses_zero_or_huge_fps_and_a_zero_frame_step() {
    let d = render_dir("fps", 3);
    let run = d.display().to_string();
    refused(&["render", &run, "--gif", "--fps", "0"], &["--fps 0"]);
    refused(
        &["render", &run, "--gif", "--fps", "100000"],
        &["--fps 100000", "1 to 100"],
    );
    refused(
        &["render", &run, "--gif", "--frame-every", "0"],
        &["--frame-every 0"],
    );
    assert!(!d.join("run.gif").exists());
}

#[test]
fn render_refuses_a_time_outside_the_run() {
    let d = render_dir("time", 3);
    let run = d.display().to_string();
    refused(
        &["render", &run, "--time", "1e9"],
        &["--time 1000000000", "outside the run"],
    );
    refused(
        &["render", &run, "--time=-5"],
        &["--time -5", "outside the run"],
    );
    refused(&["render", &run, "--time", "NaN"], &["--time NaN"]);
}

#[test]
fn render_refuses_a_gif_with_too_many_frames_naming_the_flag() {
    let d = render_dir("frames", 5001);
    let run = d.display().to_string();
    refused(
        &["render", &run, "--gif"],
        &["--gif", "5001 frames", "--frame-every 2"],
    );
    assert!(!d.join("run.gif").exists());
}

/// Address space a refused command may use (`ulimit -v`, KiB): reading `/dev/zero` or a
/// large file whole fails within it instead of filling the machine's memory.
const REFUSAL_ADDRESS_SPACE_KIB: u64 = 2 << 20;

/// `orchestrator run ARGS --out OUT` is refused with every needle in its message, and it
/// started nothing: no `--out` folder, no run folder in its temporary directory (`TMPDIR`,
/// a fresh one), no process whose command line names OUT (the world-server's would).
fn run_refused_before_spawn(args: &[&str], needles: &[&str]) {
    // a folder per call: tests run in parallel, and another call's `--out` would be seen
    // as this call's process
    static CALLS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let call = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let scratch = Scratch::created("orch-limits-spawn", &call.to_string());
    let out = scratch.join("out");
    let out_s = out.display().to_string();
    swarm_tests::build_binaries();
    let bin = swarm_tests::target_debug().join("orchestrator");
    let mut cmd = std::process::Command::new("sh");
    cmd.arg("-c")
        .arg(format!(
            "ulimit -v {REFUSAL_ADDRESS_SPACE_KIB} && exec \"$0\" \"$@\""
        ))
        .arg(&bin)
        .arg("run")
        .args(args)
        .args(["--out", &out_s])
        .env("TMPDIR", &*scratch);
    let (ok, err) = finish(cmd, args);
    assert!(!ok, "run {args:?} should be refused");
    assert!(!err.contains("panicked"), "run {args:?} panicked: {err}");
    for n in needles {
        assert!(err.contains(n), "run {args:?}: `{n}` not in: {err}");
    }
    assert!(!out.exists(), "run {args:?}: created {out_s}: {err}");
    let left: Vec<_> = std::fs::read_dir(&*scratch)
        .unwrap()
        .flatten()
        .map(|e| e.file_name())
        .collect();
    assert!(left.is_empty(), "run {args:?} left {left:?} in its TMPDIR");
    let (procs, _) = swarm_tests::leftovers(&out_s);
    assert!(procs.is_empty(), "run {args:?} started {procs:?}");
}

/// A file of `bytes` bytes: a valid configuration padded with comment lines.
fn padded_config(dir: &Path, name: &str, bytes: usize) -> String {
    let mut text = std::fs::read_to_string(root().join("configs/symmetric.toml")).unwrap();
    while text.len() < bytes {
        let line = "# padding padding padding padding padding padding padding padding\n";
        text.push_str(&line[..line.len().min(bytes - text.len())]);
    }
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.display().to_string()
}

/// `run /dev/zero` grew to gigabytes; a file over 1 MiB, a directory and a named pipe are
/// refused the same way: by the file's metadata, naming it, before a byte is read.
#[test]
fn run_refuses_a_device_or_an_oversized_config_naming_the_file_before_spawning() {
    run_refused_before_spawn(
        &["/dev/zero"],
        &["/dev/zero: `-`: cannot read", "not a regular file"],
    );
    let d = tmp("input");
    // exactly the limit is a configuration like any other; one byte more is refused
    let edge = padded_config(&d, "edge.toml", 1 << 20);
    let (ok, err) = orchestrator(&["sim", &edge, "--agents", "2", "--duration", "1"]);
    assert!(ok, "a 1 MiB configuration is read: {err}");
    let big = padded_config(&d, "big.toml", (1 << 20) + 1);
    run_refused_before_spawn(&[&big], &["big.toml", "1048577 bytes", "1 MiB"]);
    run_refused_before_spawn(&["configs"], &["configs: `-`", "a directory"]);
    // the hosts file of --hosts, read through the same reader
    run_refused_before_spawn(
        &["configs/symmetric.toml", "--hosts", "/dev/zero"],
        &["--hosts", "/dev/zero", "not a regular file"],
    );
    run_refused_before_spawn(
        &["configs/symmetric.toml", "--hosts", &big],
        &["--hosts", "big.toml", "1048577 bytes"],
    );
}

/// `sim`, `sweep` (a study file and the configuration it names) and `render` (a run's
/// config.toml) read their TOML through the same bounded reader.
#[test]
fn every_command_refuses_a_device_or_an_oversized_input_file_naming_it() {
    refused(&["sim", "/dev/zero"], &["/dev/zero", "not a regular file"]);
    refused(
        &["sweep", "/dev/zero", "--dry-run"],
        &["study file", "/dev/zero", "not a regular file"],
    );
    let d = tmp("study-input");
    let big = padded_config(&d, "big-base.toml", 3 << 20);
    let study = d.join("study.toml");
    std::fs::write(
        &study,
        format!(
            "title = \"t\"\nbase = \"{big}\"\nruns = 1\nduration = 10.0\n[[grid]]\nname = \"g\"\n"
        ),
    )
    .unwrap();
    refused(
        &["sweep", study.to_str().unwrap(), "--dry-run"],
        &["big-base.toml", "3145728 bytes", "1 MiB"],
    );
    let run = render_dir("input-render", 3);
    std::fs::remove_file(run.join("config.toml")).unwrap();
    std::os::unix::fs::symlink("/dev/zero", run.join("config.toml")).unwrap();
    refused(
        &["render", run.to_str().unwrap()],
        &["config.toml", "not a regular file"],
    );
}

/// The trace-size rule of `sim` holds for `run` on both clocks and with the gateway:
/// 101 agents × 10⁶ steps traced every step were 10⁸ rows (12 GB) written by 102 processes.
#[test]
fn run_refuses_a_trace_beyond_the_limit_on_every_clock_and_world_before_spawning() {
    let huge = ["--duration", "1000000", "--trace-every", "1"];
    for extra in [&[][..], &["--clock", "realtime"][..]] {
        let args: Vec<&str> = ["configs/symmetric.toml"]
            .iter()
            .chain(&huge)
            .chain(extra)
            .copied()
            .collect();
        run_refused_before_spawn(
            &args,
            &["--trace-every 1", "trace rows", "at most 10000000"],
        );
    }
    let mut gateway = vec!["configs/lab-elisa3.toml", "--world", "gateway"];
    gateway.extend(huge);
    run_refused_before_spawn(&gateway, &["--trace-every 1", "trace rows"]);
}

/// Each of `run`'s numeric flags has a stated range; a value outside it is refused naming
/// the flag (and its range), and nothing is started. A 2⁶⁴ − 1 ms deadline was accepted and
/// hung the run at its first --kill.
#[test]
fn run_refuses_flags_outside_their_ranges_before_spawning() {
    let sym = "configs/symmetric.toml";
    for (args, needles) in [
        (
            vec![sym, "--deadline-ms", "18446744073709551615"],
            vec!["--deadline-ms", "1..=60000"],
        ),
        (
            vec![sym, "--deadline-ms", "60001"],
            vec!["--deadline-ms", "1..=60000"],
        ),
        (
            vec![sym, "--deadline-ms", "0"],
            vec!["--deadline-ms", "1..=60000"],
        ),
        (
            vec![sym, "--clock", "realtime", "--speed", "1e9"],
            vec!["--speed 1000000000.0", "[0.001, 10000]"],
        ),
        (
            vec![sym, "--speed", "1e-4"],
            vec!["--speed", "[0.001, 10000]"],
        ),
        (
            vec![sym, "--speed", "NaN"],
            vec!["--speed", "[0.001, 10000]"],
        ),
        (
            vec![sym, "--kill", "102"],
            vec!["--kill 102", "only 101 agents"],
        ),
        (
            vec![sym, "--kill", "1", "--kill-every", "0.001"],
            vec!["--kill-every", "[0.01, 1e6]"],
        ),
        (
            vec![sym, "--respawn-after", "1e7"],
            vec!["--respawn-after", "[0, 1e6]"],
        ),
        (
            vec![sym, "--view", "127.0.0.1:0", "--view-fps", "1e-300"],
            vec!["--view-fps", "[0.1, 1000]"],
        ),
        (
            vec![sym, "--view", "localhost:1"],
            vec!["--view localhost:1", "IP:PORT"],
        ),
    ] {
        run_refused_before_spawn(&args, &needles);
    }
}

#[test]
fn sim_refuses_a_view_speed_outside_its_range_naming_the_flag() {
    refused(
        &[
            "sim",
            "configs/symmetric.toml",
            "--view",
            "127.0.0.1:0",
            "--view-speed",
            "1e308",
        ],
        &["--view-speed", "speed 1e308", "[0.001, 10000]"],
    );
}

/// A fleet run whose processes cannot have the open files they need (64 each, whatever the
/// number of agents) is refused before anything is started, naming the number and the limit.
#[test]
fn a_run_without_the_open_files_it_needs_is_refused_before_anything_starts() {
    use std::os::unix::process::CommandExt;
    let d = tmp("nofile");
    let args = ["run", "configs/symmetric.toml", "--agents", "5", "--out"];
    let mut cmd = swarm_tests::orchestrator();
    cmd.args(args).arg(d.join("out"));
    // SAFETY: setrlimit is async-signal-safe; it runs in the child before exec.
    unsafe {
        cmd.pre_exec(|| {
            let r = libc::rlimit {
                rlim_cur: 40,
                rlim_max: 40,
            };
            if libc::setrlimit(libc::RLIMIT_NOFILE, &r) == 0 {
                Ok(())
            } else {
                Err(std::io::Error::last_os_error())
            }
        });
    }
    let (ok, err) = finish(cmd, &args);
    assert!(!ok, "the run should be refused: {err}");
    for needle in ["64 open files", "limit of 40", "ulimit -n"] {
        assert!(err.contains(needle), "`{needle}` not in: {err}");
    }
    assert!(
        !d.join("out").join("run-id").exists(),
        "a run was started: {err}"
    );
}

/// A fleet this machine cannot hold (tasks: one per agent process; or memory) is refused
/// before anything is started, naming the number needed and the limit.
#[test]
fn a_fleet_larger_than_the_machine_is_refused_before_anything_starts() {
    let d = tmp("huge");
    let out = d.join("out");
    let out = out.to_str().unwrap();
    let args = [
        "run",
        "configs/symmetric.toml",
        "--agents",
        "1000000",
        "--out",
        out,
    ];
    let (ok, err) = orchestrator(&args);
    assert!(!ok, "the run should be refused: {err}");
    assert!(!err.contains("panicked"), "{err}");
    let tasks = err.contains("1000064 tasks") && err.contains("can still create");
    let memory = err.contains("of memory") && err.contains("MemAvailable");
    assert!(
        err.contains("1000000 agent processes need") && (tasks || memory),
        "{err}"
    );
    assert!(!Path::new(out).join("run-id").exists(), "a run was started");
}
