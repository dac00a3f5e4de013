"""Stage-2 recovery data, mined exactly as paper §III-D (HG-DAgger with a distance-to-path threshold).

For each counterfactual snippet of the training split (in a seeded order):

1. spawn the stage-1 policy at a pose drawn uniformly inside the snippet and roll it out closed
   loop; if it does not derail from there, roll it out from the trajectory's original start;
2. it derails at the first step ``t_off`` farther than ``d_r`` from the demonstrated trajectory;
   ``t_on`` is the last earlier step within ``eps_on`` of it;
3. the A* supervisor takes over at a step drawn uniformly in [t_on, t_off] and drives on; only its
   return segment, up to where it is back within ``eps_on`` of the demonstration, is kept, labelled
   with the supervisor's own next H poses;
4. stop after K recovery trajectories.

``route_errors_only`` (not the paper's rule, off by default) keeps only derailments whose rollout enters
an aisle the demonstration never uses: the wrong-route decisions. The paper's rule mines wherever the
policy derails, mostly small driving errors, so a decision the policy gets wrong in a few scene types
(a blocked aisle next to the start) gets a few of its K trajectories at best.

``around: any-start`` (not the paper's rule either) mines on the trajectories whose scene starts anywhere
(datagen ``--start any`` or ``mixed``), each rolled out from its own start over its whole length: stage 2
then learns to come back from the derailments an unfamiliar start causes (turning clear of a wall the
robot starts beside), not only from those inside a snippet.

The result is a dataset folder in the usual format (``kind: recovery`` in dataset.json), so the
trainer mixes it with the demonstrations at the Table I stage-2 shares.
"""

from __future__ import annotations

import dataclasses
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from tqdm import tqdm

from infravla import floorplan as fp
from infravla.data import store
from infravla.data.datagen import starts_anywhere
from infravla.data.demos import Demonstration, run_supervisor, waypoint_labels
from infravla.data.store import Dataset
from infravla.errors import check_types, require
from infravla.files import atomic_dir, atomic_write_json
from infravla.supervisor.planner import route_aisles
from infravla.tasks.scenario import Pose2D, Scenario, ScenarioError

RECOVERY_STREAM = 21  # rng_for stream of the per-snippet generators (other streams draw scenarios)


@dataclass
class RecoveryConfig:
    d_r: float = 0.5
    """Derailment distance (m): farther than this from the demonstration counts as derailed (paper)."""
    eps_on: float = 0.05
    """Back-on-path distance (m): within this of the demonstration counts as on it (paper)."""
    k: int = 48
    """Recovery trajectories to mine (Table I: semantic 48, spatial 6-48)."""
    seed: int = 0
    """Random seed (order of the snippets, spawn poses, take-over steps)."""
    max_extra_steps: int = 45
    """Decision steps a rollout may run past the snippet's end (steps)."""
    max_return_frames: int = 30
    """Cap on a return segment that never comes back within eps_on (frames)."""
    route_errors_only: bool = False
    """Keep only derailments into an aisle the demonstration does not use (not the paper's rule)."""
    around: Literal["snippets", "any-start"] = "snippets"
    """"snippets": spawn inside each counterfactual snippet, else at the trajectory's start (the paper);
    "any-start": only trajectories whose scene starts anywhere, each from its own start (not the paper's)"""
    rng: Literal["sequential", "per-snippet"] = "sequential"
    """"sequential": one generator for the whole run (the shipped recovery sets); "per-snippet": each
    snippet its own, so the set is the same mined locally or on Ray (--ray needs it)"""

    def __post_init__(self):
        check_types(self)
        require(self.d_r > 0, "d_r", self.d_r, "must be a distance > 0 m")
        require(0 < self.eps_on < self.d_r, "eps_on", self.eps_on, f"must lie in (0, d_r = {self.d_r}) m")
        for name in ("k", "max_extra_steps", "max_return_frames"):
            require(getattr(self, name) >= 1, name, getattr(self, name), "must be at least 1")


def path_distance(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Distance of each (x, y) point to the polyline ``path`` (M, 2)."""
    a, b = path[:-1], path[1:]
    ab = b - a
    L2 = np.maximum((ab**2).sum(-1), 1e-12)
    p = points[:, None, :]
    t = np.clip(((p - a) * ab).sum(-1) / L2, 0.0, 1.0)
    proj = a + t[..., None] * ab
    d = np.linalg.norm(p - proj, axis=-1)
    return d.min(1) if len(path) > 1 else np.linalg.norm(points - path[0], axis=-1)


def derailment(poses: np.ndarray, demo: np.ndarray, d_r: float, eps_on: float) -> tuple[int, int] | None:
    """(t_on, t_off) of a rollout against the demonstrated poses, or None if it never derails."""
    d = path_distance(poses[:, :2], demo[:, :2])
    off = np.flatnonzero(d > d_r)
    if len(off) == 0:
        return None
    t_off = int(off[0])
    on = np.flatnonzero(d[:t_off] <= eps_on)
    return (int(on[-1]) if len(on) else 0), t_off


def foreign_aisles(poses: np.ndarray, demo: np.ndarray, facility=None) -> list[str]:
    """The aisles (of ``facility``, the paper's by default) a rollout enters that the demonstration never
    passes through, in order."""
    f = facility or fp.PAPER
    used = set(route_aisles(demo[:, :2], f))
    return [a for a in route_aisles(poses[:, :2], f) if a not in used]


def return_segment(sup: Demonstration, demo: np.ndarray, eps_on: float, cap: int) -> Demonstration | None:
    """The supervisor's frames from take-over until back within eps_on of the demonstration (labels from
    its whole drive, so the last kept frames still look ahead)."""
    d = path_distance(sup.poses[:, :2], demo[:, :2])
    back = np.flatnonzero(d[1:] <= eps_on)
    n = min(int(back[0]) + 1 if len(back) else len(d), cap, sup.steps)
    if n < 1:
        return None
    labels = waypoint_labels(sup.poses)[:n]
    return dataclasses.replace(
        sup,
        poses=sup.poses[:n],
        commands=sup.commands[:n],
        onboard=sup.onboard[:n],
        cctv=sup.cctv[:n],
        labels=labels,
        info={**sup.info, "return_frames": n},
    )


def _candidate(policy, ds: Dataset, ti: int, cfg: RecoveryConfig, env, rng) -> tuple | None:
    """One snippet trajectory ``ti`` as a recovery candidate (steps 1-3 above): its return segment and
    stats, or None when the policy does not derail there (or no valid take-over pose exists)."""
    from infravla.eval.rollout import rollout

    g = ds.trajectory(int(ti))
    scenario = Scenario.from_json(g.attrs["scenario"])
    demo = g["pose"][()].astype(np.float64)
    if cfg.around == "any-start":  # the whole demonstration from its own start: no spawn pose is drawn
        spawns, end = (0,), len(demo) - 1
    else:
        inside = np.flatnonzero(g["snippet"][()])
        spawns, end = (int(rng.choice(inside)), 0), int(inside[-1])
    found = None
    for spawn in spawns:
        sc = scenario if spawn == 0 else _respawn(scenario, demo[spawn])
        if sc is None:
            continue
        steps = int(end - spawn + 1 + cfg.max_extra_steps)
        rec = rollout(env, sc, policy, max_steps=steps)
        der = derailment(rec.poses, demo, cfg.d_r, cfg.eps_on)
        if der is not None and cfg.route_errors_only and not foreign_aisles(rec.poses, demo, scenario.floorplan):
            der = None  # a driving error on the demonstration's own route
        if der is not None:
            found = (spawn, rec, der)
            break
    if found is None:
        return None
    spawn, rec, (t_on, t_off) = found
    t_take = int(rng.integers(t_on, t_off + 1))
    sc = _respawn(scenario, rec.poses[t_take])
    if sc is None:
        return None
    sup = run_supervisor(sc, env.world)
    seg = return_segment(sup, demo, cfg.eps_on, cfg.max_return_frames)
    if seg is None:
        return None
    stat = {"trajectory": int(ti), "spawn_step": spawn, "t_on": t_on, "t_off": t_off, "takeover": t_take}
    return seg, {**stat, "frames": seg.steps}


def _snippet_rng(cfg: RecoveryConfig, ti: int) -> np.random.Generator:
    """``rng: per-snippet``: trajectory ``ti``'s own generator, whatever was mined before it."""
    from infravla.tasks.generators import rng_for

    return rng_for(cfg.seed, int(ti), stream=RECOVERY_STREAM)


def _mine_into(tmp: Path, policy, ds: Dataset, snippets: list, cfg: RecoveryConfig, env, progress: bool, ray=None):
    """The mining loop (paper III-D): spawn in a snippet, roll out, detect the derailment, take over and
    record the supervisor's return segment, into the folder ``tmp``; (kept, tried, per-trajectory stats).

    ``rng: sequential`` draws every candidate from one generator, so each depends on those before it (the
    shipped recovery sets). ``per-snippet`` gives each its own and rolls each out from a fresh policy, so
    candidates are independent: the set is the same mined here or as Ray tasks (``ray``: the address)."""
    rng = np.random.default_rng(cfg.seed)
    order = [int(t) for t in rng.permutation(snippets)]
    bar = tqdm(total=cfg.k, desc="mine recovery", disable=not progress)
    if cfg.rng == "sequential":
        results = (_candidate(policy, ds, ti, cfg, env, rng) for ti in order)
    elif ray is None:
        results = (_candidate(_fresh(policy), ds, ti, cfg, env, _snippet_rng(cfg, ti)) for ti in order)
    else:
        results = _candidates_on_ray(policy, ds, order, cfg, env, ray)
    kept, tried, stats = 0, 0, []
    for found in results:  # (lazy: a candidate is computed only when the K found so far are not enough)
        tried += 1
        bar.set_postfix(tried=tried, refresh=False)
        if found is not None:
            seg, stat = found
            store.write_scene(tmp, kept, "train", ds.task, [seg], [], [], [np.zeros(seg.steps, bool)])
            stats.append(stat)
            kept += 1
            bar.update(1)
        if kept >= cfg.k:
            break
    bar.close()
    if kept == 0:
        what = " into an aisle its demonstration does not use" if cfg.route_errors_only else ""
        raise RuntimeError(f"the policy never derailed{what} on {tried} snippets: no recovery data to mine")
    return kept, tried, stats


def _fresh(policy):
    """A loaded InfraVLA policy with empty caches (as each Ray task starts), any other as it is."""
    from infravla.eval.evaluate import fresh
    from infravla.policy.protocol import Described

    return fresh(policy) if isinstance(policy, Described) else policy


def candidate_on_ray(args):
    """A Ray task: one recovery candidate (``rng: per-snippet``) from a fresh policy and its own stream."""
    from infravla.eval.evaluate import fresh, worker_env, worker_policy

    name, data, ti, cfg, sim, max_steps, context = args
    policy = fresh(worker_policy(name, context))
    ds = Dataset(data, split="train")
    cfg = RecoveryConfig(**cfg)
    return _candidate(policy, ds, ti, cfg, worker_env(ds.task, sim, max_steps), _snippet_rng(cfg, ti))


def _candidates_on_ray(policy, ds: Dataset, order: list[int], cfg: RecoveryConfig, env, address):
    """The candidates in ``order`` as Ray tasks, a window at a time (so a small K does not roll out every
    snippet), yielded in that order: what the local loop would compute, one after the other."""
    import ray

    from infravla.eval.evaluate import driver_context
    from infravla.scale import map_tasks, ray_cluster

    context = driver_context()
    sim = env.world.config.to_dict()
    with ray_cluster(address):
        window = max(2 * cfg.k, int(ray.cluster_resources().get("CPU", 1)))  # every CPU busy, K twice over
        for lo in range(0, len(order), window):
            chunk = order[lo : lo + window]
            tasks = [
                (policy.name, str(ds.root.resolve()), ti, asdict(cfg), sim, env.max_steps, context) for ti in chunk
            ]
            done, nxt = {}, 0
            for i, r in map_tasks(candidate_on_ray, tasks):
                done[i] = r
                while nxt in done:  # the candidates in order as soon as each one's predecessors are in
                    yield done.pop(nxt)
                    nxt += 1


def mine(
    policy, data: str | Path, out: str | Path, cfg: RecoveryConfig, env=None, progress: bool = True, ray=None
) -> dict:
    """Mine ``cfg.k`` recovery trajectories of ``policy`` (an ``infravla.Policy``; on Ray a loaded one,
    by its name) on ``data``'s snippets; ``ray``: a Ray address (``cfg.rng`` must be "per-snippet")."""
    if ray is not None and cfg.rng != "per-snippet":
        raise ValueError("rng: --ray mines with per-snippet generators (--rng per-snippet)")
    if ray is not None and not hasattr(policy, "name"):
        raise ValueError("on Ray the policy is loaded by its name: pass a loaded one (policy.registry.load)")
    from infravla.sim.env import WarehouseEnv

    ds = Dataset(data, split="train")
    snippets = candidates(ds, cfg)
    if not snippets:
        what = "scenes that start anywhere" if cfg.around == "any-start" else "counterfactual snippets"
        raise store.DatasetError(f"{data}: no {what} in the training split to mine recovery data from")
    out = Path(out)
    env = env or WarehouseEnv(ds.task, config=_sim_config(ds))
    # a recovery set is a pure function of (policy, data, config): rebuilt whole, replacing the old one only
    # when complete (a failure, a broken policy or Ctrl-C leaves the old set and no partial folder)
    with atomic_dir(out) as tmp:
        kept, tried, stats = _mine_into(tmp, policy, ds, snippets, cfg, env, progress, ray)
        meta = {
            "format": store.FORMAT,
            "task": ds.task,
            "kind": "recovery",
            "source": str(Path(data)),
            "recovery": asdict(cfg),
            "mined": kept,
            "snippets_tried": tried,
            "trajectories": stats,
            "sim": ds.meta.get("sim"),
        }
        if "facility" in ds.meta:  # as datagen writes it: only for a hall other than the paper's
            meta["facility"] = ds.meta["facility"]
        atomic_write_json(tmp / store.META, meta)
        (tmp / store.PARTIAL).mkdir(exist_ok=True)
        shutil.rmtree(tmp / store.PARTIAL)
    return {"out": str(out), "mined": kept, "snippets_tried": tried, "frames": int(sum(s["frames"] for s in stats))}


def candidates(ds: Dataset, cfg: RecoveryConfig) -> list[int]:
    """The training trajectories mining draws from: those with a snippet (``around: snippets``), or those
    whose scene datagen started anywhere (``around: any-start``, by the dataset's own start rule)."""
    if cfg.around == "snippets":
        return [i for i, t in enumerate(ds.trajectories) if t["snippet_frames"] > 0]
    start = ds.meta.get("start", "default")
    return [i for i, t in enumerate(ds.trajectories) if starts_anywhere(start, int(t["scene"]))]


def _respawn(scenario: Scenario, pose) -> Scenario | None:
    try:
        return scenario.with_start(Pose2D(*map(float, pose[:3])))
    except ScenarioError:  # e.g. the rollout ended touching a shelf: no valid pose to restart from
        return None


def _sim_config(ds: Dataset):
    from infravla.sim.config import SimConfig

    sim = ds.meta.get("sim")
    return SimConfig(**sim) if isinstance(sim, dict) else SimConfig()
