"""A Gymnasium environment over the warehouse: one 3 Hz decision step = 10 kinematic 30 Hz sub-steps.

Observation (a dict):
  ``onboard``     (h, w, 3) uint8, the robot's forward view
  ``cctv``        (N, H, W, 3) uint8, the ceiling views in order NW, NE, SW, SE
  ``pose``        (3,) float32, x, y, yaw in the world frame
  ``goal``        (3,) float32, the goal pose (spatial); zeros for the semantic task, whose goal is
                  only the instruction (the policy must find the object, not be told where it is)
  ``instruction`` str, the language goal ("" for the spatial task)
Action: (v, w) in m/s and rad/s, clipped to the robot's limits.
``info``: ``collision``, ``success``, ``goal_distance_m``, ``clearance_m`` (to the nearest obstacle)
and ``shelf_clearance_m``. An episode ends on success (within 1 m, paper Table I), on a collision
(the robot stops where it touched) or after ``max_steps``.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from infravla import floorplan as fp
from infravla.policy.protocol import CameraView, Observation
from infravla.sim.config import SimConfig
from infravla.sim.robot import clip_command, collides, unicycle_step
from infravla.sim.world import Warehouse
from infravla.tasks import generators as gen
from infravla.tasks.goals import goal_distance, is_success
from infravla.tasks.scenario import Scenario

# Instructions are free text (synonyms, typos); the space admits printable ASCII.
_CHARSET = "".join(chr(c) for c in range(32, 127))


def camera_views(images, facility: fp.Facility = fp.PAPER) -> tuple[CameraView, ...]:
    """The ceiling images (N, S, S, 3) of a scene in ``facility``, each with its camera."""
    return tuple(
        CameraView(c.name, tuple(map(float, c.eye)), tuple(map(float, c.target)), float(c.fov_deg), img)
        for c, img in zip(facility.cameras, images)
    )


def to_observation(obs: dict, step: int, scenario: Scenario, config: SimConfig, reads_cctv: bool = True) -> Observation:
    """A WarehouseEnv observation (or a recorded frame in the same form) as a policy's ``Observation``."""
    return Observation(
        onboard=np.asarray(obs["onboard"]),
        cctv=camera_views(obs["cctv"], scenario.floorplan) if reads_cctv else (),
        pose=tuple(float(v) for v in obs["pose"]),
        goal=None if scenario.goal is None else tuple(float(v) for v in obs["goal"]),
        instruction=scenario.instruction or None,
        step=int(step),
    )


class WarehouseEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": fp.DECISION_HZ}

    def __init__(
        self,
        task: str = "semantic",
        config: SimConfig | None = None,
        max_steps: int = 300,
        render_mode: str | None = None,
    ):
        if task not in ("semantic", "spatial"):
            raise ValueError(f"unknown task {task!r}")
        self.task = task
        self.config = config or SimConfig()
        self.max_steps = max_steps
        self.render_mode = render_mode
        self.world = Warehouse(self.config)
        self.observation_space = self._observation_space(self.world.facility)
        self.action_space = spaces.Box(
            np.array([0.0, -fp.ROBOT_MAX_TURN_RATE], np.float32),
            np.array([fp.ROBOT_MAX_SPEED, fp.ROBOT_MAX_TURN_RATE], np.float32),
        )
        self.scenario: Scenario | None = None
        self._obstacles = None
        self._pose = (0.0, 0.0, 0.0)
        self._steps = 0

    def _observation_space(self, facility: fp.Facility) -> spaces.Dict:
        c, o = self.config.cctv_size, self.config.onboard_size
        big = np.float32(1e3)
        return spaces.Dict(
            {
                "onboard": spaces.Box(0, 255, (o, o, 3), np.uint8),
                "cctv": spaces.Box(0, 255, (len(facility.cameras), c, c, 3), np.uint8),
                "pose": spaces.Box(-big, big, (3,), np.float32),
                "goal": spaces.Box(-big, big, (3,), np.float32),
                "instruction": spaces.Text(max_length=200, min_length=0, charset=_CHARSET),
            }
        )

    # --- gym API --------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        scenario = (options or {}).get("scenario")
        if scenario is None:
            draw = int(self.np_random.integers(2**31))
            if self.task == "semantic":
                scs = gen.sample_semantic(draw, 0)
                scenario = scs[int(self.np_random.integers(len(scs)))]
            else:
                start, goal, xs = gen.spatial_scene(gen.rng_for(draw, 0, stream=2))
                pattern = gen.PATTERNS[int(self.np_random.integers(len(gen.PATTERNS)))]
                scenario = gen.spatial_scenario(start, goal, pattern, xs, f"spatial-env-{draw}", draw)
        elif isinstance(scenario, (str, Path)):
            scenario = Scenario.load(scenario)
        elif isinstance(scenario, dict):
            scenario = Scenario.from_dict(scenario)
        if scenario.task != self.task:
            raise ValueError(f"this environment runs the {self.task} task; the scenario is {scenario.task}")
        self.scenario = scenario
        self._obstacles = scenario.obstacles()
        if scenario.floorplan is not self.world.facility:  # another hall: other cameras, another space
            self.observation_space = self._observation_space(scenario.floorplan)
        self.world.load(scenario)
        self._pose = (scenario.start.x, scenario.start.y, scenario.start.yaw)
        self._steps = 0
        return self._observe(), self._info(False)

    def step(self, action):
        v, w = clip_command(*np.asarray(action, dtype=np.float64).reshape(2))
        x, y, yaw = self._pose
        collision = False
        dt = 1.0 / fp.CONTROL_HZ
        for _ in range(fp.SUBSTEPS):
            nx, ny, nyaw = unicycle_step(x, y, yaw, v, w, dt)
            if collides(self._obstacles, nx, ny):
                collision = True
                break
            x, y, yaw = nx, ny, nyaw
        self._pose = (x, y, yaw)
        self._steps += 1
        info = self._info(collision)
        terminated = info["success"] or collision
        truncated = (not terminated) and self._steps >= self.max_steps
        return self._observe(), float(info["success"]), terminated, truncated, info

    def render(self):
        return self.world.render_cctv() if self.render_mode == "rgb_array" else None

    def close(self):
        self.world.close()

    def observe_at(self, x: float, y: float, yaw: float) -> dict:
        """The observation with the robot placed at (x, y, yaw) in the loaded scenario (re-rendering a
        recorded step: the scene is static, so this is the frame the policy saw there)."""
        if self.scenario is None:
            raise RuntimeError("reset the environment with a scenario first")
        self._pose = (float(x), float(y), float(yaw))
        return self._observe()

    # --- helpers -------------------------------------------------------------------------
    @property
    def pose(self) -> tuple[float, float, float]:
        return self._pose

    def _observe(self) -> dict:
        self.world.set_robot_pose(*self._pose)
        sc = self.scenario
        goal = sc.goal.as_array() if sc.goal is not None else np.zeros(3)
        return {
            "onboard": self.world.render_onboard(),
            "cctv": self.world.render_cctv(),
            "pose": np.asarray(self._pose, dtype=np.float32),
            "goal": goal.astype(np.float32),
            "instruction": sc.instruction or "",
        }

    def _info(self, collision: bool) -> dict:
        x, y, _ = self._pose
        return {
            "collision": collision,
            "success": (not collision) and is_success(self.scenario, x, y),
            "goal_distance_m": float(goal_distance(self.scenario, x, y)),
            "clearance_m": float(self._obstacles.distance(x, y)),
            "shelf_clearance_m": float(self._obstacles.shelf_distance(x, y)),
            "steps": self._steps,
        }


gym.register(id="infravla/Warehouse-v0", entry_point="infravla.sim.env:WarehouseEnv")
