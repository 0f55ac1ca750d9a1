//! What an agent process needs from the run's configuration, derived from the validated
//! world configuration by one function (`swarm_engine::config::Config::agent_setup`) and
//! handed to the agent as JSON: every field required, unknown fields rejected, so an agent
//! never runs on silent defaults.

use crate::params::ControllerParams;
use crate::reflex::ReflexParams;
use serde::{Deserialize, Serialize};

/// What an agent process needs to run: seed, τ, buffer, controller and motor-loop parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentSetup {
    /// The run seed (every agent's generator derives from it and its id).
    pub seed: u64,
    /// τ, the control period (s): the real-time clock's step.
    pub tau: f64,
    /// The listening buffer of a beacon (real-time clock; in lockstep the world applies it).
    pub n_buf: Option<u32>,
    /// The controller parameters.
    pub controller: ControllerParams,
    /// The robot side (motor loop) of worlds with bodies.
    pub reflex: ReflexParams,
}
