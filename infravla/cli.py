"""The ``infravla`` command line. Exit codes: 0 ok, 2 bad input (with a message naming what is wrong).

Every mistake a user can make raises an ``infravla.errors.UserError``; ``main`` prints it as one line,
``infravla: error: <message>``, and exits 2. Commands check their arguments and output paths before any
work starts. Any other exception is a bug and keeps its traceback.

Each command imports what it needs inside its function, deliberately: ``infravla --help`` and a bad
option answer at once instead of first loading torch, pybullet and the sentence encoder.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from infravla.errors import ConfigError, UserError, check_output_dir, check_writable_file
from infravla.files import atomic_write


class CLIError(UserError):
    """A bad command-line argument."""


def _at_least(value: int, lo: int, option: str) -> None:
    if value < lo:
        raise CLIError(f"{option} {value}: must be at least {lo}")


def _check_out_dir(path: str, option: str = "--out") -> None:
    try:
        check_output_dir(path, option)
    except UserError as e:
        raise CLIError(str(e)) from None


def _option_error(e: ConfigError) -> CLIError:
    """A config field's error as the command-line option that set it (swap_min -> --swap-min)."""
    field, sep, rest = str(e).partition(": ")
    return CLIError(f"--{field.replace('_', '-')}: {rest}" if sep else str(e))


def _emit(obj: dict, as_json: bool, width: int = 24) -> None:
    """Print a result as one JSON object, or as aligned ``key: value`` lines for people."""
    if as_json:
        print(json.dumps(obj, indent=2))
    else:
        for k, v in obj.items():
            print(f"{k:>{width}}: {v}")


def _load_scenario(path: str):
    from infravla.supervisor.planner import check_reachable
    from infravla.tasks.scenario import Scenario, ScenarioError

    sc = Scenario.load(path)
    try:
        check_reachable(sc)
    except ScenarioError as e:
        raise e.in_file(path) from None
    return sc


def cmd_scenario_sample(a) -> int:
    from infravla.data.datagen import sample_scenario

    try:
        sc = sample_scenario(a.task, a.seed, a.index, a.target)
    except ValueError as e:
        raise CLIError(f"--target: {e}") from None
    print(sc.to_json())
    return 0


def cmd_scenario_validate(a) -> int:
    sc = _load_scenario(a.file)
    print(f"ok: {a.file} is a valid {sc.task} scenario")
    return 0


def cmd_scenario_testset(a) -> int:
    from infravla.tasks import generators as gen

    try:
        scs = gen.testset(a.task, a.split)
    except ValueError as e:
        raise CLIError(str(e)) from None
    _check_out_dir(a.out)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    for sc in scs:
        (out / f"{sc.name}.json").write_text(sc.to_json() + "\n")
    print(f"wrote {len(scs)} {a.task} {a.split} scenarios to {out}")
    return 0


def cmd_render(a) -> int:
    from infravla.viz.plan import render_scenario

    _check_out_dir(a.out)
    sc = _load_scenario(a.file)
    for p in render_scenario(sc, a.out):
        print(p)
    return 0


def cmd_demo(a) -> int:
    from infravla.data.demos import run_supervisor

    if a.plot:
        check_writable_file(a.plot, "--plot")
    sc = _load_scenario(a.file)
    world = None
    if a.plot:
        from infravla.sim.world import Warehouse

        world = Warehouse()
    d = run_supervisor(sc, world)
    s = d.summary()
    if a.plot:
        from infravla.viz.plan import plan_view, save_png

        save_png(a.plot, plan_view(sc, astar_path=d.plan.path, executed=d.trace))
        s["plot"] = a.plot
    _emit(s, a.json)
    return 0 if d.success else 1


def cmd_datagen(a) -> int:
    from infravla.data.datagen import DatagenConfig, generate
    from infravla.sim.config import SimConfig

    overrides = {}
    for item in a.set or []:
        key, _, value = item.partition("=")
        if not key.startswith("sim.") or not value:
            raise CLIError(f"--set {item!r}: expected sim.FIELD=VALUE, e.g. sim.cctv_size=96")
        field = key[4:]
        if field not in SimConfig.__dataclass_fields__:
            raise CLIError(
                f"--set {item!r}: SimConfig has no field {field!r} "
                f"(fields: {', '.join(SimConfig.__dataclass_fields__)})"
            )
        typ = type(getattr(SimConfig(), field))
        try:
            overrides[field] = typ(value)
        except ValueError:
            raise CLIError(f"--set {item!r}: {value!r} is not a {typ.__name__}") from None
    _at_least(a.scenes, 1, "--scenes")
    _at_least(a.workers, 1, "--workers")
    try:
        sim = SimConfig(**overrides)
    except ConfigError as e:  # "sim.cctv_size: -5 must be ..."
        raise CLIError(f"--set {e}") from None
    _check_out_dir(a.out)
    try:
        cfg = DatagenConfig(
            a.task,
            a.scenes,
            a.seed,
            a.holdout_ood,
            sim,
            start_jitter_m=a.start_jitter_m,
            start_jitter_deg=a.start_jitter_deg,
            disturbance=a.disturbance,
            spatial_routes=a.spatial_routes,
            start=a.start,
        )
    except ValueError as e:
        raise CLIError(f"datagen: {e}") from None
    s = generate(cfg, a.out, workers=a.workers, progress=not a.quiet)
    print(
        json.dumps(s)
        if a.json
        else f"generated {s['generated_scenes']} scenes ({s['trajectories']} trajectories, "
        f"{s['frames']} frames); {s['skipped_scenes']} were already there"
    )
    if s["failures"]:
        print(f"warning: {len(s['failures'])} demonstrations failed: {s['failures'][:5]}", file=sys.stderr)
    return 0


def cmd_dataset_stats(a) -> int:
    from infravla.data.store import Dataset

    _emit(Dataset(a.dir).stats(), a.json)
    return 0


def cmd_bench(a) -> int:
    from infravla.bench import BENCHES

    if a.name not in BENCHES:
        raise CLIError(f"unknown benchmark {a.name!r} (known: {', '.join(BENCHES)})")
    kwargs = {"workers": a.workers} if a.name == "datagen" else {}
    _emit(BENCHES[a.name](**kwargs), a.json, width=36)
    return 0


def cmd_pretrain_vision(a) -> int:
    from infravla.train.align import AlignConfig, run

    if a.steps < 1 or a.scenes < 1 or a.probe_scenes < 1:
        raise CLIError("--steps, --scenes and --probe-scenes must be positive")
    _check_out_dir(a.out)
    r = run(
        AlignConfig(scenes=a.scenes, probe_scenes=a.probe_scenes, steps=a.steps, seed=a.seed),
        a.out,
        progress=not a.quiet,
    )
    p = r["probe"]
    summary = {
        "out": a.out,
        "seconds": r["seconds"],
        "final_loss": r["final_loss"],
        **{f"{names}_{what}_accuracy": p[names][what]["accuracy"] for names in p for what in p[names]},
    }
    _emit(summary, a.json, width=40)
    return 0


def cmd_binding_probe(a) -> int:
    from infravla.policy.vision import SHIPPED_VISION
    from infravla.train.binding import VARIANTS, BindingConfig, run

    vision = Path(a.vision) if a.vision else SHIPPED_VISION
    if not vision.exists():
        raise CLIError(f"--vision {vision}: no such file")
    _check_out_dir(a.out)
    r = run(
        BindingConfig(train_scenes=a.train_scenes, test_scenes=a.test_scenes, steps=a.steps, seed=a.seed),
        a.out,
        vision,
        progress=not a.quiet,
    )
    summary = {"out": a.out, "seconds": r["seconds"]}
    for name in VARIANTS:
        for key in (
            "test_accuracy",
            "synonym1_accuracy",
            "synonym2_accuracy",
            "first_step_above_90pct",
            "similarity_readout_accuracy",
        ):
            summary[f"{name}.{key}"] = r[name][key]
    _emit(summary, a.json, width=56)
    return 0


def _parse_value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def cmd_train(a) -> int:
    from infravla.data.store import read_meta
    from infravla.errors import config_from_dict
    from infravla.policy.configuration_infravla import InfraVLAConfig
    from infravla.train.configs import config_path, resolve
    from infravla.train.finetune import TrainConfig, train

    try:
        path = config_path(a.config)
        doc = resolve(path)  # with its "extends" chain applied
    except ConfigError as e:
        raise CLIError(f"--config {e}") from None
    for item in a.set or []:  # dotted overrides, e.g. --set steps=200 --set policy.d_model=64
        key, eq, value = item.partition("=")
        if not eq or not key or "" in key.split("."):
            raise CLIError(f"--set {item!r}: expected KEY=VALUE, e.g. steps=200 or policy.d_model=64")
        target = doc
        *parents, leaf = key.split(".")
        for i, k in enumerate(parents):
            target = target.setdefault(k, {})
            if not isinstance(target, dict):
                raise CLIError(f"--set {item!r}: {'.'.join(parents[: i + 1])} is not an object in {path}")
        target[leaf] = _parse_value(value)
    if a.seed is not None:
        doc["seed"] = a.seed
    cfg = config_from_dict(TrainConfig, doc, str(path))
    if not cfg.init:  # a fresh policy: its config is checked now, not after the data is opened
        config_from_dict(InfraVLAConfig, {**cfg.policy, "use_cctv": cfg.use_cctv}, f"{path}: policy")
    for data in [cfg.data] + ([cfg.recovery] if isinstance(cfg.recovery, str) else list(cfg.recovery or [])):
        read_meta(data)
    _check_out_dir(a.out)
    r = train(cfg, a.out, progress=not a.quiet)
    _emit(r, a.json)
    return 0


def cmd_mine_recovery(a) -> int:
    from infravla.data.recovery import RecoveryConfig, mine
    from infravla.data.store import Dataset
    from infravla.policy.checkpoint import load_policy
    from infravla.policy.inputs import PolicyRunner
    from infravla.sim.config import SimConfig

    _check_out_dir(a.out)
    model, meta = load_policy(a.checkpoint)
    task = Dataset(a.data).task
    if meta.get("task") and meta["task"] != task:
        raise CLIError(f"the checkpoint was trained on the {meta['task']} task; {a.data} is a {task} dataset")
    cfg = RecoveryConfig(d_r=a.d_r, eps_on=a.eps_on, k=a.k, seed=a.seed, route_errors_only=a.route_errors_only)
    from infravla.sim.env import WarehouseEnv

    env = WarehouseEnv(task, SimConfig.for_policy(model.cfg))
    try:
        r = mine(PolicyRunner(model), a.data, a.out, cfg, env=env, progress=not a.quiet)
    except RuntimeError as e:
        raise CLIError(str(e)) from None
    finally:
        env.close()
    _emit(r, a.json)
    return 0


def cmd_probe(a) -> int:
    from infravla.probes.run import USES_CAMERAS, Thresholds, run_probes

    try:
        th = Thresholds(swap_min=a.swap_min, ablation_min_m=a.ablation_min_m, confidence=a.confidence)
    except ConfigError as e:
        raise _option_error(e) from None
    _at_least(a.closed_loop, 0, "--closed-loop")
    if a.json_file:
        check_writable_file(a.json_file, "--json")
    if a.attribution_png:
        check_writable_file(a.attribution_png, "--attribution-png")
    r = run_probes(a.checkpoint, a.task, data=a.data, thresholds=th, closed_loop=a.closed_loop, progress=not a.quiet)
    first = r["attribution"].pop("_first", None) if r["attribution"] else None
    if a.attribution_png and first is not None:
        from infravla.probes.attribution import plot_attribution

        att, cctv = first
        Path(a.attribution_png).parent.mkdir(parents=True, exist_ok=True)
        plot_attribution(cctv, att, a.attribution_png)  # heat maps with a colour bar, written atomically
    if first is not None and a.json_file:
        r["attribution"]["first_frame"] = first[0].to_dict()
    if a.json_file:
        _write_atomic(Path(a.json_file), json.dumps(r, indent=2) + "\n")
    summary = {k: r[k] for k in ("checkpoint", "task", "verdict", "swap_score", "swap_score_lower_bound")}
    summary["ablation_other_scene_m"] = r["ablation"].get("other_scene")
    summary["closed_loop_swap_score"] = r["closed_loop_swap_score"]
    if r["attribution"]:
        summary["attribution_cctv_share"] = r["attribution"]["cctv_share"]
    summary["seconds"] = r["seconds"]["total"]
    _emit(summary, False)
    return 0 if r["verdict"] == USES_CAMERAS else 1


def cmd_eval(a) -> int:
    from infravla.eval.rollout import jittered, repeated_metrics, rollout
    from infravla.policy.checkpoint import load_policy
    from infravla.policy.inputs import PolicyRunner
    from infravla.tasks import generators as gen
    from infravla.tasks.scenario import Scenario

    _at_least(a.max_steps, 1, "--max-steps")
    _at_least(a.repeats, 1, "--repeats")
    if a.json_file:
        check_writable_file(a.json_file, "--json")
    if a.scenarios:
        if not Path(a.scenarios).is_dir():
            raise CLIError(f"--scenarios {a.scenarios}: not a folder of scenario JSON files")
        files = sorted(Path(a.scenarios).glob("*.json"))
        if not files:
            raise CLIError(f"--scenarios {a.scenarios}: no scenario JSON files there")
        scenarios = [Scenario.load(f) for f in files]  # a ScenarioError names the bad file
    model, meta = load_policy(a.checkpoint)
    if not a.scenarios:
        task = a.task or meta.get("task")
        if task is None:
            raise CLIError("--task is needed: the checkpoint does not record its task")
        try:
            scenarios = gen.testset(task, a.split)
        except ValueError as e:
            raise CLIError(str(e)) from None
    tasks = {s.task for s in scenarios}
    if meta.get("task") and tasks != {meta["task"]}:
        raise CLIError(
            f"the checkpoint was trained on the {meta['task']} task; these scenarios are {', '.join(sorted(tasks))}"
        )
    if len(tasks) != 1:
        raise CLIError(f"the scenarios mix tasks: {sorted(tasks)}")
    task = tasks.pop()
    cfg = model.cfg
    from infravla.sim.config import SimConfig
    from infravla.sim.env import WarehouseEnv  # (imports pybullet, which prints a line: after the checks)

    env = WarehouseEnv(task, SimConfig.for_policy(cfg), max_steps=a.max_steps)
    runner = PolicyRunner(model)
    from tqdm import tqdm

    runs = [(r, jittered(sc, r)) for r in range(a.repeats) for sc in scenarios]
    records = []
    for r, sc in tqdm(runs, desc="eval", disable=a.quiet):
        rec = rollout(env, sc, runner)
        if a.repeats > 1:
            rec.extra["repeat"] = r
        records.append(rec)
    env.close()
    result = {**repeated_metrics(records, a.repeats), "checkpoint": str(a.checkpoint)}
    if a.json_file:  # a finished report or none: never half of one
        _write_atomic(Path(a.json_file), json.dumps({**result, "records": [r.to_dict() for r in records]}) + "\n")
    _emit(result, False)
    return 0


def cmd_failures(a) -> int:
    from infravla.eval.report import failure_report, format_report, load_records, plot_report

    if a.png:
        check_writable_file(a.png, "--png")
    rep = failure_report(load_records(a.report))
    if a.png:
        plot_report(rep, a.png)
    print(json.dumps(rep, indent=2) if a.json else format_report(rep))
    return 0


def cmd_rollout(a) -> int:
    from tqdm import tqdm

    from infravla.policy.checkpoint import load_policy, resolve
    from infravla.viz.recording import check_live_uri, outcome, record_rollout, verify_recording

    _at_least(a.max_steps, 1, "--max-steps")
    _at_least(a.attribution_every, 0, "--attribution-every")
    if a.live:
        check_live_uri(a.live, "--live")
    check_writable_file(a.save, "--save")
    if a.latest:
        check_writable_file(a.latest, "--latest")
    sc = _load_scenario(a.scenario)
    model, meta = load_policy(a.checkpoint)
    if meta.get("task") and meta["task"] != sc.task:
        raise CLIError(f"the checkpoint was trained on the {meta['task']} task; {a.scenario} is a {sc.task} scenario")
    name = resolve(a.checkpoint).name
    save = Path(a.save)
    latest = Path(a.latest) if a.latest else None
    bar = tqdm(total=a.max_steps, desc=f"rollout {name}", unit="step", disable=a.quiet)

    def step(s):
        bar.n = s.t
        bar.refresh()

    try:
        rec, saved, _ = record_rollout(
            model,
            sc,
            save=save,
            live_uri=a.live,
            latest=latest,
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
    if a.json:
        print(json.dumps(result))
    else:
        _emit(result, False)
        print(f"open it with: rerun {saved.path}")
    return 0


def _write_atomic(out: Path, text: str) -> None:
    """Write ``text`` to ``out`` under a temporary name and rename it: a finished file or none."""
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(out, text)


def cmd_checkpoints(a) -> int:
    from infravla.policy.checkpoint import SHIPPED, shipped_policies

    rows = [{"name": r["name"], "kind": "policy", "task": r["task"], "about": r["about"]} for r in shipped_policies()]
    for d in sorted(p for p in SHIPPED.iterdir() if p.is_dir()):
        if not (d / "config.json").exists() and (d / "vision.json").exists():
            rep = json.loads((d / "vision.json").read_text())
            acc = rep["probe"]["canonical"]["pooled_cctv_tokens"]["accuracy"]
            rows.append(
                {
                    "name": d.name,
                    "kind": "vision encoder",
                    "task": None,
                    "about": f"miniature SigLIP (infravla pretrain vision); names held-out pooled CCTV tokens {100 * acc:.1f} %",
                }
            )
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


def _threshold_default(name: str) -> float:
    from infravla.probes.run import Thresholds

    return getattr(Thresholds(), name)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="infravla", description="InfraVLA Workbench command line")
    sub = p.add_subparsers(dest="cmd", required=True)

    sc = sub.add_parser("scenario", help="sample, validate and list scenarios").add_subparsers(
        dest="sub", required=True
    )
    s = sc.add_parser("sample", help="print a sampled scenario as JSON")
    s.add_argument("--task", choices=("semantic", "spatial"), required=True)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--index", type=int, default=0, help="scene index within the seed's stream")
    s.add_argument("--target", help="semantic: which object to reach (default: chosen by the seed)")
    s.set_defaults(fn=cmd_scenario_sample)
    s = sc.add_parser("validate", help="exit 0 if FILE is a valid, reachable scenario, else 2 with the reason")
    s.add_argument("file")
    s.set_defaults(fn=cmd_scenario_validate)
    s = sc.add_parser("testset", help="write the fixed test scenarios, one JSON file each")
    s.add_argument("--task", choices=("semantic", "spatial"), required=True)
    s.add_argument(
        "--split",
        default="test",
        help="test | ood | anystart (both tasks) | synonyms | synonyms-blind | phrasing | phrasing-blind (semantic)",
    )
    s.add_argument("--out", required=True)
    s.set_defaults(fn=cmd_scenario_testset)

    s = sub.add_parser("render", help="write the ceiling, on-board and plan views of a scenario as PNGs")
    s.add_argument("file")
    s.add_argument("--out", required=True)
    s.set_defaults(fn=cmd_render)

    s = sub.add_parser("demo", help="run the A* supervisor on one scenario")
    s.add_argument("file")
    s.add_argument("--json", action="store_true")
    s.add_argument("--plot", help="also write a plan view with the executed path to this PNG")
    s.set_defaults(fn=cmd_demo)

    s = sub.add_parser("datagen", help="generate (or resume) a counterfactual demonstration dataset")
    s.add_argument("--task", choices=("semantic", "spatial"), required=True)
    s.add_argument(
        "--scenes",
        type=int,
        required=True,
        help="semantic: 4 trajectories each; spatial: 2 (a pair; see --spatial-routes)",
    )
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--workers", type=int, default=2)
    s.add_argument("--out", required=True)
    s.add_argument("--holdout-ood", action="store_true", help="leave out the OOD split's configurations")
    s.add_argument("--set", action="append", metavar="sim.FIELD=VALUE", help="override a camera setting")
    s.add_argument(
        "--start-jitter-m",
        type=float,
        default=0.0,
        metavar="M",
        help="move each scene's start by up to M metres (shared by its trajectories)",
    )
    s.add_argument("--start-jitter-deg", type=float, default=0.0, metavar="DEG", help="and turn it by up to DEG")
    s.add_argument(
        "--disturbance",
        type=float,
        default=0.0,
        metavar="RAD_S",
        help="disturb the executed turn rate (std, rad/s) and label with the undisturbed supervisor (DART)",
    )
    s.add_argument(
        "--start",
        choices=("default", "any", "mixed"),
        default="default",
        help="default: the paper's starts; any: anywhere on the free floor, any heading; "
        "mixed: every other scene anywhere",
    )
    s.add_argument(
        "--spatial-routes",
        type=int,
        default=2,
        metavar="N",
        help="spatial: up to N trajectories per scene on different A* routes, all pairs counterfactual "
        "(2, the paper's one pair; up to 4)",
    )
    s.add_argument("--json", action="store_true")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(fn=cmd_datagen)

    ds = sub.add_parser("dataset", help="inspect a dataset").add_subparsers(dest="sub", required=True)
    s = ds.add_parser("stats", help="counts, snippet share, supervisor success, content hash")
    s.add_argument("dir")
    s.add_argument("--json", action="store_true")
    s.set_defaults(fn=cmd_dataset_stats)

    pt = sub.add_parser("pretrain", help="pretraining stages of the base model").add_subparsers(
        dest="sub", required=True
    )
    s = pt.add_parser(
        "vision", help="align the vision encoder with the language encoder (a miniature SigLIP) and probe it"
    )
    s.add_argument("--out", required=True)
    s.add_argument("--scenes", type=int, default=400, help="scenes rendered for training")
    s.add_argument("--probe-scenes", type=int, default=60, help="held-out scenes rendered for the probe")
    s.add_argument("--steps", type=int, default=1000)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--json", action="store_true")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(fn=cmd_pretrain_vision)

    s = pt.add_parser("binding-probe", help="can the token backbone tell which ceiling view shows the named object?")
    s.add_argument("--out", required=True)
    s.add_argument("--vision", help="vision encoder safetensors (default: the shipped one)")
    s.add_argument("--train-scenes", type=int, default=600)
    s.add_argument("--test-scenes", type=int, default=100)
    s.add_argument("--steps", type=int, default=400)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--json", action="store_true")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(fn=cmd_binding_probe)

    s = sub.add_parser("train", help="fine-tune a policy on a dataset (resumable from its last saved state)")
    s.add_argument("--config", required=True, help="a training config JSON file or a shipped config name")
    s.add_argument("--out", required=True)
    s.add_argument("--seed", type=int)
    s.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help="override a config field (dotted: policy.d_model=64)"
    )
    s.add_argument("--json", action="store_true")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(fn=cmd_train)

    s = sub.add_parser(
        "mine-recovery", help="stage 2: mine recovery data from a stage-1 policy's rollouts (paper §III-D)"
    )
    s.add_argument("--checkpoint", required=True, help="the stage-1 policy (shipped name or folder)")
    s.add_argument("--data", required=True, help="the demonstration dataset whose snippets are mined")
    s.add_argument("--out", required=True, help="the recovery dataset folder to write (replaced whole)")
    s.add_argument("--k", type=int, default=48, help="recovery trajectories (Table I: semantic 48, spatial 6-48)")
    s.add_argument("--d-r", type=float, default=0.5, help="derailment distance, m")
    s.add_argument("--eps-on", type=float, default=0.05, help="back-on-path distance, m")
    s.add_argument(
        "--route-errors-only",
        action="store_true",
        help="keep only derailments into an aisle the demonstration does not use (not the paper's rule)",
    )
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--json", action="store_true")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(fn=cmd_mine_recovery)

    s = sub.add_parser("probe", help="shortcut detection: exit 0 if the policy uses its cameras, 1 if not, 2 on error")
    s.add_argument("--checkpoint", required=True, help="a shipped name or a checkpoint folder")
    s.add_argument("--task", required=True, choices=("semantic", "spatial"))
    s.add_argument("--data", help="probe on this dataset instead of the task's probe set")
    s.add_argument("--json", dest="json_file", help="write every score and the verdict to this file")
    s.add_argument(
        "--swap-min",
        type=float,
        default=_threshold_default("swap_min"),
        help="least share of swap votes that must follow the swapped CCTV views",
    )
    s.add_argument(
        "--ablation-min-m",
        type=float,
        default=_threshold_default("ablation_min_m"),
        help="least mean waypoint change (m) when another scene's views replace the own",
    )
    s.add_argument(
        "--confidence",
        type=float,
        default=_threshold_default("confidence"),
        help="confidence with which the swap score must exceed chance (one-sided Wilson bound)",
    )
    s.add_argument(
        "--attribution-png", help="write the first probed frame's CCTV views with their attribution heat maps"
    )
    s.add_argument("--closed-loop", type=int, default=4, help="pairs also probed along closed-loop rollouts (0: none)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(fn=cmd_probe)

    s = sub.add_parser("eval", help="closed-loop evaluation of a checkpoint")
    s.add_argument("--checkpoint", required=True, help="a shipped name or a checkpoint folder")
    s.add_argument(
        "--split", default="test", help="test | ood | anystart | synonyms | synonyms-blind | phrasing | phrasing-blind"
    )
    s.add_argument("--task", choices=("semantic", "spatial"), help="default: the checkpoint's task")
    s.add_argument("--scenarios", help="evaluate every scenario JSON file in this folder instead")
    s.add_argument("--json", dest="json_file", help="write metrics and one record per rollout to this file")
    s.add_argument("--max-steps", type=int, default=300)
    s.add_argument(
        "--repeats",
        type=int,
        default=1,
        help="passes over the scenarios; after the first, each start moves by a seeded <= 1 mm / 0.1 deg "
        "(closed loop is chaotic: the spread of SR over passes is the evaluation's noise)",
    )
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(fn=cmd_eval)

    s = sub.add_parser(
        "failures",
        help="where an evaluation fails: its rollouts by start and blocking pattern "
        "(spatial) or instruction (semantic), each failure given a kind",
    )
    s.add_argument("report", help="a JSON file written by infravla eval --json")
    s.add_argument("--png", help="spatial: also draw the success per start and pattern as a heat map here")
    s.add_argument("--json", action="store_true")
    s.set_defaults(fn=cmd_failures)

    s = sub.add_parser("rollout", help="roll a checkpoint out on one scenario and save it as a Rerun recording")
    s.add_argument("--checkpoint", required=True, help="a shipped name (infravla checkpoints) or a folder")
    s.add_argument("--scenario", required=True, help="a scenario JSON file (docs/scenario.md)")
    s.add_argument("--save", default="recordings/run.rrd", help="the .rrd to write (open it with: rerun FILE)")
    s.add_argument(
        "--latest", default=None, help="also copy the recording here (the workbench uses recordings/run.rrd)"
    )
    s.add_argument("--max-steps", type=int, default=150, help="decision steps (3 Hz) before the rollout is cut off")
    s.add_argument(
        "--attribution-every",
        type=int,
        default=0,
        help="log integrated-gradients attribution over the tokens every N steps (0: never; about 1 s each)",
    )
    s.add_argument(
        "--live", default=None, help="also stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy"
    )
    s.add_argument("--json", action="store_true")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(fn=cmd_rollout)
    s = sub.add_parser("checkpoints", help="list the checkpoints shipped with the package")
    s.add_argument("--json", action="store_true")
    s.set_defaults(fn=cmd_checkpoints)

    s = sub.add_parser(
        "bench", help="run a benchmark: sim | datagen | visibility | policy | probes | workbench | workbench-browser"
    )
    s.add_argument("name")
    s.add_argument("--json", action="store_true")
    s.add_argument("--workers", type=int, default=2, help="datagen: worker processes")
    s.set_defaults(fn=cmd_bench)
    return p


def _one_line(e: BaseException) -> str:
    return " | ".join(line.strip() for line in str(e).splitlines() if line.strip()) or type(e).__name__


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.fn(args)
    except UserError as e:  # a mistake in the input: one line, exit 2; anything else is a bug (traceback)
        print(f"infravla: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
