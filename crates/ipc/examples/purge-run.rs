//! Crash recovery for a run whose processes are all gone:
//! `cargo run -p swarm-protocol --example purge-run -- <run-id> [root-base]`.
//! Removes dead nodes' resources and, if no node of the run is alive, every remaining file of
//! the run (`/dev/shm/iox2_<run>_*` and `<root-base>/<run>/`).

use std::process::ExitCode;

use swarm_ipc::{purge_run, shm_leftovers, RunId, TransportOptions};

fn main() -> ExitCode {
    let mut args = std::env::args().skip(1);
    let Some(run) = args.next() else {
        eprintln!("usage: purge-run <run-id> [root-base]");
        return ExitCode::FAILURE;
    };
    let mut opts = TransportOptions::default();
    if let Some(base) = args.next() {
        opts.root_base = base.into();
    }
    let result = RunId::new(&run).and_then(|run| {
        let report = purge_run(&run, &opts)?;
        println!("{report:?}");
        let left = shm_leftovers(&run, &opts)?;
        println!("left: {left:?}");
        Ok(left.is_empty())
    });
    match result {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(2),
        Err(e) => {
            eprintln!("purge-run: {e}");
            ExitCode::FAILURE
        }
    }
}
