"""The command line, end to end through the real entry point."""

import json
import subprocess
import sys

import pytest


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
        "--set",
        "sim.cctv_size=24",
        "--set",
        "sim.onboard_size=16",
    )
    assert r.returncode == 0, r.stderr
    r = cli("dataset", "stats", str(out), "--json")
    st = json.loads(r.stdout)
    for key in ("trajectories", "frames", "hours", "pairs", "snippet_frames", "cf_snippet_share"):
        assert key in st
    assert st["trajectories"] == 2 and st["pairs"] == 1
    r = cli("datagen", "--task", "spatial", "--scenes", "1", "--out", str(out), "--set", "sim.fov=3")
    assert r.returncode == 2 and "no field 'fov'" in r.stderr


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


def test_checkpoints_lists_the_shipped_vision_encoder():
    r = cli("checkpoints", "--json")
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)
    assert {"name": "vision", "kind": "vision encoder"}.items() <= next(
        x for x in rows if x["name"] == "vision"
    ).items()
