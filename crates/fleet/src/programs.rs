//! Which program each agent slot of a fleet runs: the `swarm-agent` binary (the swarm
//! controller; every slot's by default) or a Python robot, started as
//! `PYTHON -m foraging_swarm.robot SPEC` with the same arguments as a `swarm-agent` (the
//! Python bindings' robot process, `python/`). Either speaks the same wire through the same
//! process loop ([`crate::robot`]) and gets the same per-slot credential on its stdin; the
//! world validates, pauses, kills, respawns and counts them alike.
//!
//! The choice is the configuration's `[fleet]` section, then `orchestrator run --program`
//! (later entries win):
//!
//! ```toml
//! [fleet]
//! python = "python3"                                # the Python robots' interpreter
//! [[fleet.program]]
//! slots = "0..10"                                   # "all", "A..B" (B excluded), "A..=B", "A,B,C"
//! robot = "python:python/examples/random_walker.py" # "rust", or "python:FILE[:NAME]" / "python:MODULE:NAME"
//! ```
//!
//! ```
//! use swarm_fleet::programs::{Program, SlotPrograms};
//! let mut p = SlotPrograms::all_rust(40);
//! p.apply_flag("0..10=python:random_walker.py").unwrap();
//! assert_eq!(p.program(3), &Program::Python("random_walker.py".into()));
//! assert_eq!(p.program(10), &Program::Rust);
//! assert!(p.apply_flag("38..41=rust").is_err()); // slot 40 does not exist
//! ```

use anyhow::{anyhow, bail, Result};
use std::ffi::OsString;
use std::path::{Path, PathBuf};

/// The program of one agent slot.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Program {
    /// The `swarm-agent` binary: the swarm controller.
    Rust,
    /// A Python robot: `FILE.py[:NAME]` or `MODULE:NAME` (`foraging_swarm.robot`).
    Python(String),
}

impl Program {
    /// Parses `rust` or `python:SPEC`.
    pub fn parse(text: &str) -> Result<Program, String> {
        let t = text.trim();
        if t == "rust" {
            return Ok(Program::Rust);
        }
        match t.strip_prefix("python:") {
            Some(spec) if !spec.trim().is_empty() => Ok(Program::Python(spec.trim().to_string())),
            Some(_) => {
                Err("`python:` needs a robot: python:FILE.py[:NAME] or python:MODULE:NAME".into())
            }
            None => Err(format!(
                "unknown robot program `{t}`: `rust` (the swarm-agent) or `python:FILE.py[:NAME]`"
            )),
        }
    }
}

/// Parses a slot list of a fleet of `n` agents: `all`, `A`, `A..B` (B excluded), `A..=B`,
/// or several of them separated by commas.
pub fn parse_slots(text: &str, n: usize) -> Result<Vec<usize>, String> {
    let t = text.trim();
    if t == "all" {
        return Ok((0..n).collect());
    }
    let mut out = Vec::new();
    for part in t.split(',').map(str::trim) {
        let num = |s: &str| {
            s.trim()
                .parse::<usize>()
                .map_err(|_| format!("`{s}` is not a slot number (slots are 0..{n})"))
        };
        let (a, b) = if let Some((a, b)) = part.split_once("..=") {
            (num(a)?, num(b)?.saturating_add(1))
        } else if let Some((a, b)) = part.split_once("..") {
            (num(a)?, num(b)?)
        } else {
            let a = num(part)?;
            (a, a.saturating_add(1))
        };
        if a >= b {
            return Err(format!("`{part}` is an empty range"));
        }
        if b > n {
            return Err(format!(
                "`{part}` reaches slot {}: there are only {n} agents (0..{n})",
                b - 1
            ));
        }
        out.extend(a..b);
    }
    Ok(out)
}

/// Every slot's program, and the interpreter of the Python robots.
#[derive(Clone, Debug, PartialEq)]
pub struct SlotPrograms {
    slots: Vec<Program>,
    /// The Python robots' interpreter (`fleet.python`, `--python`; default `python3`).
    pub python: PathBuf,
}

impl SlotPrograms {
    /// `n` slots, each running the `swarm-agent`.
    pub fn all_rust(n: usize) -> SlotPrograms {
        SlotPrograms {
            slots: vec![Program::Rust; n],
            python: PathBuf::from("python3"),
        }
    }

    /// The programs the configuration's `[fleet]` section chooses for its `swarm.agents`
    /// slots (`file` names the configuration in errors, which name the key as
    /// `fleet.program[i].slots`).
    pub fn of(cfg: &swarm_engine::config::Config, file: &str) -> Result<SlotPrograms> {
        let n = cfg.swarm.agents as usize;
        let mut p = SlotPrograms::all_rust(n);
        let Some(fleet) = &cfg.fleet else {
            return Ok(p);
        };
        let fail = |key: &str, rule: &str| anyhow!("{file}: `fleet.{key}`: {rule}");
        for (key, value) in fleet {
            match (key.as_str(), value) {
                ("python", toml::Value::String(s)) if !s.trim().is_empty() => {
                    p.python = PathBuf::from(s.trim());
                }
                ("python", _) => bail!(fail("python", "must be the path of a Python interpreter")),
                ("program", toml::Value::Array(list)) => {
                    for (i, entry) in list.iter().enumerate() {
                        p.apply_entry(i, entry)
                            .map_err(|(k, rule)| fail(&format!("program[{i}]{k}"), &rule))?;
                    }
                }
                ("program", _) => bail!(fail(
                    "program",
                    "must be a list of tables ([[fleet.program]] with `slots` and `robot`)"
                )),
                (other, _) => bail!(fail(other, "unknown key (known: `python`, `program`)")),
            }
        }
        Ok(p)
    }

    /// One `[[fleet.program]]` entry; an error names the part of the entry (`.slots`).
    fn apply_entry(&mut self, _i: usize, entry: &toml::Value) -> Result<(), (String, String)> {
        let Some(t) = entry.as_table() else {
            return Err((
                String::new(),
                "must be a table with `slots` and `robot`".into(),
            ));
        };
        if let Some(k) = t.keys().find(|k| !matches!(k.as_str(), "slots" | "robot")) {
            return Err((
                format!(".{k}"),
                "unknown key (known: `slots`, `robot`)".into(),
            ));
        }
        let slots = match t.get("slots") {
            Some(toml::Value::String(s)) => parse_slots(s, self.slots.len()),
            Some(toml::Value::Array(a)) => a
                .iter()
                .map(|v| match v.as_integer() {
                    Some(i) if i >= 0 && (i as usize) < self.slots.len() => Ok(i as usize),
                    _ => Err(format!(
                        "{v} is not a slot (slots are 0..{})",
                        self.slots.len()
                    )),
                })
                .collect(),
            Some(_) => Err("must be a string (\"0..10\", \"all\") or a list of slots".into()),
            None => Err("missing: which slots run the robot (\"0..10\", \"all\")".into()),
        }
        .map_err(|rule| (".slots".to_string(), rule))?;
        let program = match t.get("robot") {
            Some(toml::Value::String(s)) => Program::parse(s),
            Some(_) => Err("must be a string: \"rust\" or \"python:FILE.py[:NAME]\"".into()),
            None => Err("missing: \"rust\" or \"python:FILE.py[:NAME]\"".into()),
        }
        .map_err(|rule| (".robot".to_string(), rule))?;
        for s in slots {
            self.slots[s] = program.clone();
        }
        Ok(())
    }

    /// Applies `--program SLOTS=ROBOT` (e.g. `0..10=python:walker.py`); the error says what
    /// is wrong with the flag's value.
    pub fn apply_flag(&mut self, flag: &str) -> Result<()> {
        let Some((slots, robot)) = flag.split_once('=') else {
            bail!("--program {flag}: expected SLOTS=ROBOT, e.g. 0..10=python:walker.py");
        };
        let slots =
            parse_slots(slots, self.slots.len()).map_err(|e| anyhow!("--program {flag}: {e}"))?;
        let program = Program::parse(robot).map_err(|e| anyhow!("--program {flag}: {e}"))?;
        for s in slots {
            self.slots[s] = program.clone();
        }
        Ok(())
    }

    /// Slot `slot`'s program.
    pub fn program(&self, slot: usize) -> &Program {
        self.slots.get(slot).unwrap_or(&Program::Rust)
    }

    /// The slots that run a Python robot.
    pub fn python_slots(&self) -> Vec<usize> {
        (0..self.slots.len())
            .filter(|&i| matches!(self.slots[i], Program::Python(_)))
            .collect()
    }

    /// The executable and leading arguments that start slot `slot`'s process (the
    /// `swarm-agent`'s arguments follow them).
    pub fn command(&self, slot: usize, agent_bin: &Path) -> (PathBuf, Vec<OsString>) {
        match self.program(slot) {
            Program::Rust => (agent_bin.to_path_buf(), Vec::new()),
            Program::Python(spec) => (
                self.python.clone(),
                vec!["-m".into(), "foraging_swarm.robot".into(), spec.into()],
            ),
        }
    }
}
