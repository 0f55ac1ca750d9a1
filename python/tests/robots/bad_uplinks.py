"""A robot that sends malformed uplinks: a NaN move on even steps, a move at 10 m/s
(above any speed limit) on odd ones. The world rejects and counts each; the robot goes on."""

import math

from foraging_swarm.robot import Action, Robot


class BadUplinks(Robot):
    def start(self):
        self.k = 0

    def step(self, sense):
        if sense.phase != "act":
            return Action(role="F1" if sense.role == "B" else None)
        self.k += 1
        if self.k % 2 == 0:
            return Action(move=(math.nan, 0.0))
        return Action(move=(10.0, 0.0))
