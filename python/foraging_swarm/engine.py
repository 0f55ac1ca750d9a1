"""The in-process engine from Python: one seed or many (in parallel, the GIL released while
it runs), and the thesis's studies. The runs are the engine's own (``orchestrator sim`` and
``sweep`` call the same library functions): the same seed gives the same numbers."""

import json
import os

from . import _native
from .config import as_config
from .tables import Table, csv_table, read_table


class RunResult:
    """One engine run: its ``summary`` (a dict, one object of ``summary.json``), its
    ``trips`` and ``trace`` (tables with the columns of ``trips.csv`` and ``trace.csv``)."""

    __slots__ = ("_native", "_summary")

    def __init__(self, native):
        self._native = native
        self._summary = None

    @property
    def seed(self):
        return self._native.seed

    @property
    def summary(self):
        if self._summary is None:
            self._summary = json.loads(self._native.summary_json())
        return self._summary

    @property
    def trips(self):
        return Table._from_native(self._native.trips())

    @property
    def trace(self):
        return Table._from_native(self._native.trace())

    def __repr__(self):
        s = self.summary
        return f"RunResult(seed {s['seed']}: {s['trips']} trips, first food {s['first_food_time_s']})"


class SimResult:
    """The runs of :func:`sim`, in seed order. ``result[i]`` is run i (a :class:`RunResult`);
    ``summaries`` their summaries, ``summary`` the first run's; ``runs`` the per-run table of
    ``runs.csv`` (the same table as ``orchestrator sim --runs N --out DIR``); ``trips`` and
    ``trace`` the first run's tables for one run, and for several every run's rows after a
    ``seed`` column."""

    def __init__(self, config, natives):
        self.config = config
        self._natives = natives
        self._runs = [RunResult(n) for n in natives]

    def __len__(self):
        return len(self._runs)

    def __getitem__(self, i):
        return self._runs[i]

    def __iter__(self):
        return iter(self._runs)

    @property
    def summaries(self):
        return [r.summary for r in self._runs]

    @property
    def summary(self):
        return self._runs[0].summary

    def runs_csv(self):
        """``runs.csv`` as text, byte for byte the command line's."""
        return _native.runs_csv(self._natives)

    @property
    def runs(self):
        return csv_table(self.runs_csv())

    def _rows(self, which):
        if len(self._runs) == 1:
            return getattr(self._runs[0], which)
        tables = [getattr(r, which) for r in self._runs]
        return Table.concat(tables, key="seed", keys=[r.seed for r in self._runs])

    @property
    def trips(self):
        return self._rows("trips")

    @property
    def trace(self):
        return self._rows("trace")

    def write(self, out):
        """Write the runs' files into ``out`` as ``orchestrator sim --out`` does."""
        os.makedirs(out, exist_ok=True)
        _native.write_outputs(self.config._native, self._natives, os.fspath(out))

    def __repr__(self):
        return f"SimResult({len(self)} run(s) of {self.config!r})"


def sim(config, runs=1, *, seed=None, agents=None, duration=None, controller=None, jobs=None,
        trace_every=0, baseline=None, out=None):
    """Run ``config`` (a :class:`Config`, a path or a dict) on the in-process engine for
    ``runs`` seeds (``run.seed``, ``run.seed + 1``, …; ``seed`` overrides the first), on
    ``jobs`` threads (default: every core). ``trace_every`` > 0 snapshots every agent every
    that many steps; ``baseline="random"`` runs the random-swarm baseline; ``out`` also writes
    the files of ``orchestrator sim --out``. The GIL is released while the runs go."""
    cfg = as_config(config, seed=seed, agents=agents, duration=duration, controller=controller)
    if baseline not in (None, "random"):
        raise ValueError(f"baseline={baseline!r}: the only baseline is 'random'")
    if baseline == "random":
        cfg = cfg.random_baseline()
    natives = _native.sim(cfg._native, runs, jobs, trace_every)
    result = SimResult(cfg, natives)
    if out is not None:
        result.write(out)
    return result


def study(path, *, runs=None, out=None, jobs=None, models=None, fresh=False):
    """Run a study file (``experiments/*.toml``) as ``orchestrator sweep`` does — resumably,
    into ``out`` (default ``results/<study>``), at most ``runs`` seeds per cell, only the
    world ``models`` given — and return its ``runs.csv`` as a :class:`Table`."""
    out_dir = _native.sweep(os.fspath(path), None if out is None else os.fspath(out), runs, jobs,
                            list(models or []), fresh)
    return read_table(os.path.join(out_dir, "runs.csv"))


__all__ = ["sim", "study", "SimResult", "RunResult"]
