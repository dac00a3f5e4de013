"""The robot: a kinematic unicycle (differential drive) with exact collision checks."""

from __future__ import annotations

import math

import numpy as np

from infravla import floorplan as fp
from infravla import geometry as geo


def clip_command(v: float, w: float) -> tuple[float, float]:
    """Clip a velocity command to the robot's limits (forward only, as the paper's controller)."""
    return float(np.clip(v, 0.0, fp.ROBOT_MAX_SPEED)), float(
        np.clip(w, -fp.ROBOT_MAX_TURN_RATE, fp.ROBOT_MAX_TURN_RATE)
    )


def unicycle_step(x: float, y: float, yaw: float, v: float, w: float, dt: float) -> tuple[float, float, float]:
    """Exact integration of a constant (v, w) over dt (an arc, or a straight line for w = 0)."""
    if abs(w) < 1e-9:
        return x + v * dt * math.cos(yaw), y + v * dt * math.sin(yaw), yaw
    ny = yaw + w * dt
    r = v / w
    return (
        x + r * (math.sin(ny) - math.sin(yaw)),
        y - r * (math.cos(ny) - math.cos(yaw)),
        math.atan2(math.sin(ny), math.cos(ny)),
    )


def collides(obstacles: geo.Obstacles, x: float, y: float) -> bool:
    """True when the robot's disc overlaps an obstacle or a wall."""
    return bool(obstacles.distance(x, y) < fp.ROBOT_RADIUS)
