"""``infravla sweep``: a whole recipe (data, stage 1, recovery mining, stage 2, evaluation, probe) per
training seed, as Ray tasks.

A recipe is a JSON file (the shipped ones in ``infravla/configs/recipes/``): an ordered list of steps,
each an ``infravla`` command line with the placeholders ``{out}`` (the sweep's folder) and ``{seed}``
(the training seed), the CPUs it asks for, and whether it runs once for all seeds (the dataset) or once
per seed. A seed's steps run in order, the seeds side by side; each step is one Ray task that runs the
command in its worker with as many torch threads as CPUs it asked for, so a step computes the same
wherever it lands.

Resuming: a finished step leaves a marker in ``{out}/.sweep/``, and a rerun of the same sweep skips it.
A step interrupted by a killed driver or node runs again; the commands resume themselves (a dataset
from its written scenes, training from its last resume point), so a sweep killed at any point and run
again with the same command ends with the same files. The steps read and write ``{out}``, so on a
cluster of several machines ``--out`` must be a folder every node sees (a shared file system).

At the end ``{out}/results.json`` gathers every evaluation summary and probe verdict, keyed
``STEP_seedS``: ``python scripts/seed_summary.py OUT/results.json eval_seed0 eval_seed1 eval_seed2``
gives the mean and spread over the seeds.
"""

from __future__ import annotations

import contextlib
import io
import json
import string
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from infravla.errors import ConfigError, UserError
from infravla.files import atomic_write_json
from infravla.scale import map_tasks, ray_cluster

RECIPES = Path(__file__).resolve().parent / "configs" / "recipes"
PLACEHOLDERS = {"out", "seed"}


@dataclass(frozen=True)
class Step:
    name: str
    args: tuple[str, ...]  # the infravla command line, with {out} and {seed}
    cpus: int = 1
    per_seed: bool = True  # False: once for all seeds (it may not use {seed})
    exit_ok: tuple[int, ...] = (0,)  # probe exits 1 for a shortcut: a verdict, not a failure
    result: bool = False  # its --out JSON goes into results.json (evaluations, probes)


@dataclass(frozen=True)
class Recipe:
    about: str
    steps: tuple[Step, ...] = field(default=())

    @classmethod
    def load(cls, name: str) -> Recipe:
        """A shipped recipe's name or a JSON file; a ``ConfigError`` names the file and the field."""
        path = RECIPES / f"{name}.json" if (RECIPES / f"{name}.json").is_file() else Path(name)
        if not path.is_file():
            shipped = ", ".join(sorted(p.stem for p in RECIPES.glob("*.json")))
            raise ConfigError(f"recipe {name}: no such file or shipped recipe (shipped: {shipped})")
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
            raise ConfigError(f"{path}: not a JSON recipe: {e}") from None
        return cls.from_dict(doc, str(path))

    @classmethod
    def from_dict(cls, doc, where: str = "recipe") -> Recipe:
        if not isinstance(doc, dict) or not isinstance(doc.get("steps"), list) or not doc["steps"]:
            raise ConfigError(f"{where}: must be an object with a non-empty list of steps")
        steps, names = [], set()
        for i, s in enumerate(doc["steps"]):
            at = f"{where}: steps[{i}]"
            if not isinstance(s, dict) or not isinstance(s.get("name"), str) or not s["name"].isidentifier():
                raise ConfigError(f"{at}: needs a name (letters, digits, _)")
            if s["name"] in names:
                raise ConfigError(f"{at}: the name {s['name']!r} is used twice")
            names.add(s["name"])
            args = s.get("args")
            if not isinstance(args, list) or not args or not all(isinstance(a, str) for a in args):
                raise ConfigError(f"{at}.args: must be a non-empty list of strings (an infravla command line)")
            used = {f for a in args for _, f, _, _ in string.Formatter().parse(a) if f is not None}
            if used - PLACEHOLDERS:
                raise ConfigError(
                    f"{at}.args: unknown placeholder {sorted(used - PLACEHOLDERS)[0]!r} (use {{out}}, {{seed}})"
                )
            per_seed = s.get("per_seed", True)
            if not per_seed and "seed" in used:
                raise ConfigError(f"{at}: a step run once for all seeds cannot use {{seed}}")
            cpus = s.get("cpus", 1)
            if isinstance(cpus, bool) or not isinstance(cpus, int) or not 1 <= cpus <= 1024:
                raise ConfigError(f"{at}.cpus: must be an integer from 1 to 1024")
            exit_ok = tuple(s.get("exit_ok", [0]))
            steps.append(Step(s["name"], tuple(args), cpus, bool(per_seed), exit_ok, bool(s.get("result", False))))
        return cls(str(doc.get("about", "")), tuple(steps))


def _args(step: Step, out: Path, seed: int) -> list[str]:
    return [a.format(out=out, seed=seed) for a in step.args]


def _tag(step: Step, seed: int) -> str:
    """A step's name in the markers and in results.json: ``data``, ``eval_seed0``."""
    return f"{step.name}_seed{seed}" if step.per_seed else step.name


def _out_file(args: list[str]) -> str | None:
    return args[args.index("--out") + 1] if "--out" in args[:-1] else None


def run_step(task) -> int:
    """A Ray task: one step's command, in this worker, unless its marker says it finished before."""
    run, name, args, cpus, exit_ok, marker = task
    if Path(marker).is_file():
        return json.loads(Path(marker).read_text())["exit"]
    import torch  # (in the worker: the driver needs no torch to run a sweep)

    torch.set_num_threads(cpus)
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = run(list(args))
    if code not in exit_ok:
        said = (err.getvalue().strip().splitlines() or [""])[-1]
        raise UserError(f"sweep step {name}: infravla {' '.join(args)} exited {code}: {said}")
    atomic_write_json(Path(marker), {"exit": code, "args": args})
    return code


def sweep(
    recipe: Recipe,
    seeds: list[int],
    out: str | Path,
    run: Callable[[list[str]], int],
    ray: str | None = "local",
    progress: bool = True,
) -> dict:
    """Run ``recipe`` for every seed (module doc); returns the gathered results (also ``out/results.json``).
    ``run`` runs one ``infravla`` command line and returns its exit code: the CLI passes its own ``main``,
    so this module needs no import of the CLI that imports it."""
    out = Path(out).resolve()
    (out / ".sweep").mkdir(parents=True, exist_ok=True)
    shared = [s for s in recipe.steps if not s.per_seed]
    per_seed = [s for s in recipe.steps if s.per_seed]

    def task(step: Step, seed: int) -> tuple:
        tag = _tag(step, seed)
        return run, tag, _args(step, out, seed), step.cpus, step.exit_ok, str(out / ".sweep" / f"{tag}.done")

    bar = tqdm(total=len(shared) + len(per_seed) * len(seeds), desc="sweep", unit="step", disable=not progress)
    with ray_cluster(ray):
        # the shared steps first (every seed needs the dataset), then the k-th step of every seed side by
        # side, round by round (the seeds' steps cost alike, so little waiting is lost to the rounds)
        for step in shared:
            list(map_tasks(run_step, [task(step, 0)], num_cpus=step.cpus))
            bar.update(1)
        for step in per_seed:
            for _ in map_tasks(run_step, [task(step, seed) for seed in seeds], num_cpus=step.cpus):
                bar.update(1)
    bar.close()
    results: dict = {}
    for step in recipe.steps:
        if not step.result:
            continue
        for seed in seeds if step.per_seed else seeds[:1]:
            path = _out_file(_args(step, out, seed))
            if path and Path(path).is_file():
                doc = json.loads(Path(path).read_text())
                results[_tag(step, seed)] = {k: v for k, v in doc.items() if k != "records"}
    atomic_write_json(out / "results.json", results)
    return results


__all__ = ["Recipe", "Step", "sweep", "run_step"]
