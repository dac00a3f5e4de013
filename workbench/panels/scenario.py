"""Scenario editor: the form, load / save / sample / test set, the plan view and the 3D scene (viser)."""

from __future__ import annotations

import math

import common
import streamlit as st

from infravla import floorplan as fp
from infravla import geometry as geo
from infravla.data.datagen import sample_scenario
from infravla.tasks import editing as ed
from infravla.tasks import generators as gen
from infravla.tasks.scenario import Scenario, ScenarioError, default_instruction

SEED_MAX = 2**31 - 1
SPLITS = {
    "semantic": ("test", "ood", "anystart", "synonyms", "synonyms-blind", "phrasing", "phrasing-blind"),
    "spatial": ("test", "ood", "anystart"),
}


def _k(name: str) -> str:
    return f"r{common.rev()}:{name}"  # a new revision (external change) rebuilds every widget from the scenario


def _touched() -> set:
    """The form groups the user changed in this revision: untouched ones keep the scenario's exact values
    (the widgets' steps would otherwise round a loaded scenario by a few centimetres)."""
    t = st.session_state.setdefault("touched", {})
    return t.setdefault(common.rev(), set())


def _touch(group: str) -> None:
    _touched().add(group)


def message(e: ScenarioError) -> str:
    """A validation error as the form shows it: an object's or blocker's error names it by kind in its reason
    ("the box overlaps the barrel (objects[0])"), so the index is not repeated in front; other fields keep
    their name ("start: ... is off the floor")."""
    if e.field.startswith(("objects[", "blockers[")) and e.field.endswith("]"):
        return e.reason[:1].upper() + e.reason[1:]
    return f"{e.field}: {e.reason}"


def _errors(owner: str) -> None:
    err = st.session_state.get("form_error")
    if err and err[0] == owner:
        st.error(err[1], icon="⚠️")


def _sources(sc: Scenario) -> None:
    with st.expander("Load, save, sample or pick a test scenario", expanded=False):
        c1, c2, c3 = st.columns([1, 2, 1])
        split = c1.selectbox(
            "Test split",
            SPLITS[sc.task],
            key="src_split",
            help="the fixed evaluation scenarios of `infravla eval --split`",
        )
        names = common.testset_names(sc.task, split, sc.facility)
        name = c2.selectbox("Test scenario", names, key=f"src_name_{sc.task}_{split}_{sc.facility}")
        if c3.button("Use it", key="src_use", help="replace the current scenario with this test scenario"):
            common.set_scenario(common.testset_scenario(sc.task, split, name, sc.facility))
            st.rerun()
        c1, c2 = st.columns([1, 1])
        seed = c1.number_input(
            "Seed",
            value=0,
            step=1,
            key="src_seed",
            help=f"the same seed always draws the same scenario (0 to {SEED_MAX})",
        )
        bad_seed = not 0 <= seed <= SEED_MAX
        if bad_seed:
            c1.error(f"seed {seed}: must lie in [0, {SEED_MAX}]", icon="⚠️")
        if c2.button(
            "Sample a random scenario", key="src_sample", help="drawn like the training data", disabled=bad_seed
        ):
            common.set_scenario(sample_scenario(sc.task, int(seed), facility=sc.facility))
            st.rerun()
        up = st.file_uploader("Load a scenario JSON (docs/scenario.md)", type=["json"], key="src_upload")
        if up is not None and st.session_state.get("src_upload_done") != up.file_id:
            st.session_state["src_upload_done"] = up.file_id
            try:
                common.set_scenario(Scenario.from_json(up.getvalue().decode("utf-8", errors="replace")))
                st.session_state.pop("load_error", None)
                st.rerun()
            except ScenarioError as e:
                st.session_state["load_error"] = f"{up.name}: {e}"
        if st.session_state.get("load_error"):
            st.error(st.session_state["load_error"], icon="⚠️")
        st.download_button(
            "Save the scenario as JSON",
            sc.to_json() + "\n",
            file_name=f"{common.file_stem(sc)}.json",
            mime="application/json",
            key="src_save",
        )


def _coordinate(where, axis: str, label: str, value: float, key: str, touched: str) -> float:
    """A number box for a world coordinate (``axis`` "x" or "y") of the current facility's floor, its
    range in the help text.

    No min / max on it: an out-of-range value reaches the scenario check, whose reason is shown as text next
    to the field (a limited number box only turns red with the reason on hover)."""
    f = common.base().floorplan
    lo, hi = (f.x_min, f.x_max) if axis == "x" else (f.y_min, f.y_max)
    return where.number_input(
        label,
        value=float(value),
        step=0.5,
        key=_k(key),
        on_change=_touch,
        args=(touched,),
        help=f"{lo:g} to {hi:g}",
    )


def _pose_inputs(label: str, pose, key: str, yaw: bool = True) -> dict:
    c1, c2, c3 = st.columns(3)
    x = _coordinate(c1, "x", f"{label} x (m, east)", pose.x, f"{key}_x", key)
    y = _coordinate(c2, "y", f"{label} y (m, north)", pose.y, f"{key}_y", key)
    out = {"x": round(x, 3), "y": round(y, 3), "yaw": float(pose.yaw)}
    if yaw:
        deg = c3.slider(
            f"{label} heading (deg, 0 = east)",
            -180,
            180,
            int(round(math.degrees(pose.yaw))),
            5,
            key=_k(f"{key}_yaw"),
            on_change=_touch,
            args=(key,),
        )
        out["yaw"] = round(math.radians(deg), 4)
    return out if key in _touched() else pose.to_dict()


def _semantic_form(b: Scenario, doc: dict) -> dict:
    st.markdown("**Objects**: one per aisle (the task's rule); where each stands along its aisle.")
    placements = {}
    f = b.floorplan
    kinds = [k for k in geo.OBJECT_KINDS if k in f.object_kinds]
    for kind in kinds:
        o = next((o for o in b.objects if o.kind == kind), None)
        aisle0, along0, off0 = ed.object_slot(o.x, o.y, f) if o else (ed.ELSEWHERE, 0.0, 0.0)
        c1, c2, c3, c4 = st.columns([1.6, 2, 2, 1.3])  # the aisle box wide enough for "elsewhere"
        choices = list(f.aisle_names) + [ed.ELSEWHERE]
        aisle = c1.selectbox(
            geo.OBJECT_NAMES[kind],
            choices,
            choices.index(aisle0),
            key=_k(f"obj_{kind}_aisle"),
            on_change=_touch,
            args=(kind,),
            help="the aisle it stands in (or 'elsewhere' for a free x, y)",
        )
        same = aisle == aisle0
        if aisle == ed.ELSEWHERE:
            along = _coordinate(c2, "x", "x (m)", o.x if o else 0.0, f"obj_{kind}_x", kind)
            off = _coordinate(c3, "y", "y (m)", o.y if o else 0.0, f"obj_{kind}_y", kind)
        else:
            # a different aisle than the scenario's starts in its outer half (where the task places objects)
            length = ed.aisle_length(aisle, f)
            west = f.aisles[aisle].center[0] < 0
            default_along = along0 if same else (0.25 * length if west else 0.75 * length)
            along = c2.slider(
                "along the aisle (m from its west end)",
                0.0,
                round(length, 2),
                round(float(default_along), 2),
                0.1,
                key=_k(f"obj_{kind}_along_{aisle}"),
                on_change=_touch,
                args=(kind,),
            )
            off = c3.slider(
                "north of the centre line (m)",
                -ed.max_offset(f),
                ed.max_offset(f),
                round(float(off0 if same else 0.0), 2),
                0.05,
                key=_k(f"obj_{kind}_off_{aisle}"),
                on_change=_touch,
                args=(kind,),
            )
        yaw = c4.slider(
            "yaw (deg)",
            -180,
            180,
            int(round(math.degrees(o.yaw if o else 0.0))),
            5,
            key=_k(f"obj_{kind}_yaw"),
            on_change=_touch,
            args=(kind,),
        )
        placements[kind] = (aisle, along, off, math.radians(yaw))
        _errors(f"object:{kind}")
    touched = _touched()
    doc = ed.with_objects(doc, placements, f)
    placed = {o["kind"]: o for o in doc["objects"]}
    order = [o.kind for o in b.objects] + [k for k in placed if k not in {o.kind for o in b.objects}]
    doc["objects"] = [
        placed[k]
        if k in touched or k not in {o.kind for o in b.objects}
        else next(o.to_dict() for o in b.objects if o.kind == k)
        for k in order
    ]
    st.markdown("**Goal**: the object to reach and the instruction the robot is given.")
    c1, c2 = st.columns([1, 2])
    target = c1.selectbox(
        "Target object",
        kinds,
        kinds.index(b.target),
        format_func=geo.OBJECT_NAMES.get,
        key=_k("target"),
        on_change=_target_changed,
    )
    text = c2.text_input(
        "Instruction (free text: try a synonym, paper Table III)",
        b.instruction,
        key=_k("instruction"),
        on_change=_touch,
        args=("instruction",),
    )
    _errors("target")
    _errors("instruction")
    common.show_heard_as(st, common.DEFAULTS["semantic"][0], text, target)
    st.markdown("**Start** (the semantic start is the facility's middle area, facing east)")
    start = _pose_inputs("start", b.start, "start")
    _errors("start")
    return {**doc, "target": target, "instruction": text, "start": start}


def _target_changed() -> None:
    """A new target rewrites the instruction field while it still holds a default template ("move toward
    the barrel"); an instruction the user typed is left alone."""
    _touch("target")
    key = _k("instruction")
    current = st.session_state.get(key, common.base().instruction)
    if current in {default_instruction(k) for k in geo.OBJECT_KINDS}:
        st.session_state[key] = default_instruction(st.session_state[_k("target")])


def _spatial_form(b: Scenario, doc: dict) -> dict:
    st.markdown("**Blocked aisles**: a barrier with a forklift in front seals the aisle at x.")
    blocked = {}
    current = {bl.aisle: bl.x for bl in b.blockers}
    f = b.floorplan
    for aisle in f.aisle_names:
        lo, hi = ed.blocker_limits(aisle, f)
        far = gen.blocker_x_range(aisle, f)
        c1, c2 = st.columns([1, 3])
        on = c1.checkbox(
            f"{aisle} blocked", aisle in current, key=_k(f"blk_{aisle}_on"), on_change=_touch, args=(aisle,)
        )
        x = c2.slider(
            f"{aisle} barrier x (m)",
            round(lo, 2),
            round(hi, 2),
            round(float(current.get(aisle, (far[0] + far[1]) / 2)), 2),
            0.1,
            key=_k(f"blk_{aisle}_x"),
            disabled=not on,
            on_change=_touch,
            args=(aisle,),
            help=f"the task places blockers in the far third, x in [{far[0]:.1f}, {far[1]:.1f}], out of the on-board camera's reach",
        )
        if on:
            blocked[aisle] = x if aisle in _touched() or aisle not in current else current[aisle]
        _errors(f"blocker:{aisle}")
    doc = ed.with_blockers(doc, blocked)
    st.markdown("**Start** (west end) and **goal** (east end)")
    start = _pose_inputs("start", b.start, "start")
    _errors("start")
    goal = _pose_inputs("goal", b.goal, "goal", yaw=False)
    _errors("goal")
    return {**doc, "start": start, "goal": goal}


def _facility_label(name: str) -> str:
    try:
        f = fp.load_facility(name)
    except fp.FacilityError:
        return name
    cams = f"{len(f.cameras)} ceiling cameras"
    return f"{name}: {f.hall_length:g} x {f.hall_width:g} m, {len(f.aisles)} aisles, {cams}"


def _sync_from_3d() -> None:
    """Pick up drags and clicks made in the 3D scene (polled; the viser callbacks run on its thread)."""
    try:
        ed3 = common.scene_editor()
    except Exception:
        return
    seen = st.session_state.get("editor_seen")
    if seen is None:
        st.session_state["editor_seen"] = ed3.version
    elif ed3.version != seen:
        st.session_state["editor_seen"] = ed3.version
        common.set_scenario(common.as_edit(ed3.scenario, common.scenario()))
        st.rerun()


def render() -> None:
    sc = common.scenario()
    st.header("Scenario")
    st.caption(
        "What the robot faces: the objects (semantic task) or the blocked aisles (spatial task), the start and "
        "the goal. Every change is checked at once; an invalid one is explained next to its field and the "
        "last valid scenario is kept. Edits here and drags in the 3D scene are the same scenario."
    )
    st.info(
        "**Next:** edit the scene below or pick a test scenario (*Load, save, sample or pick a test scenario*), "
        "then open **Rollout** in the sidebar and press **Run**.",
        icon="👉",
    )
    c1, c2 = st.columns([1, 1.6])
    task = c1.segmented_control(
        "Task",
        ["semantic", "spatial"],
        default=sc.task,
        key=_k("task"),
        help="semantic: reach a named object; spatial: reach a goal around blocked aisles",
    )
    if task and task != sc.task:
        common.set_scenario(common.default_scenario(task, sc.facility))
        st.rerun()
    choices = common.facility_choices(sc.facility)
    facility = c2.selectbox(
        "Facility",
        choices,
        choices.index(sc.facility),
        key=_k("facility"),
        format_func=_facility_label,
        help="the warehouse: a bundled one (`infravla facility list`) or the current scenario's own file "
        "(docs/facility.md); another facility starts from its first test scenario",
    )
    if facility != sc.facility:
        common.set_scenario(common.default_scenario(sc.task, facility))
        st.rerun()
    _sources(sc)
    left, right = st.columns([1, 1.2], gap="large")
    with left:
        b = common.base()
        doc = {k: v for k, v in b.to_dict().items() if k not in ("objects", "blockers")}
        doc["objects"] = [o.to_dict() for o in b.objects]
        doc["blockers"] = [bl.to_dict() for bl in b.blockers]
        cand = _semantic_form(b, doc) if b.task == "semantic" else _spatial_form(b, doc)
        try:
            new = common.as_edit(Scenario.from_dict(cand), b)  # "edited from <its name>" unless back to b
            from infravla.supervisor.planner import check_reachable

            check_reachable(new)
            cleared = st.session_state.pop("form_error", None) is not None
            if new.to_dict() != sc.to_dict():
                common.set_scenario(new, external=False)
                st.rerun()
            if cleared:
                st.rerun()  # the field was corrected back to the scenario: its message goes
        except ScenarioError as e:
            owner = ed.field_owner(e.field, cand)
            prev = st.session_state.get("form_error")
            st.session_state["form_error"] = (owner, f"{message(e)}. The last valid scenario is kept.")
            if prev != st.session_state["form_error"]:
                st.rerun()  # draw the message next to its field
            if owner == "document":
                st.error(st.session_state["form_error"][1], icon="⚠️")
    with right:
        sc = common.scenario()
        st.markdown(f"**Plan view**: {ed.summary(sc)}. Orange: the A* supervisor's path.")
        st.image(_plan_png(sc.to_json()), width="stretch")
        st.markdown(
            "**3D scene**: drag the gizmos to move objects, blockers (along their aisle), the start, the goal or a "
            "ceiling camera (which makes a facility file of its own, named in the scenario); click the floor to "
            "set the goal (spatial) or an object to make it the target (semantic)."
        )
        try:
            st.iframe(common.scene_editor().url_for(common.page_host()), height=460)
        except Exception as e:
            st.warning(f"the 3D scene is unavailable: {e}")
        st.fragment(_sync_from_3d, run_every=1.0)()


@st.cache_data(max_entries=64)
def _plan_png(scenario_json: str):
    from infravla.supervisor.planner import plan
    from infravla.viz.plan import plan_view

    sc = Scenario.from_json(scenario_json)
    return plan_view(sc, astar_path=plan(sc).path)
