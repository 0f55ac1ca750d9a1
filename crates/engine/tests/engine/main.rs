//! The engine's integration tests, one test binary: dynamic worlds, the agent-host
//! conformance suite, the Elisa-3 world.

mod conformance;
mod dynamic;
mod elisa3;
