"""The vision encoder shared in shape by the on-board and CCTV pipelines (paper §III-B).

A small fully convolutional patch encoder: 8 x 8 px patches become one feature cell, so a 128 px
ceiling view gives the 16 x 16 = 256 cells the paper pools 2 x 2 to 64 tokens, and a 64 px
on-board view 8 x 8 = 64. Two coordinate channels are appended to RGB so each cell knows where in
the frame it sits (the feasibility study's CNN needed them to find small objects).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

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

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) in [-1, 1] -> (N, width, H/8, W/8)."""
        n, _, h, w = x.shape
        x = torch.cat([x, _coords(h, w, x.device).expand(n, -1, -1, -1)], 1)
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
