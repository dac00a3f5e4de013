"""Counterfactual snippets (paper §III-C, Table I).

For a counterfactual pair, compare the two robot poses at the same step; the first step where the
heading (semantic) or the position (spatial) differs by more than the threshold is the split, and the
window around it, ``before`` frames earlier to ``after`` frames later, is the snippet of both
trajectories. A trajectory's snippet frames are the union over every pair it belongs to.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from infravla.floorplan import wrap_angle


@dataclass(frozen=True)
class SnippetRule:
    metric: str  # "heading" (rad) or "distance" (m)
    threshold: float
    before: int
    after: int

    def to_dict(self) -> dict:
        return asdict(self)


# Paper Table I.
SNIPPET_RULES = {
    "semantic": SnippetRule("heading", math.radians(1.0), 3, 0),
    "spatial": SnippetRule("distance", 0.75, 16, 8),
}
# Share of the sampling mass the upsampled snippets should take (paper Table I), used by training.
UPSAMPLED_SHARE = {"semantic": 0.50, "spatial": 0.47}


def split_step(poses_a: np.ndarray, poses_b: np.ndarray, rule: SnippetRule) -> int | None:
    """The first common step at which the pair differs by more than the rule's threshold."""
    n = min(len(poses_a), len(poses_b))
    a, b = poses_a[:n], poses_b[:n]
    if rule.metric == "heading":
        diff = np.abs(wrap_angle(a[:, 2] - b[:, 2]))
    elif rule.metric == "distance":
        diff = np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1])
    else:
        raise ValueError(f"unknown snippet metric {rule.metric!r}")
    hits = np.nonzero(diff > rule.threshold)[0]
    return int(hits[0]) if len(hits) else None


def snippet_masks(poses: list[np.ndarray], pairs: list[tuple[int, int]], rule: SnippetRule):
    """Per-trajectory boolean snippet masks and each pair's split step (-1 where none)."""
    masks = [np.zeros(len(p), dtype=bool) for p in poses]
    splits = []
    for i, j in pairs:
        t = split_step(poses[i], poses[j], rule)
        splits.append(-1 if t is None else t)
        if t is None:
            continue
        for k in (i, j):
            lo, hi = max(0, t - rule.before), min(len(poses[k]) - 1, t + rule.after)
            masks[k][lo : hi + 1] = True
    return masks, np.array(splits, dtype=np.int32)
