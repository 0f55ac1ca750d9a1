#!/usr/bin/env bash
# The Python bindings' tests: a venv under target/ (numpy and pytest from PyPI, once), the
# package laid out as its wheel installs it (python/foraging_swarm with the native module as
# foraging_swarm/_native.abi3.so, in target/python-stage), and pytest against that layout.
#
# The native module is the workspace build's own (the test command's packages, features and
# profile: nothing is compiled when `cargo test` has just run). A wheel build (maturin) builds
# the one package alone, for which cargo resolves other features of the dependencies it
# shares with the workspace and so compiles most of the workspace a second time: about
# 2.5 min on 2 cores. `--wheel` (the first argument) does that instead: it builds the wheel
# with maturin, as `pip install ./python` does, installs it into the venv and tests it.
# Other arguments go to pytest (e.g. `-k fleet`).
set -euo pipefail
cd "$(dirname "$0")/.."
wheel=false
if [ "${1:-}" = "--wheel" ]; then
  wheel=true
  shift
fi
venv="${FORAGING_SWARM_VENV:-$PWD/target/python-venv}"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
if ! "$venv/bin/python" -c "import numpy, pytest" 2>/dev/null; then
  "$venv/bin/pip" install -q numpy pytest
fi
if $wheel; then
  "$venv/bin/python" -c "import maturin" 2>/dev/null || "$venv/bin/pip" install -q maturin
  rm -rf target/wheels
  (cd python && "$venv/bin/maturin" build -q --interpreter "$venv/bin/python" --out ../target/wheels)
  "$venv/bin/pip" install -q --force-reinstall --no-deps target/wheels/foraging_swarm-*.whl
  stage=""
else
  # the test command's build (tools/test.sh), which also links the native module; its
  # artifact messages name the file
  so=$(cargo build --profile test --workspace --all-targets --features orchestrator/multihost \
        --message-format=json-render-diagnostics |
       "$venv/bin/python" -c '
import json, sys
found = []
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m["target"]["name"] == "_native":
        found += [f for f in m["filenames"] if f.endswith(".so")]
print(found[0] if found else "")')
  if [ -z "$so" ]; then
    echo "pytest.sh: the build named no native module (swarm-python's cdylib)" >&2
    exit 1
  fi
  # a wheel installed by an earlier `--wheel` would shadow the staged package
  "$venv/bin/pip" uninstall -q -y foraging-swarm 2>/dev/null || true
  stage="$PWD/target/python-stage"
  rm -rf "$stage"
  mkdir -p "$stage"
  cp -r python/foraging_swarm "$stage/"
  find "$stage" -name __pycache__ -prune -exec rm -rf {} +
  cp "$so" "$stage/foraging_swarm/_native.abi3.so"
fi
# from the tests' folder: the staged (or installed) package is imported, not the source tree
cd python/tests && PYTHONPATH="$stage" exec "$venv/bin/python" -m pytest -q -p no:cacheprovider "$@"
