"""The vision encoder shared in shape by the on-board and CCTV pipelines (paper §III-B).

A small fully convolutional patch encoder: 8 x 8 px patches become one feature cell, so a 128 px
ceiling view gives the 16 x 16 = 256 cells the paper pools 2 x 2 to 64 tokens, and a 64 px
on-board view 8 x 8 = 64. Two coordinate channels are appended to RGB so each cell knows where in
the frame it sits (the feasibility study's CNN needed them to find small objects).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

PATCH = 8
# The miniature-SigLIP encoder shipped with the package (infravla pretrain vision).
SHIPPED_VISION = Path(__file__).resolve().parents[1] / "checkpoints" / "vision" / "vision.safetensors"


@dataclass
class VisionConfig:
    width: int = 96  # feature channels per cell
    text_dim: int = 384  # the language encoder's embedding size (alignment head output)

    def to_dict(self) -> dict:
        return asdict(self)


def _coords(h: int, w: int, device) -> torch.Tensor:
    ys = torch.linspace(-1, 1, h, device=device)
    xs = torch.linspace(-1, 1, w, device=device)
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([gx, gy])[None]


def images_to_tensor(images) -> torch.Tensor:
    """uint8 (..., H, W, 3) arrays or tensors -> float (N, 3, H, W) in [-1, 1]."""
    t = torch.as_tensor(images)
    t = t.reshape(-1, *t.shape[-3:]).permute(0, 3, 1, 2).float()
    return t / 127.5 - 1.0


class PatchEncoder(nn.Module):
    def __init__(self, cfg: VisionConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or VisionConfig()
        w = cfg.width
        self.convs = nn.ModuleList([
            nn.Conv2d(5, 32, 3, 2, 1),
            nn.Conv2d(32, 64, 3, 2, 1),
            nn.Conv2d(64, w, 3, 2, 1),
            nn.Conv2d(w, w, 3, 1, 1),
            nn.Conv2d(w, w, 1),
        ])

    def forward(self, x: torch.Tensor, coords: torch.Tensor | None = None) -> torch.Tensor:
        """(N, 3, H, W) in [-1, 1] -> (N, width, H/8, W/8). ``coords``: the (1, 2, H, W) coordinate channels
        of a crop, cut from the full image's (see IncrementalStem)."""
        n, _, h, w = x.shape
        coords = _coords(h, w, x.device) if coords is None else coords
        x = torch.cat([x, coords.expand(n, -1, -1, -1)], 1)
        for i, conv in enumerate(self.convs):
            y = conv(x)
            x = F.gelu(y) if i < len(self.convs) - 1 else y
        return x


class AlignmentHead(nn.Module):
    """Maps cell features into the language encoder's space (the miniature SigLIP's image tower top)."""

    def __init__(self, cfg: VisionConfig):
        super().__init__()
        self.proj = nn.Linear(cfg.width, cfg.text_dim)
        self.logit_scale = nn.Parameter(torch.tensor(2.3))  # exp -> 10, SigLIP's initialisation
        self.logit_bias = nn.Parameter(torch.tensor(-10.0))

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        """(N, C, h, w) -> (N, h*w, text_dim), unit norm."""
        cells = feats.flatten(2).transpose(1, 2)
        return F.normalize(self.proj(cells), dim=-1)


def load_vision_state(path: str | Path = SHIPPED_VISION) -> tuple[dict, dict]:
    """The (encoder, alignment head) state dicts of a vision file written by ``infravla pretrain vision``."""
    from safetensors.torch import load_file

    state = load_file(str(path))
    enc = {k[len("encoder."):]: v for k, v in state.items() if k.startswith("encoder.")}
    align = {k[len("align."):]: v for k, v in state.items() if k.startswith("align.")}
    return enc, align


class IncrementalStem:
    """Cell features of a stream of fixed-camera views, recomputing only the cells whose receptive field
    saw a pixel change since the previous call (in closed loop, only the robot moves in a ceiling view).

    Exact: a cell's feature depends only on the pixels of its receptive field (31 px for this stem),
    and each recomputed region is encoded with enough surrounding context that zero padding at the
    crop's border never reaches a kept cell. A test checks equality with the full computation.
    """

    REACH = 3  # cells: a changed pixel affects cells up to 2 cells away (15 px); one more for safety
    CONTEXT = 3  # cells of context around a recomputed region (padding effects reach 2 cells in)

    def __init__(self, encoder: PatchEncoder):
        self.encoder = encoder
        self.prev: np.ndarray | None = None
        self.feats: torch.Tensor | None = None  # (N, C, h, w)
        self.recomputed_share = 1.0

    @torch.no_grad()
    def __call__(self, images: np.ndarray) -> torch.Tensor:
        """(N, H, W, 3) uint8 -> (N, C, H/8, W/8)."""
        if self.prev is None or self.prev.shape != images.shape:
            self.feats = self.encoder(images_to_tensor(images))
            self.prev = images.copy()
            self.recomputed_share = 1.0
            return self.feats
        n, h, w = images.shape[:3]
        ch, cw = h // PATCH, w // PATCH
        coords = _coords(h, w, self.feats.device)
        done = 0
        for v in range(n):
            diff = np.any(images[v] != self.prev[v], axis=-1)
            if not diff.any():
                continue
            rows, cols = np.flatnonzero(diff.any(1)), np.flatnonzero(diff.any(0))
            k0 = max(0, rows[0] // PATCH - self.REACH), min(ch, rows[-1] // PATCH + 1 + self.REACH)
            l0 = max(0, cols[0] // PATCH - self.REACH), min(cw, cols[-1] // PATCH + 1 + self.REACH)
            c0 = max(0, k0[0] - self.CONTEXT), min(ch, k0[1] + self.CONTEXT)
            d0 = max(0, l0[0] - self.CONTEXT), min(cw, l0[1] + self.CONTEXT)
            ys, xs = slice(c0[0] * PATCH, c0[1] * PATCH), slice(d0[0] * PATCH, d0[1] * PATCH)
            crop = images_to_tensor(images[v, ys, xs])
            f = self.encoder(crop, coords[:, :, ys, xs])
            self.feats[v, :, k0[0]:k0[1], l0[0]:l0[1]] = f[0, :, k0[0] - c0[0]:k0[1] - c0[0], l0[0] - d0[0]:l0[1] - d0[0]]
            done += (c0[1] - c0[0]) * (d0[1] - d0[0])
        self.prev = images.copy()
        self.recomputed_share = done / (n * ch * cw)
        return self.feats
