//! The engine's integration tests, one test binary: dynamic worlds, the agent-host
//! conformance suite, the Elisa-3 world, the 100 000-agent world.

mod conformance;
mod dynamic;
mod elisa3;
mod large;
