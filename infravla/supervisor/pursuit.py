"""Pure-pursuit path tracking at 30 Hz (paper §IV-A)."""

from __future__ import annotations

import math

import numpy as np

from infravla import floorplan as fp
from infravla.sim.robot import clip_command

LOOKAHEAD = 0.8  # m
TURN_IN_PLACE = math.radians(60)  # beyond this heading error the robot turns on the spot
GOAL_REACHED = 0.05  # m of path left
SLOWDOWN = 1.0  # m/s per m of path left, near the end


class PurePursuit:
    def __init__(self, path: np.ndarray, lookahead: float = LOOKAHEAD):
        self.path = np.asarray(path, dtype=np.float64)
        seg = np.linalg.norm(np.diff(self.path, axis=0), axis=1)
        self.s = np.concatenate([[0.0], np.cumsum(seg)])
        self.lookahead = lookahead
        self._k = 0  # progress index: only moves forward, so a path that loops back is followed in order

    @property
    def remaining(self) -> float:
        return float(self.s[-1] - self.s[self._k])

    def done(self, x: float, y: float) -> bool:
        end = self.path[-1]
        return self.remaining <= GOAL_REACHED and math.hypot(end[0] - x, end[1] - y) <= 2 * GOAL_REACHED + 0.05

    def advance(self, x: float, y: float) -> float:
        """Move the progress index to the nearest path point within the next 2 m; return its arc length."""
        hi = int(np.searchsorted(self.s, self.s[self._k] + 2.0))
        window = self.path[self._k : hi + 1]
        self._k += int(np.argmin(np.hypot(window[:, 0] - x, window[:, 1] - y)))
        return float(self.s[self._k])

    def command(self, x: float, y: float, yaw: float) -> tuple[float, float]:
        target_s = self.advance(x, y) + self.lookahead
        j = min(int(np.searchsorted(self.s, target_s)), len(self.path) - 1)
        tx, ty = self.path[j]
        dx, dy = tx - x, ty - y
        dist = math.hypot(dx, dy)
        if dist < 1e-6:
            return 0.0, 0.0
        alpha = math.atan2(dy, dx) - yaw
        alpha = math.atan2(math.sin(alpha), math.cos(alpha))
        if abs(alpha) > TURN_IN_PLACE:
            return 0.0, math.copysign(fp.ROBOT_MAX_TURN_RATE, alpha)
        v = min(fp.ROBOT_MAX_SPEED, max(0.1, SLOWDOWN * (self.remaining + 0.1)))
        kappa = 2.0 * math.sin(alpha) / max(dist, 1e-3)
        w = v * kappa
        if abs(w) > fp.ROBOT_MAX_TURN_RATE:  # keep the curvature, slow down instead
            v = fp.ROBOT_MAX_TURN_RATE / abs(kappa)
            w = math.copysign(fp.ROBOT_MAX_TURN_RATE, w)
        return clip_command(v, w)
