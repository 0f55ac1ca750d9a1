"""Run configurations: load a TOML file or a dict, override keys the way ``--set`` does, and
get the command line's validation (a :class:`ConfigError` naming the file and the key)."""

import json
import math
import os

from . import _native
from ._errors import ConfigError


def toml_value(v):
    """A Python value as TOML value text (what follows ``key=`` in a ``--set``)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + " }"
    if hasattr(v, "tolist"):  # a numpy scalar or array
        return toml_value(v.tolist())
    raise TypeError(f"{v!r} has no TOML form")


def assignments(sets):
    """``--set`` assignments from a dict ``{"radio.range": 0.5}`` or a list of
    ``"radio.range=0.5"`` strings."""
    if sets is None:
        return []
    if isinstance(sets, dict):
        return [f"{k}={toml_value(v)}" for k, v in sets.items()]
    if isinstance(sets, str):
        return [sets]
    return [str(s) for s in sets]


class Config:
    """A validated run configuration.

    ``Config.load("configs/symmetric.toml", {"radio.range": 0.5}, agents=40)`` — a path, a
    dict (one table per section, as the TOML file) or another ``Config``, then ``--set``-style
    overrides and the shorthands of ``orchestrator sim``: ``controller`` (``"thesis"`` or
    ``"extended"``), ``seed``, ``agents``, ``duration``. A broken rule raises
    :class:`ConfigError` with ``file``, ``key`` and ``rule``, word for word the command
    line's error.
    """

    __slots__ = ("_native",)

    def __init__(self, native):
        self._native = native

    @classmethod
    def load(cls, source, set=None, *, controller=None, seed=None, agents=None, duration=None,
             name=None):
        sets = assignments(set)
        short = dict(controller=controller, seed=seed, agents=agents, duration=duration)
        if isinstance(source, Config):
            return cls(_native.Config.parse(source.to_toml(), name or source.name, sets, **short))
        if isinstance(source, dict):
            name = name or "<dict>"
            text = _native.Config.json_to_toml(json.dumps(source), name)
            return cls(_native.Config.parse(text, name, sets, **short))
        if isinstance(source, (str, os.PathLike)):
            return cls(_native.Config.load(os.fspath(source), sets, **short))
        raise TypeError(f"a configuration is a path, a dict or a Config, not {type(source).__name__}")

    def set(self, set=None, **shorthands):
        """A new configuration: this one with ``set`` (and the shorthands) applied on top."""
        return Config.load(self, set, **shorthands)

    def to_dict(self):
        """Every key with its value, one dict per section."""
        return json.loads(self._native.json())

    def to_toml(self):
        """The configuration as TOML text (every key)."""
        return self._native.toml()

    def random_baseline(self):
        """The random-swarm baseline (thesis 5.2.1): ε = 1, no beacons."""
        return Config(self._native.random_baseline())

    def __getitem__(self, dotted):
        """A key's value: ``cfg["radio.range"]``."""
        v = self.to_dict()
        for part in dotted.split("."):
            if not isinstance(v, dict) or part not in v:
                raise KeyError(dotted)
            v = v[part]
        return v

    @property
    def name(self):
        """The file name errors give."""
        return self._native.name

    @property
    def steps(self):
        """Control steps of a run."""
        return self._native.steps

    @property
    def seed(self):
        return self["run.seed"]

    @property
    def agents(self):
        return self["swarm.agents"]

    def __repr__(self):
        d = self.to_dict()
        return (f"Config({self.name!r}: world {d['world']['name']!r}, N = {d['swarm']['agents']}, "
                f"{d['run']['duration']} s, seed {d['run']['seed']})")


def as_config(config, **shorthands):
    """``config`` (a Config, a path or a dict) as a Config, shorthands applied."""
    if isinstance(config, Config) and not any(v is not None for v in shorthands.values()):
        return config
    return Config.load(config, **shorthands)


__all__ = ["Config", "ConfigError", "as_config", "assignments", "toml_value"]
