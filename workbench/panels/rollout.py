"""Rollouts streamed live to embedded Rerun viewers, one or two checkpoints side by side."""

from __future__ import annotations

import time
from pathlib import Path

import common
import streamlit as st

from infravla.tasks import editing as ed
from infravla.viz.jobs import RolloutJob, RunSpec


def start_job(
    names: list[str], sc, max_steps: int, attribution_every: int, swap_with=None, cameras: dict | None = None
) -> RolloutJob:
    """Start one rollout per checkpoint on ``sc``, each streamed to its own viewer and saved; ``cameras``:
    checkpoint -> the ceiling cameras it is shown, by name (one that reads a fixed number of views in a
    facility with more)."""
    from infravla.policy.adapters import CameraSelection
    from infravla.policy.protocol import Described

    common.recordings().mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    runs = []
    for i, name in enumerate(names):
        tag = "swap-" if swap_with is not None else ""
        policy = common.fresh_policy(name)
        shown = (cameras or {}).get(name)
        if shown:
            policy = Described(CameraSelection(policy.policy, shown), policy.name, policy.meta)
        runs.append(
            RunSpec(
                label=f"{name} on {common.display_name(sc)}"
                + (f" seeing {swap_with.name or 'B'}'s cameras" if swap_with is not None else ""),
                policy=policy,
                scenario=sc,
                save=common.recordings() / f"{stamp}-{tag}{name}-{common.file_stem(sc)}.rrd",
                latest=common.recordings() / ("run.rrd" if i == 0 else "run-compare.rrd"),
                live_uri=common.viewer(i).uri,
                swap_with=swap_with,
                checkpoint=name,
            )
        )
        # no preview over it (``common.preview``) until the scenario, checkpoint or layout changes
        common.mark_shown(i, common.shown_key(sc, name, swap_with, common.attribution_kind(name, attribution_every)))
    job = RolloutJob(
        runs,
        max_steps=max_steps,
        attribution_every=attribution_every,
        pool=common.env_pool(),
        history=common.recordings(),
    ).start()
    common.register_job(job)
    return job


def show_outcome(state, spec) -> None:
    """The rollout's outcome in words (``infravla.eval.outcome``, the one wording), and its clearance."""
    if state.error:
        st.error(f"the rollout failed: {state.error}")
        return
    from infravla.eval.outcome import describe_outcome
    from infravla.probes.counterfactual import swap_follows

    rec = state.record
    swap = (spec.scenario, spec.swap_with) if spec.swap_with is not None else None
    follows = swap_follows(*swap, rec) if swap else None
    letters = st.session_state.get("swap_letters", ("A", "B"))
    (st.success if rec.success else st.warning)(describe_outcome(rec, swap=swap, follows=follows, letters=letters))
    st.metric("closest to a shelf", f"{rec.shelf_clearance_m:.2f} m")
    if state.saved and state.saved.path:
        st.caption(f"saved: `{state.saved.path}` (replay: `rerun {state.saved.latest or state.saved.path}`)")
    downloads(state, spec)


def downloads(state, spec) -> None:
    """The rollout to take away: its recording, its record as JSON, its plan view as PNG. Each is made
    when its button is pressed (a callable), not at every rerun of the page."""
    import json

    from infravla.viz.plan import png_bytes, rollout_plan
    from infravla.viz.session import rollout_export

    job = common.current_job()
    stem = state.saved.path.stem if state.saved and state.saved.path else common.file_stem(spec.scenario)
    key = f"{stem}-{id(state)}"
    c1, c2, c3 = st.columns(3)
    if state.saved and state.saved.path and state.saved.path.exists():
        c1.download_button(
            "Recording (.rrd)",
            state.saved.path.read_bytes,
            f"{stem}.rrd",
            "application/octet-stream",
            key=f"dl_rrd_{key}",
        )
    max_steps = job.max_steps if job is not None else state.step
    c2.download_button(
        "Record (JSON)",
        lambda: json.dumps(rollout_export(spec, state, max_steps), indent=2),
        f"{stem}.json",
        "application/json",
        key=f"dl_json_{key}",
    )
    c3.download_button(
        "Plan view (PNG)",
        lambda: png_bytes(rollout_plan(state.record)),
        f"{stem}.png",
        "image/png",
        key=f"dl_png_{key}",
    )


def history() -> None:
    """Every rollout this workbench has run (any page, any tab), newest first, each one's recording on offer."""
    from infravla.viz.session import read_history

    rows = read_history(common.recordings())
    with st.expander(f"Earlier rollouts ({len(rows)})", expanded=False):
        if not rows:
            st.caption("none yet: each finished rollout is listed here, with its recording")
            return
        st.dataframe(
            [
                {
                    "time": r.get("time"),
                    "checkpoint": r.get("checkpoint"),
                    "scenario": r.get("scenario") + (f" seeing {r['swap_with']}" if r.get("swap_with") else ""),
                    "outcome": "success" if r.get("success") else "failure",
                    "steps": r.get("steps"),
                    "recording": r.get("recording"),
                }
                for r in rows
            ],
            width="stretch",
            hide_index=True,
        )
        pick = st.selectbox(
            "Open an earlier rollout",
            range(len(rows)),
            format_func=lambda i: f"{rows[i].get('time')} · {rows[i].get('checkpoint')} on {rows[i].get('scenario')}",
            key="history_pick",
        )
        r = rows[pick]
        st.markdown(r.get("outcome", ""))
        path = Path(r["recording"]) if r.get("recording") else None
        if path is not None and path.exists():
            c1, c2 = st.columns([1, 3])
            c1.download_button("Its recording (.rrd)", path.read_bytes, path.name, key=f"dl_hist_{pick}")
            c2.caption(f"replay: `rerun {path}`")
            if st.toggle("Open it in a viewer here", key="history_open"):
                v = common.viewer(0)
                v.serve_recordings(common.recordings())
                st.iframe(v.replay_url(path, common.page_host()), height=640)
        else:
            st.caption("its recording is no longer on disk")


def progress() -> None:
    """Polled every second while a job runs (the worker threads never call Streamlit): the runs'
    progress and outcomes; a finished job reruns the whole page (the Run button, the history)."""
    job = common.current_job()
    if job is None:
        st.info("Press **Run** to start a rollout; it streams into the viewer as it runs.")
    else:
        cols = st.columns(len(job.runs))
        for col, spec, state in zip(cols, job.runs, job.states):
            with col:
                st.progress(
                    min(state.step / job.max_steps, 1.0), text=f"{spec.label}: step {state.step} / {job.max_steps}"
                )
                if state.done:
                    show_outcome(state, spec)
    if job is not None and job.done and not st.session_state.get("job_reported"):
        # the whole page: the Run button comes back. Asked again at every tick until a whole page has
        # drawn the finished job (``common.report_finished``), in case a request is lost beside another
        # fragment's rerun (the sidebar's Stop)
        st.rerun(scope="app")


def camera_pickers(names: list[str], sc) -> tuple[dict, bool]:
    """For each policy that reads a fixed number of ceiling views in a facility with more cameras, which
    of them it is shown (the corner ones by default, as ``infravla eval --cameras``). Returns the choice
    per policy and whether a choice is invalid (Run is then disabled; the reason is shown)."""
    from infravla.policy.adapters import cameras_to_show
    from infravla.policy.protocol import PolicyError

    f = sc.floorplan
    out, blocked = {}, False
    for name in names:
        spec = common.policy(name).policy.spec
        try:
            default = cameras_to_show(spec, f.camera_names)
        except PolicyError as e:
            st.error(f"`{name}`: {e}", icon="⚠️")
            blocked = True
            continue
        if default is None:
            continue
        pick = st.multiselect(
            f"Ceiling cameras shown to `{name}` (it reads {spec.cameras} of the {len(f.cameras)} in {f.name})",
            f.camera_names,
            default=list(default),
            key=f"cams_{name}_{f.name}",
            help="in this order; a policy trained in the paper's hall knows its four corner cameras",
        )
        try:
            out[name] = cameras_to_show(spec, f.camera_names, pick)
        except PolicyError as e:
            st.error(f"`{name}`: {e}", icon="⚠️")
            blocked = True
    return out, blocked


def render() -> None:
    sc = common.scenario()
    st.header("Rollout")
    st.caption(
        "The policy drives the robot closed loop at 3 Hz on the current scenario: each step it predicts 8 "
        "waypoints from the on-board view, the ceiling views, its goal and the instruction, and the 5th "
        "waypoint is executed. The viewer shows the ceiling views, the on-board view, the plan view with the "
        "A* path, the executed path and the predicted waypoints (5th in magenta), and time series. Every "
        f"rollout is also saved to `{common.recordings()}/` (the latest as `run.rrd`)."
    )
    st.markdown(f"Scenario `{common.display_name(sc)}`: {ed.summary(sc)}")
    names = common.policies(sc.task)
    if not names:
        st.error(f"no shipped checkpoint for the {sc.task} task")
        return
    c1, c2, c3, c4 = st.columns([2, 2, 1.5, 1.5])
    key = common.checkpoint_key(sc.task, sc.facility)
    ckpt = c1.selectbox(
        "Checkpoint",
        names,
        common.remembered(key, names, common.default_checkpoint(sc.task, names, sc.facility)),
        key=key,
        help="`infravla checkpoints` says what each one is",
        on_change=common.remember,
        args=(key,),
    )
    if sc.task == "semantic":
        common.show_heard_as(c1, ckpt, sc.instruction or "", sc.target)
    others = ["none"] + [n for n in names if n != ckpt]
    other = c2.selectbox(
        "Compare with (side by side)",
        others,
        common.remembered(f"cmp_{sc.task}", others, 0),
        key=f"cmp_{sc.task}",
        on_change=common.remember,
        args=(f"cmp_{sc.task}",),
        help="e.g. the baseline without cameras next to InfraVLA, on the same scenario",
    )
    max_steps = c3.slider(
        "Max decision steps",
        10,
        400,
        150 if sc.task == "semantic" else 300,
        10,
        key="max_steps",
        help="3 steps per second of robot time",
    )
    attr = c4.slider(
        "Attribution every N steps",
        0,
        30,
        0,
        1,
        key="attr_every",
        help="integrated gradients over the tokens, logged into the recording (about 1 s each; 0 = off)",
    )
    if attr:  # the cost beside the option: 0.73 s per attributed frame measured by `infravla bench probes`
        c4.caption(
            f"adds about {0.73 * (max_steps // attr + 1):.0f} s over {max_steps} steps (0.73 s per attributed step)"
        )
    chosen = [ckpt] + ([other] if other != "none" else [])
    cameras, blocked = camera_pickers(chosen, sc)
    job = common.current_job()
    common.report_finished(job)
    running = job is not None and not job.done
    b1, b2, _ = st.columns([1, 1, 4])
    if b1.button("Run", type="primary", disabled=running or blocked, key="run"):
        st.session_state["job_reported"] = False
        start_job(chosen, sc, max_steps, attr, cameras=cameras)
        st.rerun()
    b2.button("Stop", disabled=not running, key="stop", on_click=common.stop_job)
    n = len(job.runs) if job is not None else (2 if other != "none" else 1)
    cols = st.columns(n)
    for i, col in enumerate(cols):
        with col:
            st.iframe(common.viewer(i).url_for(common.page_host()), height=720)
    if not running and not blocked:  # the scenario before Run, in the layout the rollout will use
        for i, name in enumerate(chosen):
            common.preview(i, name, sc, attr)
    common.poll_while_streaming(progress, running)
    # outside the fragment: redrawn by the whole-page rerun that a finished run triggers, not at every tick
    # (the table redrawn twice a second held up the viewer drawing beside it: bench workbench-browser)
    history()
