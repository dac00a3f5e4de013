"""A facility is data: the paper's hall as a file, a user's own hall validated, rendered and used by
scenarios, the simulator and the plan view."""

import dataclasses
import itertools
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from infravla import floorplan as fp
from infravla.tasks.scenario import Scenario, ScenarioError


def small_hall() -> dict:
    """A user's own hall: one row of two aisles, two end areas, two ceiling cameras, two object kinds."""
    return {
        "schema": "infravla.facility/1",
        "name": "small",
        "hall": {"length": 30.0, "width": 12.0},
        "shelves": {"north": [-9, 4, 9, 6], "centre": [-9, -1, 9, 1], "south": [-9, -6, 9, -4]},
        "aisles": {"AN": {"row": "R", "rect": [-9, 1, 9, 4]}, "AS": {"row": "R", "rect": [-9, -4, 9, -1]}},
        "areas": {"west": {"kind": "end", "rect": [-15, -6, -9, 6]}, "east": {"kind": "end", "rect": [9, -6, 15, 6]}},
        "cameras": [
            {"name": "W", "eye": [-14.5, 5.5, 7.0], "target": [-2.0, 2.5, 0.0], "fov_deg": 60, "resolution": 96},
            {"name": "E", "eye": [14.5, -5.5, 7.0], "target": [2.0, -2.5, 0.0], "fov_deg": 60, "resolution": 96},
        ],
        "object_kinds": ["barrel", "box"],
        "semantic_start": {"x": -12.0, "y": 0.0, "yaw": 0.0},
    }


@pytest.fixture
def small_file(tmp_path):
    path = tmp_path / "small.json"
    path.write_text(json.dumps(small_hall()))
    return path


def cli(*args):
    return subprocess.run([sys.executable, "-m", "infravla.cli", *map(str, args)], capture_output=True, text=True)


def test_the_paper_file_holds_the_papers_arithmetic_to_the_last_bit():
    # §IV-A, as the floor plan computed it before it became data: any rounding in the file would move
    # a shelf face, a camera's aim, and with them every render and dataset hash
    L, W, AL, AW = 50.8, 14.1, 16.2, 3.9
    depth = (W - 2 * AW) / 3
    open_len = (L - 2 * AL) / 3
    x_min, y_max, y_min = -L / 2, W / 2, -W / 2
    rows = {"W": x_min + open_len, "E": x_min + 2 * open_len + AL}
    bands = {"north": (y_max - depth, y_max), "centre": (-depth / 2, depth / 2), "south": (y_min, y_min + depth)}
    f = fp.PAPER
    for row, x0 in rows.items():
        for band, (y0, y1) in bands.items():
            assert f.shelves[f"{row}-{band}"] == fp.Rect(x0, y0, x0 + AL, y1)
        assert f.aisles[row + "N"] == fp.Rect(x0, depth / 2, x0 + AL, y_max - depth)
        assert f.aisles[row + "S"] == fp.Rect(x0, y_min + depth, x0 + AL, -depth / 2)
    assert f.areas["middle"] == fp.Rect(rows["W"] + AL, y_min, rows["E"], y_max)
    assert f.floor == fp.Rect(x_min, y_min, L / 2, y_max)
    for cam in f.cameras:  # in the corners, 0.3 m from the walls, aimed 0.4 along the aisle beside them
        ns, ew = cam.name
        x = x_min + 0.3 if ew == "W" else L / 2 - 0.3
        y = y_max - 0.3 if ns == "N" else y_min + 0.3
        a = f.aisles[ew + ns]
        near, far = (a.x0, a.x1) if ew == "W" else (a.x1, a.x0)
        assert cam.eye == (x, y, 7.89) and cam.target == (near + 0.4 * (far - near), a.center[1], 0.0)
        assert cam.fov_deg == 50.0
    assert [c.name for c in f.cameras] == ["NW", "NE", "SW", "SE"] and f.semantic_start == (0.0, 0.0, 0.0)


def test_a_facility_round_trips_through_its_dictionary(small_file):
    assert fp.Facility.from_dict(fp.PAPER.to_dict()) == fp.PAPER
    f = fp.load_facility(small_file)
    assert fp.Facility.from_dict(json.loads(json.dumps(f.to_dict()))) == f
    assert f.rows == {"R": ("AN", "AS")} and f.camera_names == ("W", "E") and f.object_kinds == ("barrel", "box")


def _set(doc, path, value):
    node = doc
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value


@pytest.mark.parametrize(
    "path,value,names",
    [
        (("schema",), "infravla.facility/9", ["schema", "unsupported"]),
        (("hall", "length"), -3, ["hall.length", "[1, 10000]"]),
        (("hall", "width"), "wide", ["hall.width", "finite number"]),
        (("shelves", "north"), [-9, 4, 9], ["shelves.north", "4 numbers"]),
        (("shelves", "north"), [9, 4, -9, 6], ["shelves.north", "x0 < x1"]),
        (("shelves", "north"), [-9, 4, 9, 7], ["shelves.north", "outside the hall"]),
        (("shelves", "centre"), [-9, 3.5, 9, 5], ["shelves.centre", "overlaps shelf north"]),
        (("aisles", "AN", "rect"), [-9, 0.5, 9, 4], ["aisles.AN.rect", "overlaps shelf centre"]),
        (("aisles",), {}, ["aisles", "at least one"]),
        (("aisles", "AN", "row"), KeyError, ["aisles.AN.row", "is required"]),
        (("areas", "west", "kind"), "lobby", ["areas.west.kind", "'end' or 'middle'"]),
        (("cameras",), [], ["cameras", "non-empty"]),
        (("cameras", 1, "name"), "W", ["cameras[1].name", "twice"]),
        (("cameras", 0, "eye"), [-14.5, 5.5, 2.0], ["cameras[0].eye", "not above the shelves"]),
        (("cameras", 0, "eye"), [-16, 5.5, 7.0], ["cameras[0].eye", "outside the hall"]),
        (("cameras", 0, "target"), [-14.5, 5.5, 0.0], ["cameras[0].target", "straight below"]),
        (("cameras", 0, "fov_deg"), 180, ["cameras[0].fov_deg", "(0, 180)"]),
        (("cameras", 0, "resolution"), 2.5, ["cameras[0].resolution", "image side"]),
        (("cameras", 0, "zoom"), 2, ["cameras[0]", "unknown field 'zoom'"]),
        (("object_kinds",), ["barrel", "crate"], ["object_kinds[1]", "unknown object 'crate'"]),
        (("semantic_start", "x"), 0.0, ["semantic_start", "shelf centre"]),
        (("name",), "my hall", ["name", "must be a name"]),
    ],
)
def test_a_bad_facility_is_one_line_naming_the_field(tmp_path, path, value, names):
    doc = small_hall()
    _set(doc, path, value)
    with pytest.raises(fp.FacilityError) as e:
        fp.Facility.from_dict(doc, "hall.json")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("hall.json: ")
    for n in names:
        assert n in msg
    # the same through the command line: exit 2, one line, before any work
    f = tmp_path / "hall.json"
    f.write_text(json.dumps(doc))
    r = cli("facility", "validate", f)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and names[0] in r.stderr, r.stderr


def test_facility_commands(tmp_path, small_file):
    r = cli("facility", "validate", small_file)
    assert r.returncode == 0, r.stderr
    assert "2 aisles, 2 ceiling cameras" in r.stdout and "camera W sees" in r.stdout
    assert "paper" in cli("facility", "list").stdout
    r = cli("facility", "render", small_file, "--out", tmp_path / "png")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (tmp_path / "png").iterdir()) == ["cctv_E.png", "cctv_W.png", "plan.png"]
    import cv2

    assert cv2.imread(str(tmp_path / "png" / "cctv_W.png")).shape == (96, 96, 3)  # the camera's resolution
    blocker = tmp_path / "afile"
    blocker.write_text("")
    r = cli("facility", "render", small_file, "--out", blocker / "sub")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--out" in r.stderr
    r = cli("facility", "validate", "no-such-hall")
    assert r.returncode == 2 and "no such facility" in r.stderr


def test_a_scenario_names_its_facility_and_is_checked_against_it(small_file):
    doc = {
        "task": "semantic",
        "facility": str(small_file),
        "start": {"x": -12.0, "y": 0.0, "yaw": 0.0},
        "objects": [{"kind": "barrel", "x": 5.0, "y": 2.5}, {"kind": "box", "x": 5.0, "y": -2.5}],
        "target": "box",
    }
    sc = Scenario.from_dict(doc)
    assert sc.floorplan.name == "small" and json.loads(sc.to_json())["facility"] == str(small_file)
    assert Scenario.from_json(sc.to_json()) == sc
    bad = [
        ({"objects": [{"kind": "forklift", "x": 5.0, "y": 2.5}]}, ["objects[0].kind", "facility small holds"]),
        ({"objects": [{"kind": "barrel", "x": 0.0, "y": 0.0}]}, ["objects[0]", "inside shelf centre"]),
        ({"start": {"x": -14.9, "y": 0.0, "yaw": 0.0}}, ["start", "off the floor", "x in [-15, 15]"]),
        ({"facility": "nowhere"}, ["facility", "no such facility"]),
    ]
    for change, names in bad:
        with pytest.raises(ScenarioError) as e:
            Scenario.from_dict({**doc, **change})
        assert all(n in str(e.value) for n in names), str(e.value)
    spatial = {"task": "spatial", "facility": str(small_file), "start": {"x": -12, "y": 0}, "goal": {"x": 12, "y": 0}}
    Scenario.from_dict({**spatial, "blockers": [{"aisle": "AN", "x": 0.0}]})
    with pytest.raises(ScenarioError, match="unknown aisle 'WN' \\(known: AN, AS\\)"):
        Scenario.from_dict({**spatial, "blockers": [{"aisle": "WN", "x": 0.0}]})
    # the paper's scenarios say nothing of their facility, so their files (and dataset hashes) keep their bytes
    paper = Scenario.from_dict(
        {**spatial, "facility": "paper", "start": {"x": -22, "y": -4}, "goal": {"x": 22, "y": -4}}
    )
    assert paper.facility == "paper" and "facility" not in paper.to_dict()


def test_the_simulator_builds_the_hall_a_scenario_names_and_back(small_file):
    from infravla.sim.config import SimConfig
    from infravla.sim.env import WarehouseEnv
    from infravla.tasks import generators as gen
    from infravla.viz.plan import plan_view

    sim = SimConfig(cctv_size=24, onboard_size=16)
    paper_sc = gen.testset("semantic", "test")[0]
    ref = WarehouseEnv("semantic", sim)
    ref_obs, _ = ref.reset(options={"scenario": paper_sc})

    env = WarehouseEnv("semantic", sim)
    small = Scenario.from_dict(
        {
            "task": "semantic",
            "facility": str(small_file),
            "start": {"x": -12.0, "y": 0.0, "yaw": 0.0},
            "objects": [{"kind": "box", "x": 5.0, "y": 2.5}],
            "target": "box",
        }
    )
    obs, info = env.reset(options={"scenario": small})
    assert obs["cctv"].shape == (2, 24, 24, 3) and env.observation_space["cctv"].shape[0] == 2
    assert not info["collision"] and info["clearance_m"] == pytest.approx(3.0)  # 3 m to the west wall
    shelves = {lab for lab in env.world.body_labels.values() if lab.startswith("shelf:")}
    assert shelves == {"shelf:north", "shelf:centre", "shelf:south"}
    obs2, _, _, _, _ = env.step(np.array([1.0, 0.0]))
    assert obs2["pose"][0] > obs["pose"][0]
    assert plan_view(small).shape[1] == int(30 * 24) + 24  # the plan is the small hall's
    # back in the paper's hall, the frames are the ones a fresh paper world renders
    back, _ = env.reset(options={"scenario": paper_sc})
    assert back["cctv"].shape == ref_obs["cctv"].shape and np.array_equal(back["cctv"], ref_obs["cctv"])
    assert np.array_equal(back["onboard"], ref_obs["onboard"])


def test_which_aisles_each_camera_sees():
    # the paper's corner cameras: each sees the aisle beside it and not the one behind its row's
    # centre shelf (the counterfactual views the recipe relies on)
    seen = fp.PAPER.aisles_in_view()
    assert "WN" in seen["NW"] and "WS" not in seen["NW"]
    assert "WS" in seen["SW"] and "WN" not in seen["SW"]
    cam = fp.PAPER.cameras[0]
    u, v = cam.pixel(*cam.target, 128)
    assert math.isclose(u, 64, abs_tol=1e-6) and math.isclose(v, 64, abs_tol=1e-6)


def test_the_supervisor_plans_in_the_hall_a_scenario_names(small_file):
    from infravla.supervisor.planner import plan, route_aisles

    sc = Scenario.from_dict(
        {
            "task": "spatial",
            "facility": str(small_file),
            "start": {"x": -12, "y": 0, "yaw": 0},
            "goal": {"x": 12, "y": -2.5, "yaw": 0},
            "blockers": [{"aisle": "AS", "x": 3.0}],
        }
    )
    pl = plan(sc)
    assert route_aisles(pl.path, sc.floorplan) == ["AN"]  # around the blocked aisle, in the small hall
    assert pl.path[:, 0].max() <= 15 and sc.obstacles().distance(pl.path[:, 0], pl.path[:, 1]).min() > 0.35
    r = cli("demo", _write(small_file.parent / "sc.json", sc.to_json()), "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["aisles"] == ["AN"], r.stderr


def _write(path, text):
    path.write_text(text)
    return path


def test_the_larger_bundled_facility_from_data_to_a_policy_that_drives_it(tmp_path):
    """`large` (three rows, eight cameras): its test splits, data, a pose policy trained on that data and
    evaluated in closed loop there, and an index policy of four views refused before any training."""
    from infravla.data.datagen import DatagenConfig, generate
    from infravla.data.store import Dataset
    from infravla.errors import ConfigError
    from infravla.eval.evaluate import evaluate
    from infravla.policy import registry
    from infravla.sim.config import SimConfig
    from infravla.tasks import generators as gen
    from infravla.train.finetune import TrainConfig, train

    large = fp.load_facility("large")
    lay = gen.layout(large)
    assert len(large.cameras) == 8 and large.rows == {"W": ("WN", "WS"), "C": ("CN", "CS"), "E": ("EN", "ES")}
    assert len(lay.patterns) == 1 + 6 + 8 and lay.ood_patterns == (("CN",), ("WS", "CS", "ES"))
    tests = gen.testset("spatial", "test", large)
    assert len(tests) == 14 * 9 and all(sc.facility == "large" for sc in tests)
    assert all(sc.name.startswith("large-spatial-test-") for sc in tests)
    assert {len(sc.objects) for sc in gen.testset("semantic", "test", large)} == {4}  # 4 objects, 6 aisles

    sim = SimConfig(cctv_size=32, onboard_size=16)
    generate(DatagenConfig("spatial", 1, seed=0, sim=sim, facility="large"), tmp_path / "d", progress=False)
    ds = Dataset(tmp_path / "d")
    assert ds.meta["facility"] == "large" and ds.trajectory(0)["cctv"].shape[1] == 8
    small = {
        "d_model": 32, "n_layers": 2, "n_heads": 2, "vision": {"width": 16, "text_dim": 384},
        "onboard_size": 16, "cctv_size": 32, "cctv_tokens_per_view": 4,
    }  # fmt: skip
    with pytest.raises(ConfigError, match="4 views by position, but the data has 8"):
        train(TrainConfig(data=str(tmp_path / "d"), steps=1, batch=4, lora=False, policy=small, vision_init=None), tmp_path / "r0", progress=False)  # fmt: skip
    assert not (tmp_path / "r0" / "policy").exists()
    pose = {**small, "camera_embedding": "pose"}
    cfg = TrainConfig(
        data=str(tmp_path / "d"), steps=2, batch=4, lora=False, policy=pose, val_every=2, vision_init=None
    )
    train(cfg, tmp_path / "r", progress=False)
    policy = registry.load(str(tmp_path / "r" / "policy"))
    records = evaluate(policy, tests[:2], sim, max_steps=5, progress=False)
    assert len(records) == 2 and all(r.steps >= 1 and r.scenario.facility == "large" for r in records)
    # the probes run on it: recorded and closed-loop swaps, ablation, attribution over all eight views
    from infravla.probes.run import run_probes

    r = run_probes(
        policy, "spatial", data=tmp_path / "d", max_pairs=1, attribution_frames=1, closed_loop=1, progress=False
    )
    assert r["verdict"] in ("uses_cameras", "shortcut")
    assert {k for k in r["attribution"]["shares"] if k.startswith("cctv/")} == {f"cctv/{c.name}" for c in large.cameras}
    # recovery is mined from its rollouts in the larger hall, and stage 2 trains on it (issue 41)
    from infravla.data.recovery import RecoveryConfig, mine

    m = mine(policy, tmp_path / "d", tmp_path / "rec", RecoveryConfig(k=1, seed=0), progress=False)
    rec = Dataset(tmp_path / "rec")
    assert m["mined"] == 1 and rec.meta["facility"] == "large" and rec.trajectory(0)["cctv"].shape[1] == 8
    stage2 = TrainConfig(
        data=str(tmp_path / "d"), recovery=str(tmp_path / "rec"), init=str(tmp_path / "r" / "policy"),
        mix=[0.8, 0.0, 0.2], steps=1, batch=4, lora=False, val_every=1,
    )  # fmt: skip
    train(stage2, tmp_path / "r2", progress=False)
    assert (tmp_path / "r2" / "policy" / "model.safetensors").exists()
    import shutil

    shutil.copytree(tmp_path / "rec", tmp_path / "rec-paper")  # as if mined in the paper's hall
    meta = json.loads((tmp_path / "rec-paper" / "dataset.json").read_text())
    del meta["facility"]
    (tmp_path / "rec-paper" / "dataset.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="mined in facility paper, the demonstrations are in large"):
        train(dataclasses.replace(stage2, recovery=str(tmp_path / "rec-paper")), tmp_path / "r3", progress=False)
    # its recording holds the eight ceiling views, named as the facility names its cameras
    from infravla.viz.recording import record_rollout, recording_entities

    record_rollout(policy, tests[0], save=tmp_path / "r.rrd", max_steps=3)
    assert {f"/cctv/{c.name}" for c in large.cameras} <= recording_entities(tmp_path / "r.rrd")


def test_a_paper_policy_runs_in_the_large_hall_on_the_cameras_it_knows(tmp_path):
    """A policy of the paper's four views is refused in an eight-camera hall unless told which four to
    read; --cameras shows it those, by name, and names a camera the hall does not have."""
    from infravla.tasks import generators as gen

    folder = tmp_path / "sc"
    folder.mkdir()
    for sc in gen.testset("semantic", "test", fp.load_facility("large"))[:2]:
        (folder / f"{sc.name}.json").write_text(sc.to_json())
    base = ("eval", "--checkpoint", "semantic-stage2", "--scenarios", folder, "--max-steps", "3", "--quiet")
    r = cli(*base)
    assert r.returncode == 2 and "reads 4 ceiling views; facility large has 8" in r.stderr
    r = cli(*base, "--cameras", "NW", "NE", "XX", "SE")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "XX not in facility large" in r.stderr
    r = cli(*base, "--cameras", "NW", "NE", "SW", "SE", "--json", "--out", tmp_path / "r.json")
    assert r.returncode == 0, r.stderr
    records = json.loads((tmp_path / "r.json").read_text())["records"]
    assert len(records) == 2 and all(rec["steps"] == 3 for rec in records)


def test_the_paper_layout_drawn_from_the_file_is_the_papers():
    from infravla.tasks import generators as gen

    lay = gen.layout(fp.PAPER)
    assert lay.patterns == gen.PATTERNS and lay.ood_patterns == gen.OOD_SPATIAL_PATTERNS
    assert lay.ood_forklift_aisle == gen.OOD_SEMANTIC_FORKLIFT_AISLE
    assert lay.test_ys == gen.SPATIAL_TEST_STARTS_Y == gen.SPATIAL_TEST_GOALS_Y
    assert (lay.start_area, lay.goal_area, lay.prefix) == ("west", "east", "")
    assert gen.semantic_assignments() == list(itertools.permutations(gen.geo.OBJECT_KINDS))
