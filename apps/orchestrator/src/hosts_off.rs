//! `run --hosts` in a build without the `multihost` feature: the flag is refused before
//! anything starts, with the command that builds it in. The types stand in for `hosts.rs`'s
//! so that `run` reads the same either way; none of them can be made here.

use anyhow::{bail, Result};
use std::path::Path;
use swarm_ipc::RunId;

/// Never made: `plan` refuses every hosts file.
pub struct Split {
    pub local: Vec<usize>,
    pub remote: Vec<(String, Vec<usize>)>,
}

/// The hint every refusal carries.
pub const NOT_BUILT: &str = "this orchestrator was built without the `multihost` feature \
     (agents on other machines); build it with \
     `cargo build --release -p orchestrator --features multihost`";

pub fn plan(path: &Path, _n: usize) -> Result<Split> {
    bail!("{}: {NOT_BUILT}", path.display())
}

/// Uninhabited: no remote host exists in this build.
pub enum Remote {}

impl Remote {
    pub fn connect(_split: &Split) -> Result<Remote> {
        bail!(NOT_BUILT)
    }

    pub fn start(
        &mut self,
        _run: &RunId,
        _n_agents: usize,
        _setup: &Path,
        _realtime: Option<f64>,
        _fleet: &swarm_fleet::supervisor::Fleet,
    ) -> Result<()> {
        match *self {}
    }

    pub fn poll(&mut self) {
        match *self {}
    }

    pub fn take_events(&mut self) -> Option<swarm_fleet::far::FarEvents> {
        match *self {}
    }

    pub fn far(&self) -> std::sync::Arc<dyn swarm_fleet::far::FarAgents> {
        match *self {}
    }

    pub fn finish(self, _out: &Path) {
        match self {}
    }
}
