"""Attribution over the policy's input tokens with captum (integrated gradients on token embeddings).

Why IG on the assembled token sequence: it attributes the chosen output to every token of every
modality in one pass, satisfies completeness (the attributions sum to the output change from the
baseline; the convergence delta measures the gap), and costs one batched backward per integration
step (about 0.7 s per frame here). Occlusion per token would cost a forward per token
(354 tokens: several seconds); attention rollout is not tied to an output at all.

Baseline: the all-zero token sequence (the action tokens: their value without an instruction). Shares use |attribution| summed over each token's features,
so they lie in [0, 1] and sum to 1; the signed sums are reported beside them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from infravla import floorplan as fp
from infravla.eval.rollout import EXECUTED_WAYPOINT
from infravla.plotting import Normalize, overlay_rgba, save_figure
from infravla.plotting import attribution_figure as figure
from infravla.policy.inputs import to_tensors
from infravla.sim.config import SimConfig

OUTPUTS = ("lateral5", "waypoints")
SEGMENTS = (0.0, 1e-3, 1e-2, 1e-1, 1.0)  # the integration path's pieces (see ``attribute``)
DELTA_TOL = 0.05  # |convergence delta| / |output change| that stops the step doubling
MAX_STEPS = 192


@dataclass
class Attribution:
    shares: dict[str, float]  # modality -> share of |attribution| (sums to 1)
    signed: dict[str, float]  # modality -> signed attribution sum
    delta: float  # captum's convergence delta (completeness gap)
    output_change: float  # f(input) - f(baseline)
    token_maps: dict[str, np.ndarray]  # "cctv/NW" ... -> (side, side) |attribution| per CCTV token
    output: str
    n_steps: int = 48  # integration steps that were needed (all pieces of the path together)

    def to_dict(self) -> dict:
        return {
            "output": self.output,
            "shares": self.shares,
            "signed": self.signed,
            "n_steps": self.n_steps,
            "convergence_delta": self.delta,
            "output_change": self.output_change,
            "token_maps": {k: np.round(v, 6).tolist() for k, v in self.token_maps.items()},
        }


def _target(pred: torch.Tensor, output: str) -> torch.Tensor:
    if output == "lateral5":
        return pred[:, EXECUTED_WAYPOINT - 1, 1]  # the lateral offset of the executed waypoint
    if output == "waypoints":
        return pred.pow(2).sum((1, 2))  # squared norm: smooth, so completeness holds (a norm kinks at 0)
    raise ValueError(f"output must be one of {OUTPUTS}, not {output!r}")


def attribute(
    model,
    onboard,
    goal,
    lang,
    cctv=None,
    output: str = "lateral5",
    n_steps: int | None = None,
    camera_names=("NW", "NE", "SW", "SE"),
) -> Attribution:
    """Attribute one frame's chosen output (numpy inputs of a batch of one) to its input tokens."""
    from captum.attr import IntegratedGradients

    model.eval()  # never no_grad: IG needs gradients; eval() turns dropout off
    x = to_tensors(onboard, goal, lang, cctv if model.cfg.use_cctv else None)
    with torch.no_grad():
        tokens, slices = model.embed_tokens(*x)

    def f(tok):
        return _target(model.backbone(tok, slices), output)

    # Baseline: zero tokens, except that the action tokens keep their instruction-free value (they are
    # the policy's query, not an input); what the instruction adds to them is the language's share.
    base = torch.zeros_like(tokens)
    inner = model.base_model.model if hasattr(model, "base_model") else model
    with torch.no_grad():
        base[:, slices["action"]] = inner.action_pos + inner.type_emb[4]
    # The straight path is integrated piecewise on a log scale. Near the zero baseline every LayerNorm
    # sees inputs whose norm is comparable to its eps, so the output moves sharply within the first
    # percent of the path (measured on semantic-stage1: 0.80 at alpha = 0, 0.41 at 0.003, then gently);
    # one 32-point rule over [0, 1] missed that and broke completeness by up to 4.5x the output change.
    # IG is additive along the path, so summing IG over [0, 1e-3], [1e-3, 1e-2], [1e-2, 0.1], [0.1, 1]
    # is the same IG, integrated accurately. Steps are doubled (up to MAX_STEPS) while the completeness
    # gap exceeds DELTA_TOL of the output change: a frame whose output barely moves from the baseline
    # needs more for the gap to be small *relative* to it.
    steps = n_steps or 48
    ig = IntegratedGradients(f)
    with torch.no_grad():
        change_t = (f(tokens) - f(base)).sum()
    while True:
        per = max(4, steps // (len(SEGMENTS) - 1))
        attr = 0
        for a0, a1 in zip(SEGMENTS[:-1], SEGMENTS[1:]):
            attr = attr + ig.attribute(
                base + a1 * (tokens - base), baselines=base + a0 * (tokens - base), n_steps=per, internal_batch_size=per
            )
        delta = (attr.sum() - change_t).abs()
        if n_steps is not None or steps >= MAX_STEPS or float(delta) <= DELTA_TOL * max(abs(float(change_t)), 1e-6):
            break
        steps *= 2
    per_token = attr[0].sum(-1).detach()
    mag = per_token.abs()
    total = float(mag.sum()) or 1.0
    groups: dict[str, slice] = {}
    for name, sl in slices.items():
        if name == "cctv":
            n = model.cfg.cctv_tokens_per_view
            for v in range((sl.stop - sl.start) // n):  # the views given (a "pose" policy: any number)
                name = camera_names[v] if v < len(camera_names) else f"view{v}"
                groups[f"cctv/{name}"] = slice(sl.start + v * n, sl.start + (v + 1) * n)
        elif name != "action":
            groups[name] = sl
    groups["language"] = [groups["language"], slices["action"]]  # the instruction's part of the action tokens

    def gsum(t, g):
        return float(sum(t[s].sum() for s in (g if isinstance(g, list) else [g])))

    shares = {k: gsum(mag, g) / total for k, g in groups.items()}
    signed = {k: gsum(per_token, g) for k, g in groups.items()}
    change = float(change_t)
    side = int(round(model.cfg.cctv_tokens_per_view**0.5))
    maps = {k: mag[g].numpy().reshape(side, side) for k, g in groups.items() if k.startswith("cctv/")}
    return Attribution(shares, signed, float(delta), change, maps, output, steps)


def heatmap_overlay(
    image: np.ndarray, token_map: np.ndarray, vmax: float | None = None, alpha: float = 0.6
) -> np.ndarray:
    """An (H, W, 3) RGB image with the token map up-sampled (nearest) over it as a colour heat map whose
    opacity rises with the value (:func:`infravla.plotting.overlay_rgba`): where the map is low the
    view shows through untinted."""
    import cv2

    h, w = image.shape[:2]
    top = vmax if vmax else max(float(token_map.max()), 1e-12)
    layer = overlay_rgba(token_map, Normalize(0.0, top), alpha=alpha)
    layer = cv2.resize(layer.astype(np.float32), (w, h), interpolation=cv2.INTER_NEAREST)
    a = layer[..., 3:]
    out = image.astype(np.float32) * (1 - a) + layer[..., :3] * 255.0 * a
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def overlay_grid(cctv: np.ndarray, att: Attribution, camera_names=("NW", "NE", "SW", "SE")) -> np.ndarray:
    """The four CCTV views with their heat maps, side by side (one colour scale for all), as an array;
    :func:`plot_attribution` draws the same with a colour bar and titles."""
    vmax = max((float(v.max()) for v in att.token_maps.values()), default=1.0)
    tiles = [
        heatmap_overlay(cctv[i], att.token_maps[f"cctv/{n}"], vmax)
        for i, n in enumerate(camera_names)
        if f"cctv/{n}" in att.token_maps
    ]
    return np.concatenate(tiles, 1)


def token_share_maps(att: Attribution) -> dict[str, np.ndarray]:
    """The CCTV token maps in a unit people can read: each token's share of the frame's total
    |attribution| (all modalities), so a view's map sums to that view's share."""
    out = {}
    for k, m in att.token_maps.items():
        s = float(m.sum())
        out[k] = m * (att.shares.get(k, 0.0) / s) if s > 0 else np.zeros_like(m, dtype=float)
    return out


def cctv_pixels(
    x: float, y: float, z: float = fp.ROBOT_HEIGHT, size: int | None = None, sim=None, facility: fp.Facility = fp.PAPER
) -> list[tuple[float, float] | None]:
    """Where the world point (x, y, z) falls in each ceiling view of ``facility`` (pixel u, v; None: behind
    the camera or outside the image), by the pinhole model the simulator renders with (pybullet's look-at
    view with z up, a square image of the camera's field of view; ``sim`` a
    :class:`infravla.sim.config.SimConfig`, the default one if None; ``size`` its ``cctv_size`` if None).
    Occlusion is not checked."""

    sim = sim or SimConfig()
    size = size or sim.cctv_size
    return [cam.pixel(x, y, z, size) for cam in facility.cameras]


def robot_marks(pose, cctv: np.ndarray, views: list[int], sim=None, facility: fp.Facility = fp.PAPER) -> list | None:
    """Where the robot at ``pose`` appears in each of the drawn ``views`` of ``cctv`` (``facility``'s
    cameras; None where it does not, and no marks without a pose): the marks of an attribution figure."""
    if pose is None:
        return None
    px = cctv_pixels(float(pose[0]), float(pose[1]), size=int(cctv.shape[1]), sim=sim, facility=facility)
    return [px[i] if i < len(px) else None for i in views]


def camera_indices(names, facility: fp.Facility) -> list[int]:
    """Each named camera's index among ``facility``'s (past the end for a name it has none of: no mark)."""
    own = facility.camera_names
    return [own.index(n) if n in own else len(own) for n in names]


def grid_columns(n: int) -> int:
    """Columns of a figure of ``n`` ceiling views: the paper's four as on the floor plan (2 x 2), more in rows of 4."""
    return max(1, min(n, 2 if n <= 4 else 4))


def attribution_figure(
    cctv: np.ndarray,
    att: Attribution,
    pose=None,
    camera_names=None,
    ncols: int | None = None,
    sim=None,
    title: str | None = None,
    facility: fp.Facility = fp.PAPER,
):
    """The ceiling views of ``facility`` (``camera_names`` its cameras' names, in the order of ``cctv``;
    the paper's NW NE / SW SE as on the floor plan) with each token's share of |attribution|
    alpha-blended over them, one colour scale for all and a colour bar; the robot marked where ``pose``
    ((x, y[, yaw]) in metres, world frame) is given (``sim``: the views' SimConfig, see :func:`cctv_pixels`).
    ``ncols``: 2 up to four views, else 4. A matplotlib Figure."""

    camera_names = tuple(camera_names or facility.camera_names)
    shares = token_share_maps(att)
    names = [n for n in camera_names if f"cctv/{n}" in shares]
    idx = [camera_names.index(n) for n in names]
    robot = robot_marks(pose, cctv, camera_indices(names, facility), sim, facility)
    title = (
        title
        if title is not None
        else (
            f"integrated gradients of {att.output}: CCTV views hold {100 * sum(att.shares.get(f'cctv/{n}', 0) for n in names):.0f} % "
            f"of |attribution|"
        )
    )
    return figure(
        [cctv[i] for i in idx],
        [shares[f"cctv/{n}"] for n in names],
        names,
        robot=robot,
        ncols=max(1, min(ncols, len(names))) if ncols else grid_columns(len(names)),
        title=title,
        cbar_label="share of |attribution| per CCTV token",
        notes=[f"{100 * att.shares.get(f'cctv/{n}', 0):.1f} %" for n in names],
    )


def plot_attribution(cctv: np.ndarray, att: Attribution, path, pose=None, **kwargs):
    """:func:`attribution_figure` saved as a PNG at ``path`` (atomically). Returns the path."""

    return save_figure(attribution_figure(cctv, att, pose, **kwargs), path)
