//! `swarm-agent`: one robot as an OS process (started by `orchestrator run`). The loop lives in
//! [`swarm_fleet::robot`].

fn main() -> std::process::ExitCode {
    swarm_fleet::robot::main()
}
