"""A random walker: a forager that never listens, never broadcasts and never becomes a
beacon. Each step it turns to a uniformly random direction and moves at v0; it switches
F1 -> F2 in the food and F2 -> F1 in the nest, so its trips are counted (the random-swarm
baseline of thesis 5.2.1, written as a Python robot).

    orchestrator run configs/symmetric.toml --program 0..10=python:python/examples/random_walker.py
"""

import math
import random

from foraging_swarm.robot import Action, Robot


class RandomWalker(Robot):
    def start(self):
        # a generator of its own, from the run seed and the slot
        self.rng = random.Random(self.setup["seed"] * 1_000_003 + self.id)
        self.v0 = self.params["v0"]

    def step(self, sense):
        if sense.phase == "moved":
            # inside its goal region a forager starts the other leg: a trip
            if sense.role == "F1" and sense.in_food:
                return Action(role="F2")
            if sense.role == "F2" and sense.in_nest:
                return Action(role="F1")
            return Action()
        if sense.role == "B":
            # slot 0 starts as the swarm's beacon: a walker leaves that role at once
            return Action(role="F1")
        a = self.rng.uniform(-math.pi, math.pi)
        return Action(move=(self.v0 * math.cos(a), self.v0 * math.sin(a)), heading=a)
