"""A rule-based policy for the spatial task, written against the public ``infravla.Policy`` interface.

It reads the ceiling cameras the way a person would: each corner camera looks along one aisle, so the
policy projects that aisle's floor (from the facility's floor plan) into the camera's image with the
camera's pose and field of view (both come with every ``CameraView``) and compares those pixels with
what the same camera shows of the empty hall. An aisle whose pixels changed a lot is blocked. The robot
then follows the shortest free route (the package's A* planner, given only the start, the goal and the
aisles it saw blocked) with waypoints 1/3 s apart at full speed.

``make(look=False)`` is the same policy with its eyes shut: it assumes every aisle is free, which is
what a copycat does, and the shortcut probes must catch it:

    infravla probe --checkpoint "examples.rule_based:make" --task spatial              # exit 0
    infravla probe --checkpoint "examples.rule_based:make(look=False)" --task spatial  # exit 1
"""

from __future__ import annotations

import math

import numpy as np

from infravla import Observation, PolicySpec
from infravla import floorplan as fp
from infravla.geometry import to_robot_frame
from infravla.sim.config import SimConfig
from infravla.sim.world import Warehouse
from infravla.supervisor.planner import plan
from infravla.tasks.generators import blocker_x_range
from infravla.tasks.scenario import Scenario, ScenarioError

CHANGED = 60  # summed |RGB difference| above which a pixel shows something the empty hall does not
BLOCKED_SHARE = 0.04  # share of an aisle's pixels that must change for it to count as blocked


def aisle_pixels(view, aisle: str, size: int) -> np.ndarray:
    """Flat indices of the pixels where ``view``'s camera sees aisle ``aisle`` (its floor up to 1 m)."""
    r = fp.AISLES[aisle]
    xs, ys, zs = np.meshgrid(np.arange(r.x0, r.x1, 0.2), np.arange(r.y0, r.y1, 0.2), (0.0, 0.5, 1.0))
    pts = np.stack([xs.ravel(), ys.ravel(), zs.ravel()], 1) - np.asarray(view.position)
    fwd = np.subtract(view.target, view.position)
    fwd = fwd / np.linalg.norm(fwd)
    right = np.cross(fwd, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    z = pts @ fwd
    f = (size / 2) / math.tan(math.radians(view.fov_deg) / 2)  # pinhole focal length in pixels
    u = size / 2 + f * (pts @ right) / z
    v = size / 2 - f * (pts @ up) / z
    ok = (z > 0) & (u >= 0) & (u < size) & (v >= 0) & (v < size)
    return np.unique(v[ok].astype(int) * size + u[ok].astype(int))


class RuleBased:
    spec = PolicySpec(onboard_size=64, cctv_size=128, reads_cctv=True, horizon=8)

    def __init__(self, look: bool = True):
        self.look = look
        self._empty = None  # the empty hall as each camera sees it (rendered once)
        self._masks = {}

    def reset(self, scenario: Scenario) -> None:
        # Only the start and the goal are read from the scenario: where the blockers are is for the cameras.
        self.start, self.goal = scenario.start, scenario.goal
        self.blocked, self.route, self.progress = None, None, 0.0

    def _empty_views(self, task: str) -> np.ndarray:
        if self._empty is None:
            hall = Scenario.from_dict(
                {"task": task, "start": {"x": 0, "y": 0, "yaw": 0}, "goal": {"x": 1, "y": 0, "yaw": 0}}
            )
            world = Warehouse(SimConfig(cctv_size=self.spec.cctv_size))
            world.load(hall)
            world.set_robot_pose(fp.X_MIN - 50, 0, 0)  # out of every view
            self._empty = world.render_cctv().astype(np.int32)
            world.close()
        return self._empty

    def see_blocked(self, obs: Observation) -> list[str]:
        """The aisles whose own camera shows them changed from the empty hall."""
        if not self.look:
            return []
        empty, blocked = self._empty_views("spatial"), []
        for i, view in enumerate(obs.cctv):
            aisle = view.name[1] + view.name[0]  # camera NW looks along aisle WN, and so on
            if aisle not in self._masks:
                self._masks[aisle] = aisle_pixels(view, aisle, view.image.shape[0])
            changed = np.abs(view.image.astype(np.int32) - empty[i]).sum(-1).ravel() > CHANGED
            if changed[self._masks[aisle]].mean() > BLOCKED_SHARE:
                blocked.append(aisle)
        return blocked

    def _plan(self, blocked: list[str]) -> np.ndarray:
        doc = {
            "task": "spatial",
            "start": {"x": self.start.x, "y": self.start.y, "yaw": self.start.yaw},
            "goal": {"x": self.goal.x, "y": self.goal.y, "yaw": self.goal.yaw},
            "blockers": [{"aisle": a, "x": float(np.mean(blocker_x_range(a)))} for a in blocked],
        }
        try:
            return plan(Scenario.from_dict(doc)).path
        except ScenarioError:  # views that block every way (blanked, another hall): trust none of them
            return plan(Scenario.from_dict({**doc, "blockers": []})).path

    def act(self, obs: Observation) -> np.ndarray:
        blocked = self.see_blocked(obs)
        if self.route is None or blocked != self.blocked:  # replan when the views tell another story
            self.blocked, self.route = blocked, self._plan(blocked)
            seg = np.linalg.norm(np.diff(self.route[:, :2], axis=0), axis=1)
            self.s = np.concatenate([[0.0], np.cumsum(seg)])
        x, y, yaw = obs.pose
        here = float(self.s[int(np.argmin(np.linalg.norm(self.route[:, :2] - (x, y), axis=1)))])
        ts = here + fp.ROBOT_MAX_SPEED / fp.DECISION_HZ * np.arange(1, self.spec.horizon + 1)
        px, py = np.interp(ts, self.s, self.route[:, 0]), np.interp(ts, self.s, self.route[:, 1])
        heading = np.arctan2(np.gradient(py), np.gradient(px))
        return to_robot_frame(np.array([x, y, yaw]), np.stack([px, py, heading], 1)).astype(np.float32)


def make(look: bool = True) -> RuleBased:
    """``infravla ... --checkpoint examples.rule_based:make`` (or ``make(look=False)``, the copycat)."""
    return RuleBased(look=look)


make.task = "spatial"
