"""The public policy interface: what the simulator shows a policy at each decision step, what it must
answer, and what it declares about itself.

Any object with a ``spec``, ``reset(scenario)`` and ``act(observation)`` is a policy to every command
(``eval``, ``rollout``, ``probe``, ``mine-recovery``) and every view of the workbench; the shipped
InfraVLA checkpoints are one implementation (``infravla.policy.agent.InfraVLAAgent``). A policy is
loaded by name: a shipped checkpoint or a folder, ``package.module:factory`` or
``package.module:factory(key=value, ...)``, or an entry point in the group ``infravla.policies``
(``infravla.policy.registry``). docs/policies.md walks through writing one.

Frames: the world frame has x east, y north (m), yaw counter-clockwise from east (rad). The action is
the paper's: ``horizon`` waypoints ``(x, y, cos, sin)`` in the robot frame (x forward, y left, m; the
heading at the waypoint as its cosine and sine), 1/3 s apart; the closed loop drives towards the 5th.

This module needs numpy only, so ``import infravla`` stays light.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from infravla.errors import UserError

MAX_IMAGE_SIZE = 2048  # px: what the simulator renders (SimConfig's bound)
MIN_HORIZON = 5  # the closed loop executes the 5th waypoint (the paper's controller)


class PolicyError(UserError):
    """A policy that cannot be loaded, declares what the simulator cannot give, or answers wrongly."""


@dataclass(frozen=True)
class CameraView:
    """One ceiling (CCTV) camera's image at this step, with the camera it came from."""

    name: str
    """the camera's name in the facility (the paper's facility: NW, NE, SW, SE)"""
    position: tuple[float, float, float]
    """where the camera is mounted, world frame (m)"""
    target: tuple[float, float, float]
    """the point its optical axis goes through, world frame (m)"""
    fov_deg: float
    """its vertical field of view (deg)"""
    image: np.ndarray
    """(S, S, 3) uint8 RGB, S = the spec's cctv_size"""


@dataclass(frozen=True)
class Observation:
    """What a policy is shown at one decision step (3 Hz)."""

    onboard: np.ndarray
    """(s, s, 3) uint8 RGB from the robot's forward camera, s = the spec's onboard_size"""
    cctv: tuple[CameraView, ...]
    """the ceiling views, in the facility's camera order (empty when the spec does not read them)"""
    pose: tuple[float, float, float]
    """the robot's pose (x, y in m, yaw in rad), world frame"""
    goal: tuple[float, float, float] | None
    """the goal pose (spatial task), world frame; None when the goal is an instruction"""
    instruction: str | None
    """the instruction (semantic task, e.g. "move toward the box"); None with a goal pose"""
    step: int
    """decision steps since reset (0 at the first act)"""

    def cctv_images(self) -> np.ndarray:
        """(N, S, S, 3) uint8: the ceiling images stacked in camera order."""
        return np.stack([v.image for v in self.cctv]) if self.cctv else np.zeros((0, 0, 0, 3), np.uint8)


@dataclass(frozen=True)
class PolicySpec:
    """What a policy declares, so the simulator renders what it needs and the probes know what to test."""

    onboard_size: int = 64
    """side of the on-board image it reads (px)"""
    cctv_size: int = 128
    """side of each ceiling image it reads (px)"""
    reads_cctv: bool = True
    """whether it is given the ceiling views at all (False: a no-CCTV policy, which no probe can pass)"""
    horizon: int = 8
    """waypoints per action (at least 5: the closed loop drives towards the 5th)"""
    cameras: int | None = None
    """how many ceiling views it takes (None: as many as the facility has)"""
    differentiable: bool = False
    """act_torch(observation) exists and is differentiable in the ceiling pixels (gradient attribution)"""

    def __post_init__(self):
        for name in ("onboard_size", "cctv_size"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= MAX_IMAGE_SIZE):
                raise PolicyError(
                    f"spec.{name}: {v!r} is not an image size the simulator renders (1..{MAX_IMAGE_SIZE} px)"
                )
        if not (isinstance(self.horizon, int) and not isinstance(self.horizon, bool) and self.horizon >= MIN_HORIZON):
            raise PolicyError(
                f"spec.horizon: {self.horizon!r} must be an integer >= {MIN_HORIZON} (the 5th waypoint is driven)"
            )
        if self.cameras is not None and not (isinstance(self.cameras, int) and self.cameras >= 1):
            raise PolicyError(f"spec.cameras: {self.cameras!r} must be a number of views >= 1, or None")
        for name in ("reads_cctv", "differentiable"):
            if not isinstance(getattr(self, name), bool):
                raise PolicyError(f"spec.{name}: {getattr(self, name)!r} is not true or false")


@runtime_checkable
class Policy(Protocol):
    """A navigation policy: ``reset`` at the start of each rollout, then ``act`` once per decision step.

    ``act`` returns ``(spec.horizon, 4)`` finite floats: waypoints ``(x, y, cos, sin)`` in the robot
    frame. A policy may also offer ``act_batch(observations) -> (B, horizon, 4)`` (the probes use it when
    present; it must equal ``act`` on each) and, with ``spec.differentiable``, ``act_torch(observation,
    cctv)`` taking the ceiling images as a float tensor (N, S, S, 3) in [0, 255] (pixel attribution).
    """

    spec: PolicySpec

    def reset(self, scenario: Any) -> None: ...

    def act(self, observation: Observation) -> np.ndarray: ...


@dataclass
class Described:
    """A loaded policy and the name it was loaded by (what messages and reports call it)."""

    policy: Policy
    name: str
    meta: dict = field(default_factory=dict)
    """what the source says about it: for a checkpoint its ``task`` and training metadata"""

    @property
    def task(self) -> str | None:
        return self.meta.get("task")


def check_policy(obj, name: str) -> Policy:
    """``obj`` if it is a policy, else a PolicyError naming ``name`` and what is missing."""
    missing = [a for a in ("spec", "reset", "act") if not hasattr(obj, a)]
    if missing:
        raise PolicyError(f"policy {name}: {type(obj).__name__} is not a Policy (it has no {', '.join(missing)})")
    if not isinstance(obj.spec, PolicySpec):
        raise PolicyError(f"policy {name}: spec is a {type(obj.spec).__name__}, not an infravla.PolicySpec")
    if not (callable(obj.reset) and callable(obj.act)):
        raise PolicyError(f"policy {name}: reset and act must be methods")
    return obj


def check_action(action, spec: PolicySpec, name: str, step: int) -> np.ndarray:
    """The waypoints ``act`` returned, as float64 (horizon, 4), or a PolicyError saying what is wrong."""
    where = f"policy {name}: step {step}:"
    if isinstance(action, np.ndarray):
        a = action
    else:
        try:
            a = np.asarray(action)
        except Exception:  # noqa: BLE001 - anything that is not an array is the policy's error
            raise PolicyError(f"{where} act returned a {type(action).__name__}, not an array of waypoints") from None
    if a.dtype.kind not in "fiu" or a.dtype == bool:
        raise PolicyError(f"{where} act returned {a.dtype} waypoints, not numbers")
    if a.shape != (spec.horizon, 4):
        raise PolicyError(
            f"{where} act returned shape {tuple(a.shape)}, expected ({spec.horizon}, 4) waypoints (x, y, cos, sin)"
        )
    a = a.astype(np.float64)
    if not np.isfinite(a).all():
        bad = "NaN" if np.isnan(a).any() else "infinite"
        raise PolicyError(f"{where} act returned {bad} waypoints")
    return a


def check_step_time(seconds: float, limit_s: float | None, name: str, step: int) -> None:
    if limit_s is not None and seconds > limit_s:
        raise PolicyError(f"policy {name}: step {step}: act took {seconds:.2f} s, over the limit of {limit_s:g} s")
