"""Robots in Python that join the process fleet.

A robot is a subclass of :class:`Robot` with one method, ``step(sense) -> Action`` (or a
plain function ``step(sense) -> Action``). Each step it gets what a robot of the swarm gets
— its compass, its region flags, the broadcasts it heard, its role — and returns what it
broadcasts and where it moves. ``orchestrator run --program SLOTS=python:FILE.py`` (or a
``[[fleet.program]]`` entry of the configuration) runs it in those slots as
``python -m foraging_swarm.robot FILE.py``: the same process loop, credential, transport and
wire as the Rust ``swarm-agent``, so the world admits, validates, pauses, kills, respawns
and counts it like any other robot (docs/guide/python.md).

The phases of a step (docs/spec.md §3), ``sense.phase``:

``"act"``     a forager's phase B: the beacons it heard; it moves (``move``) and may report
              (``say``), or becomes a beacon (``role="B"``).
``"moved"``   a forager after its move: compass and region flags now; inside its goal region
              it switches to its next leg (``role="F2"`` from ``"F1"`` in the food: a trip).
              Outside its goal region the world answers this report itself from the robot's
              last state (the robot still gets it, but cannot switch there).
``"update"``  a beacon's phase C: the foragers (and beacons) it heard; it updates its memory
              (``memory``), stays, moves (``move``) or returns to foraging (``role="F1"``).
``"pushed"``  a beacon an obstacle pushed aside (dynamic worlds).
``"async"``   ``--clock realtime``: one step on the robot's own timer with everything heard
              since the last one.
"""

import importlib
import importlib.util
import json
import math
import os
import signal
import sys
from typing import NamedTuple

#: The roles: a beacon, and the foraging states of the legs (``"F1"`` looks for the food).
ROLES = ("B", "F1", "F2", "F3", "F4")


class Beacon(NamedTuple):
    """A beacon's broadcast: one weight and one guiding velocity ``(x, y)`` per leg."""

    w: tuple
    v: tuple


class Forager(NamedTuple):
    """A forager's broadcast: its state, the rewards Δ (one per leg of the thesis's two),
    the velocity it arrived with ``(x, y)`` and whether it is inside S or T."""

    state: str
    delta: tuple
    v: tuple
    in_region: bool


class Say(NamedTuple):
    """What a forager broadcasts in phase B (its state is its role)."""

    delta: tuple
    v: tuple
    in_region: bool


class Sense:
    """What the robot gets in one step (see the module's phases)."""

    __slots__ = ("phase", "compass", "in_nest", "in_food", "waypoints", "beacons", "foragers",
                 "own_on_air", "role", "id")

    def __repr__(self):
        return (f"Sense({self.phase}, role {self.role}, compass {self.compass:.3f}, "
                f"nest {self.in_nest}, food {self.in_food}, {len(self.beacons)} beacons, "
                f"{len(self.foragers)} foragers)")


class Action:
    """What the robot decided in a step.

    ``move``     ``(vx, vy)`` in m/s for the next τ (None: stand still);
    ``role``     its role after the step: ``"B"``, ``"F1"``, ``"F2"``, … (None: unchanged);
    ``say``      a forager's broadcast, a :class:`Say` (None: silent);
    ``memory``   a beacon's memory, broadcast in phase A: a :class:`Beacon` or ``(w, v)``
                 (None: unchanged; zero on becoming a beacon);
    ``heading``  its heading for the trace (None: its compass).

    The values are not checked here: the world validates every uplink, and rejects and
    counts one with a NaN, a speed above the limit or a negative weight.
    """

    __slots__ = ("move", "role", "say", "memory", "heading")

    def __init__(self, move=None, role=None, say=None, memory=None, heading=None):
        if role is not None and role not in ROLES:
            raise ValueError(f"role={role!r}: one of {', '.join(ROLES)}")
        self.move = move
        self.role = role
        self.say = say
        self.memory = memory
        self.heading = heading

    def __repr__(self):
        return (f"Action(move={self.move}, role={self.role}, say={self.say}, "
                f"memory={self.memory}, heading={self.heading})")


class Robot:
    """A robot program: override :meth:`step` (and :meth:`start` to set up).

    ``self.id`` is its slot, ``self.setup`` the run's agent setup (``seed``, ``tau``,
    ``n_buf``, ``controller`` — the ``[controller]`` parameters such as ``v0`` — and
    ``reflex``), ``self.params`` the controller parameters.
    """

    id = 0
    setup = {}
    params = {}

    def start(self):
        """Called once, before the first step."""

    def step(self, sense):
        """One step: return an :class:`Action`."""
        raise NotImplementedError("a Robot subclass defines step(self, sense)")


class FunctionRobot(Robot):
    """A robot whose steps are one function ``step(sense) -> Action``."""

    def __init__(self, fn):
        self._fn = fn

    def step(self, sense):
        return self._fn(sense)


def _load_module(spec):
    if spec.endswith(".py") or os.sep in spec:
        path = os.path.abspath(spec)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"robot program {spec}: no such file")
        name = "_robot_" + os.path.splitext(os.path.basename(path))[0]
        mspec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(mspec)
        sys.modules[name] = module
        mspec.loader.exec_module(module)
        return module
    return importlib.import_module(spec)


def load(spec):
    """The robot of a program spec: ``FILE.py``, ``FILE.py:NAME`` or ``MODULE:NAME``. NAME is
    a :class:`Robot` subclass (made with no arguments), a Robot, or a function
    ``step(sense)``; without it the file's one Robot subclass, else its function ``step``."""
    where, name = spec.rsplit(":", 1) if ":" in spec else (spec, "")
    module = _load_module(where)
    if name:
        if not hasattr(module, name):
            raise AttributeError(f"robot program {spec}: {where} has no `{name}`")
        return _as_robot(getattr(module, name), spec)
    mine = [v for v in vars(module).values()
            if isinstance(v, type) and issubclass(v, Robot) and v not in (Robot, FunctionRobot)
            and v.__module__ == module.__name__]
    if len(mine) == 1:
        return mine[0]()
    if len(mine) > 1:
        names = ", ".join(sorted(c.__name__ for c in mine))
        raise ValueError(f"robot program {spec}: several Robot classes ({names}); name one as {where}:NAME")
    if callable(getattr(module, "step", None)):
        return FunctionRobot(module.step)
    raise ValueError(f"robot program {spec}: no Robot subclass and no function `step` in {where}")


def _as_robot(obj, spec):
    if isinstance(obj, type) and issubclass(obj, Robot):
        return obj()
    if isinstance(obj, Robot):
        return obj
    if callable(obj):
        return FunctionRobot(obj)
    raise TypeError(f"robot program {spec}: `{obj!r}` is neither a Robot nor a function")


def _vec(v, what):
    x, y = v
    return (float(x), float(y))


class _Adapter:
    """Between the native process loop and the user's robot: plain values in, plain values
    out (``foraging_swarm._native.robot_main`` calls it)."""

    def __init__(self, robot):
        self.robot = robot
        self.legs = 2

    def start_robot(self, robot_id, setup_json):
        setup = json.loads(setup_json)
        self.robot.id = robot_id
        self.robot.setup = setup
        self.robot.params = setup.get("controller", {})
        self.legs = int(self.robot.params.get("legs", 2))
        self.robot.start()

    def step(self, phase, compass, in_nest, in_food, waypoints, beacons, foragers, own_on_air, role):
        s = Sense()
        s.phase = phase
        s.compass = compass
        s.in_nest = in_nest
        s.in_food = in_food
        s.waypoints = waypoints
        s.beacons = [Beacon(w, v) for w, v in beacons]
        s.foragers = [Forager(*f) for f in foragers]
        s.own_on_air = own_on_air
        s.role = role
        s.id = self.robot.id
        a = self.robot.step(s)
        if a is None:
            a = Action()
        if not isinstance(a, Action):
            raise TypeError(f"step() returned {a!r}: it returns an Action")
        move = None if a.move is None else _vec(a.move, "move")
        say = None
        if a.say is not None:
            if isinstance(a.say, Forager):
                d, v, inside = a.say.delta, a.say.v, a.say.in_region
            else:
                d, v, inside = a.say
            d = tuple(float(x) for x in d) + (0.0,) * (2 - len(d))
            say = ((d[0], d[1]), _vec(v, "say.v"), bool(inside))
        memory = None
        if a.memory is not None:
            w, v = a.memory
            memory = ([float(x) for x in w], [_vec(x, "memory.v") for x in v])
        heading = None if a.heading is None else float(a.heading)
        return (a.role or role, move, say, memory, heading)


def main(argv=None):
    """``python -m foraging_swarm.robot SPEC [the swarm-agent's arguments]``: run the robot
    of ``SPEC`` as one agent process of a fleet run (``orchestrator run`` starts it)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__.split("\n\n")[0])
        print("\nusage: python -m foraging_swarm.robot FILE.py[:NAME] --run RUN --id ID --config SETUP [...]")
        print("(started by `orchestrator run --program SLOTS=python:FILE.py`; the arguments after")
        print("the program are the swarm-agent's:)\n")
        from .. import _native

        return _native.robot_main(["swarm-agent", "--help"], None)
    # Ctrl-C and SIGTERM end the robot as they end a swarm-agent (the supervisor logs it as
    # ended), not through a KeyboardInterrupt inside a step
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    robot = load(argv[0])
    from .. import _native

    return _native.robot_main([f"swarm-agent (python {argv[0]})"] + argv[1:], _Adapter(robot))


__all__ = ["Robot", "FunctionRobot", "Sense", "Action", "Beacon", "Forager", "Say", "ROLES",
           "load", "main"]
