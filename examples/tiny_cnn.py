"""A small learned policy for the spatial task, written from scratch against the public ``infravla.Policy``
interface: one convolutional encoder shared by the four ceiling views, the goal and the robot's pose,
and a little MLP that outputs the eight waypoints. About 70,000 parameters; trained in a few minutes on
the CPU by ``examples/train_tiny_cnn.py`` on an ``infravla datagen`` dataset.

``make()`` loads the weights shipped beside this file (``tiny_cnn.safetensors``); ``make(weights=PATH)``
loads another training's, and a training with ``--blind`` (ceiling views replaced by black images, in
training and in use) is what a policy that never looks at the cameras learns:

    infravla probe --checkpoint examples.tiny_cnn:make --task spatial
    infravla probe --checkpoint "examples.tiny_cnn:make(weights='runs/tiny-blind.safetensors')" --task spatial

It is differentiable (``act_torch``), so ``infravla probe --pixel-frames N`` and the workbench attribute
it over the ceiling pixels by integrated gradients.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch
from torch import nn

from infravla import Observation, PolicySpec

HERE = Path(__file__).resolve().parent
SHIPPED = HERE / "tiny_cnn.safetensors"
VIEW_PX = 32  # the 128 px ceiling views are averaged down to this before the encoder
HORIZON = 8


def state_features(pose, goal) -> np.ndarray:
    """The robot's pose in the hall and the goal in the robot's frame, scaled to about [-1, 1]."""
    x, y, yaw = pose
    gx, gy, gyaw = goal
    dx, dy = gx - x, gy - y
    c, s = math.cos(yaw), math.sin(yaw)
    fx, fy = c * dx + s * dy, -s * dx + c * dy  # the goal in the robot's frame
    return np.array([x / 25, y / 6, c, s, fx / 50, fy / 50, math.cos(gyaw - yaw), math.sin(gyaw - yaw)], np.float32)


class TinyCNN(nn.Module):
    def __init__(self, views: int = 4, width: int = 32, hidden: int = 128):
        super().__init__()
        self.encoder = nn.Sequential(  # one view (3, 32, 32) -> width features
            nn.Conv2d(3, 16, 5, stride=2, padding=2),
            nn.ReLU(),
            nn.Conv2d(16, 32, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(32, 32, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Flatten(),
            nn.Linear(32 * 4 * 4, width),
            nn.ReLU(),
        )
        self.head = nn.Sequential(
            nn.Linear(views * width + 8, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, HORIZON * 4),
        )

    def forward(self, cctv: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """cctv (B, N, S, S, 3) in [0, 255] (any S divisible by 32), state (B, 8) -> waypoints (B, 8, 4)."""
        return self.from_pooled(pool_views(cctv), state)

    def from_pooled(self, views: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """views (B, N, 3, 32, 32) in [0, 1], as ``pool_views`` makes them (training reads them so, once)."""
        b, n = views.shape[:2]
        feats = self.encoder(views.reshape(b * n, *views.shape[2:])).reshape(b, -1)  # in camera order
        return self.head(torch.cat([feats, state], 1)).reshape(b, HORIZON, 4)


def pool_views(cctv: torch.Tensor) -> torch.Tensor:
    """(B, N, S, S, 3) in [0, 255] -> (B, N, 3, 32, 32) in [0, 1], averaged over S/32 px squares."""
    b, n, s = cctv.shape[:3]
    x = cctv.reshape(b * n, s, s, 3).permute(0, 3, 1, 2).float() / 255.0
    return nn.functional.avg_pool2d(x, s // VIEW_PX).reshape(b, n, 3, VIEW_PX, VIEW_PX)


class TinyCNNPolicy:
    spec = PolicySpec(onboard_size=64, cctv_size=128, reads_cctv=True, horizon=HORIZON, differentiable=True)

    def __init__(self, net: TinyCNN, blind: bool = False):
        self.net = net.eval()
        self.blind = blind

    def reset(self, scenario) -> None:
        pass  # nothing is kept between steps

    def act_torch(self, obs: Observation, cctv: torch.Tensor) -> torch.Tensor:
        """Waypoints (8, 4) as a differentiable function of the ceiling views (N, S, S, 3), float 0-255."""
        if self.blind:
            cctv = cctv * 0.0
        state = torch.from_numpy(state_features(obs.pose, obs.goal))[None]
        return self.net(cctv[None], state)[0]

    def act(self, obs: Observation) -> np.ndarray:
        with torch.no_grad():
            cctv = torch.as_tensor(obs.cctv_images(), dtype=torch.float32)
            return self.act_torch(obs, cctv).numpy().astype(np.float32)


def load_weights(path: str | Path) -> tuple[TinyCNN, dict]:
    from safetensors import safe_open
    from safetensors.torch import load_file

    with safe_open(str(path), "pt") as f:
        meta = f.metadata() or {}
    net = TinyCNN()
    net.load_state_dict(load_file(str(path)))
    return net, json.loads(meta.get("train", "{}"))


def make(weights: str | None = None) -> TinyCNNPolicy:
    """``infravla ... --checkpoint examples.tiny_cnn:make`` (or ``make(weights='FILE')``)."""
    net, train = load_weights(weights or SHIPPED)
    return TinyCNNPolicy(net, blind=bool(train.get("blind")))


make.task = "spatial"
