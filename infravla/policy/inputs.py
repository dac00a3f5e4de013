"""Turning recorded frames and live observations into the policy's inputs (one implementation for both)."""
from __future__ import annotations

import math

import numpy as np
import torch

from infravla.policy import language


def goal_features(pose, goal) -> np.ndarray:
    """(5,) the goal pose in the robot frame as (x fwd, y left, cos, sin) and a flag 1; zeros and 0 without one."""
    if goal is None:
        return np.zeros(5, np.float32)
    x, y, yaw = (float(v) for v in pose)
    gx, gy, gyaw = (float(v) for v in goal)
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = gx - x, gy - y
    return np.array([c * dx + s * dy, -s * dx + c * dy, math.cos(gyaw - yaw), math.sin(gyaw - yaw), 1.0], np.float32)


def instruction_features(text: str | None) -> np.ndarray:
    return language.embed(text) if text else np.zeros(language.DIM, np.float32)


def to_tensors(onboard, goal, lang, cctv=None) -> tuple:
    t = (torch.as_tensor(np.asarray(onboard)), torch.as_tensor(np.asarray(goal, np.float32)),
         torch.as_tensor(np.asarray(lang, np.float32)))
    return t + ((torch.as_tensor(np.asarray(cctv)),) if cctv is not None else (None,))


def policy_inputs(obs, use_cctv: bool = True) -> tuple:
    """A WarehouseEnv observation as the policy's numpy inputs, batch of one: (onboard, goal, lang, cctv)."""
    has_goal = bool(np.any(obs["goal"]))
    g = goal_features(obs["pose"], obs["goal"] if has_goal else None)[None]
    lang = instruction_features(obs["instruction"])[None]
    return (np.asarray(obs["onboard"])[None], g, lang, np.asarray(obs["cctv"])[None] if use_cctv else None)


class PolicyRunner:
    """``runner(obs) -> (H, 4)`` waypoints for a WarehouseEnv observation (batch of one, no gradients).

    With ``incremental`` (default) the ceiling views' cell features are updated only where pixels changed
    since the previous step (``IncrementalStem``; exact), since in closed loop only the robot moves in them.
    """

    def __init__(self, model, incremental: bool = True):
        self.model = model.eval()
        self.use_cctv = model.cfg.use_cctv
        self._stem = None
        if self.use_cctv and incremental:
            from infravla.policy.vision import IncrementalStem

            tok = model.onboard if model.cctv is None else model.cctv
            self._stem = IncrementalStem(tok.encoder)

    def _cctv(self, views: np.ndarray):
        if self._stem is None:
            return torch.as_tensor(views[None])
        from torch.nn import functional as F

        f = self._stem(views)
        pool = self.model.cfg.cctv_pool
        if pool > 1:
            f = F.avg_pool2d(f, pool)
        return f.flatten(2).transpose(1, 2)[None]  # (1, N, cells, C): the model skips its stem

    @torch.no_grad()
    def __call__(self, obs) -> np.ndarray:
        ob, g, lang, _ = to_tensors(*policy_inputs(obs, use_cctv=False))
        cctv = self._cctv(np.asarray(obs["cctv"])) if self.use_cctv else None
        return self.model(ob, g, lang, cctv)[0].numpy()
