"""The vision encoder shared in shape by the on-board and CCTV pipelines (paper §III-B).

A small fully convolutional patch encoder: 8 x 8 px patches become one feature cell, so a 128 px
ceiling view gives the 16 x 16 = 256 cells the paper pools 2 x 2 to 64 tokens, and a 64 px
on-board view 8 x 8 = 64. Two coordinate channels are appended to RGB so each cell knows where in
the frame it sits (the feasibility study's CNN needed them to find small objects).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

PATCH = 8
# The miniature-SigLIP encoder shipped with the package (infravla pretrain vision).
SHIPPED_VISION = Path(__file__).resolve().parents[1] / "checkpoints" / "vision" / "vision.safetensors"
# The same alignment of the patch stem (infravla pretrain vision --vision.stem patch), for the
# CCTV branch of a policy with cctv_stem "patch".
SHIPPED_VISION_PATCH = Path(__file__).resolve().parents[1] / "checkpoints" / "vision-patch" / "vision.safetensors"


@dataclass
class VisionConfig:
    width: int = 96
    """Feature channels per 8x8 px cell."""
    text_dim: int = 384
    """The language encoder's embedding size (output of the alignment head)."""
    # Not the paper's: "patch" is a ViT-style patch embedding (one 8 x 8 stride-8 layer, then two 1 x 1
    # layers). In closed loop a robot that moves in a ceiling view changes a few cells, and the patch stem
    # recomputes just those in three small products, where the five-layer stem's windows grow layer by
    # layer; that is most of what four ceiling views add to a step (the latency target, issue 39).
    stem: Literal["conv", "patch"] = "conv"
    """The encoder's layers: "conv" (five 3x3/1x1 convolutions, 3 of stride 2) or "patch" (8x8 patches, then two 1x1)."""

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
        if cfg.stem == "patch":
            layers = [nn.Conv2d(5, w, PATCH, PATCH), nn.Conv2d(w, w, 1), nn.Conv2d(w, w, 1)]
        elif cfg.stem == "conv":
            layers = [
                nn.Conv2d(5, 32, 3, 2, 1),
                nn.Conv2d(32, 64, 3, 2, 1),
                nn.Conv2d(64, w, 3, 2, 1),
                nn.Conv2d(w, w, 3, 1, 1),
                nn.Conv2d(w, w, 1),
            ]
        else:
            raise ValueError(f"vision.stem must be 'conv' or 'patch', got {cfg.stem!r}")
        self.convs = nn.ModuleList(layers)

    def activation(self, i: int, y: torch.Tensor) -> torch.Tensor:
        """What follows convolution ``i``: GELU, except after the last (the cells stay linear)."""
        return F.gelu(y) if i < len(self.convs) - 1 else y

    def forward(self, x: torch.Tensor, acts: list | None = None) -> torch.Tensor:
        """(N, 3, H, W) in [-1, 1] -> (N, width, H/8, W/8). ``acts``: a list that receives the input with its
        coordinate channels and every layer's output (what IncrementalStem updates in place)."""
        n, _, h, w = x.shape
        x = torch.cat([x, _coords(h, w, x.device).expand(n, -1, -1, -1)], 1)
        if acts is not None:
            acts.append(x)
        for i, conv in enumerate(self.convs):
            x = self.activation(i, conv(x))
            if acts is not None:
                acts.append(x)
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
    enc = {k[len("encoder.") :]: v for k, v in state.items() if k.startswith("encoder.")}
    align = {k[len("align.") :]: v for k, v in state.items() if k.startswith("align.")}
    return enc, align


class IncrementalStem:
    """Cell features of a stream of fixed-camera views, recomputing only what a changed pixel reaches
    (in closed loop, only the robot moves in a ceiling view).

    Every layer's activations are kept, each with the zero border its convolution pads with; a change is
    propagated layer by layer, each convolution recomputing just the outputs whose window overlaps the
    changed region of its input, from the cached input around it. So the costly early, high-resolution
    layers touch only the pixels around the robot, and each later layer only the region that grew from
    them. The bookkeeping runs on numpy arrays (a tensor's indexing costs more than these few-pixel
    convolutions). Exact up to float rounding; a test checks it against the full computation.
    """

    def __init__(self, encoder: PatchEncoder, batch_views: bool = False):
        self.encoder = encoder
        # Off by default: one convolution per layer for every changed view, windows cut to one size, through
        # PyTorch's own convolution. Faster (fewer calls at batch one), but it rounds differently from the
        # release (up to 1e-7 in a cell), which closed loop turns into a different rollout now and then, so
        # the documented results would not reproduce with it. Measured for the latency target only.
        self.batch_views = batch_views
        self.prev: np.ndarray | None = None
        self.acts: list[np.ndarray] = []  # the stem's input (RGB + coordinates), then each layer's output, padded
        self.pads = [int(c.padding[0]) for c in encoder.convs] + [
            0
        ]  # the border kept around acts[i] (none on the output)
        self.recomputed_share = 1.0  # share of the output cells recomputed by the last call
        # Output cells the last call changed, as (view, r0, r1, c0, c1); None: all of them.
        self.changed: list[tuple[int, int, int, int, int]] | None = None
        # A patch stem (vision.stem "patch"): each cell depends on its own patch alone, so the changed cells
        # of every view go through the layers as the rows of one matrix (``_propagate_patches``).
        convs = encoder.convs
        self._patch = (
            convs[0].kernel_size == convs[0].stride
            and convs[0].padding == (0, 0)
            and all(c.kernel_size == (1, 1) and c.stride == (1, 1) for c in convs[1:])
        )
        self._mats = None  # the layers as (in, out) matrices and biases, made on first use

    @torch.no_grad()
    def __call__(self, images: np.ndarray) -> torch.Tensor:
        """(N, H, W, 3) uint8 -> (N, C, H/8, W/8)."""
        if self.prev is None or self.prev.shape != images.shape:
            acts = []
            out = self.encoder(images_to_tensor(images), acts)
            # Kept as numpy arrays: slicing them costs a fraction of a tensor's indexing at these few-pixel
            # windows, and torch.from_numpy shares their memory with the convolutions.
            self.acts = [
                np.ascontiguousarray((F.pad(a, (p, p, p, p)) if p else a).numpy()) for a, p in zip(acts, self.pads)
            ]
            self.prev = images.copy()
            self.recomputed_share = 1.0
            self.changed = None
            return out
        return self._update(images)

    def _update(self, images: np.ndarray) -> torch.Tensor:
        pads = self.pads
        w_px = images.shape[2]
        views, boxes = [], []
        for v, idx in self._changed_bytes(images):
            rows, cols = idx // (3 * w_px), idx // 3 % w_px
            r0, r1, c0, c1 = int(rows[0]), int(rows[-1]) + 1, int(cols.min()), int(cols.max()) + 1
            p = pads[0]
            # The same scaling as images_to_tensor, in float32.
            self.acts[0][v, :3, p + r0 : p + r1, p + c0 : p + c1] = images[v, r0:r1, c0:c1].transpose(2, 0, 1).astype(
                np.float32
            ) / np.float32(127.5) - np.float32(1.0)
            views.append(v)
            boxes.append(((r0, r1), (c0, c1)))
        if self._patch:
            propagate = self._propagate_patches
        else:
            propagate = self._propagate_batched if self.batch_views else self._propagate
        boxes, done = propagate(views, boxes)
        self.changed = [(v, r0, r1, c0, c1) for v, ((r0, r1), (c0, c1)) in zip(views, boxes)]
        out = torch.from_numpy(self.acts[-1])
        self.recomputed_share = done / (out.shape[0] * out.shape[2] * out.shape[3])
        return out

    def _changed_bytes(self, images: np.ndarray) -> list:
        """[(view, its changed bytes' indices, ascending)] for the views whose pixels changed since the
        last call, and ``prev`` brought up to date. Compared 8 bytes at a time, then byte by byte within
        the few words that differ: a robot changes a few hundred of a view's 49152 bytes."""
        per_view = images[0].size
        new, old = np.ascontiguousarray(images).reshape(-1), self.prev.reshape(-1)
        if new.size % 8:
            at = np.flatnonzero(new != old)
        else:
            words = np.flatnonzero(new.view(np.uint64) != old.view(np.uint64))
            at = (words[:, None] * 8 + np.arange(8)).ravel()
            at = at[new[at] != old[at]]
        old[at] = new[at]
        if not len(at):
            return []
        view = at // per_view
        starts = np.flatnonzero(np.r_[True, view[1:] != view[:-1]])
        ends = np.r_[starts[1:], len(at)]
        return [(int(view[a]), at[a:b] - view[a] * per_view) for a, b in zip(starts, ends)]

    def _propagate(self, views: list, boxes: list) -> tuple[list, int]:
        """Each changed view's region through every layer; -> its output cells' boxes and their count.

        View by view, each window exactly the span its change reaches: the release's rounding (see
        ``batch_views``), so every result measured so far reproduces."""
        convs, pads = self.encoder.convs, self.pads
        done = 0
        for j, v in enumerate(views):
            box = boxes[j]
            for i, conv in enumerate(convs):
                k, s, n_out = conv.kernel_size[0], conv.stride[0], self.acts[i + 1].shape[2] - 2 * pads[i + 1]
                (o0, o1, i0, i1), (p0, p1, j0, j1) = (_affected(a0, a1, k, s, pads[i], n_out) for a0, a1 in box)
                q0 = pads[i]
                crop = self.acts[i][v : v + 1, :, q0 + i0 : q0 + i1, q0 + j0 : q0 + j1]
                y = self.encoder.activation(
                    i, F.conv2d(torch.from_numpy(crop), conv.weight, conv.bias, stride=conv.stride)
                ).numpy()
                q = pads[i + 1]
                self.acts[i + 1][v, :, q + o0 : q + o1, q + p0 : q + p1] = y[0]
                box = ((o0, o1), (p0, p1))
            boxes[j] = box
            done += (box[0][1] - box[0][0]) * (box[1][1] - box[1][0])
        return boxes, done

    def _propagate_batched(self, views: list, boxes: list) -> tuple[list, int]:
        """As ``_propagate``, every changed view in one convolution per layer (``batch_views``)."""
        if not views:
            return boxes, 0
        convs, pads = self.encoder.convs, self.pads
        prev, torch.backends.mkldnn.enabled = torch.backends.mkldnn.enabled, False
        try:
            for i, conv in enumerate(convs):
                k, s, n_out = conv.kernel_size[0], conv.stride[0], self.acts[i + 1].shape[2] - 2 * pads[i + 1]
                spans = [[_affected(a0, a1, k, s, pads[i], n_out)[:2] for a0, a1 in box] for box in boxes]
                size = [max(sp[d][1] - sp[d][0] for sp in spans) for d in (0, 1)]
                # One window size for every view, moved inside the map where it would overrun: the extra
                # outputs are recomputed from unchanged inputs (the same values, up to rounding).
                starts = [[min(sp[d][0], n_out - size[d]) for d in (0, 1)] for sp in spans]
                ext = [(size[d] - 1) * s + k for d in (0, 1)]
                x = self.acts[i]  # padded by pads[i]: output o reads padded inputs from o * s on
                crops = np.stack(
                    [x[v, :, o[0] * s : o[0] * s + ext[0], o[1] * s : o[1] * s + ext[1]] for v, o in zip(views, starts)]
                )
                y = self.encoder.activation(
                    i, F.conv2d(torch.from_numpy(crops), conv.weight, conv.bias, stride=conv.stride)
                ).numpy()
                q = pads[i + 1]
                for j, (v, o) in enumerate(zip(views, starts)):
                    self.acts[i + 1][v, :, q + o[0] : q + o[0] + size[0], q + o[1] : q + o[1] + size[1]] = y[j]
                # Every window written counts as changed: its extra outputs may round differently from before.
                boxes = [tuple((o[d], o[d] + size[d]) for d in (0, 1)) for o in starts]
        finally:
            torch.backends.mkldnn.enabled = prev
        return boxes, len(views) * size[0] * size[1]

    def _propagate_patches(self, views: list, boxes: list) -> tuple[list, int]:
        """As ``_propagate``, for a patch stem: the patches of every changed view's cells, flattened in the
        convolution weight's (channel, row, column) order, as one matrix through every layer (one product
        each instead of a convolution call per view and layer). Only the output is brought up to date:
        the next call starts from the input again, so the layers in between are never read."""
        if not views:
            return boxes, 0
        convs = self.encoder.convs
        if self._mats is None:
            self._mats = [(c.weight.reshape(c.weight.shape[0], -1).t().contiguous(), c.bias) for c in convs]
        k = convs[0].kernel_size[0]
        x, out = self.acts[0], self.acts[-1]
        cells, rows = [], []
        for v, ((r0, r1), (c0, c1)) in zip(views, boxes):
            r0, r1, c0, c1 = r0 // k, -(-r1 // k), c0 // k, -(-c1 // k)
            win = x[v, :, r0 * k : r1 * k, c0 * k : c1 * k]
            nc, nr, ncol = win.shape[0], r1 - r0, c1 - c0
            rows.append(win.reshape(nc, nr, k, ncol, k).transpose(1, 3, 0, 2, 4).reshape(nr * ncol, nc * k * k))
            cells.append((v, r0, r1, c0, c1))
        y = torch.from_numpy(np.concatenate(rows) if len(rows) > 1 else np.ascontiguousarray(rows[0]))
        for i, (w, b) in enumerate(self._mats):
            y = self.encoder.activation(i, torch.addmm(b, y, w))
        y, at = y.numpy(), 0
        for j, (v, r0, r1, c0, c1) in enumerate(cells):
            n = (r1 - r0) * (c1 - c0)
            out[v, :, r0:r1, c0:c1] = y[at : at + n].reshape(r1 - r0, c1 - c0, -1).transpose(2, 0, 1)
            boxes[j] = ((r0, r1), (c0, c1))
            at += n
        return boxes, at  # every row of y was one recomputed cell


def _affected(a0: int, a1: int, k: int, s: int, p: int, n_out: int) -> tuple[int, int, int, int]:
    """Outputs [o0, o1) of a convolution (kernel k, stride s, padding p) whose window overlaps inputs
    [a0, a1), and the input span [i0, i1) they read (may reach past the image: zero padding)."""
    o0 = max(0, -(-(a0 + p - k + 1) // s))  # ceil division
    o1 = min(n_out, (a1 - 1 + p) // s + 1)
    return o0, o1, o0 * s - p, (o1 - 1) * s - p + k
