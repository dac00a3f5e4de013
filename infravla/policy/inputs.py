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


class PolicyRunner:
    """``runner(obs) -> (H, 4)`` waypoints for a WarehouseEnv observation (batch of one, no gradients)."""

    def __init__(self, model):
        self.model = model.eval()
        self.use_cctv = model.cfg.use_cctv

    @torch.no_grad()
    def __call__(self, obs) -> np.ndarray:
        has_goal = bool(np.any(obs["goal"]))
        g = goal_features(obs["pose"], obs["goal"] if has_goal else None)[None]
        lang = instruction_features(obs["instruction"])[None]
        cctv = obs["cctv"][None] if self.use_cctv else None
        return self.model(*to_tensors(obs["onboard"][None], g, lang, cctv))[0].numpy()
