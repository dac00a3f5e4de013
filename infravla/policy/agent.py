"""The shipped InfraVLA checkpoints as an ``infravla.Policy`` (one implementation of the protocol)."""

from __future__ import annotations

import numpy as np
import torch

from infravla.policy.inputs import PolicyRunner, observation_inputs, to_tensors
from infravla.policy.protocol import Observation, PolicySpec


class InfraVLAAgent:
    """An ``InfraVLAPolicy`` behind the protocol: ``act`` runs the closed-loop path (``PolicyRunner``:
    the ceiling views' features updated only where pixels changed, exact), ``act_batch`` one batched
    forward pass (the probes), ``act_torch`` the differentiable one (attribution)."""

    def __init__(self, model, incremental: bool = True):
        self.model = model.eval()
        cfg = model.cfg
        self.spec = PolicySpec(
            onboard_size=cfg.onboard_size,
            cctv_size=cfg.cctv_size,
            reads_cctv=bool(cfg.use_cctv),
            horizon=cfg.horizon,
            cameras=None if cfg.camera_embedding == "pose" else cfg.n_cctv,
            differentiable=True,
        )
        self._incremental = incremental
        self._runner = None

    def reset(self, scenario=None) -> None:
        # The runner's caches carry over from the last rollout: they update what changed, which gives a
        # fresh start's result up to float rounding, and one runner per evaluation is what every figure
        # in docs/results.md was measured with (so they reproduce bit for bit).
        if self._runner is None:
            self._runner = PolicyRunner(self.model, incremental=self._incremental)

    def act(self, obs: Observation) -> np.ndarray:
        if self._runner is None:
            self.reset()
        d = {"onboard": obs.onboard, "pose": np.asarray(obs.pose), "instruction": obs.instruction or ""}
        d["goal"] = np.zeros(3) if obs.goal is None else np.asarray(obs.goal)
        d["cctv"] = obs.cctv_images() if self.spec.reads_cctv else None
        if self.spec.reads_cctv:
            self.model.set_cameras(obs.cctv)  # a "pose" policy's tokens carry these cameras (no-op for "index")
        return self._runner(d)

    def features(self, observations: list[Observation]) -> tuple:
        """The model's numpy inputs for a batch: (onboard, goal features, instruction embeddings, cctv)."""
        return observation_inputs(observations, self.spec.reads_cctv)

    @torch.no_grad()
    def act_batch(self, observations: list[Observation]) -> np.ndarray:
        if self.spec.reads_cctv and observations:
            self.model.set_cameras(observations[0].cctv)  # one facility per batch
        return self.model(*to_tensors(*self.features(observations))).numpy()

    def act_torch(self, obs: Observation, cctv: torch.Tensor) -> torch.Tensor:
        """(H, 4) waypoints as a function of the ceiling images ``cctv`` (N, S, S, 3), float in [0, 255]."""
        if self.spec.reads_cctv:
            self.model.set_cameras(obs.cctv)
        ob, goal, lang, _ = to_tensors(*self.features([obs])[:3])
        x = cctv.permute(0, 3, 1, 2) / 127.5 - 1.0  # the stem's float input: (N, 3, S, S) in [-1, 1]
        return self.model(ob, goal, lang, x[None])[0]
