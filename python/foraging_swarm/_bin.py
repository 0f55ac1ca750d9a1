"""Where the workspace's binaries are (``orchestrator``, ``world-server``, ``swarm-agent``):
a fleet run and the command-line comparisons need them next to each other."""

import os
import shutil

from . import _native
from ._errors import SwarmError


def candidates(bin_dir=None):
    """Folders to look in, in order: ``bin_dir``, ``$FORAGING_SWARM_BIN_DIR``, the target
    folder of the workspace the module was built from (``$CARGO_TARGET_DIR`` or
    ``target/``: the build's own profile first), then ``PATH``."""
    dirs = []
    for d in (bin_dir, os.environ.get("FORAGING_SWARM_BIN_DIR")):
        if d:
            dirs.append(d)
    root = _native.WORKSPACE
    target = os.environ.get("CARGO_TARGET_DIR") or (os.path.join(root, "target") if root else None)
    if target:
        profiles = ["debug", "release"] if _native.DEBUG_BUILD else ["release", "debug"]
        dirs += [os.path.join(target, p) for p in profiles]
    return dirs


def find(name, bin_dir=None):
    """The path of binary ``name``."""
    for d in candidates(bin_dir):
        p = os.path.join(d, name)
        if os.path.isfile(p) and os.access(p, os.X_OK):
            return p
    p = shutil.which(name)
    if p:
        return p
    raise SwarmError(
        f"the `{name}` binary was not found (looked in {', '.join(candidates(bin_dir)) or 'PATH'}); "
        "build the fleet's binaries in the workspace with `cargo build --release -p orchestrator "
        "-p world-server -p swarm-agent`, or point FORAGING_SWARM_BIN_DIR at them")
