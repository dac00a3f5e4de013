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
        assert ed.url_for("127.0.0.1") == ed.url.replace("127.0.0.1", "localhost")  # a process of its own
        named = SceneEditor(sc, public_host="lab-server")  # exposed: browsers use the name given, as the viewer's
        try:
            assert named.url == named.url_for("lab-server") == f"http://lab-server:{named.port}/"
        finally:
            named.close()
        assert ed.apply("goal", sc.goal.x, sc.goal.y - 1.0) and ed.version == 1 and ed.error is None
        assert ed.scenario.goal.y == pytest.approx(sc.goal.y - 1.0)
        before = ed.scenario
        assert not ed.apply("start", 0.0, 100.0)  # off the floor
        assert "off the floor" in ed.error and ed.scenario == before and ed.version == 1
        ed.set_scenario(sc)  # an edit made in the form
        assert ed.scenario == sc and ed.error is None
    finally:
        ed.close()


def test_the_editor_draws_the_scenarios_facility_and_a_dragged_camera_makes_a_facility_of_its_own(tmp_path):
    from infravla import floorplan as fp

    large = fp.load_facility("large")
    sc = gen.testset("spatial", "test", facility=large)[0]
    ed = SceneEditor(sc, facility_dir=str(tmp_path / "facilities"))
    try:
        assert ed._hall is large  # the larger hall, not the paper's
        cam = large.cameras[0]
        assert ed.apply(f"camera:{cam.name}", cam.eye[0] + 2.0, cam.eye[1] - 1.0), ed.error
        f = ed.scenario.floorplan
        moved = next(c for c in f.cameras if c.name == cam.name)
        assert moved.eye == (cam.eye[0] + 2.0, cam.eye[1] - 1.0, cam.eye[2])
        assert moved.target[:2] == (cam.target[0] + 2.0, cam.target[1] - 1.0)  # it looks the same way
        assert [c for c in f.cameras if c.name != cam.name] == [c for c in large.cameras if c.name != cam.name]
        assert f.name.startswith("large-cams-") and ed._hall is f and ed.version == 1
        path = tmp_path / "facilities" / f"{f.name}.json"
        assert ed.scenario.facility == str(path) and fp.load_facility(path) == f  # a file the CLI can read
        assert ed.scenario.blockers == sc.blockers and ed.scenario.start == sc.start
        before = ed.scenario
        assert not ed.apply(f"camera:{cam.name}", 500.0, 0.0)  # off the hall: explained, nothing changes
        assert "outside the hall" in ed.error and ed.scenario == before and ed.version == 1
        ed.set_scenario(gen.testset("spatial", "test")[0])  # back to the paper's hall
        assert ed._hall is fp.PAPER
    finally:
        ed.close()
    fixed = SceneEditor(sc, facility_dir=None)
    try:
        assert not fixed.apply(f"camera:{cam.name}", 0.0, 0.0) and "does not move cameras" in fixed.error
    finally:
        fixed.close()
