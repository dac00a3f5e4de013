"""Attribution for one step of a rollout: heat maps over the ceiling views and shares, over an InfraVLA
checkpoint's input tokens (integrated gradients) or over the ceiling pixels of any policy that reads them
(integrated gradients for a differentiable one, occlusion for a black box; captum)."""

from __future__ import annotations

import common
import streamlit as st

from infravla.policy.adapters import cameras_to_show
from infravla.policy.protocol import PolicyError
from infravla.probes.attribution import OUTPUTS

METHODS = {
    "tokens": "input tokens (integrated gradients)",
    "integrated_gradients": "ceiling pixels (integrated gradients)",
    "occlusion": "ceiling pixels (occlusion, any policy)",
}

OUTPUT_LABELS = {
    "lateral5": "lateral offset of the 5th (executed) waypoint",
    "waypoints": "the whole waypoint vector (squared norm)",
}


def methods_for(d) -> list[str]:
    """What a loaded policy can be attributed over: an InfraVLA model's tokens; the ceiling pixels of a
    policy that reads them (by gradients where it is differentiable, by occlusion always)."""
    out = ["tokens"] if common.model_of(d) is not None else []
    spec = d.policy.spec
    if spec.reads_cctv:
        if spec.differentiable and hasattr(d.policy, "act_torch"):
            out.append("integrated_gradients")
        out.append("occlusion")
    return out


def _frame(sc, pose, cfg) -> dict:
    """The observation at ``pose`` in ``sc``: the scene is static, so this is the frame the policy saw."""
    pool = common.env_pool()
    key, env = pool.acquire(sc.task, cfg.cctv_size, cfg.onboard_size)
    try:
        env.reset(options={"scenario": sc})
        return env.observe_at(*map(float, pose))
    finally:
        pool.release(key, env)


def _shown(seen: dict, f, cameras) -> dict:
    """The frame ``seen`` with only the ceiling views of ``cameras`` (names of facility ``f``'s, in that
    order); all of them when None."""
    if cameras is None:
        return seen
    return {**seen, "cctv": seen["cctv"][[f.camera_names.index(n) for n in cameras]]}


def render() -> None:
    st.header("Attribution over the CCTV views")
    st.caption(
        "Which inputs the chosen output depends on. Over an InfraVLA checkpoint's input tokens: integrated "
        "gradients on the token embeddings (the baseline is the all-zero sequence, the action tokens keeping "
        "their instruction-free value); shares of |attribution| per modality sum to 1, and the convergence "
        "delta is captum's completeness gap, small next to the output change. Over the ceiling pixels, for "
        "any policy that reads them: integrated gradients from black views, or occlusion of one 16 px patch "
        "at a time with mid grey (a black box: 256 calls of the policy), pooled per patch; shares per view. "
        "See docs/probes.md and docs/policies.md."
    )
    last = st.session_state.get("last_rollout")
    sc = common.scenario()
    if last and last["states"][0].record is not None:
        spec, state = last["runs"][0], last["states"][0]
        rec, ckpt = state.record, spec.checkpoint
        src = st.radio(
            "Frames from",
            [f"the last rollout ({spec.label})", "the current scenario's start"],
            key="attr_src",
            horizontal=True,
        )
        use_rollout = src.startswith("the last")
    else:
        use_rollout = False
        st.info("Run a rollout to attribute any of its steps; until then this shows the current scenario's start.")
    task = (rec.scenario if use_rollout else sc).task
    names = [n for n in common.policies(task) if methods_for(common.policy(n))]
    if not names:
        st.error("no policy of this task to attribute")
        return
    c1, c2, c3, c4 = st.columns([1.3, 1.3, 1.8, 3.2])  # the output's labels are long: a narrower box cuts them off
    if use_rollout:
        ckpt = (
            ckpt if ckpt in names else names[common.default_checkpoint(rec.scenario.task, names, rec.scenario.facility)]
        )
        c1.markdown(f"Policy: **{ckpt}**")
        t = c2.slider("Step of the rollout", 0, max(rec.steps - 1, 0), 0, key="attr_step")
        scenario, pose = rec.scenario, rec.poses[t]
    else:
        ckpt = c1.selectbox(
            "Policy",
            names,
            common.default_checkpoint(sc.task, names, sc.facility),
            key=f"attr_ckpt_{sc.task}_{common.hall_name(sc.facility)}",
        )
        t, scenario, pose = 0, sc, (sc.start.x, sc.start.y, sc.start.yaw)
    d = common.policy(ckpt)
    method = c3.selectbox("Attribute over", methods_for(d), format_func=METHODS.get, key="attr_method")
    pose = tuple(float(v) for v in pose)
    spec = d.policy.spec
    f = scenario.floorplan
    try:  # a policy that reads fewer views than the hall has cameras: those the Rollout page shows it
        cameras = cameras_to_show(spec, f.camera_names, st.session_state.get(f"cams_{ckpt}_{f.name}"))
    except PolicyError as e:
        st.error(f"`{ckpt}`: {e}", icon="⚠️")
        return
    seen = _shown(_frame(scenario, pose, spec), f, cameras)
    if cameras is not None:
        st.caption(f"`{ckpt}` is shown the cameras {', '.join(cameras)} of {f.name} (chosen on the Rollout page).")
    from infravla.viz.recording import heatmap_grid, pixel_heatmap_grid

    names = cameras or f.camera_names
    views = "NW NE / SW SE" if tuple(names) == ("NW", "NE", "SW", "SE") else " ".join(names)  # as drawn
    left, right = st.columns([1.6, 1])
    if method == "tokens":
        output = c4.selectbox("Output to explain", OUTPUTS, format_func=OUTPUT_LABELS.get, key="attr_output")
        att = _attribute(ckpt, scenario.to_json(), pose, output, cameras)
        if not spec.reads_cctv:
            st.info(
                f"{ckpt} has no ceiling-camera input (the baseline): its attribution is over the on-board view, "
                "the goal and the instruction only."
            )
        with left:
            if spec.reads_cctv:  # (a no-CCTV policy has no ceiling tokens to draw)
                st.image(
                    heatmap_grid(seen["cctv"], att, pose=pose, facility=f, camera_names=cameras),
                    width="stretch",
                    caption=f"ceiling views {views} with |attribution| per CCTV token (one colour scale for all)",
                )
        shares = att.shares
    else:
        c4.markdown(f"Output: **{OUTPUT_LABELS['lateral5']}**")
        att = _pixel_attribute(ckpt, scenario.to_json(), pose, method, cameras)
        with left:
            st.image(
                pixel_heatmap_grid(seen["cctv"], att, pose=pose, facility=f, camera_names=cameras),
                width="stretch",
                caption=f"ceiling views {views} with |attribution| per 16 px patch (one colour scale for all)",
            )
        shares = att.view_shares
    with right:
        st.image(seen["onboard"], caption="on-board view", width=220)
        st.bar_chart(dict(shares), horizontal=True, y_label="", x_label="share of |attribution|")
        m1, m2 = st.columns(2)
        m1.metric("output change from baseline", f"{att.output_change:.3f}")
        if method == "tokens":
            m2.metric("convergence delta", f"{att.delta:.2e}")
    if use_rollout and state.recorder is not None:
        if st.button("Log this step's attribution into the rollout's recording", key="attr_log"):
            from infravla.viz.recording import append_attribution

            side = state.saved.path.with_suffix(".attribution.rrd") if state.saved and state.saved.path else None
            append_attribution(
                state.recorder.recording_id,
                t,
                seen,
                att,
                save=side,
                live_uri=common.viewer(0).uri,
                facility=scenario.floorplan,
                layout=state.recorder.layout("pixels" if hasattr(att, "patch_maps") else "tokens"),
            )
            st.success(
                f"logged at step {t} into the live viewer"
                + (f" and `{side}` (open both: `rerun {state.saved.path} {side}`)" if side else "")
            )


@st.cache_data(max_entries=64, show_spinner="integrated gradients over the tokens (about a second) ...")
def _attribute(ckpt: str, scenario_json: str, pose: tuple, output: str, cameras: tuple | None = None):
    """Token attribution of ``ckpt`` at ``pose``, shown ``cameras`` (names; None: all the facility's)."""
    from infravla.policy.inputs import policy_inputs
    from infravla.probes.attribution import attribute
    from infravla.tasks.scenario import Scenario

    model = common.model_of(common.policy(ckpt))
    sc = Scenario.from_json(scenario_json)
    f = sc.floorplan
    seen = _shown(_frame(sc, pose, model.cfg), f, cameras)
    names = tuple(cameras or f.camera_names)
    if model.cfg.use_cctv:  # a "pose" policy's tokens carry the cameras of the views it is shown
        model.set_cameras([f.cameras[f.camera_names.index(n)] for n in names])
    return attribute(model, *policy_inputs(seen, model.cfg.use_cctv), output=output, camera_names=names)


@st.cache_data(max_entries=64, show_spinner="attributing over the ceiling pixels ...")
def _pixel_attribute(name: str, scenario_json: str, pose: tuple, method: str, cameras: tuple | None = None):
    from infravla.policy.adapters import CameraSelection
    from infravla.probes.pixels import pixel_attribution
    from infravla.sim.config import SimConfig
    from infravla.sim.env import to_observation
    from infravla.tasks.scenario import Scenario

    d = common.fresh_policy(name)  # occlusion calls act many times: not on the policy the pages share
    sc = Scenario.from_json(scenario_json)
    spec = d.policy.spec
    seen = _frame(sc, pose, spec)
    d.policy.reset(sc)
    obs = to_observation(seen, 0, sc, SimConfig.for_policy(spec), True)
    if cameras is not None:
        obs = CameraSelection(d.policy, cameras).select(obs)
    return pixel_attribution(d, obs, method)
