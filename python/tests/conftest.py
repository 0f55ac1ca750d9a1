"""Shared helpers: the workspace, its binaries, and the check that a fleet run left no
process and no shared memory behind."""

import glob
import os
import subprocess

import pytest

import foraging_swarm as fs
from foraging_swarm import _bin

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
CONFIGS = os.path.join(ROOT, "configs")
EXAMPLES = os.path.join(ROOT, "python", "examples")
ROBOTS = os.path.join(os.path.dirname(__file__), "robots")


def config_path(name):
    return os.path.join(CONFIGS, f"{name}.toml")


@pytest.fixture(scope="session")
def orchestrator():
    return _bin.find("orchestrator")


def cli(orchestrator, *args, cwd=ROOT):
    """Run the orchestrator; its stdout."""
    p = subprocess.run([orchestrator, *map(str, args)], cwd=cwd, stdout=subprocess.PIPE,
                       stderr=subprocess.PIPE, text=True)
    assert p.returncode == 0, p.stderr
    return p.stdout


def assert_clean(result):
    """Nothing of the fleet run is left: no process of it, no shared-memory file of it."""
    run_id = result.run_id
    left = glob.glob(f"/dev/shm/iox2_{run_id}_*") + glob.glob(f"/dev/shm/swarm-iox2/{run_id}")
    assert not left, f"shared memory of run {run_id} left: {left[:5]}"
    procs = []
    for cmdline in glob.glob("/proc/[0-9]*/cmdline"):
        try:
            args = open(cmdline, "rb").read().split(b"\0")
        except OSError:
            continue
        if run_id.encode() in args:
            procs.append(cmdline)
    assert not procs, f"processes of run {run_id} left: {procs}"
