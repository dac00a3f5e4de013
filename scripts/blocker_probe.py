"""Where a spatial policy loses the blocked aisle: linear probes on its frames before the aisles.

For every trajectory of a spatial dataset, the frames while the robot is still in the west end area
(the decision: which west aisle to enter). Three things are read out of each policy at those frames,
each by a logistic-regression probe cross-validated over scenes (a scene's two trajectories always in
the same fold): whether the west-north / west-south aisle is blocked, and which west aisle the
supervisor's route takes. They are read from four places along the policy: the frozen stem features of
the ceiling views, the CCTV tokens entering the backbone, the action tokens before the last block, and
the predicted waypoints; and, once, from the supervisor's own waypoints (the labels), the most that
waypoints at these frames can tell. A policy whose CCTV tokens tell "west-south blocked" but whose
action tokens do not has the information in its input and does not use it. docs/results.md (spatial)
uses it.

    python scripts/blocker_probe.py --data data/spatial-dart CKPT [CKPT ...] [--json FILE]
"""

import argparse
import json

import numpy as np
import torch
from tqdm import tqdm

from infravla import floorplan as fp
from infravla.data.store import ConcatFrames, Dataset
from infravla.policy.checkpoint import load_policy
from infravla.policy.modeling_infravla import _shift
from infravla.tasks.scenario import Scenario
from infravla.train.finetune import FrameBatcher

STAGES = ("stem", "cctv_tokens", "action_tokens", "waypoints")
TARGETS = ("WN_blocked", "WS_blocked", "route_WN")
FRAME_STRIDE = 2  # every other decision step: neighbouring frames are near copies
FOLDS = 5


def decision_frames(ds: Dataset) -> dict:
    """Frame indices in the west end area, their labels, start y and scene."""
    west_x1 = fp.OPEN_AREAS["west"].x1
    idx, labels, start_y, scene = [], [], [], []
    for k0 in np.flatnonzero(ds.frame_step == 0):
        si, ti = int(ds.frame_scene[k0]), int(ds.frame_traj[k0])
        poses = ds.trajectory_poses(si, ti)
        sc = Scenario.from_json(ds.frame(int(k0), images=False)["scenario"])
        blocked = {b.aisle for b in sc.blockers}
        west = [a for a in (fp.aisle_at(x, y) for x, y, _ in poses) if a in ("WN", "WS")]
        if not west:
            continue
        lab = ["WN" in blocked, "WS" in blocked, west[0] == "WN"]
        for t in range(0, len(poses), FRAME_STRIDE):
            if poses[t][0] >= west_x1 - fp.ROBOT_RADIUS:
                break
            idx.append(int(k0) + t)
            labels.append(lab)
            start_y.append(float(poses[0][1]))
            scene.append(si)
    waypoints = np.stack([ds.frame(int(k), images=False)["waypoints"] for k in idx]).reshape(len(idx), -1)
    return {
        "idx": np.array(idx),
        "labels": np.array(labels, bool),
        "start_y": np.array(start_y),
        "scene": np.array(scene),
        "supervisor_waypoints": waypoints.astype(np.float64),
    }


def _pool(x: torch.Tensor, n: int) -> torch.Tensor:
    """(B, n * cells, w) -> (B, n * 2w): each view's mean and max over its cells."""
    v = x.view(x.shape[0], n, -1, x.shape[-1])
    return torch.cat([v.mean(2), v.amax(2)], -1).flatten(1)


@torch.no_grad()
def policy_features(ckpt: str, ds: Dataset, idx: np.ndarray, batch: int = 32) -> dict[str, np.ndarray]:
    policy, _ = load_policy(ckpt)
    policy.eval()
    cfg = policy.cfg
    if not cfg.use_cctv:
        raise SystemExit(f"{ckpt} has no CCTV input: nothing to probe")
    tok = policy.onboard if policy.cctv is None else policy.cctv
    out = {s: [] for s in STAGES}
    # The last block's input (its action tokens), captured during the one forward pass per batch.
    last_in = []
    hook = policy.blocks[-1].register_forward_pre_hook(lambda _m, args: last_in.append(args[0]))
    batcher = FrameBatcher(ConcatFrames([ds]), use_cctv=True)  # the policy inputs training builds
    for i in tqdm(range(0, len(idx), batch), desc=f"probe features {ckpt}"):
        (ob, g, lt, cc), _, _ = batcher(idx[i : i + batch])
        n = cc.shape[1]
        stem = tok.stem(cc.flatten(0, 1), cfg.cctv_pool)
        stem = stem.view(len(ob), n, *stem.shape[1:])  # embed_tokens takes stem features for images
        tokens, sl = policy.embed_tokens(ob, g, lt, stem)
        last_in.clear()
        wp = policy.backbone(tokens, sl)
        # A read-only policy's blocks run without the CCTV tokens: its action tokens sit earlier.
        act = last_in[0][:, _shift(sl["action"], sl["cctv"]) if cfg.cctv_read_only else sl["action"]]
        out["stem"].append(_pool(stem.flatten(1, 2), n))
        out["cctv_tokens"].append(_pool(tokens[:, sl["cctv"]], n))
        out["action_tokens"].append(torch.cat([act.mean(1), act.amax(1)], -1))
        out["waypoints"].append(wp.flatten(1))
    hook.remove()
    return {s: torch.cat(v).numpy().astype(np.float64) for s, v in out.items()}


def _fit_predict(xtr, ytr, xte, l2: float = 1e-2, iters: int = 200) -> np.ndarray:
    mu, sd = xtr.mean(0), xtr.std(0) + 1e-6
    a = torch.from_numpy((xtr - mu) / sd)
    b = torch.from_numpy(ytr.astype(np.float64))
    w = torch.zeros(a.shape[1], dtype=torch.float64, requires_grad=True)
    c = torch.zeros((), dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([w, c], max_iter=iters, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        loss = torch.nn.functional.binary_cross_entropy_with_logits(a @ w + c, b) + l2 * (w * w).sum()
        loss.backward()
        return loss

    opt.step(closure)
    with torch.no_grad():
        return (torch.from_numpy((xte - mu) / sd) @ w + c).numpy() > 0


def balanced_accuracy(y: np.ndarray, p: np.ndarray) -> float:
    return float(np.mean([np.mean(p[y == v] == v) for v in (False, True) if np.any(y == v)]))


def probe(feats: dict[str, np.ndarray], frames: dict) -> dict:
    """Cross-validated balanced accuracy per stage and target, on all frames and on the southern and
    northern starts (|start y| > 2 m, where the blind route is the nearer west aisle)."""
    scenes = np.unique(frames["scene"])
    fold_of = {s: i % FOLDS for i, s in enumerate(np.random.default_rng(0).permutation(scenes))}
    fold = np.array([fold_of[s] for s in frames["scene"]])
    south, north = frames["start_y"] < -2.0, frames["start_y"] > 2.0
    res = {}
    for stage, x in feats.items():
        for ti, target in enumerate(TARGETS):
            y = frames["labels"][:, ti]
            pred = np.zeros_like(y)
            for f in range(FOLDS):
                te = fold == f
                pred[te] = _fit_predict(x[~te], y[~te], x[te])
            res[f"{stage}/{target}"] = {
                "all": balanced_accuracy(y, pred),
                "south_start": balanced_accuracy(y[south], pred[south]),
                "north_start": balanced_accuracy(y[north], pred[north]),
            }
    return res


def _show(name: str, r: dict) -> None:
    print(f"\n{name}  (balanced accuracy: all / southern starts / northern starts)")
    for key, v in r.items():
        print(f"  {key:28s} {v['all']:.3f} / {v['south_start']:.3f} / {v['north_start']:.3f}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+", help="shipped names or checkpoint folders (spatial, with CCTV)")
    ap.add_argument("--data", required=True, help="a spatial dataset folder")
    ap.add_argument("--json", help="also write the results to this file")
    a = ap.parse_args()
    torch.manual_seed(0)
    ds = Dataset(a.data)
    if ds.task != "spatial":
        raise SystemExit(f"{a.data} is a {ds.task} dataset; the blocker probe needs a spatial one")
    frames = decision_frames(ds)
    print(
        f"{len(frames['idx'])} frames in the west end area from {len(np.unique(frames['scene']))} scenes "
        f"({int((frames['start_y'] < -2).sum())} from southern starts)",
        flush=True,
    )
    rows = {"supervisor": probe({"waypoints": frames["supervisor_waypoints"]}, frames)}
    _show("supervisor (its waypoints, the labels)", rows["supervisor"])
    for ckpt in a.checkpoints:
        rows[ckpt] = probe(policy_features(ckpt, ds, frames["idx"]), frames)
        _show(ckpt, rows[ckpt])
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"data": a.data, "frames": int(len(frames["idx"])), "results": rows}, f, indent=1)
            f.write("\n")


if __name__ == "__main__":
    main()
