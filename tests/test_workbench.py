"""The Streamlit workbench under streamlit.testing: every page, invalid edits, a rollout, the 3D sync."""

import sys
import time
from pathlib import Path

import pytest
from streamlit.testing.v1 import AppTest

from infravla.viz.recording import recording_entities, verify_recording

APP = str(Path(__file__).resolve().parents[1] / "workbench" / "app.py")
PAGES = ["Scenario", "Rollout", "Counterfactual swap", "Attribution"]


def _app(tmp_path) -> AppTest:
    at = AppTest.from_file(APP, default_timeout=180)
    sys.argv = ["app.py", "--recordings", str(tmp_path / "recordings")]  # the app's own options
    at.run()
    assert not at.exception, at.exception
    return at


def _key(at, name: str) -> str:
    return f"r{at.session_state['rev']}:{name}"


def _errors(at) -> list[str]:
    return [e.value for e in at.error]


@pytest.fixture
def at(tmp_path):
    return _app(tmp_path)


def _run_and_wait(at, max_steps: int):
    """Press Run with ``max_steps`` and wait for the rollout job to end; returns the job."""
    at.slider(key="max_steps").set_value(max_steps).run()
    at.button(key="run").click().run()
    job = at.session_state["job"]
    deadline = time.monotonic() + 180
    while not job.done and time.monotonic() < deadline:
        time.sleep(0.3)
    assert job.done
    return job


@pytest.mark.parametrize("page", PAGES)
def test_every_page_renders(at, page):
    at.sidebar.radio(key="page").set_value(page).run()
    assert not at.exception, at.exception
    assert not _errors(at)
    assert at.header[0].value.startswith(page.split()[0])
    assert len(at.caption) >= 2  # each page explains itself


def test_an_invalid_semantic_edit_is_explained_and_loses_nothing(at):
    before = at.session_state["scenario"]
    barrel_aisle = at.selectbox(key=_key(at, "obj_barrel_aisle")).value
    at.selectbox(key=_key(at, "obj_box_aisle")).set_value(barrel_aisle).run()  # two objects in one aisle
    errs = _errors(at)
    assert errs and "both in aisle" in errs[0] and "last valid scenario is kept" in errs[0]
    assert at.session_state["scenario"] == before
    at.text_input(key=_key(at, "instruction")).set_value("   ").run()  # the box error still shows first
    assert at.session_state["scenario"] == before


def test_an_invalid_spatial_edit_is_explained(at):
    at.segmented_control(key=_key(at, "task")).set_value("spatial").run()
    sc = at.session_state["scenario"]
    assert sc.task == "spatial"
    at.number_input(key=_key(at, "start_y")).set_value(0.0).run()  # still in the west end area: valid
    at.number_input(key=_key(at, "start_x")).set_value(-17.0).run()  # inside the middle shelf of the west row
    errs = _errors(at)
    assert errs and errs[0].startswith("start:") and "inside an obstacle" in errs[0]
    assert at.session_state["scenario"].start.x == pytest.approx(sc.start.x, abs=1e-3)
    at.number_input(key=_key(at, "start_x")).set_value(sc.start.x).run()
    # sealing both aisles of a row leaves no way through: the supervisor's reachability check says so
    at.checkbox(key=_key(at, "blk_EN_on")).check().run()
    at.checkbox(key=_key(at, "blk_ES_on")).check().run()
    errs = _errors(at)
    assert errs and "goal" in errs[0]
    assert set(at.session_state["scenario"].blocked_aisles) != {"EN", "ES"}


def test_a_valid_edit_becomes_the_scenario(at):
    at.selectbox(key=_key(at, "target")).set_value("box").run()
    sc = at.session_state["scenario"]
    assert sc.target == "box" and sc.instruction == "move toward the box"  # the default instruction follows
    at.text_input(key=_key(at, "instruction")).set_value("go to the carton").run()
    assert at.session_state["scenario"].instruction == "go to the carton"


def test_sampling_and_test_sets(at):
    at.number_input(key="src_seed").set_value(7).run()
    at.button(key="src_sample").click().run()
    from infravla.data.datagen import sample_scenario

    assert at.session_state["scenario"] == sample_scenario("semantic", 7)
    at.selectbox(key="src_split").set_value("synonyms").run()
    at.button(key="src_use").click().run()
    assert at.session_state["scenario"].instruction == "move toward the lift truck"  # a synonym scenario
    assert not at.exception


def test_a_drag_in_the_3d_scene_reaches_the_form(at):
    sys.path.insert(0, str(Path(APP).parent))
    import common

    editor = common.scene_editor()  # the app's cached instance
    sc = at.session_state["scenario"]
    start = sc.start
    assert editor.apply("start", start.x + 1.0, start.y)
    at.run()  # the polling fragment picks it up
    assert at.session_state["scenario"].start.x == pytest.approx(start.x + 1.0)
    assert at.number_input(key=_key(at, "start_x")).value == pytest.approx(start.x + 1.0)


def test_a_rollout_runs_streams_and_is_saved(at, tmp_path):
    at.sidebar.radio(key="page").set_value("Rollout").run()
    at.slider(key="max_steps").set_value(12).run()
    at.selectbox(key="cmp_semantic").set_value("semantic-baseline").run()  # side by side with the baseline
    at.button(key="run").click().run()
    job = at.session_state["job"]
    assert [r.checkpoint for r in job.runs] == ["semantic-stage2", "semantic-baseline"]
    deadline = time.monotonic() + 180
    while not job.done and time.monotonic() < deadline:
        time.sleep(0.3)
    assert job.done and [s.error for s in job.states] == [None, None]
    at.run()
    assert not at.exception
    rec = tmp_path / "recordings"
    for latest in (rec / "run.rrd", rec / "run-compare.rrd"):
        verify_recording(latest)
        assert {"/cctv/SE", "/plan/waypoints", "/plan/astar"} <= recording_entities(latest)
    assert len(list(rec.glob("*-semantic-stage2-*.rrd"))) == 1 and len(list(rec.glob("*-semantic-baseline-*.rrd"))) == 1
    assert sum("after 12 steps" in w.value for w in list(at.warning) + list(at.success)) == 2
    # the attribution view offers the rollout's steps and logs one into its recording
    at.sidebar.radio(key="page").set_value("Attribution").run()
    assert not at.exception and at.slider(key="attr_step").max == 11
    at.slider(key="attr_step").set_value(4).run()
    at.button(key="attr_log").click().run()
    assert not at.exception
    side = next(rec.glob("*-semantic-stage2-*.attribution.rrd"))
    verify_recording(side)
    assert {"/attribution/heatmaps", "/attribution/shares/cctv_NW"} <= recording_entities(side)
    # the swap view replays the rollout's poses with a counterfactual scene's views
    at.sidebar.radio(key="page").set_value("Counterfactual swap").run()
    assert not at.exception and at.slider(key="along_step").max == 11
    assert any("Mean gap between the two predictions" in m.value for m in at.markdown)


# --- outcomes in words (issue 37): one wording, infravla.eval.outcome.describe_outcome ---------------------
def _record(sc, poses, **kw):
    import numpy as np

    from infravla.eval.rollout import RolloutRecord
    from infravla.supervisor.planner import plan, route_aisles

    poses = np.asarray(poses, dtype=float)
    d = dict(
        scenario=sc,
        poses=poses,
        predictions=np.zeros((len(poses) - 1, 8, 4)),
        commands=np.zeros((len(poses) - 1, 2)),
        success=False,
        collision=False,
        steps=len(poses) - 1,
        shelf_clearance_m=0.5,
        aisles=route_aisles(poses[:, :2]),
        astar_aisles=route_aisles(plan(sc).path),
    )
    return RolloutRecord(**{**d, **kw})


def _spatial_swap_collision():
    """A (WS blocked) driven with B's (WN blocked) views: into WS, B's way, and onto A's blocker."""
    from infravla import floorplan as fp
    from infravla.tasks import generators as gen

    ts = {s.name: s for s in gen.testset("spatial", "test")}
    a, b = ts["spatial-test-WS-s0-g0"], ts["spatial-test-WN-s0-g0"]
    ws = fp.AISLES["WS"]
    poses = [[a.start.x, a.start.y, 0.0], [ws.x0 + 1.0, ws.center[1], 0.0], [a.blockers[0].x - 3.3, ws.center[1], 0.0]]
    return a, b, _record(a, poses, collision=True)


def _finished_job(record, swap_with=None, checkpoint="spatial-stage2"):
    from infravla.viz.jobs import RolloutJob, RunSpec

    job = RolloutJob(
        [
            RunSpec(
                label=f"{checkpoint} on {record.scenario.name}",
                policy=None,
                scenario=record.scenario,
                swap_with=swap_with,
                checkpoint=checkpoint,
            )
        ],
        max_steps=300,
    )
    job.states[0].record, job.states[0].done = record, True
    return job


def _swapped(rec, a, b):
    from infravla.eval.outcome import describe_outcome
    from infravla.probes.counterfactual import swap_follows

    return describe_outcome(rec, swap=(a, b), follows=swap_follows(a, b, rec))


def test_describe_outcome_words_a_collision_and_the_aisles():
    from infravla.eval.outcome import aisles_phrase, describe_outcome

    a, b, rec = _spatial_swap_collision()
    plain = describe_outcome(rec)
    assert "collision" in plain and "the blocker in WS" in plain and a.name in plain
    assert "through WS" in plain and "A*'s route goes through WN then ES" in plain
    swapped = _swapped(rec, a, b)
    assert "A's blocker in WS" in swapped and "B's route" in swapped and "B's cameras" in swapped
    assert "[" not in swapped and "'WS'" not in swapped  # no Python list syntax
    assert aisles_phrase(["WS", "EN"]) == "through WS then EN" and aisles_phrase([]) == "through no aisle"
    timeout = describe_outcome(_record(a, rec.poses))
    assert "timeout" in timeout and "still on its way" in timeout


def test_the_rollout_page_words_outcomes_with_the_one_function(at):
    a, b, rec = _spatial_swap_collision()
    at.session_state["job"] = _finished_job(rec, swap_with=b)
    at.session_state["job_reported"] = True
    at.sidebar.radio(key="page").set_value("Rollout").run()
    assert not at.exception, at.exception
    shown = [w.value for w in at.warning]
    assert _swapped(rec, a, b) in shown
    assert not any("neither route" in m.value or "taken: [" in m.value for m in at.markdown)


def test_the_swap_page_says_whose_cameras_the_closed_loop_followed(at):
    from infravla.probes.counterfactual import counterfactual_of

    a = at.session_state["scenario"]  # semantic-test-000-barrel
    b = counterfactual_of(a)  # the barrel trades places with an object in another quarter of the hall
    o = b.target_object()
    rec = _record(a, [[a.start.x, a.start.y, a.start.yaw], [o.x * 0.5, o.y, 0.0], [o.x - 1.5, o.y, 0.0]])
    at.session_state["job"] = _finished_job(rec, swap_with=b, checkpoint="semantic-stage1")
    at.session_state["job_reported"] = True
    at.session_state["swap_pair"] = (a, b)
    at.sidebar.radio(key="page").set_value("Counterfactual swap").run()
    assert not at.exception, at.exception
    said = _swapped(rec, a, b)
    assert said in [w.value for w in at.warning]
    assert "**B's way**" in said and "timeout" in said and "[" not in said
    assert not any("neither route" in m.value for m in at.markdown)


# --- the Scenario page's messages, the instruction, the edited name, first-run guidance (issue 37) ---------
def test_an_overlap_is_named_by_kind_and_a_corrected_field_clears_it(at):
    sc = at.session_state["scenario"]
    assert [o.kind for o in sc.objects][:1] == ["barrel"]
    barrel_aisle = at.selectbox(key=_key(at, "obj_barrel_aisle")).value
    along = at.slider(key=_key(at, f"obj_barrel_along_{barrel_aisle}")).value
    box_aisle = at.selectbox(key=_key(at, "obj_box_aisle")).value
    at.selectbox(key=_key(at, "obj_box_aisle")).set_value(barrel_aisle).run()
    at.slider(key=_key(at, f"obj_box_along_{barrel_aisle}")).set_value(along).run()  # onto the barrel
    errs = _errors(at)
    assert errs and errs[0].startswith("The box overlaps the barrel (objects[0])"), errs
    assert "objects[2]: overlaps" not in errs[0]
    at.selectbox(key=_key(at, "obj_box_aisle")).set_value(box_aisle).run()  # corrected
    assert not _errors(at)


def test_a_field_corrected_back_to_the_scenario_clears_its_message(at):
    at.segmented_control(key=_key(at, "task")).set_value("spatial").run()
    at.number_input(key=_key(at, "start_y")).set_value(0.0).run()
    x0 = at.session_state["scenario"].start.x
    at.number_input(key=_key(at, "start_x")).set_value(-17.0).run()  # inside the middle shelf of the west row
    assert _errors(at)
    at.number_input(key=_key(at, "start_x")).set_value(x0).run()  # exactly the last valid scenario again
    assert not _errors(at)


def test_a_range_error_is_shown_as_text_next_to_its_field(at):
    field = at.number_input(key=_key(at, "start_x"))
    assert field.max is None and field.min is None  # a limited box only turns red, the reason on hover
    x0 = at.session_state["scenario"].start.x
    field.set_value(100.0).run()
    errs = _errors(at)
    assert errs and errs[0].startswith("start: (100.00,") and "off the floor" in errs[0]
    assert at.session_state["scenario"].start.x == x0
    at.number_input(key="src_seed").set_value(-1).run()
    assert any("seed -1: must lie in [0, " in e for e in _errors(at))


def test_choosing_a_target_rewrites_a_default_instruction_only(at):
    at.selectbox(key=_key(at, "target")).set_value("box").run()
    assert at.text_input(key=_key(at, "instruction")).value == "move toward the box"  # what the field reads
    assert at.session_state["scenario"].instruction == "move toward the box"
    at.text_input(key=_key(at, "instruction")).set_value("go to the carton").run()
    at.selectbox(key=_key(at, "target")).set_value("forklift").run()
    assert at.text_input(key=_key(at, "instruction")).value == "go to the carton"  # typed: left alone
    assert at.session_state["scenario"].instruction == "go to the carton"


def test_a_typed_instruction_shows_what_the_default_policy_hears(at):
    """The default semantic checkpoint grounds a typed instruction to one it was trained on: the page says
    which, and warns when that is not the target object."""
    at.selectbox(key=_key(at, "target")).set_value("box").run()
    at.text_input(key=_key(at, "instruction")).set_value("could you please go to the box?").run()
    assert any("hears it as “move toward the box”" in c.value for c in at.caption)
    assert not any("head elsewhere" in w.value for w in at.warning)
    at.text_input(key=_key(at, "instruction")).set_value("drive to the forklift").run()
    assert any("“move toward the forklift”" in w.value and "not the box" in w.value for w in at.warning)


def test_an_edited_scenario_is_named_as_such(at):
    name = at.session_state["scenario"].name
    at.number_input(key=_key(at, "start_y")).set_value(0.5).run()
    sc = at.session_state["scenario"]
    assert sc.name == f"edited from {name}" and sc.start.y == 0.5
    assert any(f"edited from {name}" in m.value for m in at.sidebar.markdown)
    at.number_input(key=_key(at, "start_y")).set_value(1.0).run()  # an edit of the edit
    assert at.session_state["scenario"].name == f"edited from {name}"
    at.sidebar.radio(key="page").set_value("Rollout").run()
    assert any(f"edited from {name}" in m.value for m in at.markdown)


def test_first_run_guidance_and_full_width_pickers(at):
    assert any("then open **Rollout**" in i.value and "press **Run**" in i.value for i in at.info)
    at.sidebar.radio(key="page").set_value("Attribution").run()
    narrow = [sb.key for col in at.columns if col.weight < 0.4 for sb in col.selectbox]
    assert "attr_output" not in narrow  # "lateral offset of the 5th (executed) waypoint" is not cut off


def test_plan_view_labels_are_readable_when_the_image_is_shown_in_a_column():
    import cv2

    from infravla.tasks import generators as gen
    from infravla.viz import plan

    sc = gen.testset("semantic", "test")[0]
    img = plan.plan_view(sc)
    # the page shows the plan about 450 px wide: an object's name must still be 6 px or more tall there
    (_, h), _ = cv2.getTextSize("barrel", plan.FONT, plan.LABEL_SCALE, 2)
    assert h * 450 / img.shape[1] >= 6
    for line in plan.legend_lines(sc):  # and every legend line fits the image's width
        (w, _), _ = cv2.getTextSize(line, plan.FONT, plan.LEGEND_SCALE, 2)
        assert w < img.shape[1]


# --- state that persists, one rollout at a time, results to take away (issue 37) -----------------------
def test_an_edit_survives_a_page_switch_and_a_reload(at, tmp_path):
    at.number_input(key=_key(at, "start_y")).set_value(0.5).run()
    edited = at.session_state["scenario"]
    assert edited.start.y == 0.5 and edited.name.startswith("edited from ")
    at.sidebar.radio(key="page").set_value("Rollout").run()
    at.selectbox(key="ckpt_semantic").set_value("semantic-stage1").run()
    at.sidebar.radio(key="page").set_value("Scenario").run()
    assert at.session_state["scenario"] == edited  # coming back kept the edit (it used to reset the form)
    assert at.number_input(key=_key(at, "start_y")).value == 0.5
    sid = at.query_params["session"]
    # a reload: a new script session with the same URL
    again = AppTest.from_file(APP, default_timeout=180)
    again.query_params["session"] = sid
    again.run()
    assert not again.exception, again.exception
    assert again.session_state["scenario"] == edited
    again.sidebar.radio(key="page").set_value("Rollout").run()
    assert again.selectbox(key="ckpt_semantic").value == "semantic-stage1"  # the chosen checkpoint too
    # another tab (no id in its URL) starts from the defaults
    other = _app(tmp_path)
    assert other.query_params["session"] != sid and other.session_state["scenario"] != edited


def test_a_session_id_from_the_url_never_names_another_path(tmp_path):
    from infravla.viz.session import load_session, save_session

    save_session(tmp_path, "0123456789abcdef", {"x": 1})
    assert load_session(tmp_path, "0123456789abcdef") == {"x": 1}
    assert load_session(tmp_path, "../../etc/passwd") is None
    (tmp_path / ".sessions" / "fedcba9876543210.json").write_bytes(b"\xff[[[")
    assert load_session(tmp_path, "fedcba9876543210") is None  # unreadable: the defaults, not a crash
    with pytest.raises(ValueError):
        save_session(tmp_path, "../x", {})


def test_a_finished_rollout_is_in_the_history_with_its_downloads(at, tmp_path):
    at.sidebar.radio(key="page").set_value("Rollout").run()
    at.slider(key="max_steps").set_value(10).run()
    at.button(key="run").click().run()
    job = at.session_state["job"]
    assert at.sidebar.button(key="stop_sidebar")  # the running rollout can be stopped from the sidebar
    assert job.wait(180)
    at.run()
    assert not at.exception, at.exception
    labels = {b.label for b in at.get("download_button")}
    assert {"Recording (.rrd)", "Record (JSON)", "Plan view (PNG)"} <= labels
    from infravla.viz.session import read_history

    (entry,) = read_history(tmp_path / "recordings")
    assert entry["checkpoint"] == "semantic-stage2" and entry["steps"] == job.states[0].record.steps <= 10
    assert entry["recording"] == str(job.states[0].saved.path) and Path(entry["recording"]).exists()
    assert f"after {entry['steps']} steps" in entry["outcome"]
    assert any("Earlier rollouts (1)" in e.label for e in at.expander)
    # an earlier rollout re-opens in a viewer, which fetches it from the viewer's own local server
    at.toggle(key="history_open").set_value(True).run()
    assert not at.exception, at.exception
    frame = next(f for f in at.get("iframe") if "recordings%2F" in f.proto.src)
    import urllib.parse
    import urllib.request

    rrd = urllib.parse.unquote(frame.proto.src.split("url=")[1].split("&")[0])
    with urllib.request.urlopen(rrd, timeout=10) as r:
        assert r.read() == Path(entry["recording"]).read_bytes()


def test_one_rollout_at_a_time_across_pages(at):
    """While a rollout runs, the swap page cannot start another, and Stop ends it within a step or two."""
    at.sidebar.radio(key="page").set_value("Rollout").run()
    at.slider(key="max_steps").set_value(150).run()
    at.button(key="run").click().run()
    job = at.session_state["job"]
    at.sidebar.radio(key="page").set_value("Counterfactual swap").run()
    assert not at.exception, at.exception
    assert at.button(key="swap_drive").disabled
    while job.states[0].step < 3 and not job.done:
        time.sleep(0.05)
    at.sidebar.button(key="stop_sidebar").click().run()
    stopped_at = job.states[0].step
    assert job.wait(60)
    assert job.states[0].record.extra.get("stopped") and job.states[0].record.steps <= stopped_at + 2
    at.run()
    assert not at.button(key="swap_drive").disabled


def test_the_swap_page_draws_both_scenes(at):
    at.sidebar.radio(key="page").set_value("Counterfactual swap").run()
    assert not at.exception, at.exception
    text = " ".join(c.caption for im in at.get("image") for c in im.proto.imgs)
    assert "A's scene, the robot driven" in text and "B's scene, whose ceiling views the policy is shown" in text


def test_a_reload_re_attaches_to_the_running_rollout(at):
    at.sidebar.radio(key="page").set_value("Rollout").run()
    at.slider(key="max_steps").set_value(100).run()
    at.button(key="run").click().run()
    job = at.session_state["job"]
    again = AppTest.from_file(APP, default_timeout=180)
    again.query_params["session"] = at.query_params["session"]
    again.run()
    again.sidebar.radio(key="page").set_value("Rollout").run()
    assert not again.exception, again.exception
    assert again.session_state["job"] is job  # the same rollout, not a new one
    assert again.button(key="run").disabled != job.done
    job.stop.set()
    assert job.wait(60)


def test_a_users_own_policy_runs_in_the_workbench(tmp_path):
    """A policy that is not part of the package (examples/rule_based.py), named with --policy: offered in
    the selectors of its task, rolled out side by side with a shipped checkpoint, recorded, and its
    swap view drawn, and one step attributed over its ceiling pixels into a recording."""
    root = str(Path(APP).resolve().parents[1])
    sys.path.insert(0, root)  # examples/ is importable from the project folder, as in the app
    try:
        at = AppTest.from_file(APP, default_timeout=180)
        sys.argv = ["app.py", "--recordings", str(tmp_path / "recordings"), "--policy", "examples.rule_based:make"]
        at.run()
        at.segmented_control(key=_key(at, "task")).set_value("spatial").run()
        at.sidebar.radio(key="page").set_value("Rollout").run()
        assert "examples.rule_based:make" in at.selectbox(key="ckpt_spatial").options
        at.selectbox(key="ckpt_spatial").set_value("examples.rule_based:make").run()
        at.selectbox(key="cmp_spatial").set_value("spatial-stage2").run()
        job = _run_and_wait(at, 8)
        assert [s.error for s in job.states] == [None, None], [s.error for s in job.states]
        at.run()
        assert not at.exception
        verify_recording(tmp_path / "recordings" / "run.rrd")
        at.sidebar.radio(key="page").set_value("Counterfactual swap").run()
        assert not at.exception and not _errors(at)
        # a black box is attributed over its ceiling pixels by occlusion, drawn and logged like the tokens
        at.sidebar.radio(key="page").set_value("Attribution").run()
        assert not at.exception and not _errors(at)
        assert any("Policy: **examples.rule_based:make**" in m.value for m in at.markdown)
        assert at.selectbox(key="attr_method").options == ["ceiling pixels (occlusion, any policy)"]
        at.slider(key="attr_step").set_value(2).run()
        at.button(key="attr_log").click().run()
        assert not at.exception
        side = next((tmp_path / "recordings").glob("*.attribution.rrd"))
        verify_recording(side)
        assert {"/attribution/pixel_heatmaps", "/attribution/pixel_shares/NW"} <= recording_entities(side)
    finally:
        sys.path.remove(root)


def test_a_hall_with_policies_of_its_own_starts_the_rollout_page_on_them(at):
    """issue 41: in `large` the Rollout page offers and starts on the checkpoint trained there, for both
    tasks, and the paper's hall keeps its own choice."""
    at.sidebar.radio(key="page").set_value("Rollout").run()
    assert at.selectbox(key="ckpt_semantic").value == "semantic-stage2"
    at.sidebar.radio(key="page").set_value("Scenario").run()
    at.selectbox(key=_key(at, "facility")).set_value("large").run()
    at.sidebar.radio(key="page").set_value("Rollout").run()
    assert not at.exception, at.exception
    box = at.selectbox(key="ckpt_semantic_large")
    assert box.value == "large-semantic-stage2" and "semantic-stage2" in box.options
    at.sidebar.radio(key="page").set_value("Scenario").run()
    at.segmented_control(key=_key(at, "task")).set_value("spatial").run()  # the hall stays `large`
    at.sidebar.radio(key="page").set_value("Rollout").run()
    assert not at.exception, at.exception
    box = at.selectbox(key="ckpt_spatial_large")
    assert box.value == "large-spatial-stage2" and "spatial-stage2" in box.options


def test_a_facility_is_chosen_edited_and_driven_in_with_its_cameras(at, tmp_path):
    """issue 41: the Scenario page's facility selector, a form that follows the facility, a camera
    dragged in the 3D scene making a facility file, and a paper policy shown four of its eight cameras."""
    at.selectbox(key=_key(at, "facility")).set_value("large").run()
    assert not at.exception, at.exception
    sc = at.session_state["scenario"]
    assert sc.facility == "large" and sc.name.startswith("large-semantic-test")
    aisle = at.selectbox(key=_key(at, f"obj_{sc.target}_aisle"))
    assert set(aisle.options) == {"WN", "WS", "CN", "CS", "EN", "ES", "elsewhere"}
    at.segmented_control(key=_key(at, "task")).set_value("spatial").run()  # the task changes, the hall stays
    assert at.session_state["scenario"].facility == "large"
    assert at.checkbox(key=_key(at, "blk_CN_on")) is not None
    sys.path.insert(0, str(Path(APP).parent))
    import common

    editor = common.scene_editor()
    editor.set_scenario(at.session_state["scenario"])
    cam = editor.scenario.floorplan.cameras[0]
    assert editor.apply(f"camera:{cam.name}", cam.eye[0] + 1.0, cam.eye[1])
    at.run()  # the polling fragment picks the moved camera up
    sc = at.session_state["scenario"]
    moved = Path(sc.facility)
    # beside the recordings (of the app that made the cached editor: an earlier test's, in this process)
    assert moved.parent.name == "facilities" and moved.parent.parent.name == "recordings" and moved.exists()
    assert sc.floorplan.cameras[0].eye[0] == pytest.approx(cam.eye[0] + 1.0)
    assert at.selectbox(key=_key(at, "facility")).value == sc.facility  # offered as the current facility
    at.sidebar.radio(key="page").set_value("Rollout").run()
    box = at.selectbox(key="ckpt_spatial_large")
    assert box.value == "large-spatial-stage2"  # a camera moved: still the hall's own policy first
    box.set_value("spatial-stage2").run()  # a paper policy, shown four of the hall's eight cameras
    picker = at.multiselect(key=f"cams_spatial-stage2_{sc.floorplan.name}")
    assert picker.value == ["NW", "NE", "SW", "SE"] and len(picker.options) == 8
    picker.set_value(["NW", "NE"]).run()  # two views for a four-view policy: explained, Run disabled
    assert any("reads 4 distinct ceiling views" in e for e in _errors(at)) and at.button(key="run").disabled
    at.multiselect(key=f"cams_spatial-stage2_{sc.floorplan.name}").set_value(["NW", "NE", "SW", "SE"]).run()
    job = _run_and_wait(at, 6)
    assert [s.error for s in job.states] == [None]
    assert job.states[0].record.scenario.facility == sc.facility
    latest = tmp_path / "recordings" / "run.rrd"
    assert {"/cctv/CNW", "/cctv/CSE"} <= recording_entities(latest)  # the hall's eight views are recorded
