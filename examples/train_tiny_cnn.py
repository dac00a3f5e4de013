"""Train examples/tiny_cnn.py on an ``infravla datagen`` spatial dataset, from scratch, on the CPU.

    infravla datagen --task spatial --scenes 132 --seed 0 --out data/spatial-dart-132 \\
        --start-jitter-m 0.3 --start-jitter-deg 20 --disturbance 0.5
    python examples/train_tiny_cnn.py data/spatial-dart-132 --out examples/tiny_cnn.safetensors
    python examples/train_tiny_cnn.py data/spatial-dart-132 --blind --out runs/tiny-blind.safetensors

Every frame of the training split is read once, its ceiling views averaged down to 32 px; each batch is
half counterfactual-snippet frames (the frames where the two routes of a pair part, which only the
ceiling views tell apart: the paper's upsampling) and half any frame. The loss is the mean squared error
of the eight waypoints. ``--blind`` trains on black ceiling views: that policy can only learn the most
common route, and the probes should say so.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import save_file
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # examples/ importable when run as a script
from examples.tiny_cnn import TinyCNN, pool_views, state_features  # noqa: E402
from infravla.data.store import Dataset  # noqa: E402
from infravla.files import atomic_path  # noqa: E402
from infravla.tasks.scenario import Scenario  # noqa: E402


def load_split(root: str, split: str, blind: bool):
    """(views (F, 4, 3, 32, 32) float16 in [0, 1], state (F, 8), waypoints (F, 8, 4), snippet (F,))."""
    ds = Dataset(root, split=split)
    if ds.task != "spatial":
        raise SystemExit(f"train_tiny_cnn: {root}: a {ds.task} dataset; this example is for the spatial task")
    if not ds.trajectories:
        return None
    views, states, targets = [], [], []
    for i in tqdm(range(len(ds.trajectories)), desc=f"read {split}", leave=False):
        g = ds.trajectory(i)
        goal = Scenario.from_json(g.attrs["scenario"]).goal
        x = pool_views(torch.from_numpy(g["cctv"][()]))  # (T, 4, S, S, 3) uint8 -> (T, 4, 3, 32, 32)
        views.append((x * 0 if blind else x).half())
        g_pose = (goal.x, goal.y, goal.yaw)
        states.append(np.stack([state_features(p, g_pose) for p in g["pose"][()]]))
        targets.append(g["waypoints"][()])
    return (
        torch.cat(views),
        torch.from_numpy(np.concatenate(states)),
        torch.from_numpy(np.concatenate(targets)).float(),
        ds.snippet.copy(),
    )


def mean_loss(net: TinyCNN, split, chunk: int = 512) -> float:
    """The mean squared waypoint error over a whole split, in chunks."""
    views, state, target, _ = split
    with torch.no_grad():
        total = sum(
            torch.nn.functional.mse_loss(
                net.from_pooled(views[i : i + chunk].float(), state[i : i + chunk]),
                target[i : i + chunk],
                reduction="sum",
            ).item()
            for i in range(0, len(views), chunk)
        )
    return total / target.numel()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", help="an infravla datagen folder of the spatial task")
    ap.add_argument("--out", required=True, help="the weights to write (.safetensors)")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--blind", action="store_true", help="black ceiling views (a policy that cannot look)")
    a = ap.parse_args(argv)
    out = Path(a.out)
    if out.suffix != ".safetensors" or not out.resolve().parent.is_dir():
        print(f"train_tiny_cnn: --out {out}: give a .safetensors file in an existing folder", file=sys.stderr)
        return 2
    if not (Path(a.data) / "dataset.json").is_file():
        print(f"train_tiny_cnn: {a.data}: not an infravla datagen folder (no dataset.json)", file=sys.stderr)
        return 2
    torch.manual_seed(a.seed)
    rng = np.random.default_rng(a.seed)
    t0 = time.perf_counter()
    train_split = load_split(a.data, "train", a.blind)
    if train_split is None:
        print(f"train_tiny_cnn: {a.data}: the training split has no frames", file=sys.stderr)
        return 2
    views, state, target, snippet = train_split
    val = load_split(a.data, "val", a.blind)  # None for a dataset too small to have one
    snip, every = np.flatnonzero(snippet), np.arange(len(snippet))
    net = TinyCNN()
    opt = torch.optim.Adam(net.parameters(), lr=a.lr)
    bar = tqdm(range(a.steps), desc="train")
    for step in bar:
        half = a.batch // 2
        idx = np.concatenate([rng.choice(snip if len(snip) else every, half), rng.choice(every, a.batch - half)])
        pred = net.from_pooled(views[idx].float(), state[idx])
        loss = torch.nn.functional.mse_loss(pred, target[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 50 == 0:
            bar.set_postfix(loss=f"{loss.item():.4f}")
    net.eval()
    val_loss = None if val is None else round(mean_loss(net, val), 5)
    train = {**vars(a), "frames": len(snippet), "val_loss": val_loss}
    with atomic_path(out) as tmp:
        save_file(
            {k: v.contiguous() for k, v in net.state_dict().items()}, str(tmp), metadata={"train": json.dumps(train)}
        )
    print(json.dumps({**train, "seconds": round(time.perf_counter() - t0, 1)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
