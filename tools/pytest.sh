#!/usr/bin/env bash
# The Python bindings' tests: a venv under target/ (maturin, numpy, pytest from PyPI, once),
# the wheel built from the units cargo has just compiled, installed into the venv, and pytest.
#
# The wheel reuses the test build's units: maturin builds with cargo's dev profile (cargo's
# `rustc --profile test` would compile a test harness), whose settings equal the test
# profile's once the workspace's own crates get its opt-level 1 (CARGO_PROFILE_DEV_OPT_LEVEL);
# both write target/debug, so only the native module is linked anew. Extra arguments go to
# pytest (e.g. `-k fleet`).
set -euo pipefail
cd "$(dirname "$0")/.."
venv="${FORAGING_SWARM_VENV:-$PWD/target/python-venv}"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
if ! "$venv/bin/python" -c "import maturin, numpy, pytest" 2>/dev/null; then
  "$venv/bin/pip" install -q maturin numpy pytest
fi
export PYO3_PYTHON="$venv/bin/python"
export CARGO_PROFILE_DEV_OPT_LEVEL=1
rm -rf target/wheels
(cd python && "$venv/bin/maturin" build -q --interpreter "$venv/bin/python" --out ../target/wheels)
"$venv/bin/pip" install -q --force-reinstall --no-deps target/wheels/foraging_swarm-*.whl
# from the tests' folder: the installed wheel is imported, not the source tree
cd python/tests && exec "$venv/bin/python" -m pytest -q -p no:cacheprovider "$@"
