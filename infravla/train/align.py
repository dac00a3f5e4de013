"""Stage 0: a miniature SigLIP. Pretrain the vision encoder so its cells speak the language encoder's tongue.

OmniVLA's SigLIP tower arrives aligned with language; ours is trained here, read top to bottom:
1. render the four objects from many viewpoints (the deployment ceiling cameras, jittered ceiling
   cameras, and low on-board-like cameras) with pybullet segmentation masks;
2. label every 8 x 8 px cell with the object that covers it (or none);
3. train the encoder and an alignment head with the sigmoid (SigLIP) loss of each cell against the
   frozen MiniLM embeddings of the four object names, under varied phrasings;
4. probe the frozen result on held-out scenes: which object is this? (by cosine to the name), on
   cells, on the 2 x 2 pooled CCTV tokens the policy sees, and zero-shot with unseen synonyms.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F
from tqdm import tqdm

from infravla import floorplan as fp
from infravla import geometry as geo
from infravla.files import atomic_path
from infravla.policy import language
from infravla.policy.vision import PATCH, AlignmentHead, PatchEncoder, VisionConfig, images_to_tensor
from infravla.tasks import generators as gen
from infravla.tasks.scenario import Scenario, ScenarioError

KINDS = geo.OBJECT_KINDS
TEMPLATES = ("{}", "a {}", "the {}", "move toward the {}", "go to the {}", "a photo of a {}")
MIN_CELL_PX = 4  # pixels of an object that make a cell (64 px) show it


@dataclass
class AlignConfig:
    scenes: int = 400
    """Scenes rendered for training the alignment."""
    probe_scenes: int = 60
    """Held-out scenes rendered for probing the result."""
    steps: int = 1000
    """Training steps."""
    batch: int = 24
    """Images of each size per training step."""
    lr: float = 1e-3
    """Peak learning rate (AdamW, one-cycle schedule)."""
    seed: int = 0
    """Random seed (scenes, viewpoints, batches and initialisation)."""
    ceiling_size: int = 128
    """Side of the square ceiling-camera views rendered (px)."""
    onboard_size: int = 64
    """Side of the square on-board-like views rendered (px)."""
    vision: VisionConfig = field(default_factory=VisionConfig)
    """Shape of the vision encoder to train (default: the standard VisionConfig)."""

    def __post_init__(self):
        if self.vision is None:
            self.vision = VisionConfig()


# --- 1. views -----------------------------------------------------------------------------
def _scatter_scene(rng: np.random.Generator) -> Scenario:
    """The four objects anywhere on the free floor (aisles and open areas), for varied viewpoints."""
    while True:
        objs = []
        for kind in KINDS:
            x = rng.uniform(fp.X_MIN + 1.5, fp.X_MAX - 1.5)
            y = rng.uniform(fp.Y_MIN + 1.0, fp.Y_MAX - 1.0)
            objs.append({"kind": kind, "x": float(x), "y": float(y), "yaw": float(rng.uniform(-math.pi, math.pi))})
        doc = {"task": "semantic", "start": {"x": 0.0, "y": 0.0, "yaw": 0.0}, "objects": objs, "target": KINDS[0]}
        try:
            return Scenario.from_dict(doc)
        except ScenarioError:
            continue


def _cell_labels(seg: np.ndarray, uid_to_kind: dict[int, int], cell: int) -> np.ndarray:
    """(H/cell, W/cell) int: index of the object covering most of each cell (>= MIN_CELL_PX), else -1."""
    h, w = seg.shape
    kinds = np.full(seg.shape, -1, np.int64)
    for uid, k in uid_to_kind.items():
        kinds[seg == uid] = k
    blocks = kinds.reshape(h // cell, cell, w // cell, cell).transpose(0, 2, 1, 3).reshape(h // cell, w // cell, -1)
    counts = np.stack([(blocks == k).sum(-1) for k in range(len(KINDS))], -1)
    label = counts.argmax(-1)
    label[counts.max(-1) < MIN_CELL_PX * (cell // PATCH) ** 2] = -1
    return label


def render_views(n_scenes: int, seed: int, ceiling_size: int, onboard_size: int, progress: bool = True):
    """Rendered views with per-cell labels: dict of size -> (images uint8, labels int64, is_deploy bool)."""
    from infravla.sim.world import Warehouse

    world = Warehouse()
    rng = np.random.default_rng(np.random.SeedSequence([seed, 31]))
    cams = world.camera_poses
    out = {ceiling_size: ([], [], []), onboard_size: ([], [], [])}
    for i in tqdm(range(n_scenes), desc="render alignment views", disable=not progress):
        sc = gen.sample_semantic(seed + 1000, i)[0] if i % 2 == 0 else _scatter_scene(rng)
        world.load(sc)
        world.set_robot_pose(
            float(rng.uniform(-20, 20)), float(rng.choice([-3.0, 0.0, 3.0])), float(rng.uniform(-3, 3))
        )
        uid_to_kind = {world.bodies_labelled(f"object:{k}")[0]: j for j, k in enumerate(KINDS)}
        views = [(c.eye, c.target, ceiling_size, c.fov_deg, True) for c in cams]
        for _ in range(2):
            c = cams[int(rng.integers(4))]
            eye = (c.eye[0] + rng.uniform(-1.5, 1.5), c.eye[1] + rng.uniform(-1.5, 1.5), rng.uniform(5.0, 9.0))
            tgt = (rng.uniform(-20, 20), rng.uniform(-5, 5), 0.0)
            views.append((eye, tgt, ceiling_size, float(rng.uniform(40, 65)), False))
        obstacles = sc.obstacles()
        for o in rng.permutation(sc.objects)[:4]:
            for _ in range(20):  # a free spot 2-10 m from the object, looking at it
                d, a = rng.uniform(2.0, 10.0), rng.uniform(-math.pi, math.pi)
                ex, ey = o.x + d * math.cos(a), o.y + d * math.sin(a)
                if fp.FLOOR.contains(ex, ey, 0.5) and obstacles.distance(ex, ey) > 0.5:
                    break
            else:
                continue
            z = float(rng.uniform(0.4, 1.5))
            tgt = (o.x + rng.uniform(-1.5, 1.5), o.y + rng.uniform(-1.5, 1.5), rng.uniform(0.0, 1.0))
            views.append(((ex, ey, z), tgt, onboard_size, 90.0, False))
        for eye, tgt, size, fov, deploy in views:
            rgb, seg = world.render_camera(eye, tgt, size, fov, segmentation=True)
            imgs, labels, dep = out[size]
            imgs.append(rgb)
            labels.append(_cell_labels(seg, uid_to_kind, PATCH))
            dep.append(deploy)
    world.close()
    return {s: (np.stack(a), np.stack(b), np.array(c)) for s, (a, b, c) in out.items()}


# --- 2./3. training -----------------------------------------------------------------------
def text_bank(names: list[str], templates=TEMPLATES) -> torch.Tensor:
    """(T, K, 384): each template applied to each name, embedded by the frozen language encoder."""
    return torch.from_numpy(np.stack([language.embed([t.format(n) for n in names]) for t in templates]))


def siglip_loss(cells: torch.Tensor, labels: torch.Tensor, text: torch.Tensor, head: AlignmentHead) -> torch.Tensor:
    """Sigmoid loss of every cell against every name; positives and negatives averaged separately."""
    logits = head.logit_scale.exp() * cells @ text.T + head.logit_bias  # (N, cells, K)
    target = F.one_hot(labels.clamp(min=0), text.shape[0]).float() * (labels >= 0)[..., None]
    bce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    pos = target.bool()
    return bce[pos].mean() + bce[~pos].mean() if pos.any() else bce.mean()


def train_alignment(cfg: AlignConfig, views=None, progress: bool = True):
    torch.manual_seed(cfg.seed)
    views = views or render_views(cfg.scenes, cfg.seed, cfg.ceiling_size, cfg.onboard_size, progress)
    enc, head = PatchEncoder(cfg.vision), AlignmentHead(cfg.vision)
    params = list(enc.parameters()) + list(head.parameters())
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=cfg.steps, pct_start=0.1)
    bank = text_bank([geo.OBJECT_NAMES[k] for k in KINDS])
    g = torch.Generator().manual_seed(cfg.seed)
    curve = []
    for step in tqdm(range(cfg.steps), desc="align vision to language", disable=not progress):
        loss = 0.0
        for imgs, labels, _ in views.values():
            idx = torch.randint(len(imgs), (cfg.batch,), generator=g)
            x = images_to_tensor(imgs[idx.numpy()])
            cells = head(enc(x))
            text = bank[int(torch.randint(len(bank), (1,), generator=g))]
            loss = loss + siglip_loss(cells, torch.from_numpy(labels[idx.numpy()]).flatten(1), text, head)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        curve.append(float(loss.detach()))
    return enc, head, curve


# --- 4. probe ------------------------------------------------------------------------------
@torch.no_grad()
def naming_probe(enc: PatchEncoder, head: AlignmentHead, views, pool: int = 2) -> dict:
    """Which object is it, by cosine of its (cell-averaged) aligned feature to each name?

    ``cells``: every labelled cell of every view; ``objects``: each visible object in each view, its
    cells averaged; ``pooled_cctv_tokens``: the deployment ceiling views pooled 2 x 2 (64 tokens per
    view, what the policy sees), each token labelled by the object covering most of it.
    Synonym rows use the paper's unseen words (Table III), never seen in training, as the names.
    """
    enc.eval()
    names = {"canonical": [geo.OBJECT_NAMES[k] for k in KINDS]}
    for slot in (0, 1):
        names[f"synonym{slot + 1}"] = [gen.SYNONYMS[k][slot] for k in KINDS]
    banks = {key: text_bank(v, ("a {}",))[0] for key, v in names.items()}
    res: dict = {}
    hits = {key: {"cells": [], "objects": [], "pooled_cctv_tokens": []} for key in banks}
    for size, (imgs, labels, deploy) in views.items():
        for start in range(0, len(imgs), 64):
            x = images_to_tensor(imgs[start : start + 64])
            feats = enc(x)
            cells = head(feats)  # (N, hw, D)
            lab = torch.from_numpy(labels[start : start + 64]).flatten(1)
            pooled = head(F.avg_pool2d(feats, pool))
            plab = _pool_labels(labels[start : start + 64], pool)
            dep = deploy[start : start + 64]
            for key, bank in banks.items():
                pred = (cells @ bank.T).argmax(-1)
                m = lab >= 0
                hits[key]["cells"] += (pred[m] == lab[m]).tolist()
                for n in range(len(x)):
                    for k in range(len(KINDS)):
                        sel = lab[n] == k
                        if sel.sum() >= 1:
                            v = F.normalize(cells[n][sel].mean(0), dim=-1)
                            hits[key]["objects"].append(int((v @ bank.T).argmax()) == k)
                    if dep[n]:
                        pm = plab[n] >= 0
                        pp = (pooled[n] @ bank.T).argmax(-1)
                        hits[key]["pooled_cctv_tokens"] += (pp[pm] == torch.from_numpy(plab[n][pm])).tolist()
    for key, d in hits.items():
        res[key] = {k: {"accuracy": round(float(np.mean(v)), 4) if v else None, "n": len(v)} for k, v in d.items()}
    return res


def _pool_labels(labels: np.ndarray, pool: int) -> np.ndarray:
    """Labels of pooled tokens: the object on most of the pool's labelled cells (ties: the lower kind
    index), else -1."""
    n, h, w = labels.shape
    b = (
        labels.reshape(n, h // pool, pool, w // pool, pool)
        .transpose(0, 1, 3, 2, 4)
        .reshape(n, h // pool, w // pool, -1)
    )
    counts = np.stack([(b == k).sum(-1) for k in range(len(KINDS))], -1)
    out = counts.argmax(-1)
    out[counts.max(-1) == 0] = -1
    return out.reshape(n, -1)


# --- entry point ---------------------------------------------------------------------------
def run(cfg: AlignConfig, out_dir: str | Path, progress: bool = True) -> dict:
    from safetensors.torch import save_file

    torch.set_num_threads(max(1, torch.get_num_threads()))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    probe_views = render_views(cfg.probe_scenes, cfg.seed + 7919, cfg.ceiling_size, cfg.onboard_size, progress)
    untrained = naming_probe(PatchEncoder(cfg.vision), AlignmentHead(cfg.vision), probe_views)
    enc, head, curve = train_alignment(cfg, progress=progress)
    probe = naming_probe(enc, head, probe_views)
    state = {f"encoder.{k}": v.contiguous() for k, v in enc.state_dict().items()}
    state.update({f"align.{k}": v.contiguous() for k, v in head.state_dict().items()})
    with atomic_path(out / "vision.safetensors") as tmp:
        save_file(state, str(tmp))
    report = {
        "config": {**asdict(cfg), "vision": cfg.vision.to_dict()},
        "seconds": round(time.perf_counter() - t0, 1),
        "initial_loss": round(float(np.mean(curve[:20])), 4),
        "final_loss": round(float(np.mean(curve[-20:])), 4),
        "probe": probe,
        "probe_untrained": untrained,
    }
    (out / "vision.json").write_text(json.dumps(report, indent=2) + "\n")
    _plot_curve(curve, out / "align_curve.png")
    return report


def _plot_curve(curve: list[float], path: Path) -> Path:
    """The alignment loss per step (raw and EMA-smoothed, log scale) as a PNG, saved atomically."""
    from infravla.plotting import plot_loss_curve

    return plot_loss_curve(
        curve, path, title="stage 0: vision-language alignment", ylabel="SigLIP loss (summed over view sets)"
    )
