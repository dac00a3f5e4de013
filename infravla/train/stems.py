"""Encode every dataset frame once when the vision stems are frozen (``freeze_vision_stem``).

With the convolutional stems fixed, a frame's pooled cell features never change during training, so
the trainer reads them from memory instead of re-running the encoders on 4 ceiling views per sample
(on this CPU the CCTV encoder's forward and backward are most of a training step). The features are
cached on disk, keyed by the stem weights and the dataset's identity, so the next run on the same
data (another seed, another recipe row) starts at once. The cache is only an accelerator: delete it
at will; a partly written file never counts (atomic rename).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from infravla.data.store import Dataset
from infravla.files import atomic_path


def cache_dir() -> Path:
    return Path(os.environ.get("INFRAVLA_CACHE", Path.home() / ".cache" / "infravla")) / "stems"


def _stem_digest(policy) -> str:
    h = hashlib.sha256()
    for branch in ("onboard", "cctv"):
        tok = getattr(policy, branch, None)
        if tok is None:
            continue
        for k, v in sorted(tok.encoder.state_dict().items()):
            h.update(f"{branch}.{k}".encode())
            h.update(v.detach().float().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def _dataset_digest(ds: Dataset, split: str | None) -> str:
    h = hashlib.sha256((ds.root / "dataset.json").read_bytes())
    for p in ds.files:
        h.update(f"{p.name}:{p.stat().st_size}:{p.stat().st_mtime_ns}".encode())
    h.update(str(split).encode())
    return h.hexdigest()[:16]


@torch.no_grad()
def encode_dataset(
    policy, ds: Dataset, split: str | None, use_cctv: bool, batch: int = 64, progress: bool = True
) -> dict[str, torch.Tensor]:
    """{"onboard": (F, cells, width) float16[, "cctv": (F, N, cells, width) float16]}, cached on disk."""
    from safetensors.torch import load_file, save_file

    pool = policy.cfg.cctv_pool
    # The CCTV features are cached pooled, so the pooling (tokens per view) is part of the key.
    key = f"{_dataset_digest(ds, split)}-{_stem_digest(policy)}-{f'cctv-pool{pool}' if use_cctv else 'onboard'}"
    path = cache_dir() / f"{key}.safetensors"
    if path.exists():
        try:
            out = load_file(str(path))
            cells = policy.cfg.cctv_tokens_per_view if use_cctv else None
            if len(out["onboard"]) == len(ds) and (cells is None or out["cctv"].shape[2] == cells):
                return out
        except Exception:  # a damaged cache is recomputed, never trusted
            pass
    was_training = policy.training
    policy.eval()
    # Written into tensors allocated once at full size: collecting per-batch parts and concatenating them
    # held the features twice, which on a 528-scene spatial set (9.3 GB) no longer fits beside training.
    out: dict[str, torch.Tensor] = {}
    for i in tqdm(range(0, len(ds), batch), desc="encode frames (frozen stems)", disable=not progress):
        frames = [ds[k] for k in range(i, min(i + batch, len(ds)))]
        feats = {"onboard": policy.onboard.stem(torch.from_numpy(np.stack([f["onboard"] for f in frames])), 1)}
        if use_cctv:
            cc = torch.from_numpy(np.stack([f["cctv"] for f in frames]))
            tok = policy.onboard if policy.cctv is None else policy.cctv
            s = tok.stem(cc.flatten(0, 1), pool)
            feats["cctv"] = s.view(len(frames), cc.shape[1], *s.shape[1:])
        for k, v in feats.items():
            if k not in out:
                out[k] = torch.empty((len(ds), *v.shape[1:]), dtype=torch.float16)
            out[k][i : i + len(frames)] = v
    policy.train(was_training)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        save_file(out, str(tmp), metadata={"dataset": str(ds.root), "split": json.dumps(split)})
    return out
