//! `orchestrator host` in a build without the `multihost` feature: refused with the command
//! that builds it in (`host_cmd.rs` is the daemon).

use anyhow::{bail, Result};
use clap::Args;

#[derive(Args, Debug)]
pub struct HostArgs {
    /// (This build has no host daemon: see the error it gives.)
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, hide = true)]
    pub rest: Vec<String>,
}

pub fn run(_args: HostArgs) -> Result<()> {
    bail!(crate::hosts::NOT_BUILT)
}
