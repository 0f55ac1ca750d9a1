//! Which program each fleet slot runs (`run --program`, `[fleet]`): a bad choice is refused
//! before anything is started, naming the flag or the key; `sim` carries the table unread.
//! (The Python robots themselves are tested by the Python package's suite, python/tests.)

use crate::cli::fails_with;
use swarm_tests::{orchestrator, root, Scratch};

#[test]
fn a_program_flag_beyond_the_fleet_or_of_an_unknown_kind_is_refused_naming_the_flag() {
    let cfg = "configs/symmetric.toml";
    fails_with(
        &["run", cfg, "--agents", "40", "--program", "30..50=rust"],
        &["--program 30..50=rust", "only 40 agents"],
    );
    fails_with(
        &["run", cfg, "--program", "all=java:Robot"],
        &["--program all=java:Robot", "unknown robot program"],
    );
    fails_with(
        &["run", cfg, "--program", "0..5"],
        &["--program 0..5", "SLOTS=ROBOT"],
    );
}

#[test]
fn a_bad_fleet_section_is_refused_naming_the_file_and_key_and_sim_carries_a_good_one_unread() {
    let dir = Scratch::created("swarm-programs", "cfg");
    let base = std::fs::read_to_string(root().join("configs/symmetric.toml")).unwrap();
    let bad = dir.join("bad.toml");
    std::fs::write(
        &bad,
        format!("{base}\n[[fleet.program]]\nslots = \"0..5\"\nrobot = \"java:x\"\n"),
    )
    .unwrap();
    fails_with(
        &["run", bad.to_str().unwrap()],
        &[
            "bad.toml",
            "`fleet.program[0].robot`",
            "unknown robot program",
        ],
    );
    let good = dir.join("good.toml");
    std::fs::write(
        &good,
        format!("{base}\n[fleet]\npython = \"python3\"\n[[fleet.program]]\nslots = [0, 3]\nrobot = \"python:walker.py\"\n"),
    )
    .unwrap();
    let out = orchestrator()
        .args([
            "sim",
            good.to_str().unwrap(),
            "--agents",
            "10",
            "--duration",
            "5",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
