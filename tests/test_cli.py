"""The command line, end to end through the real entry point."""

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def cli(*args):
    return subprocess.run([sys.executable, "-m", "infravla.cli", *args], capture_output=True, text=True)


@pytest.mark.parametrize("task", ["semantic", "spatial"])
def test_sample_validate_demo(tmp_path, task):
    r = cli("scenario", "sample", "--task", task, "--seed", "4")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["task"] == task and doc["schema"] == "infravla.scenario/1"
    f = tmp_path / "s.json"
    f.write_text(r.stdout)
    assert cli("scenario", "validate", str(f)).returncode == 0
    r = cli("demo", str(f), "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    for key in ("success", "steps", "path_length_m", "min_clearance_m", "aisles"):
        assert key in s
    assert s["success"] is True and s["steps"] > 10 and s["min_clearance_m"] > 0.35 and s["aisles"]


def test_testset_and_render(tmp_path):
    r = cli("scenario", "testset", "--task", "spatial", "--out", str(tmp_path / "ts"))
    assert r.returncode == 0, r.stderr
    files = sorted((tmp_path / "ts").glob("*.json"))
    assert len(files) == 72
    r = cli("render", str(files[0]), "--out", str(tmp_path / "png"))
    assert r.returncode == 0, r.stderr
    names = sorted(p.name for p in (tmp_path / "png").glob("*.png"))
    assert names == ["cctv_NE.png", "cctv_NW.png", "cctv_SE.png", "cctv_SW.png", "onboard.png", "plan.png"]
    assert (
        cli("scenario", "testset", "--task", "spatial", "--split", "synonyms", "--out", str(tmp_path)).returncode == 2
    )


def test_datagen_and_stats(tmp_path):
    out = tmp_path / "ds"
    r = cli(
        "datagen",
        "--task",
        "spatial",
        "--scenes",
        "1",
        "--workers",
        "1",
        "--quiet",
        "--out",
        str(out),
        "--sim.cctv-size",
        "24",
        "--sim.onboard-size",
        "16",
    )
    assert r.returncode == 0, r.stderr
    r = cli("dataset", "stats", str(out), "--json")
    st = json.loads(r.stdout)
    for key in ("trajectories", "frames", "hours", "pairs", "snippet_frames", "cf_snippet_share"):
        assert key in st
    assert st["trajectories"] == 2 and st["pairs"] == 1
    r = cli("datagen", "--task", "spatial", "--scenes", "1", "--out", str(out), "--sim.fov", "3")
    assert r.returncode == 2 and "--sim.fov" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_bench_sim_prints_its_figures():
    r = cli("bench", "sim", "--json")
    assert r.returncode == 0, r.stderr
    b = json.loads(r.stdout)
    assert b["render_ms_per_cctv_view"] > 0 and b["planning_ms_per_scenario_spatial"] > 0
    assert cli("bench", "nonsense").returncode == 2


def test_every_shipped_policy_loads_by_name_says_what_it_is_and_fits_the_size_bound():
    from infravla.policy.checkpoint import SHIPPED, load_policy, shipped_policies

    rows = shipped_policies()
    assert {"base", "semantic-stage1", "semantic-stage2", "spatial-stage1", "spatial-stage2"} <= {
        r["name"] for r in rows
    }
    for r in rows:
        model, meta = load_policy(r["name"])
        assert r["about"] and meta["task"] in (None, "semantic", "spatial") and model.cfg.use_cctv == r["use_cctv"]
        size = sum(f.stat().st_size for f in (SHIPPED / r["name"]).iterdir())
        assert size <= 10 * 2**20, f"{r['name']}: {size} bytes"


def test_checkpoints_lists_the_shipped_vision_encoders():
    r = cli("checkpoints", "--json")
    assert r.returncode == 0, r.stderr
    rows = {x["name"]: x for x in json.loads(r.stdout)}
    for name, stem in (("vision", "conv"), ("vision-patch", "patch")):
        assert rows[name]["kind"] == "vision encoder" and f"{stem} stem" in rows[name]["about"], rows[name]


def test_the_probe_gate_covers_every_shipped_policy():
    """.ci/run gates each checkpoint of .ci/expected_verdicts.json on its probe verdict; a checkpoint shipped
    without an entry there would escape the gate (the base policy, pretrained on-board only for both
    tasks, has no task of its own to probe)."""
    from infravla.policy.checkpoint import shipped_policies

    gate = json.loads((ROOT / ".ci" / "expected_verdicts.json").read_text())["checkpoints"]
    assert sorted(gate) == sorted(r["name"] for r in shipped_policies() if r["name"] != "base")


def _documented_fields(cls) -> dict[str, bool]:
    """Each field of the dataclass ``cls`` (and its bases) and whether a docstring follows it in the source,
    which is what tyro shows as the option's help line."""
    import ast
    import inspect
    import textwrap

    out = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        body = ast.parse(textwrap.dedent(inspect.getsource(klass))).body[0].body
        for i, node in enumerate(body):
            if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                nxt = body[i + 1] if i + 1 < len(body) else None
                doc = (
                    isinstance(nxt, ast.Expr)
                    and isinstance(nxt.value, ast.Constant)
                    and isinstance(nxt.value.value, str)
                )
                out[node.target.id] = doc
    return out


def test_every_option_of_every_command_has_its_help_line_and_json():
    """The typed configs are the command line: every field of every command's options and of every config
    they embed (recursively) carries the docstring tyro prints as its --help line, so no switch is
    undocumented; and --json exists, meaning the same, in every command."""
    import typing

    from infravla import cli

    seen, missing = set(), []

    def walk(cls, path):
        if cls in seen:
            return
        seen.add(cls)
        hints = typing.get_type_hints(cls, include_extras=True)
        docs = _documented_fields(cls)
        for f in dataclasses.fields(cls):
            tp = hints[f.name]
            if typing.get_origin(tp) is typing.Annotated:
                tp = typing.get_args(tp)[0]
            if dataclasses.is_dataclass(tp):
                walk(tp, f"{path}.{f.name}")
            elif not docs.get(f.name):
                missing.append(f"{path}: {cls.__name__}.{f.name}")

    for name, (cls, _) in cli.COMMANDS.items():
        cli._load_lazy_types(cls)
        assert "json" in {f.name for f in dataclasses.fields(cls)}, name
        walk(cls, name)
    assert not missing, missing
    r = subprocess.run([sys.executable, "-m", "infravla.cli", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and all(name in r.stdout for name in cli.COMMANDS)


def test_train_options_override_the_config_and_help_shows_its_values():
    r = cli("train", "--config", "spatial-stage1", "--help")
    assert r.returncode == 0, r.stderr
    text = " ".join(r.stdout.split())
    for option in ("--steps", "--policy.d-model", "--policy.cctv-read-only", "--recovery", "--no-lora"):
        assert option in text, option
    assert "data/spatial-dart-528" in text and "10000" in text  # the config's values are the defaults


def test_a_command_group_lists_its_subcommands_on_help():
    r = subprocess.run([sys.executable, "-m", "infravla.cli", "dataset", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "dataset stats" in r.stdout and "content hash" in r.stdout
    r = subprocess.run([sys.executable, "-m", "infravla.cli", "scenario"], capture_output=True, text=True)
    assert r.returncode == 2 and "choose one of" in r.stderr and "sample" in r.stderr
