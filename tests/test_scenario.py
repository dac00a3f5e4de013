"""Scenario schema: round trips, and every kind of invalid document names its field and reason."""

import copy
import json
import subprocess
import sys

import pytest

from infravla.supervisor.planner import Unreachable, check_reachable
from infravla.tasks import generators as gen
from infravla.tasks.scenario import Scenario, ScenarioError


@pytest.fixture
def semantic_doc():
    return gen.sample_semantic(0, 0)[0].to_dict()


@pytest.fixture
def spatial_doc():
    return gen.spatial_testset()[0].to_dict()


def test_round_trip(semantic_doc, spatial_doc):
    for doc in (semantic_doc, spatial_doc):
        sc = Scenario.from_dict(doc)
        assert Scenario.from_json(sc.to_json()) == sc


def _err(doc) -> ScenarioError:
    with pytest.raises(ScenarioError) as e:
        Scenario.from_dict(doc)
    return e.value


def test_unknown_object(semantic_doc):
    semantic_doc["objects"][0]["kind"] = "piano"
    e = _err(semantic_doc)
    assert e.field == "objects[0].kind" and "unknown object 'piano'" in e.reason


def test_object_inside_a_shelf(semantic_doc):
    semantic_doc["objects"][1].update(x=-10.0, y=0.0)
    e = _err(semantic_doc)
    assert e.field == "objects[1]" and "inside shelf W-centre" in e.reason


def test_two_objects_in_one_aisle(semantic_doc):
    a, b = semantic_doc["objects"][0], semantic_doc["objects"][1]
    b.update(x=a["x"] + 3.0 if a["x"] < -12 else a["x"] - 3.0, y=a["y"], yaw=0.0)
    e = _err(semantic_doc)
    assert e.field == "objects[1]" and "one object per aisle" in e.reason


@pytest.mark.parametrize(
    "where,x,y,reason",
    [
        ("start", 30.0, 0.0, "off the floor"),
        ("start", -10.0, 0.0, "inside an obstacle"),
        ("start", 0.0, 6.9, "off the floor"),
    ],
)
def test_start_off_floor_or_in_obstacle(semantic_doc, where, x, y, reason):
    semantic_doc[where].update(x=x, y=y)
    e = _err(semantic_doc)
    assert e.field == where and reason in e.reason


def test_goal_inside_obstacle(spatial_doc):
    spatial_doc["goal"].update(x=10.0, y=5.5)
    e = _err(spatial_doc)
    assert e.field == "goal" and "inside an obstacle" in e.reason and "shelf:E-north" in e.reason


@pytest.mark.parametrize(
    "mutate,field,reason",
    [
        (lambda d: d["start"].update(x="0"), "start.x", "must be a number"),
        (lambda d: d["start"].update(yaw=True), "start.yaw", "must be a number"),
        (lambda d: d.update(objects={}), "objects", "must be a list"),
        (lambda d: d.update(task="cooking"), "task", "must be one of"),
        (lambda d: d.update(colour="red"), "colour", "unknown field"),
        (lambda d: d.pop("start"), "start", "is required"),
        (
            lambda d: d.update(
                target="forklift",
                objects=d["objects"][:1] if d["objects"][0]["kind"] != "forklift" else d["objects"][1:2],
            ),
            "target",
            "not among",
        ),
        (lambda d: d.update(instruction=""), "instruction", "non-empty"),
        (lambda d: d.update(seed=1.5), "seed", "integer"),
    ],
)
def test_wrong_types_and_fields(semantic_doc, mutate, field, reason):
    mutate(semantic_doc)
    e = _err(semantic_doc)
    assert e.field == field and reason in e.reason


def test_spatial_specific_errors(spatial_doc):
    d = copy.deepcopy(spatial_doc)
    d["blockers"][0]["aisle"] = "XX"
    assert _err(d).field == "blockers[0].aisle"
    d = copy.deepcopy(spatial_doc)
    d["blockers"][0]["x"] = 100.0
    e = _err(d)
    assert e.field == "blockers[0].x" and "does not fit" in e.reason
    d = copy.deepcopy(spatial_doc)
    d.pop("goal")
    assert _err(d).field == "goal"


def test_unreachable_goal_is_rejected(spatial_doc):
    spatial_doc["blockers"] = [{"aisle": "WN", "x": -5.0}, {"aisle": "WS", "x": -5.0}]
    sc = Scenario.from_dict(spatial_doc)  # structurally fine ...
    with pytest.raises(Unreachable) as e:  # ... but the supervisor cannot get through
        check_reachable(sc)
    assert e.value.field == "goal" and "unreachable" in e.value.reason and "WN, WS" in e.value.reason


def test_invalid_json_text():
    with pytest.raises(ScenarioError) as e:
        Scenario.from_json("{not json")
    assert e.value.field == "<document>" and "not valid JSON" in e.value.reason


def test_cli_validate_exit_codes(tmp_path, semantic_doc):
    good = tmp_path / "good.json"
    good.write_text(json.dumps(semantic_doc))
    bad = tmp_path / "bad.json"
    semantic_doc["objects"][0]["kind"] = "piano"
    bad.write_text(json.dumps(semantic_doc))
    run = lambda f: subprocess.run(
        [sys.executable, "-m", "infravla.cli", "scenario", "validate", str(f)], capture_output=True, text=True
    )
    r = run(good)
    assert r.returncode == 0, r.stderr
    r = run(bad)
    assert r.returncode == 2 and "objects[0].kind" in r.stderr and "piano" in r.stderr
    r = run(tmp_path / "missing.json")
    assert r.returncode == 2 and "cannot read" in r.stderr
