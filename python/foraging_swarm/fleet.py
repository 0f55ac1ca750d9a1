"""Fleet runs from Python: ``orchestrator run`` (one world-server and one process per robot
over iceoryx2 shared memory), with its outputs read back — the summary, the trips and trace
tables, ``fleet.json`` — and the fleet's counters. Slots can run Python robots
(``programs``). The run is the orchestrator's own, so every promise of the command holds:
each process and each shared-memory file of the run is gone when it returns, failed or not.
"""

import json
import os
import shutil
import subprocess
import sys
import tempfile

from . import _bin
from ._errors import SwarmError
from .config import as_config
from .tables import read_table


class FleetResult:
    """A fleet run's outputs: ``summary`` (dict), ``trips`` and ``trace`` (tables), ``fleet``
    (``fleet.json`` as a dict), ``counters`` (the run's counters with the orchestrator's
    process counts: missed deadlines, rejected messages, dead and respawned agents, kills…)
    and ``out`` (the folder of the files, None when they were not kept)."""

    def __init__(self, out, keep=True):
        self.out = out if keep else None
        self._tables = {}
        with open(os.path.join(out, "summary.json")) as f:
            self.summaries = json.load(f)
        self.summary = self.summaries[0]
        path = os.path.join(out, "fleet.json")
        self.fleet = {}
        if os.path.exists(path):
            with open(path) as f:
                self.fleet = json.load(f)
        self.counters = dict(self.summary.get("counters", {}))
        for k, v in (self.fleet.get("processes") or {}).items():
            self.counters[f"processes_{k}"] = v
        for k in ("impostors_refused",):
            if k in self.fleet:
                self.counters[k] = self.fleet[k]

        if not keep:
            # the files go with the temporary folder: the tables are read now
            for name in ("trips", "trace"):
                path = os.path.join(out, f"{name}.csv")
                if os.path.exists(path):
                    self._tables[name] = read_table(path)
        self._run_id = open(os.path.join(out, "run-id")).read().strip()

    def _table(self, name):
        if name not in self._tables:
            if self.out is None:
                raise FileNotFoundError(f"the run wrote no {name}.csv")
            self._tables[name] = read_table(os.path.join(self.out, f"{name}.csv"))
        return self._tables[name]

    @property
    def run_id(self):
        """The run's id (its processes' `--run`, its shared-memory files' prefix)."""
        return self._run_id

    @property
    def trips(self):
        return self._table("trips")

    @property
    def trace(self):
        """``trace.csv`` as a table (a run with ``trace_every`` > 0)."""
        return self._table("trace")

    def __repr__(self):
        c = self.counters
        return (f"FleetResult({self.summary['trips']} trips, {c.get('dead_agents')} dead, "
                f"{c.get('rejected_messages')} rejected, out {self.out})")


def robot_spec(robot):
    """A ``--program`` robot: ``"rust"``, ``"python:SPEC"``, a path to a ``.py`` file, or a
    Robot subclass / function defined in an importable module or a file."""
    if isinstance(robot, str):
        if robot == "rust" or robot.startswith("python:"):
            kind, _, spec = robot.partition(":")
            if kind == "python":
                return "python:" + _absolute_spec(spec)
            return robot
        if robot.endswith(".py") or ".py:" in robot:
            return "python:" + _absolute_spec(robot)
        raise ValueError(f"robot {robot!r}: 'rust', 'python:FILE.py[:NAME]' or a FILE.py")
    if isinstance(robot, os.PathLike):
        return "python:" + os.path.abspath(os.fspath(robot))
    module = getattr(robot, "__module__", None)
    name = getattr(robot, "__qualname__", None)
    if module and name and "<" not in name:
        if module != "__main__":
            return f"python:{module}:{name}"
        path = getattr(sys.modules.get("__main__"), "__file__", None)
        if path:
            return f"python:{os.path.abspath(path)}:{name}"
    raise ValueError(
        f"robot {robot!r}: a robot class or function must live in a file or an importable "
        "module for the robot processes to load it (a notebook cell is neither): put it in "
        "a .py file and pass the file")


def _absolute_spec(spec):
    where, sep, name = spec.rpartition(":") if ".py:" in spec else (spec, "", "")
    if not sep:
        where, name = spec, ""
    if where.endswith(".py") or os.sep in where:
        where = os.path.abspath(where)
    return where + (":" + name if name else "")


def run(config, *, programs=None, clock="lockstep", speed=None, seed=None, agents=None,
        duration=None, controller=None, trace_every=0, deadline_ms=None, kill=None,
        kill_every=None, kill_rounds=None, respawn_after=None, python=None, out=None,
        args=(), timeout=None, bin_dir=None):
    """Run ``config`` as a process fleet (``orchestrator run``) and read its outputs.

    ``programs`` maps slot lists to robot programs, as ``--program SLOTS=ROBOT``:
    ``{"0..10": "python:random_walker.py"}`` (or a ``.py`` path, a Robot class or function
    from a file or module, or ``"rust"``); the Python robots run in this interpreter
    (``python``, default ``sys.executable``). ``clock`` is ``"lockstep"`` or ``"realtime"``
    (``speed``: simulated seconds per wall second). ``kill``, ``kill_every``,
    ``kill_rounds``, ``respawn_after``, ``deadline_ms`` and ``trace_every`` are the command's
    flags; ``args`` adds any other. ``out`` keeps the files there; without it they go to a
    temporary folder, read into the result and removed.
    """
    cfg = as_config(config, seed=seed, agents=agents, duration=duration, controller=controller)
    orchestrator = _bin.find("orchestrator", bin_dir)
    work = tempfile.mkdtemp(prefix="foraging-swarm-run-")
    cfg_path = os.path.join(work, "config.toml")
    with open(cfg_path, "w") as f:
        f.write(cfg.to_toml())
    keep = out is not None
    out = os.path.abspath(out) if keep else os.path.join(work, "out")
    cmd = [orchestrator, "run", cfg_path, "--out", out, "--json", "--clock", clock,
           "--python", python or sys.executable, "--trace-every", str(trace_every)]
    flags = dict(speed=speed, deadline_ms=deadline_ms, kill=kill, kill_every=kill_every,
                 kill_rounds=kill_rounds, respawn_after=respawn_after)
    for k, v in flags.items():
        if v is not None:
            cmd += ["--" + k.replace("_", "-"), str(v)]
    for slots, robot in (programs or {}).items():
        if not isinstance(slots, str):
            slots = ",".join(str(s) for s in slots)
        cmd += ["--program", f"{slots}={robot_spec(robot)}"]
    cmd += [str(a) for a in args]
    try:
        p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           timeout=timeout)
        if p.returncode != 0:
            tail = "\n".join(p.stderr.strip().splitlines()[-15:])
            raise SwarmError(f"orchestrator run failed (exit {p.returncode}):\n{tail}")
        return FleetResult(out, keep=keep)
    finally:
        shutil.rmtree(work, ignore_errors=True)


__all__ = ["run", "FleetResult", "robot_spec"]
