"""Counterfactual demonstration data: scenes -> supervisor demonstrations -> pairs and snippets.

A semantic scene yields four demonstrations (one per object; all six pairs are counterfactual),
a spatial scene one counterfactual pair (same start and goal, two blocking patterns whose A* routes
differ). Scene *i* depends only on (seed, i), so generation runs in any number of worker processes,
in any order, and resumes after a kill with the same bytes as an uninterrupted run.

Two optional kinds of variety, both shared by every trajectory of a scene so that its counterfactual
pairs still differ only in the instruction (semantic) or the blocking (spatial): a start moved by up to
``start_jitter_m`` / ``start_jitter_deg``, and a disturbed turn rate with the supervisor's labels
(DART; see :mod:`infravla.data.demos`). Both are off by default, as in the paper.
"""

from __future__ import annotations

import itertools
import math
import multiprocessing as mp
import shutil
import signal
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from tqdm import tqdm

from infravla import floorplan as fp
from infravla.data import store
from infravla.data.demos import HORIZON, run_supervisor
from infravla.data.snippets import SNIPPET_RULES, snippet_masks
from infravla.errors import ConfigError, check_types, require
from infravla.files import atomic_path, atomic_write_json
from infravla.scale import map_tasks, node_id, ray_cluster
from infravla.sim.config import SimConfig
from infravla.supervisor.planner import plan, route_aisles
from infravla.tasks import generators as gen
from infravla.tasks.scenario import Pose2D, Scenario

# Paper Table I sizes: semantic 552 + 48 trajectories = 150 scenes x 4; spatial 481 + 46 ~ 264 pairs.
PAPER_SCENES = {"semantic": 150, "spatial": 264}
VAL_FRACTION = 0.08  # 48 / 600 (paper)
DISTURBANCE_CORRELATION = 0.7  # AR(1) per decision step: a disturbance lasts about a second
DISTURBANCE_STEPS = 1200  # longer than any demonstration (max_seconds x 3 Hz)
# Meta keys added after the first datasets were written, with the value those datasets were made with.
_META_DEFAULTS = {
    "start_jitter_m": 0.0,
    "start_jitter_deg": 0.0,
    "disturbance": 0.0,
    "spatial_routes": 2,
    "start": "default",
}


@dataclass(frozen=True)
class DatagenConfig:
    task: Literal["semantic", "spatial"]
    """Which task to generate: "semantic" or "spatial"."""
    scenes: int
    """Number of scenes to generate (the last 8% become the validation split)."""
    seed: int = 0
    """Random seed; scene i depends only on (seed, i)."""
    holdout_ood: bool = False
    """Leave the OOD split's configurations out (paper Tables IV, VII)."""
    sim: SimConfig = SimConfig()
    """Rendering settings: image sizes and fields of view."""
    start_jitter_m: float = 0.0
    """Move each scene's start up to this far (m, uniform in a disc); 0: off."""
    start_jitter_deg: float = 0.0
    """Turn each scene's start up to this much (deg); 0: off."""
    disturbance: float = 0.0
    """Standard deviation of the turn-rate disturbance (rad/s, DART); 0: none."""
    # Spatial: trajectories per scene, each on a different A* route (same start, goal and blocker
    # positions), every two of them a counterfactual pair. 2 is the paper's one pair per scene; up to 4
    # (two west aisles x two east aisles) gives each start more decisions to contrast.
    spatial_routes: int = 2
    """Spatial task only: trajectories per scene, each on a different A* route (2 to 4; paper: 2)."""
    # "default": the paper's starts (semantic: the middle of the hall facing east; spatial: the west end
    # area facing east). "any": each scene's start anywhere on the free floor in any heading, half of
    # them drawn beside a shelf end or a wall (generators.START_KINDS), shared by the scene's
    # trajectories; spatial starts are redrawn until the blocking patterns give two A* routes.
    # "mixed": the odd scenes start anywhere, the even ones at the task's start (moved by the jitter).
    start: Literal["default", "any", "mixed"] = "default"
    """Where trajectories start: "default" (the paper's), "any" (anywhere) or "mixed" (half each)."""
    facility: str = "paper"
    """The warehouse: a bundled facility's name or the path of a facility file (docs/facility.md)."""

    def __post_init__(self):
        check_types(self)
        require(self.scenes >= 1, "scenes", self.scenes, "must be at least 1")
        if self.start == "any" and (self.start_jitter_m or self.start_jitter_deg):
            raise ConfigError(
                "start: 'any' draws the whole start pose: leave start_jitter_m/start_jitter_deg at 0 "
                "(or use start 'mixed', whose default-start scenes are jittered)"
            )
        for name in ("start_jitter_m", "start_jitter_deg", "disturbance"):
            require(getattr(self, name) >= 0, name, getattr(self, name), "must be a finite number >= 0")
        require(2 <= self.spatial_routes <= 4, "spatial_routes", self.spatial_routes, "must be 2, 3 or 4")
        if self.task != "spatial" and self.spatial_routes != 2:
            raise ConfigError("spatial_routes: a spatial-task setting (a semantic scene has one trajectory per object)")
        try:
            f = fp.load_facility(self.facility)
            gen.layout(f)
        except (fp.FacilityError, ValueError) as e:
            raise ConfigError(f"facility: {e}") from None

    @property
    def floorplan(self) -> fp.Facility:
        return fp.load_facility(self.facility)

    def any_start(self, index: int) -> bool:
        """Whether scene ``index`` starts anywhere (``start`` "any", or "mixed" and an odd index)."""
        return starts_anywhere(self.start, index)

    @property
    def val_scenes(self) -> int:
        return int(round(self.scenes * VAL_FRACTION)) if self.scenes >= 4 else 0

    def split_of(self, index: int) -> str:
        return "val" if index >= self.scenes - self.val_scenes else "train"

    def to_meta(self) -> dict:
        return {
            "format": store.FORMAT,
            "task": self.task,
            "scenes": self.scenes,
            "seed": self.seed,
            "holdout_ood": self.holdout_ood,
            "val_scenes": self.val_scenes,
            "sim": self.sim.to_dict(),
            "horizon": HORIZON,
            "snippet_rule": SNIPPET_RULES[self.task].to_dict(),
            "start_jitter_m": self.start_jitter_m,
            "start_jitter_deg": self.start_jitter_deg,
            "disturbance": self.disturbance,
            "spatial_routes": self.spatial_routes,
            # written only when not the default, so that earlier datasets keep their bytes
            **({"start": self.start} if self.start != "default" else {}),
            **({"facility": self.facility} if self.facility != "paper" else {}),
        }


def scene_variety(cfg: DatagenConfig, index: int):
    """Scene ``index``'s start offset (dx, dy, dyaw) and turn-rate disturbance (None when off); its own
    random stream, so the scenes' objects and blockers are those of the same seed without variety."""
    rng = gen.rng_for(cfg.seed, index, stream=3)
    r = cfg.start_jitter_m * math.sqrt(rng.uniform())
    a = rng.uniform(-math.pi, math.pi)
    dyaw = math.radians(cfg.start_jitter_deg) * rng.uniform(-1.0, 1.0)
    eps = rng.standard_normal(DISTURBANCE_STEPS)
    offset = (r * math.cos(a), r * math.sin(a), dyaw)
    if cfg.disturbance <= 0:
        return offset, None
    rho = DISTURBANCE_CORRELATION
    d = np.empty(DISTURBANCE_STEPS)
    d[0] = cfg.disturbance * eps[0]
    for t in range(1, DISTURBANCE_STEPS):  # stationary AR(1): every step has standard deviation `disturbance`
        d[t] = rho * d[t - 1] + math.sqrt(1 - rho * rho) * cfg.disturbance * eps[t]
    return offset, d


def _moved(start: Pose2D, offset) -> Pose2D:
    dx, dy, dyaw = offset
    if not any(offset):
        return start
    yaw = math.atan2(math.sin(start.yaw + dyaw), math.cos(start.yaw + dyaw))
    return Pose2D(round(start.x + dx, 4), round(start.y + dy, 4), round(yaw, 5))


def scene_scenarios(cfg: DatagenConfig, index: int, variety=None):
    """The scenarios of scene ``index`` and its counterfactual pairs (with the plans already made);
    ``variety`` is the scene's ``scene_variety`` when the caller has drawn it already."""
    offset, _ = variety if variety is not None else scene_variety(cfg, index)
    f = cfg.floorplan
    if cfg.task == "semantic":
        ood = "train" if cfg.holdout_ood else "all"
        scs = gen.sample_semantic(cfg.seed, index, ood=ood, facility=f)
        if cfg.any_start(index):
            rng = gen.rng_for(cfg.seed, index, stream=4)
            start = gen.any_start(rng, scs[0].obstacles(), _start_kind(cfg, index), facility=f)
            return (
                [sc.with_start(start) for sc in scs],
                [None] * len(scs),
                list(itertools.combinations(range(len(scs)), 2)),
            )
        scs = [sc.with_start(_moved(sc.start, offset)) for sc in scs]
        return scs, [None] * len(scs), list(itertools.combinations(range(len(scs)), 2))
    rng = gen.rng_for(cfg.seed, index, stream=2)
    start, goal, xs = gen.spatial_scene(rng, f)
    start = _moved(start, offset)
    lay = gen.layout(f)
    patterns = [p for p in lay.patterns if not (cfg.holdout_ood and p in lay.ood_patterns)]
    order = [patterns[int(i)] for i in rng.permutation(len(patterns))]
    name = f"{lay.prefix}spatial-s{cfg.seed}-{index:05d}"
    if cfg.any_start(index):
        return _any_start_spatial(cfg, index, goal, xs, order, name)
    scenarios, plans, routes = _distinct_routes(cfg, start, goal, xs, order, name)
    if len(scenarios) < 2:
        raise RuntimeError(f"spatial scene {index}: no blocking pattern changes the A* route {routes[0]}")
    return scenarios, plans, list(itertools.combinations(range(len(scenarios)), 2))


def _distinct_routes(cfg: DatagenConfig, start, goal, xs, order, name: str):
    """The first pattern of ``order``, then each next one whose A* route is new, up to ``spatial_routes``."""
    scenarios, plans, routes = [], [], []
    f = cfg.floorplan
    for pattern in order:
        sc = gen.spatial_scenario(start, goal, pattern, xs, f"{name}-{gen.pattern_name(pattern)}", cfg.seed, f)
        pl = plan(sc)
        route = route_aisles(pl.path, f)
        if route not in routes:
            scenarios.append(sc)
            plans.append(pl)
            routes.append(route)
            if len(scenarios) == cfg.spatial_routes:
                break
    return scenarios, plans, routes


def starts_anywhere(start: str, index: int) -> bool:
    """Whether scene ``index`` of a dataset generated with ``start`` starts anywhere (also read by the
    recovery miner from a dataset's recorded ``start``)."""
    return start == "any" or (start == "mixed" and index % 2 == 1)


def _start_kind(cfg: DatagenConfig, index: int) -> str:
    """Half the any-start scenes start anywhere, a quarter beside a shelf end, a quarter beside a wall."""
    return ("free", "shelf_end", "free", "wall")[(index if cfg.start == "any" else index // 2) % 4]


def _any_start_spatial(cfg: DatagenConfig, index: int, goal, xs, order, name: str):
    """A spatial scene from a start anywhere: drawn clear of every aisle's blocker, and redrawn (same
    stream) until its blocking patterns give at least two A* routes, so the scene still has a pair."""
    rng = gen.rng_for(cfg.seed, index, stream=4)
    f = cfg.floorplan
    every = gen.every_blocker_obstacles(xs, f)
    for _ in range(100):
        start = gen.any_start(rng, every, _start_kind(cfg, index), facility=f)
        scenarios, plans, _ = _distinct_routes(cfg, start, goal, xs, order, name)
        if len(scenarios) >= 2:
            return scenarios, plans, list(itertools.combinations(range(len(scenarios)), 2))
    raise RuntimeError(f"spatial scene {index}: no start with two A* routes in 100 draws")


_WORLD = None


def _world(sim: SimConfig):
    global _WORLD
    if _WORLD is None or _WORLD.config != sim:
        from infravla.sim.world import Warehouse

        _WORLD = Warehouse(sim)
    return _WORLD


def generate_scene(cfg: DatagenConfig, index: int, root: Path) -> dict:
    """Generate and write scene ``index``; returns its summary."""
    variety = scene_variety(cfg, index)
    scenarios, plans, pairs = scene_scenarios(cfg, index, variety)
    world = _world(cfg.sim)
    _, disturbance = variety
    demos = [run_supervisor(sc, world, plan=pl, disturbance=disturbance) for sc, pl in zip(scenarios, plans)]
    masks, splits = snippet_masks([d.poses for d in demos], pairs, SNIPPET_RULES[cfg.task])
    store.write_scene(root, index, cfg.split_of(index), cfg.task, demos, pairs, splits, masks)
    return {
        "index": index,
        "trajectories": len(demos),
        "frames": sum(d.steps for d in demos),
        "failures": [d.scenario.name for d in demos if not d.success],
    }


def _worker_init():
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and cleans up


def _work(args):
    cfg, index, root = args
    return generate_scene(cfg, index, Path(root))


def scene_on_ray(args) -> tuple[dict, bytes]:
    """A Ray task: scene ``index`` generated in a folder of the worker's own and returned as the summary
    and the file's bytes (the driver writes it: nodes need no shared file system)."""
    cfg, index = args
    with tempfile.TemporaryDirectory(prefix="infravla-scene-") as tmp:
        r = generate_scene(cfg, index, Path(tmp))
        return {**r, "node": node_id()}, (Path(tmp) / store.SCENES / store.scene_filename(index)).read_bytes()


def _generate_on_ray(cfg: DatagenConfig, root: Path, todo: list[int], account) -> set[str]:
    """Every scene of ``todo`` as a Ray task; each written (atomically) as it arrives. Returns the nodes."""
    nodes = set()
    for _, (r, data) in map_tasks(scene_on_ray, [(cfg, i) for i in todo]):
        final = root / store.SCENES / store.scene_filename(r["index"])
        with atomic_path(final, tmp_dir=root / store.PARTIAL) as tmp:
            tmp.write_bytes(data)
        nodes.add(r.pop("node"))
        account(r)
    return nodes


def prepare(cfg: DatagenConfig, root: Path) -> list[int]:
    """Create or check the dataset folder; return the scene indices still to generate."""
    root.mkdir(parents=True, exist_ok=True)
    meta_path = root / store.META
    meta = cfg.to_meta()
    if meta_path.exists():
        try:
            old = store.read_meta(root)
        except store.DatasetError as e:
            raise store.DatasetError(f"{e}; delete the folder and generate again") from None
        old, now = {**_META_DEFAULTS, **old}, {**_META_DEFAULTS, **meta}
        diff = sorted(k for k in now if old.get(k) != now[k])
        if diff:
            shown = ", ".join(f"{k}: {old.get(k)!r} there, {now[k]!r} now" for k in diff)
            raise store.DatasetError(
                f"{root} holds a dataset made with other settings ({shown}); use another --out or delete it"
            )
    else:
        atomic_write_json(meta_path, meta)
    shutil.rmtree(root / store.PARTIAL, ignore_errors=True)  # leftovers of a killed run
    (root / store.SCENES).mkdir(exist_ok=True)
    done = {p.name for p in (root / store.SCENES).glob("scene_*.h5")}
    return [i for i in range(cfg.scenes) if store.scene_filename(i) not in done]


def generate(
    cfg: DatagenConfig, root: str | Path, workers: int = 1, progress: bool = True, ray: str | None = None
) -> dict:
    """Generate (or resume) a dataset; returns a summary of what this call generated. With ``ray`` (an
    address or "local", ``infravla.scale``) the scenes are Ray tasks instead of ``workers`` processes: the
    same files' content, whatever the number of nodes."""
    root = Path(root)
    todo = prepare(cfg, root)
    summary = {
        "generated_scenes": 0,
        "skipped_scenes": cfg.scenes - len(todo),
        "trajectories": 0,
        "frames": 0,
        "failures": [],
    }
    bar = tqdm(
        total=cfg.scenes, initial=cfg.scenes - len(todo), unit="scene", disable=not progress, desc=f"datagen {cfg.task}"
    )

    def account(r):
        summary["generated_scenes"] += 1
        summary["trajectories"] += r["trajectories"]
        summary["frames"] += r["frames"]
        summary["failures"] += r["failures"]
        bar.update(1)

    try:
        if ray is not None and todo:
            with ray_cluster(ray):
                summary["ray_nodes"] = len(_generate_on_ray(cfg, root, todo, account))
        elif workers <= 1:
            for i in todo:
                account(generate_scene(cfg, i, root))
        else:
            ctx = mp.get_context("spawn")  # a clean interpreter per worker: one pybullet client each
            with ctx.Pool(workers, initializer=_worker_init) as pool:
                try:
                    for r in pool.imap_unordered(_work, [(cfg, i, str(root)) for i in todo]):
                        account(r)
                except BaseException:
                    pool.terminate()
                    raise
    finally:
        bar.close()
        shutil.rmtree(root / store.PARTIAL, ignore_errors=True)
    return summary


def sample_scenario(
    task: str, seed: int, index: int = 0, target: str | None = None, facility: str = "paper"
) -> Scenario:
    """One scenario drawn like the training data (``infravla scenario sample`` and the workbench's
    "random scenario") in ``facility``: semantic, the scene's target ``target`` (or one chosen by the
    seed); spatial, the scene's first blocking pattern of its counterfactual group. Here, not in
    ``tasks``, because a spatial group is chosen by its A* routes."""
    if task == "semantic":
        scs = gen.sample_semantic(seed, index, facility=fp.load_facility(facility))
        if target is None:
            return scs[seed % len(scs)]
        found = next((s for s in scs if s.target == target), None)
        if found is None:
            raise ValueError(f"target {target!r} is not an object kind")
        return found
    if task == "spatial":
        return scene_scenarios(DatagenConfig("spatial", index + 1, seed=seed, facility=facility), index)[0][0]
    raise ValueError(f"unknown task {task!r}")


__all__ = ["DatagenConfig", "generate", "generate_scene", "scene_scenarios", "sample_scenario", "PAPER_SCENES"]
