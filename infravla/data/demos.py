"""Supervisor demonstrations: A* plan, pure pursuit at 30 Hz, frames recorded at 3 Hz (paper §IV-A).

Optionally the executed turn rate is disturbed (DART, Laskey et al. 2017): the robot then visits states
a little off the supervisor's path, and each frame's waypoint label is what the *undisturbed*
supervisor would drive from there, so the policy sees how to correct the small errors it will make.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from infravla import floorplan as fp
from infravla.geometry import to_robot_frame
from infravla.sim.robot import clip_command, collides, unicycle_step
from infravla.supervisor.planner import Plan, route_aisles
from infravla.supervisor.planner import plan as make_plan
from infravla.supervisor.pursuit import PurePursuit
from infravla.tasks.goals import goal_distance, is_success
from infravla.tasks.scenario import Scenario

HORIZON = 8  # H waypoints per label (paper)


@dataclass
class Demonstration:
    scenario: Scenario
    plan: Plan
    poses: np.ndarray  # (T, 3) x, y, yaw at 3 Hz
    commands: np.ndarray  # (T, 2) mean (v, w) over the interval after each frame (0 for the last)
    trace: np.ndarray  # (S, 3) every 30 Hz pose, for clearance and drawing
    success: bool
    collision: bool
    onboard: np.ndarray | None = None  # (T, H, W, 3) uint8
    cctv: np.ndarray | None = None  # (T, N, H, W, 3) uint8
    info: dict = field(default_factory=dict)
    labels: np.ndarray | None = None  # (T, H, 4) waypoint labels when they look past the kept poses (recovery)

    @property
    def steps(self) -> int:
        return len(self.poses)

    @property
    def min_clearance(self) -> float:
        """Closest distance from the robot's centre to any obstacle or wall (> robot radius: no contact)."""
        return float(self.scenario.obstacles().distance(self.trace[:, 0], self.trace[:, 1]).min())

    @property
    def shelf_clearance(self) -> float:
        """The paper's clearance: closest distance from the robot's centre to a shelf."""
        return float(self.scenario.obstacles().shelf_distance(self.trace[:, 0], self.trace[:, 1]).min())

    @property
    def path_length(self) -> float:
        return float(np.linalg.norm(np.diff(self.trace[:, :2], axis=0), axis=1).sum())

    @property
    def aisles(self) -> list[str]:
        return route_aisles(self.trace[:, :2], self.scenario.floorplan)

    def waypoints(self, horizon: int = HORIZON) -> np.ndarray:
        if self.labels is not None and self.labels.shape[1] == horizon:
            return self.labels
        return waypoint_labels(self.poses, horizon)

    def summary(self) -> dict:
        return {
            "scenario": self.scenario.name,
            "task": self.scenario.task,
            "success": self.success,
            "collision": self.collision,
            "steps": self.steps,
            "duration_s": round((self.steps - 1) / fp.DECISION_HZ, 3),
            "path_length_m": round(self.path_length, 3),
            "planned_length_m": round(self.plan.length, 3),
            "min_clearance_m": round(self.min_clearance, 3),
            "shelf_clearance_m": round(self.shelf_clearance, 3),
            "final_goal_distance_m": round(float(goal_distance(self.scenario, *self.poses[-1, :2])), 3),
            "aisles": self.aisles,
            "planned_aisles": route_aisles(self.plan.path, self.scenario.floorplan),
        }


def waypoint_labels(poses: np.ndarray, horizon: int = HORIZON) -> np.ndarray:
    """(T, H, 4): the poses of the next H recorded frames in each frame's robot frame.

    Past the end the robot stands still, so the last pose repeats.
    """
    T = len(poses)
    idx = np.minimum(np.arange(T)[:, None] + np.arange(1, horizon + 1)[None, :], T - 1)
    return np.stack([to_robot_frame(poses[t], poses[idx[t]]) for t in range(T)]).astype(np.float32)


def _drive_interval(pp: PurePursuit, x, y, yaw, obstacles=None, turn_offset: float = 0.0, trace=None):
    """One decision interval (SUBSTEPS control steps) of pure pursuit, the turn rate moved by
    ``turn_offset``; stops early when the path is done or (with ``obstacles``) before a collision.
    Returns (x, y, yaw, (v, w) summed over the interval, finished, collision)."""
    dt = 1.0 / fp.CONTROL_HZ
    vs = ws = 0.0
    for _ in range(fp.SUBSTEPS):
        if pp.done(x, y):
            return x, y, yaw, (vs, ws), True, False
        v, w = pp.command(x, y, yaw)
        if turn_offset:
            v, w = clip_command(v, w + turn_offset)
        nx, ny, nyaw = unicycle_step(x, y, yaw, v, w, dt)
        if obstacles is not None and collides(obstacles, nx, ny):
            return x, y, yaw, (vs, ws), False, True
        x, y, yaw = nx, ny, nyaw
        vs += v
        ws += w
        if trace is not None:
            trace.append((x, y, yaw))
    return x, y, yaw, (vs, ws), False, False


def supervisor_labels(poses: np.ndarray, pursuits: list[PurePursuit], horizon: int = HORIZON) -> np.ndarray:
    """(T, H, 4): from each frame's pose and pursuit state, the next H frame poses of the undisturbed
    supervisor (no collision check: a label, not a drive). Without disturbance this equals
    ``waypoint_labels(poses)``."""
    out = np.empty((len(poses), horizon, 4), dtype=np.float32)
    for t, (pose, pp0) in enumerate(zip(poses, pursuits)):
        pp = copy.copy(pp0)  # the path arrays are shared, the progress index is not
        x, y, yaw = (float(v) for v in pose)
        future, finished = [], False
        for _ in range(horizon):
            if not finished:
                x, y, yaw, _, finished, _ = _drive_interval(pp, x, y, yaw)
            future.append((x, y, yaw))
        out[t] = to_robot_frame(np.asarray(pose, dtype=np.float64), np.asarray(future))
    return out


def _record_frame(world, pose: tuple, onboard: list, cctv: list) -> None:
    """The on-board and ceiling images at ``pose``, when the demonstration records images."""
    if world is not None:
        world.set_robot_pose(*pose)
        onboard.append(world.render_onboard())
        cctv.append(world.render_cctv())


def _disturbance_at(disturbance, step: int, obstacles, x: float, y: float, clearance: float) -> float:
    """The turn-rate offset injected at ``step``: none past the sequence's end or within ``clearance`` m
    of an obstacle."""
    if disturbance is None or step >= len(disturbance) or obstacles.distance(x, y) <= clearance:
        return 0.0
    return float(disturbance[step])


def run_supervisor(
    scenario: Scenario,
    world=None,
    plan: Plan | None = None,
    max_seconds: float | None = None,
    disturbance: np.ndarray | None = None,
    disturbance_clearance: float = 1.0,
) -> Demonstration:
    """Drive the supervisor through ``scenario``; with a ``world`` (Warehouse), record the images.

    ``disturbance`` (rad/s per decision step) is added to the executed turn rate of that interval,
    except within ``disturbance_clearance`` m of an obstacle (so the demonstration stays collision-free);
    the labels then come from :func:`supervisor_labels`.
    """
    plan = plan or make_plan(scenario)
    obstacles = scenario.obstacles()
    pp = PurePursuit(plan.path)
    max_seconds = max_seconds or (30.0 + 3.0 * plan.length / fp.ROBOT_MAX_SPEED)
    x, y, yaw = scenario.start.x, scenario.start.y, scenario.start.yaw
    if world is not None:
        world.load(scenario)
    poses, commands, trace, onboard, cctv = [], [], [(x, y, yaw)], [], []
    pursuits = []
    collision = False
    finished = False
    t_max = int(max_seconds * fp.DECISION_HZ)
    for step in range(t_max):
        poses.append((x, y, yaw))
        if disturbance is not None:  # the relabelling restarts the supervisor from each frame's state
            pursuits.append(copy.copy(pp))
        _record_frame(world, (x, y, yaw), onboard, cctv)
        if finished:
            commands.append((0.0, 0.0))
            break
        offset = _disturbance_at(disturbance, step, obstacles, x, y, disturbance_clearance)
        x, y, yaw, (vs, ws), finished, collision = _drive_interval(pp, x, y, yaw, obstacles, offset, trace)
        commands.append((vs / fp.SUBSTEPS, ws / fp.SUBSTEPS))
        if collision:
            poses.append((x, y, yaw))
            commands.append((0.0, 0.0))
            _record_frame(world, (x, y, yaw), onboard, cctv)  # the frame of the collision
            break
        if finished and len(poses) and poses[-1] == (x, y, yaw):
            # Stopped exactly on a frame boundary: that frame is already the last.
            break
    poses_a = np.array(poses, dtype=np.float64)
    success = (not collision) and finished and is_success(scenario, x, y)
    labels = None
    if disturbance is not None:
        pursuits += [copy.copy(pp)] * (len(poses_a) - len(pursuits))  # the frame appended after a collision
        labels = supervisor_labels(poses_a, pursuits)
    return Demonstration(
        scenario=scenario,
        plan=plan,
        poses=poses_a,
        commands=np.array(commands[: len(poses)], dtype=np.float32),
        trace=np.array(trace, dtype=np.float64),
        success=bool(success),
        collision=collision,
        onboard=np.stack(onboard) if onboard else None,
        cctv=np.stack(cctv) if cctv else None,
        labels=labels,
    )
