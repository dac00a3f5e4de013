"""The viser scene editor: drags and clicks become validated scenario edits."""

import pytest

from infravla.tasks import generators as gen
from infravla.tasks.scenario import ScenarioError
from infravla.viz.scene3d import SceneEditor, edited, retargeted


def test_edits_are_validated():
    sc = gen.testset("semantic", "test")[0]
    box = next(o for o in sc.objects if o.kind == "box")
    moved = edited(sc, "object:box", box.x + 1.0, box.y)
    assert next(o for o in moved.objects if o.kind == "box").x == pytest.approx(box.x + 1.0)
    with pytest.raises(ScenarioError, match="shelf"):
        edited(sc, "object:box", -17.0, 0.0)  # the middle shelf of the west row
    with pytest.raises(ScenarioError, match="goal"):
        edited(sc, "goal", 0.0, 0.0)  # a semantic scenario has no goal pose
    re = retargeted(sc, "box")
    assert re.target == "box" and re.instruction == "move toward the box"


def test_the_editor_takes_valid_drags_and_snaps_back_from_invalid_ones():
    sc = gen.testset("spatial", "test")[0]
    ed = SceneEditor(sc)
    try:
        assert ed.url.startswith("http://127.0.0.1:")
        assert ed.apply("goal", sc.goal.x, sc.goal.y - 1.0) and ed.version == 1 and ed.error is None
        assert ed.scenario.goal.y == pytest.approx(sc.goal.y - 1.0)
        before = ed.scenario
        assert not ed.apply("start", 0.0, 100.0)  # off the floor
        assert "off the floor" in ed.error and ed.scenario == before and ed.version == 1
        ed.set_scenario(sc)  # an edit made in the form
        assert ed.scenario == sc and ed.error is None
    finally:
        ed.close()
