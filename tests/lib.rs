//! Shared helpers for the workspace-level behaviour tests.

use std::path::PathBuf;
use swarm_engine::config::Config;

/// The workspace root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Load `configs/<name>.toml` with `sets` applied.
pub fn config(name: &str, sets: &[&str]) -> Config {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Config::load(&root().join("configs").join(format!("{name}.toml")), &sets)
        .unwrap_or_else(|e| panic!("config {name}: {e}"))
}

/// `summary.json` text with the wall-clock `timing` fields removed.
pub fn strip_timing(json: &str) -> String {
    let mut v: serde_json::Value = serde_json::from_str(json).expect("summary.json is JSON");
    if let Some(arr) = v.as_array_mut() {
        for o in arr {
            if let Some(m) = o.as_object_mut() {
                m.remove("timing");
            }
        }
    }
    v.to_string()
}

/// Median of the finite values (None when there are none).
pub fn median(mut xs: Vec<f64>) -> Option<f64> {
    xs.retain(|x| x.is_finite());
    if xs.is_empty() {
        return None;
    }
    xs.sort_by(f64::total_cmp);
    let n = xs.len();
    Some(if n % 2 == 1 {
        xs[n / 2]
    } else {
        0.5 * (xs[n / 2 - 1] + xs[n / 2])
    })
}

/// The folder of the workspace's debug binaries (`CARGO_TARGET_DIR` or `target/`).
pub fn target_debug() -> PathBuf {
    std::env::var("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or(root().join("target"))
        .join("debug")
}

/// Build the product's binaries once per test process, from the very units the README's test
/// command has just compiled: the same profile (`test`), package set and features, and with
/// the test targets selected so that dev-dependencies unify features as they do under
/// `cargo test`. Any other choice compiles the dependency graph a second time.
pub fn build_binaries() {
    static BUILT: std::sync::Once = std::sync::Once::new();
    BUILT.call_once(|| {
        let mut args = vec!["build", "-q", "--profile", "test", "--workspace", "--tests"];
        for bin in [
            "orchestrator",
            "world-server",
            "swarm-agent",
            "gateway",
            "elisa3-emulator",
        ] {
            args.extend(["--bin", bin]);
        }
        args.extend(["--features", "orchestrator/multihost"]);
        let status = std::process::Command::new(env!("CARGO"))
            .args(&args)
            .current_dir(root())
            .status()
            .expect("cargo build runs");
        assert!(status.success(), "building the binaries failed");
    });
}

/// A command for the workspace's `orchestrator` binary (built on first use), run from the
/// workspace root.
pub fn orchestrator() -> std::process::Command {
    build_binaries();
    let mut c = std::process::Command::new(target_debug().join("orchestrator"));
    c.current_dir(root());
    c
}

/// `orchestrator <cmd> <args> --out <dir>`, which must succeed (else a panic with its stderr).
pub fn orchestrator_ok(cmd: &str, args: &[&str], dir: &std::path::Path) {
    let out = orchestrator()
        .arg(cmd)
        .args(args)
        .arg("--out")
        .arg(dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{cmd}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Processes whose command line mentions `needle`, and /dev/shm entries of fleet run
/// `run` (its files are `/dev/shm/iox2_<run>_*` and `/dev/shm/swarm-iox2/<run>/`).
pub fn leftovers(run: &str) -> (Vec<String>, Vec<String>) {
    let mut procs = Vec::new();
    if let Ok(rd) = std::fs::read_dir("/proc") {
        for e in rd.flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            if !name.chars().all(|c| c.is_ascii_digit()) || name == std::process::id().to_string() {
                continue;
            }
            if let Ok(cmd) = std::fs::read(e.path().join("cmdline")) {
                let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
                // zombies have an empty command line and are not running
                if cmd.contains(run) {
                    procs.push(format!("{name}: {cmd}"));
                }
            }
        }
    }
    let mut files = Vec::new();
    if let Ok(rd) = std::fs::read_dir("/dev/shm") {
        for e in rd.flatten() {
            let n = e.file_name().to_string_lossy().to_string();
            if n.contains(&format!("iox2_{run}_")) {
                files.push(n);
            }
        }
    }
    if std::path::Path::new("/dev/shm/swarm-iox2")
        .join(run)
        .exists()
    {
        files.push(format!("swarm-iox2/{run}"));
    }
    (procs, files)
}

/// A realtime run with bodies (`fleet.json`): more than `min_frames` motor frames went out
/// and most were answered in their own tick (a loaded machine may miss some ticks' waits,
/// never most of them).
pub fn assert_realtime_motor_loops_answered(fleet: &serde_json::Value, min_frames: u64) {
    assert_eq!(fleet["clock"], "realtime", "{fleet}");
    let rt = &fleet["realtime"];
    let (frames, answers) = (
        rt["motor_frames"].as_u64().unwrap_or(0),
        rt["motor_answers"].as_u64().unwrap_or(0),
    );
    assert!(
        frames > min_frames && answers * 2 > frames,
        "motor frames {frames}, answered in their tick {answers}"
    );
}

/// A small three-region tour (S → T → R2 → S, no obstacle, N = 30, 300 s) with the extended
/// controller (normal random turns, stall escape), which keeps a swarm this small
/// foraging (the thesis's controller traps it after ≈ 100 s, on two regions as on three).
/// Seed 1: 33 trips, 9 tours, 5 of them in [100, 300] s. Used by `tours.rs` and `fleet.rs`.
pub const SMALL_TOUR: &str = r#"
[world]
name = "small-tour"
size = [2.0, 2.0]
nest = [-0.6, -0.3]
waypoints = [[0.6, -0.3], [0.0, 0.6]]
region_radius = 0.2

[swarm]
agents = 30

[controller]
random_turn = "normal"
stall_steps = 10

[run]
duration = 300.0
seed = 1
metric_window = [100.0, 300.0]
"#;

/// A scratch folder (or file) of one test, `<temp>/<prefix>-<pid>-<name>`, removed when
/// dropped: no test leaves its output behind. It is not created (the commands under test create their
/// `--out`); one left by an earlier process of the same pid is removed first. When the test
/// fails (the drop happens while panicking) the folder is kept and named on stderr, for
/// inspection.
#[derive(Debug)]
pub struct Scratch(PathBuf);

impl Scratch {
    /// The folder's path, emptied but not created.
    pub fn new(prefix: &str, name: &str) -> Self {
        let d = std::env::temp_dir().join(format!("{prefix}-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        let _ = std::fs::remove_file(&d);
        Scratch(d)
    }

    /// The folder, created empty.
    pub fn created(prefix: &str, name: &str) -> Self {
        let s = Self::new(prefix, name);
        std::fs::create_dir_all(&s.0).unwrap_or_else(|e| panic!("creating {}: {e}", s.0.display()));
        s
    }
}

impl std::ops::Deref for Scratch {
    type Target = std::path::Path;
    fn deref(&self) -> &std::path::Path {
        &self.0
    }
}

impl AsRef<std::path::Path> for Scratch {
    fn as_ref(&self) -> &std::path::Path {
        &self.0
    }
}

impl AsRef<std::ffi::OsStr> for Scratch {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.0.as_os_str()
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!("kept {} (the test failed)", self.0.display());
        } else if self.0.is_dir() {
            let _ = std::fs::remove_dir_all(&self.0);
        } else {
            let _ = std::fs::remove_file(&self.0);
        }
    }
}
