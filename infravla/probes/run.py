"""The shortcut verdict: run the probes on a task's probe set and decide whether a policy uses its cameras.

The probe set is a small demonstration dataset generated from a fixed seed disjoint from training
(``PROBE_SEED``), cached after its first use, so every checkpoint is judged on the same frames.
A policy passes when its counterfactual votes follow the swapped CCTV views (share >= ``swap_min`` and
above chance with ``confidence``) and replacing the views with another scene's moves its waypoints by at least
``ablation_min_m``; thresholds are configuration, their defaults are discussed in docs/probes.md.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from statistics import NormalDist

import numpy as np

from infravla import floorplan as fp
from infravla.data.datagen import DatagenConfig, generate
from infravla.data.store import Dataset
from infravla.errors import check_types, require
from infravla.policy import registry
from infravla.policy.inputs import goal_features, instruction_features
from infravla.policy.protocol import Described
from infravla.probes.attribution import attribute
from infravla.probes.counterfactual import (
    ProbeError,
    ablation_probe,
    closed_loop_swap,
    counterfactual_pairs,
    swap_probe,
)
from infravla.sim.config import SimConfig
from infravla.tasks.scenario import Scenario

PROBE_SEED = 4242
PROBE_SCENES = {"semantic": 12, "spatial": 48}  # spatial: 1 pair per scene, about 3 votes before the split each

USES_CAMERAS, SHORTCUT, NO_CCTV = "uses_cameras", "shortcut", "no_cctv_input"


@dataclass
class Thresholds:
    swap_min: float = 0.6
    """Share of swap votes that must follow the swapped CCTV views to pass (0.5: chance)."""
    ablation_min_m: float = 0.05
    """Mean waypoint change (m) required when another scene's views replace the policy's own."""
    # ... and the swap score must be above chance with this confidence (one-sided Wilson bound > 0.5),
    # so that a handful of lucky votes cannot pass a policy
    confidence: float = 0.95
    """Confidence with which the swap score must be above chance (one-sided Wilson bound > 0.5)."""

    def __post_init__(self):
        check_types(self)
        require(0 <= self.swap_min <= 1, "swap_min", self.swap_min, "must be a share in [0, 1]")
        require(self.ablation_min_m >= 0, "ablation_min_m", self.ablation_min_m, "must be a distance >= 0 m")
        require(0 < self.confidence < 1, "confidence", self.confidence, "must be a probability in (0, 1)")


def wilson_lower(successes: int, n: int, confidence: float) -> float:
    """One-sided lower Wilson bound of a binomial share."""

    if n == 0:
        return 0.0
    z = NormalDist().inv_cdf(confidence)
    p = successes / n
    centre = p + z * z / (2 * n)
    margin = z * ((p * (1 - p) + z * z / (4 * n)) / n) ** 0.5
    return (centre - margin) / (1 + z * z / n)


def probe_set(
    task: str,
    sim=None,
    scenes: int | None = None,
    seed: int = PROBE_SEED,
    progress: bool = True,
    ray=None,
    facility: str = "paper",
) -> Path:
    """The task's probe dataset in ``facility`` (generated on first use into the cache, on Ray with ``ray``,
    then reused)."""

    if task not in PROBE_SCENES:
        raise ProbeError(f"unknown task {task!r} (semantic or spatial)")
    sim = sim or SimConfig()
    cfg = DatagenConfig(task, scenes or PROBE_SCENES[task], seed=seed, sim=sim, facility=facility)
    key = hashlib.sha256(json.dumps(cfg.to_meta(), sort_keys=True).encode()).hexdigest()[:12]
    root = Path(os.environ.get("INFRAVLA_CACHE", Path.home() / ".cache" / "infravla")) / "probe_sets" / f"{task}-{key}"
    # resumes, or does nothing when the set is complete
    generate(cfg, root, workers=min(2, os.cpu_count() or 1), progress=progress, ray=ray)
    return root


def verdict(swap: dict, ablation: dict, th: Thresholds) -> str:
    if not swap.get("uses_cctv_input", True):
        return NO_CCTV
    n = swap["steps_before_split"] or swap["steps_after_split"]
    lower = wilson_lower(round(swap["swap_score"] * n), n, th.confidence)
    swap["swap_score_lower_bound"] = round(lower, 4)
    ok = swap["swap_score"] >= th.swap_min and lower > 0.5 and ablation["other_scene"] >= th.ablation_min_m
    return USES_CAMERAS if ok else SHORTCUT


def run_probes(
    checkpoint,
    task: str,
    data: str | Path | None = None,
    thresholds: Thresholds | None = None,
    max_pairs: int | None = 48,
    attribution_frames: int = 4,
    closed_loop: int = 4,
    pixel_frames: int = 0,
    progress: bool = True,
    ray: str | None = None,
    facility: str = "paper",
) -> dict:
    """Every probe of ``checkpoint`` on ``task``'s probe set in ``facility`` (or ``data``) and the verdict. With ``ray``
    (``infravla.scale``) the probe set is generated and the closed-loop swaps run as Ray tasks (each from
    a fresh policy state); the frame probes run here."""

    th = thresholds or Thresholds()
    described = checkpoint if isinstance(checkpoint, Described) else registry.load(checkpoint)
    policy, spec = described.policy, described.policy.spec
    if described.task and described.task != task:
        raise ProbeError(f"the checkpoint was trained on the {described.task} task, not {task}")
    t0 = time.perf_counter()
    if data is None:
        data = probe_set(task, SimConfig.for_policy(spec), progress=progress, ray=ray, facility=facility)
    ds = Dataset(data)
    if ds.task != task:
        raise ProbeError(f"{data} is a {ds.task} dataset, not {task}")
    t1 = time.perf_counter()
    swap = swap_probe(described, ds, max_pairs=max_pairs)
    t2 = time.perf_counter()
    abl = ablation_probe(described, ds)
    model = getattr(policy, "model", None)  # token attribution needs the InfraVLA model's token embedding
    att = (
        _attribution_summary(model, ds, attribution_frames)
        if model is not None and spec.reads_cctv and attribution_frames
        else None
    )
    pixels = pixel_summary(described, ds, pixel_frames, model is not None) if pixel_frames and spec.reads_cctv else None
    t3 = time.perf_counter()
    closed = None

    # (a policy built for fewer cameras than the warehouse has cannot drive it: frame probes only)
    if closed_loop and spec.reads_cctv and spec.cameras in (None, len(fp.CAMERA_NAMES)):

        def scen(i):
            return ds.trajectory_scenario(i)

        pairs = counterfactual_pairs(ds, closed_loop)
        closed = closed_loop_swap(described, [(scen(a), scen(b)) for a, b in pairs], progress=progress, ray=ray)
    v = verdict(swap, abl, th)
    return {
        "checkpoint": described.name,
        "task": task,
        "verdict": v,
        "uses_cameras": v == USES_CAMERAS,
        "swap_score": swap["swap_score"],
        "swap_score_lower_bound": swap.get("swap_score_lower_bound"),
        "ablation": abl,
        "attribution": att,
        "pixel_attribution": pixels,
        "thresholds": asdict(th),
        "closed_loop_swap_score": closed["closed_loop_swap_score"] if closed else None,
        "closed_loop": closed,
        "swap": swap,
        "data": str(data),
        "seconds": {
            "probe_set": round(t1 - t0, 2),
            "swap": round(t2 - t1, 2),
            "closed_loop": round(time.perf_counter() - t3, 2),
            "total": round(time.perf_counter() - t0, 2),
        },
    }


def snippet_frames(ds, n: int) -> np.ndarray:
    """``n`` snippet frames spread evenly over the dataset (the frames every attribution summary uses)."""
    snip = np.flatnonzero(ds.snippet)
    return snip[np.linspace(0, len(snip) - 1, min(n, len(snip))).astype(int)]


def pixel_summary(policy, ds, n: int, with_tokens: bool, method: str | None = None) -> dict:
    """Pixel attribution (IG for a differentiable policy, occlusion for a black box) on n snippet frames:
    mean view shares, each frame's top view and, for an InfraVLA checkpoint, how often the token
    attribution names the same top view."""
    from infravla.probes.counterfactual import dataset_sim, frame_observation
    from infravla.probes.pixels import pixel_attribution

    sim, frames = dataset_sim(ds), []
    for k in snippet_frames(ds, n):
        f = ds[int(k)]
        obs = frame_observation(f, Scenario.from_json(f["scenario"]), sim)
        pa = pixel_attribution(policy, obs, method)
        row = {"frame": int(k), "top_view": pa.top_view(), "view_shares": pa.view_shares}
        if with_tokens:
            agent = policy.policy
            ta = attribute(agent.model, *agent.features([obs]))
            views = {name.split("/", 1)[1]: v for name, v in ta.shares.items() if name.startswith("cctv/")}
            row["token_top_view"] = max(views, key=views.get)
        frames.append(row)
    names = list(frames[0]["view_shares"])
    out = {
        "method": pa.method,
        "frames": len(frames),
        "view_shares": {v: round(float(np.mean([r["view_shares"][v] for r in frames])), 4) for v in names},
        "per_frame": frames,
    }
    if with_tokens:
        out["top_view_agreement"] = round(float(np.mean([r["top_view"] == r["token_top_view"] for r in frames])), 4)
    return out


def _attribution_summary(model, ds, n: int) -> dict:
    """Mean modality shares of the lateral offset of the executed waypoint over n snippet frames."""

    idx = snippet_frames(ds, n)
    shares, deltas, first = [], [], None
    for k in idx:
        f = ds[int(k)]
        sc = Scenario.from_json(f["scenario"])
        model.set_cameras(sc.floorplan.cameras)  # a "pose" policy's tokens carry the frame's cameras
        a = attribute(
            model,
            f["onboard"][None],
            goal_features(f["pose"], sc.goal.as_array() if sc.goal else None)[None],
            instruction_features(sc.instruction)[None],
            f["cctv"][None],
            camera_names=sc.floorplan.camera_names,
        )
        shares.append(a.shares)
        if first is None:
            first = (a, f["cctv"])
        deltas.append(abs(a.delta) / max(abs(a.output_change), 1e-9))
    mean = {k: round(float(np.mean([s[k] for s in shares])), 8) for k in shares[0]}  # still sums to 1 within 1e-6
    return {
        "frames": len(idx),
        "shares": mean,
        "_first": first,
        "cctv_share": round(sum(v for k, v in mean.items() if k.startswith("cctv/")), 4),
        "max_relative_delta": round(float(max(deltas)), 6),
    }
