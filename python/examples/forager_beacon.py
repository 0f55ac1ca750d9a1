"""The thesis's forager and beacon rules in plain Python (docs/spec.md §3 and §4), without
the extensions (switching, moving beacons, double updating). Read it next to the spec: each
rule names its equation. It is not the Rust controller line by line (its random draws are
its own), but the same rules, so a swarm of these finds the food and lays the paths.

    orchestrator run configs/symmetric.toml --program all=python:python/examples/forager_beacon.py
"""

import math
import random

from foraging_swarm.robot import Action, Robot, Say


class ForagerBeacon(Robot):
    def start(self):
        p = self.params
        self.rng = random.Random(self.setup["seed"] * 1_000_003 + self.id)
        self.v0, self.lam, self.r = p["v0"], p["lambda"], p["reward"]
        self.rho_w, self.rho_v = p["rho_w"], p["rho_v"]
        self.eps, self.eta_w = p["epsilon"], p["eta_w"]
        self.heading = None          # α, from the compass
        self.v = (0.0, 0.0)          # v_f(k): the velocity it arrived with
        self.w = [0.0, 0.0]          # a beacon's ω^F1, ω^F2
        self.g = [(0.0, 0.0), (0.0, 0.0)]  # a beacon's v^F1, v^F2

    # ---- forager, phase B -------------------------------------------------------------
    def act(self, sense):
        s = 0 if sense.role == "F1" else 1       # the field it writes
        other = 1 - s                            # R1: it follows the inverse state's field
        if not sense.beacons:
            # 3.4: no beacon heard: become one where it stands, memory zeroed
            self.w, self.g = [0.0, 0.0], [(0.0, 0.0), (0.0, 0.0)]
            return Action(role="B", memory=(self.w, self.g))
        # 3.6, 3.7: the reward it reports, paid in the region it leaves
        gamma = self.r if (sense.in_nest if s == 0 else sense.in_food) else 0.0
        delta = [0.0, 0.0]
        delta[s] = gamma + self.lam * max(b.w[s] for b in sense.beacons)
        say = Say(delta=tuple(delta), v=self.v, in_region=sense.in_nest or sense.in_food)
        # 3.10, 3.11: follow g = Σ ω^s̄ v^s̄, or make a random move
        gx = sum(b.w[other] * b.v[other][0] for b in sense.beacons)
        gy = sum(b.w[other] * b.v[other][1] for b in sense.beacons)
        strongest = max(b.w[other] for b in sense.beacons)
        alpha = self.heading if self.heading is not None else sense.compass
        if self.rng.random() < self.eps or math.hypot(gx, gy) <= 1e-12 or strongest < self.eta_w:
            alpha += self.rng.uniform(-math.pi, math.pi)
        else:
            alpha = math.atan2(gy, gx)
        self.heading = alpha
        self.v = (self.v0 * math.cos(alpha), self.v0 * math.sin(alpha))
        return Action(move=self.v, say=say, heading=alpha)

    # ---- forager, after its move ---------------------------------------------------------
    def moved(self, sense):
        self.heading = sense.compass
        goal = sense.in_food if sense.role == "F1" else sense.in_nest
        if not goal:
            return Action()
        # 3.4, 3.12: in its goal region: the other leg (a trip), velocity reversed
        self.v = (-self.v[0], -self.v[1])
        self.heading = sense.compass + math.pi
        return Action(role="F2" if sense.role == "F1" else "F1", heading=self.heading)

    # ---- beacon, phase C -------------------------------------------------------------------
    def update(self, sense):
        for s, state in enumerate(("F1", "F2")):
            heard = [f for f in sense.foragers if f.state == state]
            if not heard:
                continue  # R5: a field nobody reported stays as it was
            n = len(heard)
            # 3.8: ω ← (1 − ρ_w) ω + ρ_w mean(Δ^s)
            self.w[s] = (1 - self.rho_w) * self.w[s] + self.rho_w * sum(f.delta[s] for f in heard) / n
            # 3.9: v ← (1 − ρ_v) v + ρ_v mean(−v_f)
            mx = sum(-f.v[0] for f in heard) / n
            my = sum(-f.v[1] for f in heard) / n
            gx, gy = self.g[s]
            self.g[s] = ((1 - self.rho_v) * gx + self.rho_v * mx, (1 - self.rho_v) * gy + self.rho_v * my)
        return Action(memory=(self.w, self.g))

    def step(self, sense):
        if sense.phase == "act":
            return self.act(sense)
        if sense.phase == "moved":
            return self.moved(sense)
        if sense.phase == "update":
            return self.update(sense)
        if sense.phase == "async":
            # realtime: a forager checks its region, then acts; a beacon updates
            if sense.role == "B":
                return self.update(sense)
            switched = self.moved(sense)
            role = switched.role or sense.role
            sense.role = role
            a = self.act(sense)
            a.role = a.role or role
            return a
        return Action()
