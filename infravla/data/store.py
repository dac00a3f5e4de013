"""The on-disk dataset: one compressed, chunked HDF5 file per scene.

Layout of a dataset folder (format ``infravla.dataset/1``)::

    DIR/dataset.json            what was generated: task, seed, scenes, camera config, snippet rule
    DIR/scenes/scene_00042.h5   one scene: its trajectories and counterfactual pairs
    DIR/.partial/               files being written (never read; cleared on resume)

A scene file holds, for each trajectory ``traj_K`` (K = 0, 1, ...):

    onboard    (T, h, w, 3) uint8   on-board RGB, chunked one frame per chunk, gzip
    cctv       (T, N, h, w, 3) uint8 the N ceiling views (NW, NE, SW, SE), one frame per chunk, gzip
    pose       (T, 3) float32        x, y, yaw in the world frame at 3 Hz
    waypoints  (T, H, 4) float32     the next H poses in the robot frame: x fwd, y left, cos, sin
    snippet    (T,) uint8            1 inside a counterfactual snippet
    command    (T, 2) float32        the supervisor's mean (v, w) until the next frame
    attrs      scenario (JSON), success, collision, min_clearance_m, shelf_clearance_m,
               path_length_m, aisles (JSON)

and at the file's root ``pairs`` (P, 2) int32 (trajectory indices) and ``pair_split`` (P,) int32
(the split step, -1 where none), with attrs ``format``, ``task``, ``scene_index`` and ``split``
("train" or "val"). One frame is one chunk, so a training loop reads a random frame without
decompressing anything else, and never holds more than the frames it asks for.

Files are written under ``.partial/`` and moved into ``scenes/`` by an atomic rename, so a killed
run never leaves a half-written scene where a reader would look.
"""

from __future__ import annotations

import hashlib
import json
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from infravla.errors import UserError, read_json, show
from infravla.files import atomic_path
from infravla.tasks.scenario import Scenario

FORMAT = "infravla.dataset/1"
META = "dataset.json"
SCENES = "scenes"
PARTIAL = ".partial"
COMPRESSION = dict(compression="gzip", compression_opts=3)


class DatasetError(UserError, RuntimeError):
    """A dataset folder or scene file that cannot be read (a UserError; still a RuntimeError for old callers)."""


TASKS = ("semantic", "spatial")


def read_meta(root: str | Path) -> dict:
    """A dataset folder's ``dataset.json``, checked: a JSON object of this format naming a known task."""
    meta_path = Path(root) / META
    if not meta_path.exists():
        raise DatasetError(f"{root} is not a dataset folder: {META} is missing")
    try:
        meta = read_json(meta_path)
    except UserError as e:
        raise DatasetError(f"{e}; the dataset is corrupt") from None
    if not isinstance(meta, dict):
        raise DatasetError(f"{meta_path}: must be a JSON object (format, task, ...), got {type(meta).__name__}")
    if meta.get("format") != FORMAT:
        raise DatasetError(f"{meta_path}: format: unsupported {show(meta.get('format'))} (expected {FORMAT})")
    if "task" not in meta:
        raise DatasetError(f"{meta_path}: task: is required ({' or '.join(TASKS)})")
    if meta["task"] not in TASKS:
        raise DatasetError(f"{meta_path}: task: {show(meta['task'])} is not one of {', '.join(TASKS)}")
    rule = meta.get("snippet_rule")
    if rule is not None and not (
        isinstance(rule, dict)
        and isinstance(rule.get("before", 0), int)
        and not isinstance(rule.get("before", 0), bool)
        and 0 <= rule.get("before", 0) < 10**6
    ):
        raise DatasetError(f"{meta_path}: snippet_rule: {show(rule)} must be an object whose 'before' is a step count")
    return meta


def scene_filename(index: int) -> str:
    return f"scene_{index:05d}.h5"


def write_scene(root: Path, index: int, split: str, task: str, demos, pairs, pair_split, snippet_masks) -> Path:
    """Write one scene atomically; returns the final path."""
    final = root / SCENES / scene_filename(index)
    final.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(final, tmp_dir=root / PARTIAL) as tmp, h5py.File(tmp, "w", track_order=True) as f:
        f.attrs["format"] = FORMAT
        f.attrs["task"] = task
        f.attrs["scene_index"] = index
        f.attrs["split"] = split
        f.create_dataset("pairs", data=np.asarray(pairs, dtype=np.int32).reshape(-1, 2), track_times=False)
        f.create_dataset("pair_split", data=np.asarray(pair_split, dtype=np.int32), track_times=False)
        for k, (d, mask) in enumerate(zip(demos, snippet_masks)):
            g = f.create_group(f"traj_{k}", track_order=True)
            T = d.steps
            g.create_dataset(
                "onboard", data=d.onboard, chunks=(1,) + d.onboard.shape[1:], track_times=False, **COMPRESSION
            )
            g.create_dataset("cctv", data=d.cctv, chunks=(1,) + d.cctv.shape[1:], track_times=False, **COMPRESSION)
            g.create_dataset("pose", data=d.poses.astype(np.float32), track_times=False)
            g.create_dataset("waypoints", data=d.waypoints(), track_times=False)
            g.create_dataset("snippet", data=mask.astype(np.uint8), track_times=False)
            g.create_dataset("command", data=d.commands.reshape(T, 2), track_times=False)
            s = d.summary()
            g.attrs["scenario"] = d.scenario.to_json(indent=None)
            for key in ("success", "collision", "min_clearance_m", "shelf_clearance_m", "path_length_m"):
                g.attrs[key] = s[key]
            g.attrs["aisles"] = json.dumps(s["aisles"])
    return final


def _hash_node(h, node) -> None:
    for key in sorted(node.attrs):
        v = node.attrs[key]
        h.update(f"@{key}={v.tolist() if isinstance(v, np.ndarray) else v}".encode())
    for key in sorted(node):
        item = node[key]
        if isinstance(item, h5py.Group):
            h.update(f"/{key}/".encode())
            _hash_node(h, item)
        else:
            arr = item[()]
            h.update(f"{key}:{arr.dtype.str}:{arr.shape}".encode())
            h.update(np.ascontiguousarray(arr).tobytes())


@dataclass
class FrameRef:
    scene: int
    traj: int
    t: int


class Dataset:
    """Random access to the frames of a dataset folder, reading one chunk per image.

    ``split`` selects "train", "val" or None (all). Frame k is (scene file, trajectory, step);
    ``snippet`` tells which frames lie inside a counterfactual snippet (for upsampling).
    """

    def __init__(self, root: str | Path, split: str | None = None, max_open_files: int = 32):
        self.root = Path(root)
        self.meta = read_meta(self.root)
        self.task = self.meta["task"]
        self.files = sorted((self.root / SCENES).glob("scene_*.h5"))
        self._open: OrderedDict[Path, h5py.File] = OrderedDict()
        self._max_open = max_open_files
        scene_ids, traj_ids, steps, snippet, decision = [], [], [], [], []
        pair_windows: list[tuple[int, int, int, int]] = []  # (global traj, lo, hi, global partner traj)
        before = int((self.meta.get("snippet_rule") or {}).get("before", 0))
        self.trajectories: list[dict] = []
        self.pairs: list[tuple[int, int]] = []  # global trajectory ids
        for si, path in enumerate(self.files):
            f = self._file(si)
            keys, pairs, splits = _check_scene(f, path)
            if split is not None and f.attrs["split"] != split:
                continue
            base = len(self.trajectories)
            windows = _pre_split_windows(pairs, splits, before)
            for k in keys:
                g, ti = f[k], int(k.split("_")[1])
                mask = g["snippet"][()].astype(bool)
                T = len(mask)
                self.trajectories.append(
                    {
                        "scene": si,
                        "traj": ti,
                        "frames": T,
                        "snippet_frames": int(mask.sum()),
                        "success": bool(g.attrs["success"]),
                        "shelf_clearance_m": float(g.attrs["shelf_clearance_m"]),
                        "min_clearance_m": float(g.attrs["min_clearance_m"]),
                        "split": str(f.attrs["split"]),
                    }
                )
                scene_ids.append(np.full(T, si, np.int32))
                traj_ids.append(np.full(T, ti, np.int32))
                steps.append(np.arange(T, dtype=np.int32))
                snippet.append(mask)
                pre = np.zeros(T, bool)
                for lo, hi, other in windows.get(ti, ()):
                    pre[lo:hi] = True
                    pair_windows.append((base + ti, lo, hi, base + other))
                decision.append(pre)
            self.pairs += [(base + int(a), base + int(b)) for a, b in pairs]
        cat = lambda xs, dt: np.concatenate(xs) if xs else np.zeros(0, dt)
        self.frame_scene = cat(scene_ids, np.int32)
        self.frame_traj = cat(traj_ids, np.int32)
        self.frame_step = cat(steps, np.int32)
        self.snippet = cat(snippet, bool)
        # The snippet frames before their pair's split: both trajectories still see (nearly) the same
        # on-board view but their waypoints part, so mainly the ceiling views tell them apart.
        self.decision = cat(decision, bool)
        self.partner = self._decision_partners(pair_windows)

    def _decision_partners(self, pair_windows) -> np.ndarray:
        """Per frame, the same step of its pair's other trajectory if the frame is a decision frame, else -1.

        A trajectory in several pairs (three routes per scene) keeps its first pair's partner."""
        start = np.cumsum([0] + [t["frames"] for t in self.trajectories])
        partner = np.full(len(self.frame_step), -1, np.int64)
        for k, lo, hi, other in pair_windows:
            rows = np.arange(start[k] + lo, start[k] + hi)
            free = partner[rows] < 0
            partner[rows[free]] = start[other] + np.arange(lo, hi)[free]
        return partner

    def _file(self, si: int) -> h5py.File:
        path = self.files[si]
        f = self._open.get(path)
        if f is None:
            try:
                f = h5py.File(path, "r")
            except OSError as e:
                raise DatasetError(f"{path} is corrupt or not an HDF5 scene file: {e}") from None
            self._open[path] = f
            while len(self._open) > self._max_open:
                self._open.popitem(last=False)[1].close()
        else:
            self._open.move_to_end(path)
        return f

    def __len__(self) -> int:
        return len(self.frame_step)

    def __getitem__(self, k: int) -> dict:
        return self.frame(k)

    def frame(self, k: int, images: bool = True) -> dict:
        """Frame k; ``images=False`` skips decoding the on-board and CCTV images (cached-feature training)."""
        si, ti, t = int(self.frame_scene[k]), int(self.frame_traj[k]), int(self.frame_step[k])
        g = self._file(si)[f"traj_{ti}"]
        out = {"onboard": g["onboard"][t], "cctv": g["cctv"][t]} if images else {}
        return out | {
            "pose": g["pose"][t],
            "waypoints": g["waypoints"][t],
            "snippet": bool(self.snippet[k]),
            "scenario": g.attrs["scenario"],
            "scene": si,
            "traj": ti,
            "t": t,
        }

    def trajectory_poses(self, scene: int, traj: int) -> np.ndarray:
        return self._file(scene)[f"traj_{traj}"]["pose"][()]

    def trajectory(self, index: int) -> h5py.Group:
        """The stored group of trajectory ``index`` (an entry of ``trajectories``): its frames and attributes."""
        tr = self.trajectories[index]
        return self._file(tr["scene"])[f"traj_{tr['traj']}"]

    def trajectory_scenario(self, index: int) -> Scenario:
        """The scenario trajectory ``index`` was recorded in."""
        return Scenario.from_json(self.trajectory(index).attrs["scenario"])

    def close(self) -> None:
        for f in self._open.values():
            f.close()
        self._open.clear()

    def content_hash(self) -> str:
        """SHA-256 over every scene's arrays and attributes, in a canonical order."""
        h = hashlib.sha256()
        for si, path in enumerate(self.files):
            h.update(path.name.encode())
            _hash_node(h, self._file(si))
        return h.hexdigest()

    def stats(self) -> dict:
        frames = int(len(self))
        snip = int(self.snippet.sum())
        tr = self.trajectories
        return {
            "task": self.task,
            "scenes": len({t["scene"] for t in tr}),
            "trajectories": len(tr),
            "train_trajectories": sum(t["split"] == "train" for t in tr),
            "val_trajectories": sum(t["split"] == "val" for t in tr),
            "frames": frames,
            "hours": round(frames / 3.0 / 3600.0, 3),
            "pairs": len(self.pairs),
            "snippet_frames": snip,
            "cf_snippet_share": round(snip / frames, 4) if frames else 0.0,
            "supervisor_success": round(sum(t["success"] for t in tr) / len(tr), 4) if tr else 0.0,
            "mean_shelf_clearance_m": round(float(np.mean([t["shelf_clearance_m"] for t in tr])), 3) if tr else 0.0,
            "min_clearance_m": round(float(min(t["min_clearance_m"] for t in tr)), 3) if tr else 0.0,
            "content_hash": self.content_hash(),
        }


_TRAJ_ATTRS = ("success", "shelf_clearance_m", "min_clearance_m", "scenario")
_TRAJ_ARRAYS = ("onboard", "cctv", "pose", "waypoints", "snippet")


def _check_scene(f: h5py.File, path: Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """A scene file's trajectory keys (in index order), pairs and pair splits, after checking that it
    has everything a reader takes from it; a DatasetError names the file and what is missing."""

    def bad(what: str):
        return DatasetError(f"{path}: {what} (not a scene file written by infravla datagen)")

    if str(f.attrs.get("split", "")) not in ("train", "val"):
        raise bad(f"split: {show(f.attrs.get('split'))} is not 'train' or 'val'")
    keys = [k for k in f if k.startswith("traj_")]
    for k in keys:
        if not k[5:].isdigit() or not isinstance(f[k], h5py.Group):
            raise bad(f"{k}: not a trajectory group traj_<number>")
        g = f[k]
        for name in _TRAJ_ARRAYS:
            if not isinstance(g.get(name), h5py.Dataset):
                raise bad(f"{k}/{name}: is missing")
        for name in _TRAJ_ATTRS:
            if name not in g.attrs:
                raise bad(f"{k}: attribute {name} is missing")
        if g["snippet"].ndim != 1:
            raise bad(f"{k}/snippet: must be one flag per frame, has shape {g['snippet'].shape}")
    keys.sort(key=lambda k: int(k[5:]))
    for name in ("pairs", "pair_split"):
        if not isinstance(f.get(name), h5py.Dataset):
            raise bad(f"{name}: is missing")
    pairs, splits = f["pairs"][()], f["pair_split"][()]
    if pairs.ndim != 2 or pairs.shape[1] != 2 or splits.shape != (len(pairs),):
        raise bad(f"pairs {pairs.shape} / pair_split {splits.shape}: expected shapes (P, 2) and (P,)")
    if not (np.issubdtype(pairs.dtype, np.integer) and np.issubdtype(splits.dtype, np.integer)):
        raise bad("pairs and pair_split must hold integers")
    have = {int(k[5:]) for k in keys}
    if have != set(range(len(keys))):
        raise bad(f"trajectories {sorted(have)[:6]}: expected traj_0 ... traj_{len(keys) - 1}")
    missing = sorted({int(i) for i in pairs.ravel()} - have)
    if missing:
        raise bad(f"pairs: refers to trajectory {missing[0]}, which the file does not hold")
    return keys, pairs, splits


def _pre_split_windows(pairs: np.ndarray, splits: np.ndarray, before: int) -> dict[int, list[tuple[int, int, int]]]:
    """Per trajectory index, the step windows [split - before, split) of every pair it belongs to, each
    with the pair's other trajectory index, in pair order."""
    out: dict[int, list[tuple[int, int, int]]] = {}
    for (a, b), t in zip(pairs, splits):
        if t >= 0:
            for k, other in ((int(a), int(b)), (int(b), int(a))):
                out.setdefault(k, []).append((max(0, int(t) - before), int(t), other))
    return out


class ConcatFrames:
    """Several datasets of one task read as one frame sequence (stage 2: demonstrations + recovery data).

    ``source[k]`` tells which part frame k comes from; frame dicts carry it too.
    """

    def __init__(self, parts: list[Dataset]):
        tasks = {p.task for p in parts}
        if len(tasks) != 1:
            raise DatasetError(f"cannot mix datasets of different tasks: {sorted(tasks)}")
        self.parts, self.task = parts, parts[0].task
        self.offsets = np.cumsum([0] + [len(p) for p in parts])
        self.source = np.concatenate([np.full(len(p), i, np.int32) for i, p in enumerate(parts)])
        self.snippet = np.concatenate([p.snippet for p in parts])
        self.decision = np.concatenate([p.decision for p in parts])
        self.partner = np.concatenate(
            [np.where(p.partner >= 0, p.partner + off, -1) for p, off in zip(parts, self.offsets)]
        )

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def frame(self, k: int, images: bool = True) -> dict:
        i = int(self.source[k])
        return self.parts[i].frame(int(k - self.offsets[i]), images) | {"source": i}

    def __getitem__(self, k: int) -> dict:
        return self.frame(k)

    def trajectory_poses(self, source: int, scene: int, traj: int) -> np.ndarray:
        return self.parts[source].trajectory_poses(scene, traj)
