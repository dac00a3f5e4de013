"""Counterfactual swap: give the policy one rollout's robot and the other rollout's ceiling views."""

from __future__ import annotations

import common
import numpy as np
import streamlit as st

from infravla.viz.recording import waypoints_world


@st.cache_resource(show_spinner="preparing the task's probe set (first use only: up to a minute or two) ...")
def probe_data(task: str):
    from infravla.data.store import Dataset
    from infravla.probes.counterfactual import counterfactual_pairs
    from infravla.probes.run import probe_set

    ds = Dataset(probe_set(task, progress=False))
    return ds, counterfactual_pairs(ds)


@st.cache_resource(max_entries=8)
def _traj(task: str, index: int):
    from infravla.probes.counterfactual import Traj

    return Traj.load(probe_data(task)[0], index)


@st.cache_data(show_spinner=False)
def pair_labels(task: str, n: int = 40) -> list[str]:
    """The first ``n`` pairs by their two scenarios' names (read from the store's attributes only: loading
    every pair's frames to name them thrashed the trajectory cache, 5-6 s per slider move)."""
    ds, pairs = probe_data(task)
    name = lambda i: ds.trajectory_scenario(i).name  # noqa: E731
    return [f"pair {i}: A = {name(a)}, B = {name(b)}" for i, (a, b) in enumerate(pairs[:n])]


@st.cache_data(max_entries=32, show_spinner="running the swap ...")
def swap(ckpt: str, task: str, own: int, other: int) -> dict:
    from infravla.probes.counterfactual import swap_steps

    return swap_steps(common.policy(ckpt), _traj(task, own), _traj(task, other), with_predictions=True)


def plan_image(own, other, res: dict, k: int):
    """The plan view of the robot's own scenario with both labels and both predictions at step k."""
    from infravla.viz.plan import plan_view

    t = res["steps"][k]
    pose = own.poses[t]
    paths = [
        (waypoints_world(pose, res["label_own"][k]), (40, 160, 40)),
        (waypoints_world(pose, res["label_other"][k]), (200, 120, 0)),
        (waypoints_world(pose, res["pred_own"][k][:, :2]), (160, 160, 160)),
        (waypoints_world(pose, res["pred_swapped"][k][:, :2]), (200, 0, 200)),
    ]
    return plan_view(own.scenario, executed=own.poses[: t + 1], extra_paths=[(p, c[::-1]) for p, c in paths])


def other_scene_image(own, other, res: dict, k: int):
    """The plan view of the scene whose ceiling views were swapped in, with its label at step k."""
    from infravla.viz.plan import plan_view

    t = res["steps"][k]
    label = waypoints_world(own.poses[t], res["label_other"][k])
    return plan_view(other.scenario, executed=other.poses[: t + 1], extra_paths=[(label, (0, 120, 200))])


def render() -> None:
    sc = common.scenario()
    task = sc.task
    st.header("Counterfactual swap")
    st.caption(
        "A counterfactual pair: two rollouts from the same start whose scenes differ only in what the ceiling "
        "cameras show, so their routes split (the paper's §IV-C). Give the policy rollout A's robot (on-board "
        "view, pose, goal, instruction) but B's ceiling views. A policy that reads the cameras follows B's way; "
        "a copycat follows its own on-board view (A's way). The swap score is the share of steps that follow "
        "the cameras; `infravla probe` computes it over the whole probe set."
    )
    names = common.policies(task, cctv_only=True)
    if not names:
        st.error(f"no shipped {task} checkpoint with ceiling cameras")
        return
    ckpt = st.selectbox("Checkpoint", names, common.default_checkpoint(task, names), key=f"swap_ckpt_{task}")
    ds, pairs = probe_data(task)
    labels = pair_labels(task)
    # a row of its own: the two scenario names are long and a narrower box cuts them off
    pi = st.selectbox(
        f"Counterfactual pair ({task} probe set)",
        range(len(labels)),
        format_func=labels.__getitem__,
        key=f"pair_{task}",
    )
    a, b = pairs[pi]
    direction = st.radio(
        "Which robot, whose cameras",
        ["A's robot with B's ceiling views", "B's robot with A's ceiling views"],
        horizontal=True,
        key="swap_dir",
    )
    own_i, other_i = (a, b) if direction.startswith("A") else (b, a)
    letters = ("A", "B") if direction.startswith("A") else ("B", "A")
    own, other = _traj(task, own_i), _traj(task, other_i)
    res = swap(ckpt, task, own_i, other_i)
    if not res["steps"]:
        st.warning("this trajectory has no snippet steps to swap")
        return
    votes = res["votes"]
    cams = sum(v["follows"] == "cctv" for v in votes)
    c1, c2, c3 = st.columns(3)
    c1.metric(
        "swap score (this direction)",
        f"{cams / len(votes):.2f}" if votes else "n/a",
        help="share of decisive steps whose prediction is closer to the swapped views' label",
    )
    c2.metric("decisive steps", len(votes), help="steps where the two labels differ by at least 0.25 m")
    c3.metric(
        "before the routes split",
        sum(v["before_split"] for v in votes),
        help="A and B still stand at the same pose: the ceiling views are the only input that differs",
    )
    k = st.slider("Snippet step", 0, len(res["steps"]) - 1, 0, key=f"swap_step_{ckpt}_{pi}_{own_i}")
    left, right = st.columns(2)
    left.image(
        plan_image(own, other, res, k),
        width="stretch",
        caption=f"{letters[0]}'s scene, the robot driven. Green: its own label; orange: the swapped scene's label; "
        "grey: prediction with its own ceiling views; magenta: prediction with the swapped views; red: the path so far",
    )
    right.image(
        other_scene_image(own, other, res, k),
        width="stretch",
        caption=f"{letters[1]}'s scene, whose ceiling views the policy is shown: orange, its label from the same "
        f"step; red, {letters[1]}'s own path so far",
    )
    t = res["steps"][k]
    vote = next((v for v in votes if v["t"] == t), None)
    if vote is None:
        st.caption("at this step the two labels nearly agree: no evidence either way")
    else:
        st.markdown(
            f"Step {t}: the prediction with the swapped views follows **{'the cameras (B)' if vote['follows'] == 'cctv' else 'its own on-board view (A)'}** "
            f"(distance to own label {vote['dist_own_m']:.2f} m, to the swapped label {vote['dist_swapped_m']:.2f} m)."
        )
    with st.expander("every step"):
        st.dataframe(votes, width="stretch")
    st.subheader("Closed loop")
    st.caption(
        f"Drive {letters[0]}'s scenario while the policy sees {letters[1]}'s scene (rendered with the robot where "
        "it really is), streamed to the viewer and saved like any rollout. The outcome says whose way it went."
    )
    busy = common.running()
    if busy:
        st.caption("A rollout is running (see the sidebar): one at a time per tab.")
    if st.button(f"Drive {letters[0]} with {letters[1]}'s cameras", key="swap_drive", disabled=busy):
        from panels.rollout import start_job

        st.session_state["job_reported"] = False
        st.session_state["swap_pair"] = (own.scenario, other.scenario)
        st.session_state["swap_letters"] = letters
        start_job([ckpt], own.scenario, 150 if task == "semantic" else 300, 0, swap_with=other.scenario)
    job = common.current_job()
    st.iframe(common.viewer(0).url_for(common.page_host()), height=640)
    common.poll_while_streaming(_closed_loop_progress, job is not None and not job.done)
    _from_recording()


@st.cache_data(max_entries=8, show_spinner="re-rendering the rollout's steps with both scenes' views ...")
def _along(ckpt: str, scenario_json: str, other_json: str, poses: tuple) -> dict:
    from infravla.probes.counterfactual import swap_along
    from infravla.tasks.scenario import Scenario

    d = common.policy(ckpt)
    return swap_along(d, Scenario.from_json(scenario_json), Scenario.from_json(other_json), np.array(poses))


def _from_recording() -> None:
    """The swap along the last rollout: its recorded poses, its own views against a counterfactual's."""
    from infravla.probes.counterfactual import ProbeError, counterfactual_of
    from infravla.viz.plan import plan_view

    st.subheader("Along the last rollout")
    st.caption(
        "Replay the last rollout's recorded poses and, at each, predict with its own ceiling views and "
        "with the views of a counterfactual scene (semantic: the named object trades places with one "
        "in another quarter of the hall; spatial: each blocker moves to the other aisle of its row). "
        "Where the two predictions part, the views decide; where they agree, the cameras are ignored."
    )
    last = st.session_state.get("last_rollout")
    if not last or last["states"][0].record is None:
        st.info("Run a rollout on the Rollout page first.")
        return
    spec, rec = last["runs"][0], last["states"][0].record
    if not common.policy(spec.checkpoint).policy.spec.reads_cctv:
        st.info(f"{spec.checkpoint} has no ceiling-camera input: there is nothing to swap.")
        return
    try:
        other = counterfactual_of(rec.scenario)
    except ProbeError as e:
        st.warning(str(e))
        return
    poses = tuple(tuple(float(v) for v in p) for p in rec.poses[:-1])
    res = _along(spec.checkpoint, rec.scenario.to_json(), other.to_json(), poses)
    st.markdown(
        f"Rollout: **{spec.label}**; counterfactual: `{other.name}`. Mean gap between the two predictions: "
        f"**{float(np.mean(res['gap_m'])):.2f} m**."
    )
    st.line_chart({"gap between own-view and swapped-view predictions (m)": res["gap_m"]}, x_label="step", height=180)
    k = st.slider("Step of the rollout", 0, len(poses) - 1, 0, key="along_step")
    pose = rec.poses[k]
    paths = [
        (waypoints_world(pose, res["pred_own"][k][:, :2]), (160, 160, 160)),
        (waypoints_world(pose, res["pred_swapped"][k][:, :2]), (200, 0, 200)),
    ]
    st.image(
        plan_view(rec.scenario, executed=rec.poses[: k + 1], extra_paths=[(p, c[::-1]) for p, c in paths]),
        width="stretch",
        caption="grey: prediction with the rollout's own ceiling views; magenta: with the "
        "counterfactual's; red: the path so far",
    )


def _closed_loop_progress() -> None:
    job = common.current_job()
    pair = st.session_state.get("swap_pair")
    if job is None or pair is None or job.runs[0].swap_with is None:
        return
    state = job.states[0]
    st.progress(min(state.step / job.max_steps, 1.0), text=f"step {state.step} / {job.max_steps}")
    if state.done and state.record is not None:
        from infravla.eval.outcome import describe_outcome
        from infravla.probes.counterfactual import swap_follows

        follows = swap_follows(pair[0], pair[1], state.record)
        (st.success if state.record.success else st.warning)(
            describe_outcome(
                state.record, swap=pair, follows=follows, letters=st.session_state.get("swap_letters", ("A", "B"))
            )
        )
        if state.saved and state.saved.path:
            st.caption(f"saved: `{state.saved.path}`")
    elif state.error:
        st.error(state.error)
