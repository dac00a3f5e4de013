"""Synthetic-data factories for the probe tests: a simplified scene with one ceiling camera and one
large cue, written in the real dataset format so the real trainer and probes read it.

Each scene is one counterfactual pair from the same spawn: trajectory A turns left, B turns right.
With ``cue="cctv"`` only the ceiling view shows which way (a bright block on the left or the right
half) and the on-board image is the same noise for both, so the only route to a low loss is the
CCTV view. With ``cue="onboard"`` the on-board image shows the side and the ceiling view is noise
that says nothing about the action: a policy trained on it has every reason to ignore its camera.
"""

import json
from dataclasses import dataclass

import numpy as np

from infravla.data import store
from infravla.tasks import generators as gen

T = 6  # frames per trajectory, all inside the snippet
ONBOARD, CCTV = 16, 32


@dataclass
class SyntheticDemo:
    scenario: object
    poses: np.ndarray
    labels: np.ndarray
    onboard: np.ndarray
    cctv: np.ndarray

    @property
    def steps(self) -> int:
        return len(self.poses)

    @property
    def commands(self) -> np.ndarray:
        return np.zeros((self.steps, 2), np.float32)

    def waypoints(self) -> np.ndarray:
        return self.labels

    def summary(self) -> dict:
        return {
            "success": True,
            "collision": False,
            "min_clearance_m": 1.0,
            "shelf_clearance_m": 1.0,
            "path_length_m": 1.0,
            "aisles": [],
        }


def _cue_image(size: int, side: int, rng) -> np.ndarray:
    img = rng.integers(0, 60, (size, size, 3), dtype=np.uint8)
    half = slice(0, size // 2) if side > 0 else slice(size // 2, size)
    img[:, half] = 230
    return img


def write_cue_dataset(
    root, cue: str, scenes: int = 16, val_scenes: int = 2, seed: int = 0, pairs: bool = True, snippets: bool = True
):
    rng = np.random.default_rng(seed)
    sc = gen.testset("spatial", "test")[0]
    k = np.arange(1, 9)[:, None]
    for index in range(scenes):
        noise_ob = rng.integers(0, 60, (T, ONBOARD, ONBOARD, 3), dtype=np.uint8)
        demos = []
        for side in (+1, -1):  # A turns left (+y), B right
            labels = np.concatenate([0.3 * k, side * 0.3 * k, np.ones((8, 1)), np.zeros((8, 1))], 1)
            labels = np.repeat(labels[None], T, 0).astype(np.float32)
            if cue == "cctv":
                ob = noise_ob
                cc = np.stack([_cue_image(CCTV, side, rng)[None] for _ in range(T)])
            else:
                ob = np.stack([_cue_image(ONBOARD, side, rng) for _ in range(T)])
                cc = rng.integers(0, 255, (T, 1, CCTV, CCTV, 3), dtype=np.uint8)
            poses = np.zeros((T, 3))
            demos.append(SyntheticDemo(sc, poses, labels, ob, cc))
        split = "val" if index >= scenes - val_scenes else "train"
        store.write_scene(
            root,
            index,
            split,
            "spatial",
            demos,
            [(0, 1)] if pairs else [],
            [0] if pairs else [],
            [np.full(T, snippets)] * 2,
        )
    (root / store.META).write_text(json.dumps({"format": store.FORMAT, "task": "spatial", "synthetic": cue}))
    return root


TINY_POLICY = {
    "d_model": 32,
    "n_layers": 2,
    "n_heads": 2,
    "vision": {"width": 16, "text_dim": 384},
    "onboard_size": ONBOARD,
    "cctv_size": CCTV,
    "cctv_tokens_per_view": 4,
    "n_cctv": 1,
    "similarity_init": False,
}
