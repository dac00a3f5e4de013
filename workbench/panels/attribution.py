"""Attribution over the input tokens for one step of a rollout: heat maps over the ceiling views and
modality shares (integrated gradients, captum)."""

from __future__ import annotations

import common
import streamlit as st

from infravla.probes.attribution import OUTPUTS

OUTPUT_LABELS = {
    "lateral5": "lateral offset of the 5th (executed) waypoint",
    "waypoints": "the whole waypoint vector (squared norm)",
}


def _frame(sc, pose, cfg) -> dict:
    """The observation at ``pose`` in ``sc``: the scene is static, so this is the frame the policy saw."""
    pool = common.env_pool()
    key, env = pool.acquire(sc.task, cfg.cctv_size, cfg.onboard_size)
    try:
        env.reset(options={"scenario": sc})
        return env.observe_at(*map(float, pose))
    finally:
        pool.release(key, env)


def render() -> None:
    st.header("Attribution over CCTV tokens")
    st.caption(
        "Which input tokens the chosen output depends on, by integrated gradients on the token embeddings "
        "(the baseline is the all-zero sequence, the action tokens keeping their instruction-free value). "
        "Shares of |attribution| per modality sum to 1; the convergence delta is captum's completeness gap "
        "and should be small next to the output change. See docs/probes.md for why this method."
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
    # token attribution reads the InfraVLA model's tokens: the shipped checkpoints and their folders
    names = [
        n for n in common.policies((rec.scenario if use_rollout else sc).task) if common.model_of(common.policy(n))
    ]
    if not names:
        st.error("no InfraVLA checkpoint for this task (token attribution needs one)")
        return
    c1, c2, c3 = st.columns([1.5, 1.5, 2.5])  # the output's labels are long: a narrower box cuts them off
    if use_rollout:
        ckpt = ckpt if ckpt in names else names[common.default_checkpoint(rec.scenario.task, names)]
        c1.markdown(f"Checkpoint: **{ckpt}**")
        t = c2.slider("Step of the rollout", 0, max(rec.steps - 1, 0), 0, key="attr_step")
        scenario, pose = rec.scenario, rec.poses[t]
    else:
        ckpt = c1.selectbox("Checkpoint", names, common.default_checkpoint(sc.task, names), key=f"attr_ckpt_{sc.task}")
        t, scenario, pose = 0, sc, (sc.start.x, sc.start.y, sc.start.yaw)
    output = c3.selectbox("Output to explain", OUTPUTS, format_func=OUTPUT_LABELS.get, key="attr_output")
    model = common.model_of(common.policy(ckpt))
    seen = _frame(scenario, pose, model.cfg)
    att = _attribute(ckpt, scenario.to_json(), tuple(float(v) for v in pose), output)
    if not model.cfg.use_cctv:
        st.info(
            f"{ckpt} has no ceiling-camera input (the baseline): its attribution is over the on-board view, "
            "the goal and the instruction only."
        )
    from infravla.viz.recording import heatmap_grid

    left, right = st.columns([1.6, 1])
    with left:
        if model.cfg.use_cctv:  # (a no-CCTV policy has no ceiling tokens to draw)
            st.image(
                heatmap_grid(seen["cctv"], att, pose=tuple(float(v) for v in pose)),
                width="stretch",
                caption="ceiling views NW NE / SW SE with |attribution| per CCTV token (one colour scale for all)",
            )
    with right:
        st.image(seen["onboard"], caption="on-board view", width=220)
        st.bar_chart(
            {k: v for k, v in att.shares.items()}, horizontal=True, y_label="", x_label="share of |attribution|"
        )
        m1, m2 = st.columns(2)
        m1.metric("output change from baseline", f"{att.output_change:.3f}")
        m2.metric("convergence delta", f"{att.delta:.2e}")
    if use_rollout and state.recorder is not None:
        if st.button("Log this step's attribution into the rollout's recording", key="attr_log"):
            from infravla.viz.recording import append_attribution

            side = state.saved.path.with_suffix(".attribution.rrd") if state.saved and state.saved.path else None
            append_attribution(state.recorder.recording_id, t, seen, att, save=side, live_uri=common.viewer(0).uri)
            st.success(
                f"logged at step {t} into the live viewer"
                + (f" and `{side}` (open both: `rerun {state.saved.path} {side}`)" if side else "")
            )


@st.cache_data(max_entries=64, show_spinner="integrated gradients over the tokens (about a second) ...")
def _attribute(ckpt: str, scenario_json: str, pose: tuple, output: str):
    from infravla.policy.inputs import policy_inputs
    from infravla.probes.attribution import attribute
    from infravla.tasks.scenario import Scenario

    model = common.model_of(common.policy(ckpt))
    sc = Scenario.from_json(scenario_json)
    seen = _frame(sc, pose, model.cfg)
    return attribute(model, *policy_inputs(seen, model.cfg.use_cctv), output=output)
