"""The ``infravla`` command line. Exit codes: 0 ok, 2 bad input (with a message naming what is wrong).

Each command's options are a dataclass below, and the settings of the work itself are the package's own
config dataclasses embedded in it (``DatagenConfig`` with its ``SimConfig``, ``TrainConfig`` with its
``InfraVLAConfig``, ``RecoveryConfig``, ``AlignConfig``, ``BindingConfig``, the probes' ``Thresholds``).
tyro turns them into options: a field's docstring is its ``--help`` line, its default the option's
default, and a nested config is set with a dotted option (``--sim.cctv-size 96``, ``--policy.d-model 64``:
the one override grammar). The values are checked where the dataclasses are built (``__post_init__``), so
a bad one fails before any work. Every command takes ``--json`` (print the result as one JSON object),
names what it makes with ``--out`` and a picture with ``--png``.

tyro rather than draccus: tyro has positional arguments (``infravla demo FILE``), takes a default
instance (``infravla train --config X``: the file's values become the defaults the options override) and
reads the field docstrings; draccus has no positional arguments.

Every mistake a user can make raises an ``infravla.errors.UserError``; ``main`` prints it as one line,
``infravla: error: <message>``, and exits 2 (tyro's own parse errors are folded into the same line).
Commands check their arguments and output paths before any work starts. Any other exception is a bug
and keeps its traceback.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import io
import json
import os
import re
import sys
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal

import tyro

from infravla.errors import ConfigError, UserError, check_output_dir, check_writable_file, config_from_dict
from infravla.files import atomic_write

if TYPE_CHECKING:
    from infravla.data.datagen import DatagenConfig
    from infravla.data.recovery import RecoveryConfig
    from infravla.probes.run import Thresholds
    from infravla.train.align import AlignConfig
    from infravla.train.binding import BindingConfig
    from infravla.train.finetune import TrainConfig

# The config classes a command embeds, imported when that command runs (they load torch and pybullet):
# deliberately lazy, so that ``infravla --help`` and a bad option answer at once.
_LAZY = {
    "DatagenConfig": "infravla.data.datagen",
    "RecoveryConfig": "infravla.data.recovery",
    "Thresholds": "infravla.probes.run",
    "AlignConfig": "infravla.train.align",
    "BindingConfig": "infravla.train.binding",
    "TrainConfig": "infravla.train.finetune",
}

Task = Literal["semantic", "spatial"]
Flat = tyro.conf.arg(name="")  # an embedded config's fields are the command's own options (no prefix)


class CLIError(UserError):
    """A bad command-line argument."""


def _at_least(value: int, lo: int, option: str) -> None:
    if value < lo:
        raise CLIError(f"{option} {value}: must be at least {lo}")


# --- options every command shares ---------------------------------------------------------------
@dataclass(kw_only=True)
class _Json:
    json: bool = False
    """print the result as one JSON object"""


@dataclass(kw_only=True)
class _Quiet:
    quiet: bool = False
    """no progress bar"""


# --- the commands' options ------------------------------------------------------------------------
@dataclass(kw_only=True)
class ScenarioSample(_Json):
    """Print a sampled scenario as JSON (with or without --json)."""

    task: Task
    """which task's generator"""
    seed: int = 0
    """the scene stream's seed"""
    index: int = 0
    """the scene's index within the seed's stream"""
    target: str | None = None
    """semantic: which object to reach (None: chosen by the seed)"""


@dataclass(kw_only=True)
class ScenarioValidate(_Json):
    """Exit 0 if FILE is a valid, reachable scenario, else 2 with the reason."""

    file: tyro.conf.Positional[str]
    """a scenario JSON file (docs/scenario.md)"""


@dataclass(kw_only=True)
class ScenarioTestset(_Json):
    """Write a fixed test split's scenarios, one JSON file each."""

    task: Task
    """which task's split"""
    out: str
    """the folder to write the scenario files to"""
    split: str = "test"
    """test | ood | anystart (both tasks) | synonyms | synonyms-blind | phrasing | phrasing-blind (semantic)"""
    facility: str = "paper"
    """the split in this facility: a bundled one's name (infravla facility list) or a facility file"""


@dataclass(kw_only=True)
class FacilityValidate(_Json):
    """Exit 0 if FILE is a valid facility (and say which aisles each ceiling camera sees), else 2."""

    file: tyro.conf.Positional[str]
    """a facility JSON file or a bundled facility's name (docs/facility.md)"""


@dataclass(kw_only=True)
class FacilityRender(_Json):
    """Write a facility's plan and each ceiling camera's view of its empty hall as PNGs."""

    file: tyro.conf.Positional[str]
    """a facility JSON file or a bundled facility's name"""
    out: str
    """the folder to write the PNGs to"""


@dataclass(kw_only=True)
class FacilityList(_Json):
    """The bundled facilities, one line each."""


@dataclass(kw_only=True)
class Render(_Json):
    """Write the ceiling, on-board and plan views of a scenario as PNGs."""

    file: tyro.conf.Positional[str]
    """a scenario JSON file"""
    out: str
    """the folder to write the PNGs to"""


@dataclass(kw_only=True)
class Demo(_Json):
    """Run the A* supervisor on one scenario (exit 1 if it fails)."""

    file: tyro.conf.Positional[str]
    """a scenario JSON file"""
    png: str | None = None
    """also draw the plan view with the executed path to this PNG"""


@dataclass(kw_only=True)
class _Ray:
    ray: str | None = None
    """run the tasks on Ray (pip install 'infravla[ray]'): --ray alone starts one on this machine (on
    127.0.0.1 only), --ray HOST:PORT or --ray auto joins a running cluster (docs/scale.md)"""


@dataclass(kw_only=True)
class Datagen(_Json, _Quiet, _Ray):
    """Generate (or resume) a counterfactual demonstration dataset."""

    out: str
    """the dataset folder (a rerun with the same options resumes it)"""
    data: Annotated[DatagenConfig, Flat]
    workers: int = 2
    """worker processes"""

    def __post_init__(self):
        _at_least(self.workers, 1, "--workers")


@dataclass(kw_only=True)
class DatasetStats(_Json):
    """Counts, snippet share, supervisor success and content hash of a dataset."""

    dir: tyro.conf.Positional[str]
    """the dataset folder"""


@dataclass(kw_only=True)
class PretrainVision(_Json, _Quiet):
    """Align the vision encoder with the language encoder (a miniature SigLIP) and probe it."""

    out: str
    """the folder for the encoder and its probe report"""
    align: Annotated[AlignConfig, Flat]

    def __post_init__(self):
        for name in ("steps", "scenes", "probe_scenes"):
            _at_least(getattr(self.align, name), 1, f"--{name.replace('_', '-')}")


@dataclass(kw_only=True)
class BindingProbe(_Json, _Quiet):
    """Can the token backbone tell which ceiling view shows the named object?"""

    out: str
    """the folder for the probe's report"""
    vision: str | None = None
    """vision encoder safetensors (None: the shipped one)"""
    binding: Annotated[BindingConfig, Flat]


@dataclass(kw_only=True)
class Train(_Json, _Quiet):
    """Fine-tune a policy on a dataset (resumable from its last saved state).

    The options below override the fields of the config named by --config."""

    config: str
    """a training config JSON file or a shipped config name (infravla/configs); its values are the defaults"""
    out: str
    """the run folder (a rerun with the same folder resumes it)"""
    train: Annotated[TrainConfig, Flat]


@dataclass(kw_only=True)
class MineRecovery(_Json, _Quiet, _Ray):
    """Stage 2: mine recovery data from a stage-1 policy's rollouts (paper III-D)."""

    checkpoint: str
    """the stage-1 policy: a shipped name, a folder, package.module:factory or a plugin (docs/policies.md)"""
    data: str
    """the demonstration dataset whose snippets are mined"""
    out: str
    """the recovery dataset folder to write (replaced whole)"""
    recovery: Annotated[RecoveryConfig, Flat]


@dataclass(kw_only=True)
class Probe(_Json, _Quiet, _Ray):
    """Shortcut detection: exit 0 if the policy uses its cameras, 1 if not, 2 on error."""

    checkpoint: str
    """the policy: a shipped name, a folder, package.module:factory or a plugin (docs/policies.md)"""
    task: Task
    """the policy's task"""
    data: str | None = None
    """probe on this dataset instead of the task's probe set"""
    facility: str = "paper"
    """the probe set's facility: a bundled one's name or a facility file (docs/facility.md)"""
    out: str | None = None
    """write every score and the verdict to this JSON file"""
    png: str | None = None
    """draw the first probed frame's CCTV views with their attribution heat maps to this PNG"""
    closed_loop: int = 4
    """pairs also probed along closed-loop rollouts (0: none)"""
    pixel_frames: int = 0
    """frames also attributed over the ceiling pixels (IG if differentiable, else occlusion; 0: none)"""
    thresholds: Annotated[Thresholds, Flat]

    def __post_init__(self):
        _at_least(self.closed_loop, 0, "--closed-loop")
        _at_least(self.pixel_frames, 0, "--pixel-frames")


@dataclass(kw_only=True)
class Eval(_Json, _Quiet, _Ray):
    """Closed-loop evaluation of a checkpoint."""

    checkpoint: str
    """the policy: a shipped name, a folder, package.module:factory or a plugin (docs/policies.md)"""
    split: str = "test"
    """test | ood | anystart | synonyms | synonyms-blind | phrasing | phrasing-blind"""
    facility: str = "paper"
    """the split in this facility: a bundled one's name (infravla facility list) or a facility file"""
    task: Task | None = None
    """the split's task (None: the checkpoint's)"""
    scenarios: str | None = None
    """evaluate every scenario JSON file in this folder instead of a split"""
    out: str | None = None
    """write the metrics and one record per rollout to this JSON file"""
    max_steps: int = 300
    """decision steps (3 Hz) before a rollout is cut off"""
    # Closed loop is chaotic: the spread of SR over passes is the evaluation's noise.
    repeats: int = 1
    """passes over the scenarios; after the first, each start moves by a seeded <= 1 mm / 0.1 deg"""
    step_limit_s: float | None = None
    """stop with an error (exit 2) when the policy takes longer than this for one step (s; None: no limit)"""
    independent_rollouts: bool = False
    """each rollout from a fresh policy state, so its result does not depend on the rollouts before it
    (always so with --ray; off, one InfraVLA agent's caches carry over, as the shipped tables were run)"""
    cameras: list[str] | None = None
    """show the policy only these ceiling cameras, by name, in this order (e.g. a paper policy in large:
    --cameras NW NE SW SE); None: every camera of the facility"""

    def __post_init__(self):
        _at_least(self.max_steps, 1, "--max-steps")
        _at_least(self.repeats, 1, "--repeats")
        _check_limit(self.step_limit_s)


@dataclass(kw_only=True)
class Failures(_Json):
    """Where an evaluation fails: its rollouts by start and blocking pattern (spatial) or instruction
    (semantic), each failure given a kind."""

    report: tyro.conf.Positional[str]
    """a JSON file written by infravla eval --out"""
    png: str | None = None
    """spatial: also draw the success per start and pattern as a heat map to this PNG"""


@dataclass(kw_only=True)
class Rollout(_Json, _Quiet):
    """Roll a checkpoint out on one scenario and save it as a Rerun recording."""

    checkpoint: str
    """the policy: a shipped name (infravla checkpoints), a folder, package.module:factory or a plugin"""
    scenario: str
    """a scenario JSON file (docs/scenario.md)"""
    out: str = "recordings/run.rrd"
    """the .rrd to write (open it with: rerun FILE)"""
    latest: str | None = None
    """also copy the recording here"""
    max_steps: int = 150
    """decision steps (3 Hz) before the rollout is cut off"""
    attribution_every: int = 0
    """log attribution every N steps (0: never): integrated gradients over an InfraVLA checkpoint's tokens
    (about 1 s each), over the ceiling pixels of another differentiable policy, occlusion for a black box"""
    live: str | None = None
    """also stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy"""

    def __post_init__(self):
        _at_least(self.max_steps, 1, "--max-steps")
        _at_least(self.attribution_every, 0, "--attribution-every")


@dataclass(kw_only=True)
class Export(_Json):
    """Export an InfraVLA checkpoint as an ONNX file that any command takes as a policy (infravla[onnx])."""

    checkpoint: str
    """a shipped name or a checkpoint folder"""
    onnx: str
    """the .onnx file to write"""

    def __post_init__(self):
        if not self.onnx.endswith(".onnx"):
            raise CLIError(f"--onnx {self.onnx}: the file name must end in .onnx (that is how it is loaded)")


@dataclass(kw_only=True)
class Sweep(_Json, _Quiet, _Ray):
    """A whole recipe (data, stage 1, recovery, stage 2, evaluation, probe) per training seed, as Ray
    tasks; a rerun of the same command resumes (docs/scale.md)."""

    recipe: tyro.conf.Positional[str]
    """a shipped recipe's name (infravla/configs/recipes: spatial) or a recipe JSON file"""
    out: str
    """the sweep's folder: every step's output, its markers and results.json (on a cluster, a folder
    every node sees)"""
    seeds: tuple[int, ...] = (0, 1, 2)
    """the training seeds"""

    def __post_init__(self):
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise CLIError(f"--seeds {' '.join(map(str, self.seeds))}: give distinct seeds")


@dataclass(kw_only=True)
class Checkpoints(_Json):
    """List the checkpoints shipped with the package and the installed policy plugins."""


@dataclass(kw_only=True)
class Bench(_Json, _Ray):
    """Run a benchmark and print its figures."""

    name: tyro.conf.Positional[
        Literal["sim", "datagen", "visibility", "policy", "views", "probes", "workbench", "workbench-browser"]
    ]
    """which benchmark"""
    workers: int = 2
    """datagen: worker processes"""
    checkpoint: str | None = None
    """policy, probes, workbench: the policy to measure (a shipped name or folder, module:factory, a plugin,
    FILE.onnx); policy without it: fresh InfraVLA models with and without CCTV, side by side"""
    out: str | None = None
    """also write the figures with the machine, the date and the command as one JSON file (docs/results/bench/NAME.json
    is what docs/benchmarks.md is built from)"""


def _check_ray(address: str | None) -> None:
    """--ray: Ray installed and the cluster answering, said before any work."""
    if address is not None:
        from infravla.scale import check_address

        check_address(address)


def _check_limit(limit) -> None:
    if limit is not None and not (limit > 0 and limit < float("inf")):
        raise CLIError(f"--step-limit-s {limit}: must be a finite number of seconds > 0")


# --- shared pieces --------------------------------------------------------------------------------
def _emit(obj, as_json: bool, width: int = 24) -> None:
    """Print a result as one JSON object, or as aligned ``key: value`` lines for people."""
    if as_json:
        print(json.dumps(obj, indent=2))
    else:
        for k, v in obj.items():
            print(f"{k:>{width}}: {v}")


def _check_out_dir(path: str, option: str = "--out") -> None:
    try:
        check_output_dir(path, option)
    except UserError as e:
        raise CLIError(str(e)) from None


def _write_report(path: str, doc) -> None:
    """A finished report or none: written under a temporary name and renamed."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(out, json.dumps(doc) + "\n")


def _load_scenario(path: str):
    from infravla.supervisor.planner import check_reachable
    from infravla.tasks.scenario import Scenario, ScenarioError

    sc = Scenario.load(path)
    try:
        check_reachable(sc)
    except ScenarioError as e:
        raise e.in_file(path) from None
    return sc


def _same_task(meta: dict, task: str, what: str) -> None:
    if meta.get("task") and meta["task"] != task:
        raise CLIError(f"the checkpoint was trained on the {meta['task']} task; {what} is {task}")


# --- the commands ---------------------------------------------------------------------------------
def cmd_scenario_sample(a: ScenarioSample) -> int:
    from infravla.data.datagen import sample_scenario

    try:
        sc = sample_scenario(a.task, a.seed, a.index, a.target)
    except ValueError as e:
        raise CLIError(f"--target: {e}") from None
    print(sc.to_json())
    return 0


def cmd_scenario_validate(a: ScenarioValidate) -> int:
    sc = _load_scenario(a.file)
    if a.json:
        _emit({"file": a.file, "valid": True, "task": sc.task}, True)
    else:
        print(f"ok: {a.file} is a valid {sc.task} scenario")
    return 0


def cmd_scenario_testset(a: ScenarioTestset) -> int:
    from infravla.floorplan import load_facility
    from infravla.tasks import generators as gen

    facility = load_facility(a.facility)
    try:
        scs = gen.testset(a.task, a.split, facility)
    except ValueError as e:
        raise CLIError(f"--split: {e}") from None
    _check_out_dir(a.out)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    for sc in scs:
        atomic_write(out / f"{sc.name}.json", sc.to_json() + "\n")
    if a.json:
        _emit({"out": str(out), "task": a.task, "split": a.split, "scenarios": len(scs)}, True)
    else:
        print(f"wrote {len(scs)} {a.task} {a.split} scenarios to {out}")
    return 0


def cmd_facility_validate(a: FacilityValidate) -> int:
    from infravla.floorplan import load_facility

    f = load_facility(a.file)
    seen = f.aisles_in_view()
    blind = [a_ for a_ in f.aisles if not any(a_ in v for v in seen.values())]
    if a.json:
        _emit(
            {"file": a.file, "valid": True, "name": f.name, "aisles": list(f.aisles), "cameras": seen, "unseen": blind},
            True,
        )
        return 0
    print(f"ok: {a.file} is a valid facility: {f.name}, {len(f.aisles)} aisles, {len(f.cameras)} ceiling cameras")
    for cam, aisles in seen.items():
        print(f"  camera {cam} sees {', '.join(aisles) or 'no aisle'}")
    if blind:
        print(f"  warning: no camera sees aisle {', '.join(blind)}: a policy cannot read a blocker there")
    return 0


def cmd_facility_render(a: FacilityRender) -> int:
    from infravla.floorplan import load_facility
    from infravla.viz.plan import render_facility

    f = load_facility(a.file)
    _check_out_dir(a.out)
    paths = [str(p) for p in render_facility(f, a.out)]
    print(json.dumps({"out": a.out, "images": paths}, indent=2) if a.json else "\n".join(paths))
    return 0


def cmd_facility_list(a: FacilityList) -> int:
    from infravla.floorplan import bundled_facilities, load_facility

    rows = []
    for name in bundled_facilities():
        f = load_facility(name)
        rows.append(
            {"name": name, "hall_m": [f.hall_length, f.hall_width], "aisles": len(f.aisles), "cameras": len(f.cameras)}
        )
    if a.json:
        _emit(rows, True)
    else:
        for r in rows:
            print(
                f"{r['name']:<12} {r['hall_m'][0]:g} m x {r['hall_m'][1]:g} m, {r['aisles']} aisles, {r['cameras']} cameras"
            )
    return 0


def cmd_render(a: Render) -> int:
    from infravla.viz.plan import render_scenario

    _check_out_dir(a.out)
    sc = _load_scenario(a.file)
    paths = [str(p) for p in render_scenario(sc, a.out)]
    print(json.dumps({"out": a.out, "images": paths}, indent=2) if a.json else "\n".join(paths))
    return 0


def cmd_demo(a: Demo) -> int:
    from infravla.data.demos import run_supervisor

    if a.png:
        check_writable_file(a.png, "--png")
    sc = _load_scenario(a.file)
    world = None
    if a.png:
        from infravla.sim.world import Warehouse

        world = Warehouse()
    d = run_supervisor(sc, world)
    s = d.summary()
    if a.png:
        from infravla.viz.plan import plan_view, save_png

        save_png(a.png, plan_view(sc, astar_path=d.plan.path, executed=d.trace))
        s["png"] = a.png
    _emit(s, a.json)
    return 0 if d.success else 1


def cmd_datagen(a: Datagen) -> int:
    from infravla.data.datagen import generate

    _check_out_dir(a.out)
    _check_ray(a.ray)
    s = generate(a.data, a.out, workers=a.workers, progress=not a.quiet, ray=a.ray)
    if a.json:
        _emit(s, True)
    else:
        print(
            f"generated {s['generated_scenes']} scenes ({s['trajectories']} trajectories, "
            f"{s['frames']} frames); {s['skipped_scenes']} were already there"
        )
    if s["failures"]:
        print(f"warning: {len(s['failures'])} demonstrations failed: {s['failures'][:5]}", file=sys.stderr)
    return 0


def cmd_dataset_stats(a: DatasetStats) -> int:
    from infravla.data.store import Dataset

    _emit(Dataset(a.dir).stats(), a.json)
    return 0


def cmd_sweep(a: Sweep) -> int:
    # main by its module's name: under `python -m infravla.cli` this file runs as __main__, whose
    # functions Ray would pickle by value rather than import in the worker
    from infravla.cli import main as run
    from infravla.sweep import Recipe, sweep

    recipe = Recipe.load(a.recipe)
    _check_out_dir(a.out)
    _check_ray(a.ray)
    results = sweep(recipe, list(a.seeds), a.out, run, ray=a.ray or "local", progress=not a.quiet)
    _emit({"out": a.out, "results": str(Path(a.out) / "results.json"), "gathered": sorted(results)}, a.json)
    return 0


def cmd_bench(a: Bench) -> int:
    from infravla.bench import BENCHES, record
    from infravla.policy import registry

    if a.out:
        check_writable_file(a.out, "--out")
    kwargs, command = {}, f"infravla bench {a.name}"
    if a.name == "datagen":
        kwargs, command = {"workers": a.workers}, f"{command} --workers {a.workers}"
        if a.ray is not None:
            _check_ray(a.ray)
            kwargs["ray"], command = a.ray, f"{command} --ray" + ("" if a.ray == "local" else f" {a.ray}")
    elif a.ray is not None:
        raise CLIError(f"--ray: bench {a.name} has no Ray variant (bench datagen has)")
    if a.checkpoint is not None:
        if a.name not in ("policy", "probes", "workbench"):
            raise CLIError(f"--checkpoint: bench {a.name} measures no policy (policy, probes and workbench do)")
        registry.load(a.checkpoint)  # a policy that does not load is one line before the benchmark runs
        kwargs, command = {"checkpoint": a.checkpoint}, f"{command} --checkpoint {a.checkpoint}"
    figures = BENCHES[a.name](**kwargs)
    _emit(figures, a.json, width=36)
    if a.out:
        _write_report(a.out, record(a.name, command, figures))
    return 0


def cmd_pretrain_vision(a: PretrainVision) -> int:
    from infravla.train.align import run

    _check_out_dir(a.out)
    r = run(a.align, a.out, progress=not a.quiet)
    p = r["probe"]
    summary = {
        "out": a.out,
        "seconds": r["seconds"],
        "final_loss": r["final_loss"],
        **{f"{names}_{what}_accuracy": p[names][what]["accuracy"] for names in p for what in p[names]},
    }
    _emit(summary, a.json, width=40)
    return 0


def cmd_binding_probe(a: BindingProbe) -> int:
    from infravla.policy.vision import SHIPPED_VISION
    from infravla.train.binding import VARIANTS, run

    vision = Path(a.vision) if a.vision else SHIPPED_VISION
    if not vision.exists():
        raise CLIError(f"--vision {vision}: no such file")
    _check_out_dir(a.out)
    r = run(a.binding, a.out, vision, progress=not a.quiet)
    summary = {"out": a.out, "seconds": r["seconds"]}
    keys = ("test_accuracy", "synonym1_accuracy", "synonym2_accuracy", "first_step_above_90pct")
    for name in VARIANTS:
        for key in (*keys, "similarity_readout_accuracy"):
            summary[f"{name}.{key}"] = r[name][key]
    _emit(summary, a.json, width=56)
    return 0


def cmd_train(a: Train) -> int:
    from infravla.data.store import read_meta
    from infravla.train.finetune import train

    cfg = a.train
    for data in [cfg.data] + ([cfg.recovery] if isinstance(cfg.recovery, str) else list(cfg.recovery or [])):
        read_meta(data)
    if cfg.init:
        from infravla.policy.checkpoint import resolve

        resolve(cfg.init)  # a missing initial checkpoint is named now, not after the data is opened
    _check_out_dir(a.out)
    r = train(cfg, a.out, progress=not a.quiet)
    _emit(r, a.json)
    return 0


def cmd_mine_recovery(a: MineRecovery) -> int:
    from infravla.data.recovery import mine
    from infravla.data.store import Dataset
    from infravla.policy import registry
    from infravla.sim.config import SimConfig
    from infravla.sim.env import WarehouseEnv

    _check_out_dir(a.out)
    if a.ray is not None and a.recovery.rng != "per-snippet":
        raise CLIError("--ray: mining on Ray needs --rng per-snippet (each snippet its own generator)")
    _check_ray(a.ray)
    policy = registry.load(a.checkpoint)
    task = Dataset(a.data).task
    _same_task(policy.meta, task, f"{a.data}'s task")
    env = WarehouseEnv(task, SimConfig.for_policy(policy.policy.spec))
    try:
        r = mine(policy, a.data, a.out, a.recovery, env=env, progress=not a.quiet, ray=a.ray)
    except RuntimeError as e:
        raise CLIError(str(e)) from None
    finally:
        env.close()
    _emit(r, a.json)
    return 0


def cmd_probe(a: Probe) -> int:
    from infravla.probes.run import USES_CAMERAS, run_probes

    if a.out:
        check_writable_file(a.out, "--out")
    if a.png:
        check_writable_file(a.png, "--png")
    _check_ray(a.ray)
    from infravla.floorplan import load_facility

    facility = load_facility(a.facility)  # a bad name or file: one line, before the probe set is generated
    r = run_probes(
        a.checkpoint,
        a.task,
        data=a.data,
        facility=a.facility,
        thresholds=a.thresholds,
        closed_loop=a.closed_loop,
        pixel_frames=a.pixel_frames,
        progress=not a.quiet,
        ray=a.ray,
    )
    first = r["attribution"].pop("_first", None) if r["attribution"] else None
    if a.png and first is not None:
        from infravla.probes.attribution import plot_attribution

        att, cctv = first
        Path(a.png).parent.mkdir(parents=True, exist_ok=True)
        plot_attribution(cctv, att, a.png, facility=facility)  # heat maps with a colour bar, written atomically
    if first is not None and a.out:
        r["attribution"]["first_frame"] = first[0].to_dict()
    if a.out:
        _write_report(a.out, r)
    summary = {k: r[k] for k in ("checkpoint", "task", "verdict", "swap_score", "swap_score_lower_bound")}
    summary["ablation_other_scene_m"] = r["ablation"].get("other_scene")
    summary["closed_loop_swap_score"] = r["closed_loop_swap_score"]
    if r["attribution"]:
        summary["attribution_cctv_share"] = r["attribution"]["cctv_share"]
    if r["pixel_attribution"]:
        summary["pixel_attribution_view_shares"] = r["pixel_attribution"]["view_shares"]
        if "top_view_agreement" in r["pixel_attribution"]:
            summary["pixel_token_top_view_agreement"] = r["pixel_attribution"]["top_view_agreement"]
    summary["seconds"] = r["seconds"]["total"]
    _emit(summary, a.json)
    return 0 if r["verdict"] == USES_CAMERAS else 1


def _scenario_files(folder: str) -> list:
    from infravla.tasks.scenario import Scenario

    if not Path(folder).is_dir():
        raise CLIError(f"--scenarios {folder}: not a folder of scenario JSON files")
    files = sorted(Path(folder).glob("*.json"))
    if not files:
        raise CLIError(f"--scenarios {folder}: no scenario JSON files there")
    return [Scenario.load(f) for f in files]  # a ScenarioError names the bad file


def cmd_eval(a: Eval) -> int:
    from infravla.eval.rollout import repeated_metrics
    from infravla.policy import registry
    from infravla.tasks import generators as gen

    _check_ray(a.ray)
    if a.out:
        check_writable_file(a.out, "--out")
    from infravla.floorplan import load_facility

    facility = load_facility(a.facility)
    scenarios = _scenario_files(a.scenarios) if a.scenarios else None
    policy = registry.load(a.checkpoint)
    meta = policy.meta
    if scenarios is None:
        task = a.task or meta.get("task")
        if task is None:
            raise CLIError("--task is needed: the policy does not say which task it is for")
        try:
            scenarios = gen.testset(task, a.split, facility)
        except ValueError as e:
            raise CLIError(f"--split: {e}") from None
    if a.cameras is not None and a.ray is not None:
        raise CLIError("--cameras: not with --ray (the Ray workers load the policy by its name alone)")
    spec = policy.policy.spec
    for f in {s.floorplan for s in scenarios}:
        if a.cameras is not None:
            missing = [n for n in a.cameras if n not in f.camera_names]
            if missing:
                raise CLIError(
                    f"--cameras: {', '.join(missing)} not in facility {f.name} ({', '.join(f.camera_names)})"
                )
        elif spec.reads_cctv and spec.cameras is not None and spec.cameras != len(f.cameras):
            raise CLIError(
                f"{a.checkpoint} reads {spec.cameras} ceiling views; facility {f.name} has {len(f.cameras)} cameras "
                "(--cameras picks which it is shown)"
            )
    if a.cameras is not None:
        from infravla.policy.adapters import CameraSelection
        from infravla.policy.protocol import Described

        policy = Described(CameraSelection(policy.policy, a.cameras), policy.name, policy.meta)
    tasks = {s.task for s in scenarios}
    if len(tasks) != 1:
        raise CLIError(f"the scenarios mix tasks: {sorted(tasks)}")
    _same_task(meta, next(iter(tasks)), "the scenarios' task")
    from infravla.eval.evaluate import evaluate  # (imports pybullet, which prints a line: after the checks)
    from infravla.sim.config import SimConfig

    independent = a.independent_rollouts or a.ray is not None  # Ray's rollouts are always independent
    records = evaluate(
        policy,
        scenarios,
        SimConfig.for_policy(policy.policy.spec),
        max_steps=a.max_steps,
        repeats=a.repeats,
        step_limit_s=a.step_limit_s,
        independent=independent,
        ray=a.ray,
        progress=not a.quiet,
    )
    result = {**repeated_metrics(records, a.repeats), "checkpoint": str(a.checkpoint)}
    if independent:
        result["independent_rollouts"] = True
    if a.out:
        _write_report(a.out, {**result, "records": [r.to_dict() for r in records]})
    _emit(result, a.json)
    return 0


def cmd_failures(a: Failures) -> int:
    from infravla.eval.report import failure_report, format_report, load_records, plot_report

    if a.png:
        check_writable_file(a.png, "--png")
    rep = failure_report(load_records(a.report))
    if a.png:
        plot_report(rep, a.png)
    print(json.dumps(rep, indent=2) if a.json else format_report(rep))
    return 0


def cmd_rollout(a: Rollout) -> int:
    from tqdm import tqdm

    from infravla.policy import registry
    from infravla.viz.recording import check_live_uri, outcome, record_rollout, verify_recording

    if a.live:
        check_live_uri(a.live, "--live")
    check_writable_file(a.out, "--out")
    if a.latest:
        check_writable_file(a.latest, "--latest")
    sc = _load_scenario(a.scenario)
    policy = registry.load(a.checkpoint)
    _same_task(policy.meta, sc.task, f"{a.scenario}'s task")
    name = Path(a.checkpoint).name if ":" not in a.checkpoint else a.checkpoint
    bar = tqdm(total=a.max_steps, desc=f"rollout {name}", unit="step", disable=a.quiet)

    def step(s):
        bar.n = s.t
        bar.refresh()

    try:
        rec, saved, _ = record_rollout(
            policy,
            sc,
            save=Path(a.out),
            live_uri=a.live,
            latest=Path(a.latest) if a.latest else None,
            max_steps=a.max_steps,
            attribution_every=a.attribution_every,
            on_step=step,
            title=f"{name} on {sc.name or sc.task}",
        )
    finally:
        bar.close()
    verify_recording(saved.path)
    result = {
        **outcome(rec),
        "recording": str(saved.path),
        **({"latest": str(saved.latest)} if saved.latest and saved.latest != saved.path else {}),
    }
    _emit(result, a.json)
    if not a.json:
        print(f"open it with: rerun {saved.path}")
    return 0


def cmd_export(a: Export) -> int:
    from infravla.policy.checkpoint import load_policy
    from infravla.policy.onnx import OnnxPolicy, export_onnx

    check_writable_file(a.onnx, "--onnx")
    model, meta = load_policy(a.checkpoint)
    path = export_onnx(model, a.onnx, meta.get("task"))
    spec = OnnxPolicy(path).spec  # it loads back, as a policy
    _emit({"onnx": str(path), "bytes": path.stat().st_size, "task": meta.get("task"), "horizon": spec.horizon}, a.json)
    return 0


def cmd_checkpoints(a: Checkpoints) -> int:
    from infravla.policy import registry
    from infravla.policy.checkpoint import SHIPPED, shipped_policies

    rows = [{"name": r["name"], "kind": "policy", "task": r["task"], "about": r["about"]} for r in shipped_policies()]
    for d in sorted(p for p in SHIPPED.iterdir() if p.is_dir()):
        if not (d / "config.json").exists() and (d / "vision.json").exists():
            rep = json.loads((d / "vision.json").read_text())
            acc = rep["probe"]["canonical"]["pooled_cctv_tokens"]["accuracy"]
            stem = rep["config"]["vision"].get("stem", "conv")
            about = (
                f"miniature SigLIP (infravla pretrain vision), {stem} stem; "
                f"names held-out pooled CCTV tokens {100 * acc:.1f} %"
            )
            rows.append({"name": d.name, "kind": "vision encoder", "task": None, "about": about})
    for name, value in registry.plugin_names().items():  # other packages' policies (entry points)
        rows.append({"name": name, "kind": "plugin", "task": None, "about": f"entry point {value}"})
    rows.sort(key=lambda r: r["name"])
    if a.json:
        print(json.dumps(rows, indent=2))
    else:
        w = max((len(r["name"]) for r in rows), default=0)
        for r in rows:
            print(f"{r['name']:<{w}} {r['kind']:<15} {r['task'] or '-':<9} {r['about']}")
        if not any(r["kind"] == "policy" for r in rows):
            print("(no policy checkpoints are shipped yet)")
    return 0


COMMANDS = {
    "scenario sample": (ScenarioSample, cmd_scenario_sample),
    "scenario validate": (ScenarioValidate, cmd_scenario_validate),
    "scenario testset": (ScenarioTestset, cmd_scenario_testset),
    "facility validate": (FacilityValidate, cmd_facility_validate),
    "facility render": (FacilityRender, cmd_facility_render),
    "facility list": (FacilityList, cmd_facility_list),
    "render": (Render, cmd_render),
    "demo": (Demo, cmd_demo),
    "datagen": (Datagen, cmd_datagen),
    "dataset stats": (DatasetStats, cmd_dataset_stats),
    "pretrain vision": (PretrainVision, cmd_pretrain_vision),
    "pretrain binding-probe": (BindingProbe, cmd_binding_probe),
    "train": (Train, cmd_train),
    "mine-recovery": (MineRecovery, cmd_mine_recovery),
    "probe": (Probe, cmd_probe),
    "eval": (Eval, cmd_eval),
    "failures": (Failures, cmd_failures),
    "rollout": (Rollout, cmd_rollout),
    "checkpoints": (Checkpoints, cmd_checkpoints),
    "export": (Export, cmd_export),
    "bench": (Bench, cmd_bench),
    "sweep": (Sweep, cmd_sweep),
}


# --- parsing --------------------------------------------------------------------------------------
def _summary(cls) -> str:
    return " ".join((cls.__doc__ or "").split("\n\n")[0].split())


def usage(group: str | None = None) -> str:
    """The commands (or a group's, e.g. ``infravla scenario --help``), one line each."""
    names = [n for n in COMMANDS if group is None or n.split()[0] == group]
    w = max(map(len, names))
    head = f"infravla {group} SUBCOMMAND" if group else "infravla COMMAND"
    lines = [f"usage: {head} [OPTIONS]   (add --help after a command for its options)", ""]
    lines += [f"  {name:<{w}}  {_summary(COMMANDS[name][0])}" for name in names]
    return "\n".join(lines)


def _groups() -> set[str]:
    """The commands that have subcommands (``scenario``, ``dataset``)."""
    return {c.split()[0] for c in COMMANDS if " " in c}


def _find_command(argv: list[str]) -> tuple[str, list[str]]:
    for n in (2, 1):
        name = " ".join(argv[:n])
        if name in COMMANDS:
            return name, argv[n:]
    if argv and argv[0] in _groups():
        subs = [c.split()[1] for c in COMMANDS if c.split()[0] == argv[0]]
        given = f" {argv[1]!r}" if len(argv) > 1 else ""
        raise CLIError(f"infravla {argv[0]}:{given or ' a subcommand is needed'}: choose one of {', '.join(subs)}")
    given = argv[0] if argv else ""
    raise CLIError(f"unknown command {given!r}: choose one of {', '.join(sorted({c.split()[0] for c in COMMANDS}))}")


def _load_lazy_types(cls) -> None:
    """Import the config classes ``cls``'s fields name, so tyro can read the annotations."""
    for klass in cls.__mro__:
        for ann in getattr(klass, "__annotations__", {}).values():
            for name, module in _LAZY.items():
                if name in str(ann) and name not in globals():
                    globals()[name] = getattr(importlib.import_module(module), name)


def _tyro_message(text: str, cls) -> str:
    """tyro's parse error as one line: the message under its title, without the frame (drawn with box
    characters on a terminal, as plain rules otherwise) and the help text below the next rule."""
    title, lines = None, []
    for raw in text.splitlines():
        line = raw.strip().lstrip("╭╰│").rstrip("╮╯│").strip().strip("─").strip()
        if not line:
            continue
        if re.fullmatch(r"[─\-\s]+", line):  # a rule: after the message, what follows is help text
            if lines:
                break
            continue
        if title is None:
            title = line  # "Value error", "Unrecognized options", ...
        elif not line.startswith(("For full helptext", "usage:")):
            lines.append(line)
    msg = " ".join(lines) or title or ""
    m = re.match(r"^Error parsing (\S+): ", msg)
    if m:  # "Error parsing train.policy: n_heads: ..." -> "policy.n_heads: ..."
        where, msg = m.group(1), msg[m.end() :]
        prefix = _nested(cls).get(where)
        msg = _prefixed(prefix, msg) if prefix is not None else (f"{where}: {msg}" if where.startswith("--") else msg)
    return _as_option(msg) or "bad command-line arguments"


def _as_option(msg: str) -> str:
    """A config field's own message ("swap_min: ...", "sim.cctv_size: ...") named by the option that
    sets it (--swap-min, --sim.cctv-size)."""
    m = re.match(r"^([a-z_][a-z0-9_]*(?:\.[a-z_][a-z0-9_]*)*)(\[\d+\])?: ", msg)
    if not m:
        return msg
    return f"--{m.group(1).replace('_', '-')}{m.group(2) or ''}: {msg[m.end() :]}"


def _nested(cls, path: str = "", prefix: str = "", out: dict | None = None) -> dict:
    """Each config nested in ``cls``, by its dotted field path ("train.policy") and by its class: the
    dotted prefix of its options ("policy.": the embedded configs' own fields take no prefix)."""
    out = {} if out is None else out
    out.setdefault(cls, prefix)
    out.setdefault(path, prefix)
    hints = typing.get_type_hints(cls, include_extras=True)
    for f in dataclasses.fields(cls):
        tp, flat = hints[f.name], False
        if typing.get_origin(tp) is Annotated:
            tp, *extras = typing.get_args(tp)
            flat = any(getattr(x, "name", None) == "" for x in extras)
        if dataclasses.is_dataclass(tp):
            _nested(tp, f"{path}.{f.name}" if path else f.name, prefix if flat else f"{prefix}{f.name}.", out)
    return out


def _prefixed(prefix: str, msg: str) -> str:
    return msg if not prefix or msg.startswith(prefix) else prefix + msg


def _field_path(cls, e: UserError) -> str:
    """The message of ``e``, raised by a nested config's ``__post_init__``, with its field's dotted path."""
    owner, tb = None, e.__traceback__
    while tb is not None:  # the innermost __post_init__ of one of cls's configs raised it
        obj = tb.tb_frame.f_locals.get("self") if tb.tb_frame.f_code.co_name == "__post_init__" else None
        owner = type(obj) if dataclasses.is_dataclass(obj) else owner
        tb = tb.tb_next
    return _prefixed(_nested(cls).get(owner, ""), str(e))


def _bare_ray(args: list[str]) -> list[str]:
    """``--ray`` with no address (last, or before another option) means a Ray on this machine."""
    out = list(args)
    for i, a in enumerate(out):
        if a == "--ray" and (i + 1 == len(out) or out[i + 1].startswith("--")):
            out.insert(i + 1, "local")
            break
    return out


def parse(cls, args: list[str], prog: str, default=None):
    """``cls`` from the command line via tyro; a parse error or a rejected value becomes one CLIError."""
    _load_lazy_types(cls)
    args = _bare_ray(args)
    if any(a in ("-h", "--help") for a in args):
        return tyro.cli(cls, args=args, prog=prog, default=default)  # prints the help and exits 0
    err, columns = io.StringIO(), os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100000"  # so that tyro does not wrap the message inside its box
    try:
        with contextlib.redirect_stderr(err):
            return tyro.cli(cls, args=args, prog=prog, default=default)
    except SystemExit:
        raise CLIError(_tyro_message(err.getvalue(), cls)) from None
    except UserError as e:  # a nested config rejected its value: name the option
        raise CLIError(_as_option(_field_path(cls, e))) from None
    finally:
        if columns is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = columns


def _config_option(args: list[str]) -> str | None:
    for i, a in enumerate(args):
        if a == "--config" and i + 1 < len(args):
            return args[i + 1]
        if a.startswith("--config="):
            return a.split("=", 1)[1]
    return None


def _train_default(args: list[str]):
    """``infravla train``'s defaults: the fields of the config named by ``--config`` (with its "extends")."""
    from infravla.train.configs import config_path, resolve
    from infravla.train.finetune import TrainConfig

    name = _config_option(args)
    if name is None:
        if any(a in ("-h", "--help") for a in args):
            return None
        raise CLIError("--config is required: a training config JSON file or a shipped config name")
    try:
        path = config_path(name)
        cfg = config_from_dict(TrainConfig, resolve(path), str(path))
    except ConfigError as e:
        raise CLIError(f"--config {e}") from None
    return Train(config=name, out=tyro.MISSING, train=cfg)


def _one_line(e: BaseException) -> str:
    return " | ".join(line.strip() for line in str(e).splitlines() if line.strip()) or type(e).__name__


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if not argv or argv[0] in ("-h", "--help"):
            print(usage())
            return 0 if argv else 2
        if len(argv) == 2 and argv[1] in ("-h", "--help") and argv[0] in _groups():  # a group: its subcommands
            print(usage(argv[0]))
            return 0
        name, rest = _find_command(argv)
        cls, fn = COMMANDS[name]
        default = _train_default(rest) if cls is Train else None
        args = parse(cls, rest, f"infravla {name}", default)
        return fn(args)
    except UserError as e:  # a mistake in the input: one line, exit 2; anything else is a bug (traceback)
        print(f"infravla: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
