"""Attribution over the ceiling-view pixels, for any policy (captum's implementations).

Token attribution (``attribution.py``) needs the InfraVLA model's token embedding. A policy of any
other make is attributed on what every policy shares, the ceiling pixels:

- a differentiable policy (``spec.differentiable`` and ``act_torch(observation, cctv)``): integrated
  gradients on the (N, S, S, 3) ceiling images from a black baseline;
- a black box (``act`` only): occlusion of one patch at a time (mid grey, 128), each patch
  the size the ceiling images are tokenised at (16 px: 8 x 8 patches per 128 px view).

Either way the |attribution| is pooled to that patch grid, so the maps and the per-view shares read like
the token attribution's: which ceiling view, and where in it, moved the executed waypoint's lateral
offset (the output that decides a route).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch
from captum.attr import IntegratedGradients, Occlusion

from infravla import floorplan as fp
from infravla.eval.rollout import EXECUTED_WAYPOINT
from infravla.plotting import attribution_figure as figure
from infravla.policy.protocol import Observation, check_action
from infravla.policy.registry import as_policy
from infravla.probes.attribution import camera_indices, grid_columns, robot_marks

PATCH_PX = 16  # the patch the ceiling views are tokenised at (InfraVLA's 2x2-pooled 8 px cells)
IG_STEPS = 32
GREY = 128.0  # the occluding patch: mid grey (images are uint8)


@dataclass
class PixelAttribution:
    method: str  # "integrated_gradients" or "occlusion"
    view_shares: dict[str, float]  # camera name -> share of |attribution| (sums to 1)
    patch_maps: dict[str, np.ndarray]  # camera name -> (side, side) |attribution| pooled per patch
    output_change: float  # lateral offset with the views minus with the baseline views

    def top_view(self) -> str:
        return max(self.view_shares, key=self.view_shares.get)

    @property
    def label(self) -> str:
        return {"integrated_gradients": "integrated gradients", "occlusion": "occlusion"}[self.method]

    def share_maps(self) -> dict[str, np.ndarray]:
        """Each patch's share of the frame's total |attribution|, so a view's map sums to its share (the
        unit the token maps are drawn in)."""
        total = sum(float(m.sum()) for m in self.patch_maps.values()) or 1.0
        return {k: m / total for k, m in self.patch_maps.items()}

    def to_dict(self) -> dict:
        return {
            "method": self.method,
            "view_shares": self.view_shares,
            "top_view": self.top_view(),
            "output_change": self.output_change,
            "patch_maps": {k: np.round(v, 6).tolist() for k, v in self.patch_maps.items()},
        }


def _pooled(attr: np.ndarray, names: list[str]) -> tuple[dict, dict]:
    """(N, S, S, 3) attributions -> per-view shares and (S/16, S/16) maps of |attribution|."""
    a = np.abs(attr).sum(-1)  # (N, S, S)
    n, s = a.shape[0], a.shape[1]
    side = max(1, s // PATCH_PX)
    p = s // side
    maps = a[:, : side * p, : side * p].reshape(n, side, p, side, p).sum((2, 4))
    total = float(maps.sum()) or 1.0
    return {k: round(float(m.sum()) / total, 6) for k, m in zip(names, maps)}, dict(zip(names, maps))


def _lateral(pred: torch.Tensor) -> torch.Tensor:
    return pred[..., EXECUTED_WAYPOINT - 1, 1]


def pixel_attribution(policy, obs: Observation, method: str | None = None) -> PixelAttribution:
    """Attribute the executed waypoint's lateral offset to ``obs``'s ceiling pixels (see module doc).
    ``method``: "integrated_gradients" (needs a differentiable policy), "occlusion", or None: the first
    that applies."""
    d = as_policy(policy)
    pol, spec = d.policy, d.policy.spec
    if not obs.cctv:
        raise ValueError("the observation has no ceiling views to attribute")
    names = [v.name for v in obs.cctv]
    views = torch.as_tensor(obs.cctv_images(), dtype=torch.float32)
    differentiable = spec.differentiable and hasattr(pol, "act_torch")
    method = method or ("integrated_gradients" if differentiable else "occlusion")
    if method == "integrated_gradients":
        if not differentiable:
            raise ValueError(f"policy {d.name} is not differentiable: use occlusion")
        ig = IntegratedGradients(lambda x: _lateral(torch.stack([pol.act_torch(obs, v) for v in x])))
        attr = ig.attribute(views[None], baselines=torch.zeros_like(views[None]), n_steps=IG_STEPS)[0]
        with torch.no_grad():
            change = float(_lateral(pol.act_torch(obs, views)) - _lateral(pol.act_torch(obs, torch.zeros_like(views))))
    elif method == "occlusion":

        def forward(x: torch.Tensor) -> torch.Tensor:  # a batch of ceiling-image sets -> lateral offsets
            out = []
            for v in x:
                images = v.round().clamp(0, 255).to(torch.uint8).numpy()
                o = replace(obs, cctv=tuple(replace(c, image=img) for c, img in zip(obs.cctv, images)))
                out.append(check_action(pol.act(o), spec, d.name, obs.step)[EXECUTED_WAYPOINT - 1, 1])
            return torch.tensor(out, dtype=torch.float32)

        occ = Occlusion(forward)
        window = (1, PATCH_PX, PATCH_PX, 3)
        attr = occ.attribute(views[None], sliding_window_shapes=window, strides=window, baselines=GREY)[0]
        change = float(forward(views[None])[0] - forward(torch.full_like(views[None], GREY))[0])
    else:
        raise ValueError(f"method must be integrated_gradients or occlusion, not {method!r}")
    shares, maps = _pooled(attr.detach().numpy(), names)
    return PixelAttribution(method, shares, maps, round(change, 6))


def pixel_figure(
    cctv: np.ndarray, pa: PixelAttribution, pose=None, camera_names=None, sim=None, title=None, facility=None
):
    """The ceiling views with each patch's share of |attribution| over them, one colour scale and a colour
    bar, the robot marked where ``pose`` is given: the token attribution's picture
    (:func:`infravla.probes.attribution.attribution_figure`) for pixel attribution. A matplotlib Figure."""
    names = list(camera_names or pa.patch_maps)
    maps = pa.share_maps()
    facility = facility or fp.PAPER
    robot = robot_marks(pose, cctv, camera_indices(names, facility), sim, facility)
    return figure(
        list(cctv[: len(names)]),
        [maps[n] for n in names],
        names,
        robot=robot,
        ncols=grid_columns(len(names)),
        title=title or f"{pa.label} on the ceiling pixels (lateral offset of the executed waypoint)",
        cbar_label=f"share of |attribution| per {PATCH_PX} px patch",
        notes=[f"{100 * pa.view_shares[n]:.1f} %" for n in names],
    )
