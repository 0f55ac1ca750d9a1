//! The product's behaviour tests, one test binary (each test binary is a separate link): the
//! in-process engine, the command line, the process fleet, Elisa-3 and the hardware gateway,
//! several machines, the live view and the experiments pipeline.

// the fleet tests signal, stop and kill the processes under test (libc::kill)
#![allow(unsafe_code)]

mod behaviour;
mod browser;
mod cli;
mod determinism;
mod docs;
mod elisa3;
mod experiments;
mod fleet;
mod ipc;
mod lab;
mod limits;
mod multihost;
mod programs;
mod science;
mod stale_pose;
mod tours;
mod view;
