"""foraging_swarm: the minimalistic foraging robot swarm from Python.

The Python face of the Rust workspace: configurations with ``--set``-style overrides and the
command line's validation (:class:`Config`, :class:`ConfigError`), the in-process engine for
one seed or many (:func:`sim`), the thesis's studies (:func:`study`), process-fleet runs
(:func:`run`) and robots written in Python (:mod:`foraging_swarm.robot`). Tables are numpy
columns (:class:`Table`; ``to_pandas()`` / ``to_arrow()`` when those are installed).
docs/guide/python.md is the guide.

    import foraging_swarm as fs
    cfg = fs.Config.load("configs/symmetric.toml", {"radio.range": 0.5})
    res = fs.sim(cfg, runs=50)
    res.runs["trips_in_window"]
"""

from ._errors import ConfigError, SwarmError

__version__ = "0.1.0"

# The rest is imported when first used: a robot process (`python -m foraging_swarm.robot`)
# loads only the robot module and the native one.
_LAZY = {
    "Config": ".config",
    "sim": ".engine",
    "study": ".engine",
    "SimResult": ".engine",
    "RunResult": ".engine",
    "run": ".fleet",
    "FleetResult": ".fleet",
    "Table": ".tables",
    "read_table": ".tables",
}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'foraging_swarm' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_LAZY))


__all__ = ["Config", "ConfigError", "SwarmError", "sim", "study", "run", "SimResult",
           "RunResult", "FleetResult", "Table", "read_table"]
