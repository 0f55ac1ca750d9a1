//! Runnable examples of the swarm crates: `cargo run --release -p swarm-examples --example engine`
//! and `--example custom_world`.
