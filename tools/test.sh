#!/usr/bin/env bash
# Every test of the project: the Rust workspace's (`cargo test`) and the Python bindings'
# (pytest, tools/pytest.sh: a venv under target/, the wheel, the tests). Run as root for the
# multi-host tests (they make network namespaces). Arguments go to `cargo test`.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test --workspace --features orchestrator/multihost "$@"
tools/pytest.sh
