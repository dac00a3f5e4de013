"""infravla failures: an evaluation's records grouped by scenario, each failure given a kind."""

import json

import numpy as np
import pytest

from infravla.cli import main
from infravla.eval.report import failure_kind, failure_report, format_report
from infravla.eval.rollout import RolloutRecord
from infravla.tasks import generators as gen


def record(sc, end_xy=None, success=False, collision=False, aisles=(), astar=("WS", "ES")) -> dict:
    """A rollout record as infravla eval --json writes it: from the scenario's start to ``end_xy``."""
    start = np.array([sc.start.x, sc.start.y, sc.start.yaw])
    end = start if end_xy is None else np.array([*end_xy, 0.0])
    poses = np.stack([start, (start + end) / 2, end])
    return RolloutRecord(
        sc, poses, np.zeros((2, 8, 4)), np.zeros((2, 2)), success, collision, 2, 1.0, list(aisles), list(astar)
    ).to_dict()


def spatial(pattern: str, start: int):
    return next(s for s in gen.testset("spatial") if s.name.startswith(f"spatial-test-{pattern}-s{start}-"))


def test_spatial_failures_are_grouped_by_start_and_pattern():
    south_wn, north_ws = spatial("WN", 0), spatial("WS", 2)
    recs = [
        record(south_wn, success=True, aisles=("WS", "ES")),
        record(south_wn, collision=True),  # into a shelf end before any aisle
        record(south_wn, collision=True, aisles=("WS",)),  # on the supervisor's route
        record(north_ws, collision=True, aisles=("WS",), astar=("WN", "EN")),  # the blocked aisle
        record(north_ws, aisles=("WN", "EN"), astar=("WN", "EN")),  # right route, never arrived
    ]
    assert [failure_kind(r) for r in recs] == [
        None,
        "collision before any aisle",
        "collision on the route",
        "wrong aisle",
        "timeout",
    ]
    rep = failure_report(recs)
    assert rep["task"] == "spatial" and rep["rollouts"] == 5 and rep["success"] == 1
    assert rep["failures"] == {
        "wrong aisle": 1,
        "collision before any aisle": 1,
        "collision on the route": 1,
        "timeout": 1,
    }
    groups = {(g["start_y"], g["blocked"]): g for g in rep["groups"]}
    assert set(groups) == {(-4, "WN"), (4, "WS")}
    assert groups[(-4, "WN")]["rollouts"] == 3 and groups[(-4, "WN")]["success"] == 1
    assert groups[(4, "WS")]["wrong aisle"] == 1
    text = format_report(rep)
    assert text.splitlines()[0].split()[:3] == ["start", "y", "blocked"] and text.splitlines()[-1].startswith("all")
    # A report from before the records carried their pattern: found by name in the fixed test sets.
    old = [{k: v for k, v in r.items() if k != "blocked"} for r in recs]
    assert failure_report(old) == rep
    with pytest.raises(ValueError, match="record 1: missing aisles"):
        failure_report([recs[0], {k: v for k, v in recs[1].items() if k != "aisles"}])
    with pytest.raises(ValueError, match="record 0: task 'navigation' is not one infravla eval writes"):
        failure_report([{**recs[0], "task": "navigation"}])
    with pytest.raises(ValueError, match="not a test-set scenario"):
        failure_report([{**old[0], "scenario": "my-own-scene"}])


def test_semantic_failures_name_the_wrong_side():
    sc = gen.testset("semantic", "synonyms")[0]
    obj = sc.target_object()
    recs = [
        record(sc, (obj.x, obj.y), success=True),
        record(sc, (obj.x, obj.y), collision=True),
        record(sc),
    ]  # never left the start: no decision
    rep = failure_report(recs)
    assert [g["instruction"] for g in rep["groups"]] == [sc.instruction]
    assert rep["failures"] == {"wrong side": 1, "collision": 1, "timeout": 0}
    with pytest.raises(ValueError, match="mix tasks"):
        failure_report(recs + [record(spatial("WN", 0))])
    with pytest.raises(ValueError, match="record 1: missing right_quadrant"):  # semantic records need it
        failure_report([recs[0], {k: v for k, v in recs[1].items() if k != "right_quadrant"}])


def test_failures_cli(tmp_path, capsys):
    recs = [record(spatial("WN", 0), collision=True), record(spatial("EN", 1), success=True, aisles=("WS", "ES"))]
    path = tmp_path / "eval.json"
    path.write_text(json.dumps({"sr": 0.5, "records": recs}))
    assert main(["failures", str(path), "--json", "--png", str(tmp_path / "grid.png")]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["rollouts"] == 2 and rep["failures"]["collision before any aisle"] == 1
    import cv2

    img = cv2.imread(str(tmp_path / "grid.png"))
    assert img is not None and img.shape[0] > 100
    (tmp_path / "bare.json").write_text(json.dumps({"sr": 0.5}))
    assert main(["failures", str(tmp_path / "bare.json")]) == 2
    assert "no per-rollout records" in capsys.readouterr().err
    assert main(["failures", str(tmp_path / "missing.json")]) == 2
