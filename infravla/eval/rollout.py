"""Closed-loop rollouts (paper §IV-A "Execution"): at 3 Hz the policy predicts H waypoints, the 5th is
turned into (v, w) by the inverse unicycle model, clipped to the robot's limits and executed for one
decision step; success within 1 m; metrics SR, clearance and route share.

A policy here is an ``infravla.Policy`` (``reset(scenario)``, ``act(Observation)``: the checkpoints, a
user's own), its answer checked every step, or, inside the package, a callable of the environment's
observation dict (the supervisor's replay), so all of them run through the same loop.
"""

from __future__ import annotations

import math
import sys
import time
import zlib
from dataclasses import dataclass, field

import numpy as np

from infravla import floorplan as fp
from infravla.geometry import to_robot_frame
from infravla.policy.protocol import Described, check_action, check_step_time
from infravla.sim.env import to_observation
from infravla.sim.robot import clip_command
from infravla.supervisor.planner import plan as make_plan
from infravla.supervisor.planner import route_aisles
from infravla.supervisor.pursuit import PurePursuit
from infravla.tasks.scenario import Pose2D, Scenario, default_instruction

EXECUTED_WAYPOINT = 5  # paper: "its fifth predicted waypoint"
DECISION_MARGIN_M = 0.5  # semantic decision: the rollout must end this far from the hall's centre lines


def waypoint_to_command(x: float, y: float, horizon_s: float) -> tuple[float, float]:
    """Inverse unicycle: the constant (v, w) whose arc from the origin, heading +x, reaches (x, y) in horizon_s."""
    d2 = x * x + y * y
    if d2 < 1e-8:
        return 0.0, 0.0
    if x <= 0.0:  # behind the robot: turn towards it on the spot
        return clip_command(0.0, math.copysign(fp.ROBOT_MAX_TURN_RATE, y if abs(y) > 1e-9 else 1.0))
    kappa = 2.0 * y / d2
    theta = 2.0 * math.atan2(y, x)  # heading change along the arc
    s = abs(theta / kappa) if abs(kappa) > 1e-9 else x
    v = s / horizon_s
    return clip_command(v, v * kappa)


EXECUTED_HORIZON_S = EXECUTED_WAYPOINT / fp.DECISION_HZ  # the executed waypoint lies this far ahead in time


def policy_command(waypoints) -> tuple[float, float]:
    """The wheel command of one decision step: the policy's 5th waypoint through the inverse unicycle model,
    clipped (the controller of every closed loop here: rollouts, benchmarks)."""
    x, y = np.asarray(waypoints, dtype=np.float64)[EXECUTED_WAYPOINT - 1, :2]
    return waypoint_to_command(float(x), float(y), EXECUTED_HORIZON_S)


@dataclass
class Step:
    """One decision step as the rollout loop saw it. Step 0 is the reset (no prediction yet); step t > 0
    holds the observation ``seen`` that produced ``waypoints`` and the observation ``obs`` after moving."""

    t: int
    obs: dict
    seen: dict | None
    waypoints: np.ndarray | None  # (H, 4), robot frame of ``seen``
    pose: tuple[float, float, float]
    info: dict
    command: tuple[float, float] | None = None


@dataclass
class RolloutRecord:
    scenario: Scenario
    poses: np.ndarray  # (T, 3)
    predictions: np.ndarray  # (T-1, H, 4)
    commands: np.ndarray  # (T-1, 2)
    success: bool
    collision: bool
    steps: int
    shelf_clearance_m: float
    aisles: list[str]
    astar_aisles: list[str]
    extra: dict = field(default_factory=dict)

    @property
    def same_route(self) -> bool:
        return self.aisles == self.astar_aisles

    def to_dict(self) -> dict:
        return {
            "scenario": self.scenario.name,
            "task": self.scenario.task,
            "success": self.success,
            "collision": self.collision,
            "steps": self.steps,
            "shelf_clearance_m": round(self.shelf_clearance_m, 3),
            "aisles": self.aisles,
            "astar_aisles": self.astar_aisles,
            "same_route": self.same_route,
            **(
                {"right_quadrant": right_quadrant(self.scenario, self.poses)}
                if self.scenario.task == "semantic"
                else {}
            ),
            **scenario_fields(self.scenario),
            "poses": np.round(self.poses, 4).tolist(),
            "predictions": np.round(self.predictions, 4).tolist(),
            **self.extra,
        }


def scenario_fields(scenario: Scenario) -> dict:
    """What a record names of its scenario besides the name, for grouping results (``eval.report``):
    the instruction (semantic) or the blocked aisles (spatial)."""
    if scenario.task == "semantic":
        return {"instruction": scenario.instruction or default_instruction(scenario.target)}
    return {"blocked": [b.aisle for b in scenario.blockers]}


def actor(policy, env, scenario: Scenario, step_limit_s: float | None = None):
    """``policy`` as a function of the environment's observation dict and the step: an ``infravla.Policy``
    (or a ``Described`` one) is reset for ``scenario`` and shown ``Observation``s, and each answer is
    checked (shape, dtype, finite; the step time against ``step_limit_s``): a PolicyError names it."""
    modeling = sys.modules.get("infravla.policy.modeling_infravla")  # a model exists only if it was imported
    is_model = modeling is not None and isinstance(policy, modeling.InfraVLAPolicy)
    if not (isinstance(policy, Described) or hasattr(policy, "act") or is_model):
        return lambda obs, t: policy(obs)  # a function of the observation dict (the supervisor's replay)
    from infravla.policy.registry import as_policy  # (loads torch only where a policy is run)

    d = as_policy(policy)
    policy, name = d.policy, d.name
    policy.reset(scenario)
    spec = policy.spec

    def act(obs, t):
        t0 = time.perf_counter()
        wp = policy.act(to_observation(obs, t, scenario, env.config, spec.reads_cctv))
        check_step_time(time.perf_counter() - t0, step_limit_s, name, t)
        return check_action(wp, spec, name, t)

    return act


def rollout(
    env,
    scenario: Scenario,
    policy,
    max_steps: int | None = None,
    on_step=None,
    stop=None,
    step_limit_s: float | None = None,
) -> RolloutRecord:
    """Run ``policy`` closed loop on ``scenario`` in ``env`` (a WarehouseEnv of the scenario's task).

    ``on_step(step)`` is called after every decision step with a ``Step`` (what the policy saw, what it
    predicted, where the robot went), so recorders and live views share this one loop; ``stop`` (a
    ``threading.Event``) ends the rollout early, recorded as ``extra["stopped"]``.
    """
    obs, info = env.reset(options={"scenario": scenario})
    act = actor(policy, env, scenario, step_limit_s)
    if on_step is not None:
        on_step(Step(0, obs, None, None, tuple(env.pose), info))
    poses, preds, cmds = [tuple(env.pose)], [], []
    shelf = info["shelf_clearance_m"]
    max_steps = max_steps or env.max_steps
    stopped = False
    for t in range(max_steps):
        if stop is not None and stop.is_set():
            stopped = True
            break
        seen = obs
        wp = np.asarray(act(obs, t), dtype=np.float64)
        v, w = policy_command(wp)
        obs, _, term, trunc, info = env.step(np.array([v, w]))
        preds.append(wp)
        cmds.append((v, w))
        poses.append(tuple(env.pose))
        shelf = min(shelf, info["shelf_clearance_m"])
        if on_step is not None:
            on_step(Step(t + 1, obs, seen, wp, tuple(env.pose), info, (v, w)))
        if term or trunc:
            break
    poses_a = np.array(poses)
    return RolloutRecord(
        scenario=scenario,
        poses=poses_a,
        predictions=np.array(preds),
        commands=np.array(cmds),
        success=bool(info["success"]),
        collision=bool(info["collision"]),
        steps=len(preds),
        shelf_clearance_m=float(shelf),
        aisles=route_aisles(poses_a[:, :2], scenario.floorplan),
        astar_aisles=route_aisles(make_plan(scenario).path, scenario.floorplan),
        extra={"stopped": True} if stopped else {},
    )


START_JITTER_M = 0.001  # repeats of an evaluation move each start this far at most (and 0.1 degree)
START_JITTER_RAD = math.radians(0.1)


def jittered(scenario: Scenario, repeat: int, seed: int = 0) -> Scenario:
    """The scenario itself for repeat 0; for later repeats, its start moved by a seeded sub-millimetre
    amount. Closed loop is chaotic here (a rendered pixel flips with the pose, a waypoint near the robot
    switches between turning on the spot and driving an arc), so one pass over a test set measures one
    draw of a noisy outcome; repeats measure the spread."""
    if repeat == 0:
        return scenario
    rng = np.random.default_rng([seed, repeat, zlib.crc32(scenario.name.encode())])
    dx, dy = rng.uniform(-START_JITTER_M, START_JITTER_M, 2)
    st = scenario.start
    start = Pose2D(st.x + float(dx), st.y + float(dy), st.yaw + float(rng.uniform(-START_JITTER_RAD, START_JITTER_RAD)))
    return scenario.with_start(start)


def right_quadrant(scenario: Scenario, poses: np.ndarray) -> bool:
    """Semantic: the rollout ended on the named object's side of the hall (east/west of the centre and
    north/south of the middle shelves), i.e. it made the camera decision right, whether or not it then
    drove to the object without touching anything."""
    o = scenario.target_object()
    # within the margin of the centre lines (near the start) the rollout has decided nothing
    end = fp.hall_quarter(float(poses[-1][0]), float(poses[-1][1]), DECISION_MARGIN_M)
    return end is not None and end == fp.hall_quarter(o.x, o.y)


def repeated_metrics(records: list[RolloutRecord], repeats: int) -> dict:
    """``metrics`` over all ``repeats`` passes (records in pass order), with each pass's SR (and decision or
    route share) and their sample standard deviation."""
    out = metrics(records)
    if repeats <= 1:
        return out
    n = len(records) // repeats
    passes = [metrics(records[i * n : (i + 1) * n]) for i in range(repeats)]
    out["repeats"] = repeats
    for k in ("sr", "decision_share", "route_share"):
        if k in out:
            vals = [p[k] for p in passes]
            out[f"{k}_per_repeat"] = vals
            out[f"{k}_std"] = round(float(np.std(vals, ddof=1)), 4)
    return out


def metrics(records: list[RolloutRecord]) -> dict:
    """SR, mean clearance to the shelves and (spatial) the share of rollouts through the A* aisles."""
    n = len(records)
    out = {
        "rollouts": n,
        "sr": round(sum(r.success for r in records) / n, 4) if n else 0.0,
        "clearance_m": round(float(np.mean([r.shelf_clearance_m for r in records])), 3) if n else 0.0,
        "collisions": sum(r.collision for r in records),
    }
    if records and records[0].scenario.task == "semantic":
        out["decision_share"] = round(sum(right_quadrant(r.scenario, r.poses) for r in records) / n, 4)
    if records and records[0].scenario.task == "spatial":
        out["route_share"] = round(sum(r.same_route for r in records) / n, 4)
    return out


class PlanFollower:
    """A waypoint policy that reads the A* plan ahead of the robot: the execution pipeline's upper bound.

    It predicts the points 1/3 s apart at full speed along the planned path from the robot's nearest
    path point, as a perfect policy would, and so checks the 5th-waypoint controller, the clipping and
    the success test without any learning.
    """

    def __init__(self, scenario: Scenario, horizon: int = 8):
        self._progress = PurePursuit(make_plan(scenario).path)  # its progress tracking, not its control
        self.path, self.s = self._progress.path, self._progress.s
        self.horizon = horizon

    def __call__(self, obs) -> np.ndarray:
        x, y, yaw = (float(v) for v in obs["pose"])
        here = self._progress.advance(x, y)
        ts = here + fp.ROBOT_MAX_SPEED / fp.DECISION_HZ * np.arange(1, self.horizon + 1)
        px = np.interp(ts, self.s, self.path[:, 0])
        py = np.interp(ts, self.s, self.path[:, 1])
        nxt = np.minimum(np.searchsorted(self.s, ts), len(self.path) - 1)
        prv = np.maximum(nxt - 1, 0)
        heading = np.arctan2(self.path[nxt, 1] - self.path[prv, 1], self.path[nxt, 0] - self.path[prv, 0])
        pts = np.stack([px, py, heading], 1)
        return to_robot_frame(np.array([x, y, yaw]), pts)
