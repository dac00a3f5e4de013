"""The goal of a scenario and its success test, defined together (paper Table I: 1 m).

Semantic: success is the robot's centre within 1 m of the named object's *footprint* (not its
centre: the robot could never come within 1 m of a 2.4 m forklift's centre). The supervisor drives
to 0.75 m of the footprint, so every demonstration ends 0.25 m inside the success radius, whatever
the object. Spatial: within 1 m of the goal position; the supervisor drives to the goal itself.
"""

from __future__ import annotations

import numpy as np

from infravla.tasks.scenario import Scenario

SUCCESS_RADIUS = 1.0  # m (paper Table I)
SEMANTIC_APPROACH = 0.75  # m from the object's footprint where the supervisor stops


def goal_distance(scenario: Scenario, x, y):
    """The distance the success test compares with SUCCESS_RADIUS (vectorised over points)."""
    if scenario.task == "semantic":
        return scenario.target_object().shape().distance(x, y)
    return np.hypot(np.asarray(x) - scenario.goal.x, np.asarray(y) - scenario.goal.y)


def supervisor_tolerance(scenario: Scenario) -> float:
    """How close (in goal_distance) the supervisor's path must end."""
    return SEMANTIC_APPROACH if scenario.task == "semantic" else 0.0


def is_success(scenario: Scenario, x: float, y: float) -> bool:
    return bool(goal_distance(scenario, x, y) <= SUCCESS_RADIUS)


def goal_point(scenario: Scenario) -> tuple[float, float]:
    """A representative goal position (the object's centre, or the goal pose) for drawing."""
    if scenario.task == "semantic":
        o = scenario.target_object()
        return (o.x, o.y)
    return (scenario.goal.x, scenario.goal.y)


__all__ = ["SUCCESS_RADIUS", "SEMANTIC_APPROACH", "goal_distance", "supervisor_tolerance", "is_success", "goal_point"]
