"""Closed-loop evaluation over a list of scenarios (``infravla eval``), on this machine or as Ray tasks.

One rollout per scenario and pass; after the first pass each start moves by a seeded sub-millimetre
jitter (``jittered``), since closed loop is chaotic and the spread over passes is the evaluation's noise.

On one machine a single policy object drives every rollout in order. For the InfraVLA agent that means
its incremental caches carry over from one rollout to the next, which changes float rounding and so,
through the chaotic closed loop, some outcomes: the shipped tables were evaluated that way.
``independent=True`` gives each rollout a fresh policy state instead, so a rollout's record depends on
its scenario alone; Ray evaluation always runs so (its rollouts run anywhere, in any order), and its
records are identical to ``independent=True`` here, whatever the number of nodes.
"""

from __future__ import annotations

import sys
from pathlib import Path

from tqdm import tqdm

from infravla.eval.rollout import RolloutRecord, jittered, rollout
from infravla.policy.protocol import Described
from infravla.scale import run_tasks
from infravla.sim.config import SimConfig
from infravla.sim.env import WarehouseEnv
from infravla.tasks.scenario import Scenario


def fresh(policy: Described) -> Described:
    """``policy`` with a fresh state: an InfraVLA agent becomes a new agent around the same weights (its
    caches empty); any other policy is the same object, whose ``reset`` the rollout calls."""
    from infravla.policy.agent import InfraVLAAgent  # (loads torch only where an InfraVLA policy runs)

    if isinstance(policy.policy, InfraVLAAgent):
        return Described(InfraVLAAgent(policy.policy.model), policy.name, policy.meta)
    return policy


def evaluate(
    policy: Described,
    scenarios: list[Scenario],
    sim: SimConfig,
    *,
    max_steps: int,
    repeats: int = 1,
    step_limit_s: float | None = None,
    independent: bool = False,
    ray: str | None = None,
    progress: bool = True,
) -> list[RolloutRecord]:
    """The records of ``repeats`` passes over ``scenarios`` (module doc), in that order."""
    runs = [(r, jittered(sc, r)) for r in range(repeats) for sc in scenarios]
    if ray is not None:
        records = _evaluate_on_ray(policy, runs, sim, max_steps, step_limit_s, ray, progress)
    else:
        records = []
        env = WarehouseEnv(scenarios[0].task, sim, max_steps=max_steps)
        try:
            for _, sc in tqdm(runs, desc="eval", disable=not progress):
                records.append(rollout(env, sc, fresh(policy) if independent else policy, step_limit_s=step_limit_s))
        finally:
            env.close()
    if repeats > 1:
        for (r, _), rec in zip(runs, records):
            rec.extra["repeat"] = r
    return records


# --- Ray ---------------------------------------------------------------------------------------------

_worker: dict = {}  # per worker process: the loaded policies and simulators, reused by its later tasks


def driver_context() -> tuple[str, int | None]:
    """What a Ray task needs from the driver to compute as it would: its folder (``module:factory`` names
    import from it) and torch's thread count, if torch is loaded (the count changes float rounding in
    torch's kernels, and the closed loop amplifies it; Ray would give each task one thread)."""
    torch = sys.modules.get("torch")
    return str(Path.cwd()), (torch.get_num_threads() if torch is not None else None)


def worker_policy(name: str, context: tuple[str, int | None]) -> Described:
    """In a Ray worker: the policy named ``name``, loaded once per process, with the driver's context."""
    from infravla.policy import registry

    cwd, threads = context
    if cwd not in sys.path and Path(cwd).is_dir():
        sys.path.insert(0, cwd)
    if name not in _worker:
        _worker[name] = registry.load(name)
    torch = sys.modules.get("torch")
    if threads and torch is not None and torch.get_num_threads() != threads:
        torch.set_num_threads(threads)
    return _worker[name]


def worker_env(task: str, sim: dict, max_steps: int) -> WarehouseEnv:
    """In a Ray worker: one simulator per task and settings, reused by the process's later tasks."""
    key = (task, tuple(sorted(sim.items())), max_steps)
    if key not in _worker:
        _worker[key] = WarehouseEnv(task, SimConfig.from_dict(sim), max_steps=max_steps)
    return _worker[key]


def rollout_on_ray(args) -> RolloutRecord:
    """A Ray task: one rollout of the policy named ``name`` from a fresh state."""
    name, scenario_json, sim, max_steps, step_limit_s, context = args
    policy = worker_policy(name, context)
    sc = Scenario.from_json(scenario_json)
    return rollout(worker_env(sc.task, sim, max_steps), sc, fresh(policy), step_limit_s=step_limit_s)


def _evaluate_on_ray(policy: Described, runs, sim, max_steps, step_limit_s, address, progress) -> list[RolloutRecord]:
    context = driver_context()
    tasks = [(policy.name, sc.to_json(), sim.to_dict(), max_steps, step_limit_s, context) for _, sc in runs]
    return run_tasks(rollout_on_ray, tasks, address, "eval (ray)", progress)
