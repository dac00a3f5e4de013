"""Turning recorded frames and live observations into the policy's inputs (one implementation for both)."""

from __future__ import annotations

import math

import numpy as np
import torch

from infravla.policy import language

GOAL_FEATURES = 9  # what goal_features returns; a policy reads the first 5, and with robot_pose all 9
POSE_UNIT_M = 25.0  # the robot's position in these units (as the cameras' mount points: camera_features)


def goal_features(pose, goal) -> np.ndarray:
    """(9,) the goal pose in the robot frame as (x fwd, y left, cos, sin) and a flag 1 (zeros and 0 without
    one), then the robot's own pose in the facility frame as (x, y in units of 25 m, cos, sin of the heading).
    The last four reach only a policy with ``robot_pose`` (the paper's policy knows no pose of its own)."""
    x, y, yaw = (float(v) for v in pose)
    c, s = math.cos(yaw), math.sin(yaw)
    own = [x / POSE_UNIT_M, y / POSE_UNIT_M, c, s]
    if goal is None:
        return np.array([0.0] * 5 + own, np.float32)
    gx, gy, gyaw = (float(v) for v in goal)
    dx, dy = gx - x, gy - y
    rel = [c * dx + s * dy, -s * dx + c * dy, math.cos(gyaw - yaw), math.sin(gyaw - yaw), 1.0]
    return np.array(rel + own, np.float32)


def instruction_features(text: str | None) -> np.ndarray:
    return language.embed(text) if text else np.zeros(language.DIM, np.float32)


def to_tensors(onboard, goal, lang, cctv=None) -> tuple:
    t = (
        torch.as_tensor(np.asarray(onboard)),
        torch.as_tensor(np.asarray(goal, np.float32)),
        torch.as_tensor(np.asarray(lang, np.float32)),
    )
    return t + ((torch.as_tensor(np.asarray(cctv)),) if cctv is not None else (None,))


def observation_inputs(observations, use_cctv: bool = True) -> tuple:
    """A batch of ``infravla.Observation``s as the policy's numpy inputs: (onboard, goal, lang, cctv)."""
    ob = np.stack([o.onboard for o in observations])
    goal = np.stack([goal_features(o.pose, None if o.goal is None else np.asarray(o.goal)) for o in observations])
    lang = np.stack([instruction_features(o.instruction) for o in observations])
    cctv = np.stack([o.cctv_images() for o in observations]) if use_cctv else None
    return ob, goal, lang, cctv


def policy_inputs(obs, use_cctv: bool = True) -> tuple:
    """A WarehouseEnv observation as the policy's numpy inputs, batch of one: (onboard, goal, lang, cctv)."""
    has_goal = bool(np.any(obs["goal"]))
    g = goal_features(obs["pose"], obs["goal"] if has_goal else None)[None]
    lang = instruction_features(obs["instruction"])[None]
    return (np.asarray(obs["onboard"])[None], g, lang, np.asarray(obs["cctv"])[None] if use_cctv else None)


class PolicyRunner:
    """``runner(obs) -> (H, 4)`` waypoints for a WarehouseEnv observation (batch of one, no gradients).

    With ``incremental`` (default) the ceiling views' cell features are updated only where pixels changed
    since the previous step (``IncrementalStem``; exact), since in closed loop only the robot moves in them,
    and so are the CCTV tokens built from them (``CCTVTokenCache``; exact). ``batch_views`` (off): the
    stem's faster variant that rounds differently from the release (``IncrementalStem``).
    """

    def __init__(self, model, incremental: bool = True, batch_views: bool = False):
        self.model = model.eval()
        self.use_cctv = model.cfg.use_cctv
        self._stem = None
        if self.use_cctv and incremental:
            from infravla.policy.vision import IncrementalStem

            tok = model.onboard if model.cctv is None else model.cctv
            self._stem = IncrementalStem(tok.encoder, batch_views)  # batch_views: not the release's rounding
        self._tokens, self._pooled = None, None
        if self.use_cctv and incremental and not model.cfg.cctv_relevance:
            from infravla.policy.modeling_infravla import CCTVTokenCache

            self._tokens = CCTVTokenCache(model)

    def _cctv(self, views: np.ndarray):
        if self._stem is None:
            return torch.as_tensor(views[None])
        from torch.nn import functional as F

        f = self._stem(views)
        p = self.model.cfg.cctv_pool
        if p == 1:
            pooled = f
        elif self._stem.changed is None or self._pooled is None:
            pooled = self._pooled = F.avg_pool2d(f, p)
        else:  # pool again only the cells the stem changed (the same windows as the full pooling)
            pooled, side, rows = self._pooled, self._pooled.shape[-1], []
            fast = self._stem.batch_views  # numpy's mean of each window: fewer calls, its own rounding
            pn, fn = (pooled.numpy(), f.numpy()) if fast else (None, None)
            for v, r0, r1, c0, c1 in self._stem.changed:
                r0, c0, r1, c1 = r0 // p, c0 // p, -(-r1 // p), -(-c1 // p)
                if fast:
                    win = fn[v, :, r0 * p : r1 * p, c0 * p : c1 * p]
                    pn[v, :, r0:r1, c0:c1] = win.reshape(win.shape[0], r1 - r0, p, c1 - c0, p).mean((2, 4))
                else:
                    pooled[v, :, r0:r1, c0:c1] = F.avg_pool2d(f[v : v + 1, :, r0 * p : r1 * p, c0 * p : c1 * p], p)[0]
                if self._tokens is not None:
                    rows.append((v * side + np.arange(r0, r1))[:, None] * side + np.arange(c0, c1))
            if self._tokens is not None:  # the only cells whose tokens can have changed
                self._tokens.expect(np.concatenate([r.ravel() for r in rows]) if rows else np.zeros(0, np.int64))
        return pooled.flatten(2).transpose(1, 2)[None]  # (1, N, cells, C): the model skips its stem

    @torch.no_grad()
    def __call__(self, obs) -> np.ndarray:
        ob, g, lang, _ = to_tensors(*policy_inputs(obs, use_cctv=False))
        cctv = self._cctv(np.asarray(obs["cctv"])) if self.use_cctv else None
        return self.model(ob, g, lang, cctv, self._tokens)[0].numpy()
