//! The hardware crate's integration tests, one test binary: the base-station packets
//! against golden bytes, the pose stream, the `[lab]` section.

mod golden;
mod lab_config;
mod pose;
