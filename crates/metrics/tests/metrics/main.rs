//! The metrics' integration tests, one test binary.

mod delay;
mod entropy;
