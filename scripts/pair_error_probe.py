"""How a policy's waypoint errors split between a counterfactual pair's two trajectories.

At a decision frame (a snippet's frames before its pair's split) the two trajectories of a pair stand
at nearly the same pose and differ in the blocked aisles, so only the ceiling views can tell their
labels apart. With e_a and e_b the two predictions' errors at the same step, the summed squared error
splits exactly into a common part and a differential part:

    |e_a|^2 + |e_b|^2 = |e_a + e_b|^2 / 2 + |e_a - e_b|^2 / 2

A policy that cannot tell the two apart and predicts their mean has only differential error
(common share 0); independent errors give a share of 0.5; a policy that tells them apart by the right
amount but shifts both by the same offset has only common error (share 1). The counterfactual
difference loss (`pair_weight`) penalises the differential part alone. On the training split this
shows whether the loss fits the pairs' differences; on the held-out split, whether that fit carries
to unseen scenes. docs/results.md (spatial, the pair-loss seeds) uses it.

    python scripts/pair_error_probe.py --data data/spatial-dart CKPT [CKPT ...] [--json FILE]
"""

import argparse
import json

import numpy as np
import torch
from tqdm import tqdm

from infravla.data.store import ConcatFrames, Dataset
from infravla.policy.checkpoint import load_policy
from infravla.train.finetune import FrameBatcher

END_START_Y = 2.0  # m: |start y| above this is a northern or southern start (the blind route is the nearer aisle)


def pair_frames(ds: Dataset, stride: int) -> dict:
    """Decision frames with their partner, each unordered pair once, every ``stride``-th, and the
    trajectory's start y. (A trajectory in several pairs keeps one partner, so the relation need not be
    symmetric: a frame is dropped only when its partner points back at it and comes first.)"""
    k = np.flatnonzero(ds.partner >= 0)
    back = ds.partner[ds.partner[k]] == k
    k = k[~back | (ds.partner[k] > k)][::stride]
    start_y = {}
    ys = []
    for f in k:
        key = (int(ds.frame_scene[f]), int(ds.frame_traj[f]))
        if key not in start_y:
            start_y[key] = float(ds.trajectory_poses(*key)[0][1])
        ys.append(start_y[key])
    return {"a": k, "b": ds.partner[k], "start_y": np.array(ys)}


@torch.no_grad()
def errors(ckpt: str, ds: Dataset, frames: dict, batch: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """Per pair, the two predictions' waypoint errors (n, horizon * 4)."""
    policy, _ = load_policy(ckpt)
    policy.eval()
    batcher = FrameBatcher(ConcatFrames([ds]), use_cctv=policy.cfg.use_cctv)  # the inputs training builds
    out = {"a": [], "b": []}
    n = len(frames["a"])
    for i in tqdm(range(0, n, batch), desc=f"pair errors {ckpt}"):
        for side in ("a", "b"):
            x, target, _ = batcher(frames[side][i : i + batch])
            out[side].append((policy(*x) - target).flatten(1).double())
    return torch.cat(out["a"]).numpy(), torch.cat(out["b"]).numpy()


def split(ea: np.ndarray, eb: np.ndarray) -> dict:
    """Mean squared error per waypoint element over both members, its common and differential parts."""
    common = ((ea + eb) ** 2).sum(1) / 2
    diff = ((ea - eb) ** 2).sum(1) / 2
    m = 2 * ea.shape[1]  # elements per pair
    total = float((common + diff).sum())
    return {
        "pairs": int(len(ea)),
        "mse": round(total / (m * len(ea)), 5),
        "common_mse": round(float(common.sum()) / (m * len(ea)), 5),
        "differential_mse": round(float(diff.sum()) / (m * len(ea)), 5),
        "common_share": round(float(common.sum()) / total, 3) if total else None,
    }


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoints", nargs="+")
    p.add_argument("--data", required=True)
    p.add_argument("--split", default="val", help="dataset split: train | val (default: the held-out scenes)")
    p.add_argument("--stride", type=int, default=1, help="every STRIDE-th pair of decision frames")
    p.add_argument("--json")
    args = p.parse_args()
    ds = Dataset(args.data, split=args.split)
    frames = pair_frames(ds, args.stride)
    if not len(frames["a"]):
        raise SystemExit(f"{args.data} ({args.split}) has no decision frames with a partner")
    parts = {
        "all": np.ones(len(frames["a"]), bool),
        "south_start": frames["start_y"] < -END_START_Y,
        "middle_start": np.abs(frames["start_y"]) <= END_START_Y,
        "north_start": frames["start_y"] > END_START_Y,
    }
    res = {}
    for ckpt in args.checkpoints:
        ea, eb = errors(ckpt, ds, frames)
        res[ckpt] = {name: split(ea[m], eb[m]) for name, m in parts.items() if m.any()}
    cols = ("pairs", "mse", "common_mse", "differential_mse", "common_share")
    for ckpt, r in res.items():
        print(ckpt)
        for name, s in r.items():
            print(f"  {name:13s} " + "  ".join(f"{c} {s[c]}" for c in cols))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"data": args.data, "split": args.split, "stride": args.stride, "results": res}, f, indent=1)
            f.write("\n")


if __name__ == "__main__":
    main()
