"""Does the policy read its ceiling cameras? The counterfactual swap probe and the CCTV ablation probe.

Swap (paper §IV-C, "copycat"): a counterfactual pair (A, B) starts from the same spawn point and
differs only in what the ceiling cameras can show (spatial: which aisles are blocked; semantic:
where the named object stands), so their routes split. At each step of A's snippet the policy gets
A's on-board image, pose, goal and instruction but B's CCTV views. A policy that uses the cameras
predicts B's way (the views decide); a copycat predicts A's (its own on-board view decides). The
per-step vote compares the predicted waypoints with both labels in A's robot frame; steps where
the two labels hardly differ carry no evidence and are skipped. The swap score is the share of
votes for the swapped views, over both directions of every pair, at the steps where A and B still
stand at the same pose (then the views are the only input that differs); the share after the
split, where the robot's own view already shows the way it took, is reported beside it.

Ablation: blank the CCTV views, shuffle them across cameras, or replace them with another scene's,
and report the mean change of the predicted waypoints (metres, over the horizon).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from infravla import floorplan as fp
from infravla.data.store import Dataset
from infravla.errors import UserError
from infravla.eval.evaluate import driver_context, fresh, worker_env, worker_policy
from infravla.eval.rollout import DECISION_MARGIN_M, rollout
from infravla.policy.protocol import Observation, check_action
from infravla.policy.registry import as_policy
from infravla.scale import run_tasks
from infravla.sim.config import SimConfig
from infravla.sim.env import WarehouseEnv, to_observation
from infravla.sim.world import Warehouse
from infravla.supervisor.planner import check_reachable, route_aisles
from infravla.supervisor.planner import plan as make_plan
from infravla.tasks.generators import blocker_x_range
from infravla.tasks.scenario import Scenario, ScenarioError

MIN_LABEL_GAP_M = 0.25  # mean (x, y) distance between the pair's labels below which a step is no evidence
SAME_POSE_M, SAME_YAW_RAD = 0.05, 0.05  # A and B still at the same pose: the views are the only difference


class ProbeError(UserError, RuntimeError):
    """Bad input to a probe (wrong task, no pairs, no snippet, no CCTV): the CLI exits 2."""


def dataset_sim(ds: Dataset) -> SimConfig:
    """The camera settings a dataset was rendered with (what its frames' ceiling views show)."""
    return SimConfig.from_dict(ds.meta["sim"]) if isinstance(ds.meta.get("sim"), dict) else SimConfig()


def frame_observation(frame: dict, scenario: Scenario, sim: SimConfig, cctv=None, step: int = 0) -> Observation:
    """A recorded frame as the ``Observation`` a policy saw there, optionally with other ceiling views."""
    goal = scenario.goal.as_array() if scenario.goal else np.zeros(3)
    obs = {"onboard": frame["onboard"], "cctv": frame["cctv"] if cctv is None else cctv, "pose": frame["pose"]}
    return to_observation({**obs, "goal": goal}, step, scenario, sim)


@dataclass
class Traj:
    """One recorded trajectory of a dataset, loaded whole (the probe set is small)."""

    scenario: Scenario
    poses: np.ndarray
    waypoints: np.ndarray
    snippet: np.ndarray
    onboard: np.ndarray
    cctv: np.ndarray
    sim: SimConfig

    @classmethod
    def load(cls, ds: Dataset, index: int) -> Traj:
        g = ds.trajectory(index)
        return cls(
            Scenario.from_json(g.attrs["scenario"]),
            g["pose"][()].astype(np.float64),
            g["waypoints"][()],
            g["snippet"][()].astype(bool),
            g["onboard"][()],
            g["cctv"][()],
            dataset_sim(ds),
        )

    def observation(self, t: int, cctv: np.ndarray | None = None) -> Observation:
        """Step ``t`` as the policy saw it, or with the ceiling views ``cctv`` in place of its own."""
        frame = {"onboard": self.onboard[t], "cctv": self.cctv[t], "pose": self.poses[t]}
        return frame_observation(frame, self.scenario, self.sim, cctv, t)


def reframe(labels: np.ndarray, from_pose: np.ndarray, to_pose: np.ndarray) -> np.ndarray:
    """(H, >=2) robot-frame (x, y) points of ``from_pose`` expressed in the frame of ``to_pose``."""
    c, s = math.cos(from_pose[2]), math.sin(from_pose[2])
    wx = from_pose[0] + c * labels[:, 0] - s * labels[:, 1]
    wy = from_pose[1] + s * labels[:, 0] + c * labels[:, 1]
    c2, s2 = math.cos(to_pose[2]), math.sin(to_pose[2])
    dx, dy = wx - to_pose[0], wy - to_pose[1]
    return np.stack([c2 * dx + s2 * dy, -s2 * dx + c2 * dy], 1)


def counterfactual_pairs(ds: Dataset, max_pairs: int | None = None, seed: int = 0) -> list[tuple[int, int]]:
    """Pairs of trajectories with the same spawn and goal whose scenes (what the cameras show) differ.

    Spatial: the dataset's own pairs (same start and goal, different blocking pattern). Semantic:
    the dataset's pairs differ in the instruction, not in the views, so a swap would change nothing;
    instead A is paired with a trajectory of another scene that is given the same instruction and
    whose named object stands in a different aisle (same spawn point, the views decide the route).
    """
    if ds.task == "spatial":
        pairs = list(ds.pairs)
    else:
        info = []
        for i, tr in enumerate(ds.trajectories):
            sc = ds.trajectory_scenario(i)
            o = sc.target_object()
            aisle = next((n for n, a in fp.AISLES.items() if a.contains(o.x, o.y)), None)
            info.append((tr["scene"], sc.target, aisle, tr["snippet_frames"] > 0))
        rng = np.random.default_rng(seed)
        pairs = []
        for i, (scene, target, aisle, has_snip) in enumerate(info):
            if not has_snip:
                continue
            others = [j for j, (s2, t2, a2, _) in enumerate(info) if s2 != scene and t2 == target and a2 != aisle]
            if others:
                pairs.append((i, int(rng.choice(others))))
    if not pairs:
        raise ProbeError(f"{ds.root}: no counterfactual pairs to probe (a dataset from infravla datagen has them)")
    if max_pairs is not None and len(pairs) > max_pairs:
        keep = np.random.default_rng(seed).choice(len(pairs), max_pairs, replace=False)
        pairs = [pairs[int(k)] for k in sorted(keep)]
    return pairs


def unwrap(policy) -> tuple:
    """(policy, name) of a policy, a ``Described`` one or an ``InfraVLAPolicy`` model."""
    d = as_policy(policy)
    return d.policy, d.name


def predict(policy, observations: list[Observation], scenario: Scenario | None = None) -> np.ndarray:
    """(B, H, 4) waypoints for ``observations``: the policy's ``act_batch`` where it has one, else ``act``
    on each in order after ``reset(scenario)``; every answer checked (shape, dtype, finite)."""
    policy, name = unwrap(policy)
    if hasattr(policy, "act_batch"):
        out = np.asarray(policy.act_batch(observations))
        return np.stack([check_action(a, policy.spec, name, o.step) for a, o in zip(out, observations)])
    policy.reset(scenario)
    return np.stack([check_action(policy.act(o), policy.spec, name, o.step) for o in observations])


def reads_cctv(policy) -> bool:
    return bool(unwrap(policy)[0].spec.reads_cctv)


def swap_steps(policy, own: Traj, other: Traj, with_predictions: bool = False) -> dict:
    """The swap on one direction of a pair: at each snippet step of ``own``, predict with ``own``'s on-board
    view, pose and goal but ``other``'s ceiling views, and vote for the label the prediction is closer to.

    Returns ``{"steps", "votes"}``; with ``with_predictions`` also, per step, the prediction with the
    swapped views, the prediction with ``own``'s views and both labels, all in ``own``'s robot frame
    (what the workbench draws).
    """
    steps = [int(t) for t in np.flatnonzero(own.snippet) if t < len(other.poses)]
    out = {"steps": steps, "votes": []}
    if not steps:
        return out
    pred = predict(policy, [own.observation(t, other.cctv[t]) for t in steps], own.scenario)
    labels_own = np.stack([own.waypoints[t][:, :2] for t in steps])
    labels_other = np.stack([reframe(other.waypoints[t], other.poses[t], own.poses[t]) for t in steps])
    if with_predictions:
        out["pred_swapped"] = pred
        out["pred_own"] = predict(policy, [own.observation(t) for t in steps], own.scenario)
        out["label_own"], out["label_other"] = labels_own, labels_other
    for k, t in enumerate(steps):
        la, lb = labels_own[k], labels_other[k]
        gap = float(np.linalg.norm(la - lb, axis=1).mean())
        if gap < MIN_LABEL_GAP_M:
            continue
        da = float(np.linalg.norm(pred[k, :, :2] - la, axis=1).mean())
        db = float(np.linalg.norm(pred[k, :, :2] - lb, axis=1).mean())
        dp = own.poses[t] - other.poses[t]
        same = bool(np.hypot(dp[0], dp[1]) <= SAME_POSE_M and abs(math.remainder(dp[2], 2 * math.pi)) <= SAME_YAW_RAD)
        out["votes"].append(
            {
                "t": t,
                "follows": "cctv" if db < da else "onboard",
                "before_split": same,
                "dist_own_m": round(da, 3),
                "dist_swapped_m": round(db, 3),
                "label_gap_m": round(gap, 3),
            }
        )
    return out


def swap_probe(policy, ds: Dataset, max_pairs: int | None = 48, seed: int = 0) -> dict:
    """Per-step votes, per-pair scores and the swap score (share of votes for the swapped views)."""
    if not reads_cctv(policy):
        return {
            "uses_cctv_input": False,
            "swap_score": None,
            "pairs": [],
            "steps": 0,
            "note": "the policy has no CCTV input: it cannot use the cameras",
        }
    pairs = counterfactual_pairs(ds, max_pairs, seed)
    cache: dict[int, Traj] = {}

    def traj(i):
        if i not in cache:
            cache[i] = Traj.load(ds, i)
        return cache[i]

    out_pairs, votes = [], []
    for a_i, b_i in pairs:
        pair_votes = [
            v
            for own, other in ((traj(a_i), traj(b_i)), (traj(b_i), traj(a_i)))
            for v in swap_steps(policy, own, other)["votes"]
        ]
        if pair_votes:
            score = sum(v["follows"] == "cctv" for v in pair_votes) / len(pair_votes)
            out_pairs.append(
                {
                    "a": int(a_i),
                    "b": int(b_i),
                    "a_name": traj(a_i).scenario.name,
                    "b_name": traj(b_i).scenario.name,
                    "score": round(score, 4),
                    "steps": pair_votes,
                }
            )
            votes += [(v["follows"] == "cctv", v["before_split"]) for v in pair_votes]
    if not votes:
        raise ProbeError(f"{ds.root}: no snippet step where the pair's routes differ: nothing to probe")
    before = [c for c, b in votes if b]
    after = [c for c, b in votes if not b]
    # The score counts the steps where A and B still stand at the same pose, so the ceiling views are
    # the only thing that differs; once the robot has turned, its own view shows the way it committed
    # to, and following it there is consistency, not necessarily copying (reported separately).
    score = before if before else after
    return {
        "uses_cctv_input": True,
        "swap_score": round(float(np.mean(score)), 4),
        "swap_score_after_split": round(float(np.mean(after)), 4) if after else None,
        "steps_before_split": len(before),
        "steps_after_split": len(after),
        "pairs": out_pairs,
        "steps": len(votes),
        "n_pairs": len(out_pairs),
    }


def _ablate(kind: str, cctv: np.ndarray, other: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    if kind == "blank":
        return np.zeros_like(cctv)
    if kind == "shuffle":  # every frame's views in a derangement of the camera order
        n = cctv.shape[1]
        perm = np.roll(np.arange(n), int(rng.integers(1, n))) if n > 1 else np.arange(n)
        return cctv[:, perm]
    if kind == "other_scene":
        return other
    raise ValueError(kind)


ABLATIONS = ("blank", "shuffle", "other_scene")


def ablation_probe(policy, ds: Dataset, max_frames: int = 96, seed: int = 0) -> dict:
    """Mean change (m, over the horizon) of the predicted waypoints under each CCTV ablation, on snippet frames."""
    if not reads_cctv(policy):
        return {"uses_cctv_input": False, **{k: None for k in ABLATIONS}}
    rng = np.random.default_rng(seed)
    snip = np.flatnonzero(ds.snippet)
    if len(snip) == 0:
        raise ProbeError(f"{ds.root}: no counterfactual snippet frames to probe")
    idx = np.sort(rng.choice(snip, min(max_frames, len(snip)), replace=False))
    frames = [ds[int(k)] for k in idx]
    scs = [Scenario.from_json(f["scenario"]) for f in frames]
    sim = dataset_sim(ds)
    cctv = np.stack([f["cctv"] for f in frames])

    def predicted(views: np.ndarray) -> np.ndarray:
        obs = [frame_observation(f, s, sim, v) for f, s, v in zip(frames, scs, views)]
        if hasattr(unwrap(policy)[0], "act_batch"):
            return predict(policy, obs)
        return np.concatenate([predict(policy, [o], s) for o, s in zip(obs, scs)])  # frames of many scenes

    # another scene's views: frames of a different scene file, drawn at random
    scene = ds.frame_scene[idx]
    other_idx = [
        int(rng.choice(np.flatnonzero(ds.frame_scene != s))) if (ds.frame_scene != s).any() else int(k)
        for s, k in zip(scene, idx)
    ]
    other = np.stack([ds[k]["cctv"] for k in other_idx])
    base = predicted(cctv)
    out = {"uses_cctv_input": True, "frames": len(idx)}
    for kind in ABLATIONS:
        pred = predicted(_ablate(kind, cctv, other, rng))
        out[kind] = round(float(np.linalg.norm(pred[..., :2] - base[..., :2], axis=-1).mean()), 4)
    return out


class SwappedViews:
    """A WarehouseEnv whose observations carry ``other``'s ceiling views, rendered with the robot where it
    is in the real scene: closed-loop driving of scenario A while the policy sees B's cameras."""

    def __init__(self, env, other: Scenario):

        if other.task != env.task:
            raise ProbeError(f"cannot swap in a {other.task} scenario's views into a {env.task} rollout")
        self.env, self.other = env, other
        self.world = Warehouse(env.config)
        self.world.load(other)

    def __getattr__(self, name):  # task, max_steps, config, ... come from the wrapped environment
        return getattr(self.env, name)

    @property
    def pose(self):
        return self.env.pose

    def _swap(self, obs: dict) -> dict:
        self.world.set_robot_pose(*self.env.pose)
        return {**obs, "cctv": self.world.render_cctv()}

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        return self._swap(obs), info

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        return self._swap(obs), r, term, trunc, info

    def close(self) -> None:  # the wrapped environment belongs to the caller
        self.world.close()


def swap_follows(a: Scenario, b: Scenario, rec) -> dict:
    """Whose way a rollout of A driven with B's views went: ``follows`` is "cctv" (B's A* route; semantic:
    the side of the hall where B's object stands), "onboard" (A's) or "neither"."""

    if a.task == "semantic":
        own, theirs = (fp.hall_quarter(s.target_object().x, s.target_object().y) for s in (a, b))
        taken = fp.hall_quarter(*map(float, rec.poses[-1][:2]), DECISION_MARGIN_M)
    else:
        own, theirs = route_aisles(make_plan(a).path), route_aisles(make_plan(b).path)
        taken = rec.aisles
    follows = "cctv" if taken == theirs else "onboard" if taken == own else "neither"
    return {"taken": taken, "own": own, "swapped": theirs, "follows": follows}


def closed_loop_swap(
    policy,
    pairs: list[tuple[Scenario, Scenario]],
    sim=None,
    max_steps: int = 150,
    progress: bool = False,
    ray: str | None = None,
) -> dict:
    """The swap probe along closed-loop rollouts: drive scenario A while the policy sees B's ceiling views
    (B's scene rendered with the robot where it is in A), and check whose A* route it takes.

    A vote for the cameras is a rollout that takes B's A* route (semantic: ends on the side of the hall
    where B's object stands); for A's, a vote for the on-board view. Rollouts that take neither count
    in neither. With ``ray`` (``infravla.scale``) each rollout is a Ray task from a fresh policy state.
    """
    policy = as_policy(policy)
    if not policy.policy.spec.reads_cctv:
        return {"uses_cctv_input": False, "closed_loop_swap_score": None, "rollouts": []}
    sim = sim or SimConfig.for_policy(policy.policy.spec)
    if ray is not None:
        records = _closed_loop_swap_on_ray(policy, pairs, sim, max_steps, progress, ray)
    else:
        env = WarehouseEnv(pairs[0][0].task, sim, max_steps=max_steps)
        records = []
        try:
            for a, b in tqdm(pairs, desc="closed-loop swap", disable=not progress):
                records.append(_swap_rollout(env, a, b, policy, max_steps))
        finally:
            env.close()
    decided = [r for r in records if r["follows"] != "neither"]
    score = sum(r["follows"] == "cctv" for r in decided) / len(decided) if decided else None
    return {
        "uses_cctv_input": True,
        "closed_loop_swap_score": None if score is None else round(score, 4),
        "decided": len(decided),
        "rollouts": records,
    }


def _swap_rollout(env, a: Scenario, b: Scenario, policy, max_steps: int) -> dict:
    swapped = SwappedViews(env, b)
    try:
        rec = rollout(swapped, a, policy, max_steps=max_steps)
    finally:
        swapped.close()
    return {"a": a.name, "b": b.name, **swap_follows(a, b, rec), "success_in_a": rec.success}


def swap_rollout_on_ray(args) -> dict:
    """A Ray task: one closed-loop swap rollout (A driven with B's views) from a fresh policy state."""
    name, a_json, b_json, sim, max_steps, context = args
    a, b = Scenario.from_json(a_json), Scenario.from_json(b_json)
    policy = fresh(worker_policy(name, context))
    return _swap_rollout(worker_env(a.task, sim, max_steps), a, b, policy, max_steps)


def _closed_loop_swap_on_ray(policy, pairs, sim, max_steps, progress, address) -> list[dict]:
    context = driver_context()
    tasks = [(policy.name, a.to_json(), b.to_json(), sim.to_dict(), max_steps, context) for a, b in pairs]
    return run_tasks(swap_rollout_on_ray, tasks, address, "closed-loop swap (ray)", progress)


def counterfactual_of(scenario: Scenario) -> Scenario:
    """A counterfactual partner of ``scenario``: same start, goal and instruction, different camera
    evidence, so the right route differs. Semantic: the named object trades places with an object in
    another quarter of the hall; spatial: each blocker moves to the other aisle of its row (an open
    scenario gets its first route's aisle blocked). Raises ProbeError when no valid partner exists."""

    doc = scenario.to_dict()
    candidates = []
    if scenario.task == "semantic":
        t = scenario.target_object()
        for o in scenario.objects:
            if o.kind != t.kind and fp.hall_quarter(o.x, o.y) != fp.hall_quarter(t.x, t.y):
                objs = [
                    {**p, "x": (o.x if p["kind"] == t.kind else t.x), "y": (o.y if p["kind"] == t.kind else t.y)}
                    if p["kind"] in (t.kind, o.kind)
                    else p
                    for p in doc["objects"]
                ]
                candidates.append({**doc, "objects": objs, "name": f"{scenario.name or 'scenario'}-cf-{o.kind}"})
    else:
        other = {"WN": "WS", "WS": "WN", "EN": "ES", "ES": "EN"}
        if scenario.blockers:
            moved = [{"aisle": other[b.aisle], "x": b.x} for b in scenario.blockers]
        else:
            first = route_aisles(make_plan(scenario).path)[:1]
            moved = [{"aisle": a, "x": float(np.mean(blocker_x_range(a)))} for a in first]
        candidates.append({**doc, "blockers": moved, "name": f"{scenario.name or 'scenario'}-cf"})
    for c in candidates:
        try:
            sc = Scenario.from_dict(c)
            check_reachable(sc)
            return sc
        except ScenarioError:
            continue
    raise ProbeError(f"no valid counterfactual of {scenario.name or 'this scenario'}: the trade or move is blocked")


def swap_along(policy, scenario: Scenario, other: Scenario, poses: np.ndarray, sim=None) -> dict:
    """The swap along a recorded trajectory: at each pose, the prediction with the scenario's own ceiling
    views and with ``other``'s (rendered with the robot at that pose), and how far apart they are (mean
    metres over the horizon). A camera reader's two predictions part where the views disagree."""

    if not reads_cctv(policy):
        raise ProbeError("the policy has no CCTV input: there is nothing to swap")
    sim = sim or SimConfig.for_policy(unwrap(policy)[0].spec)
    own_w, other_w = Warehouse(sim), Warehouse(sim)
    try:
        own_w.load(scenario)
        other_w.load(other)
        goal = scenario.goal.as_array().astype(np.float32) if scenario.goal else np.zeros(3, np.float32)
        frames_own, frames_other = [], []
        for x, y, yaw in np.asarray(poses, dtype=np.float64):
            own_w.set_robot_pose(x, y, yaw)
            other_w.set_robot_pose(x, y, yaw)
            obs = {
                "onboard": own_w.render_onboard(),
                "cctv": own_w.render_cctv(),
                "goal": goal,
                "pose": np.array([x, y, yaw], np.float32),
            }
            k = len(frames_own)
            frames_own.append(to_observation(obs, k, scenario, sim))
            frames_other.append(to_observation({**obs, "cctv": other_w.render_cctv()}, k, scenario, sim))
    finally:
        own_w.close()
        other_w.close()
    own = predict(policy, frames_own, scenario)
    swapped = predict(policy, frames_other, scenario)
    gap = np.linalg.norm(own[..., :2] - swapped[..., :2], axis=-1).mean(-1)
    return {"pred_own": own, "pred_swapped": swapped, "gap_m": gap}
