"""Shared state of the workbench: options, cached resources (models, viewers, the 3D editor) and the
current scenario. UI only; every computation is in ``infravla``."""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
import threading
from pathlib import Path

import streamlit as st

from infravla import floorplan as fp
from infravla import geometry as geo
from infravla.policy import registry
from infravla.policy.checkpoint import shipped_policies
from infravla.tasks import generators as gen
from infravla.tasks.scenario import Scenario, ScenarioError
from infravla.viz.session import SESSION_ID, load_session, new_session_id, save_session

DEFAULTS = {"semantic": ("semantic-stage2", "semantic-stage1"), "spatial": ("spatial-stage2", "spatial-stage1")}


def _positive(text: str) -> int:
    n = int(text)
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be 1 or more, got {n}")
    return n


def options() -> argparse.Namespace:
    """``streamlit run workbench/app.py -- --host 0.0.0.0`` exposes the viewers (deliberately)."""
    p = argparse.ArgumentParser(prog="workbench")
    p.add_argument("--host", default="127.0.0.1", help="where the Rerun and viser servers listen")
    p.add_argument("--public-host", default=None, help="the host name browsers use to reach them")
    p.add_argument("--recordings", default="recordings", help="where every rollout's .rrd is written")
    p.add_argument(
        "--policy",
        action="append",
        default=[],
        metavar="NAME",
        help="also offer this policy in every selector: package.module:factory or a checkpoint folder "
        "(installed plugins of the group infravla.policies are offered anyway)",
    )
    p.add_argument(
        "--torch-threads",
        type=_positive,
        default=1,
        help="torch threads of the app process (rollouts, attribution): 1 leaves a core to a browser on this "
        "machine that draws the viewer with the CPU; with the browser elsewhere, 2 runs rollouts faster",
    )
    return p.parse_known_args(sys.argv[1:])[0]


def recordings() -> Path:
    return Path(options().recordings)


def policies(task: str, cctv_only: bool = False) -> list[str]:
    """The policies a selector offers for ``task``: the shipped checkpoints, then the installed plugins and
    those named with ``--policy`` (docs/policies.md) whose task is ``task`` or unknown."""
    names = [r["name"] for r in shipped_policies() if r["task"] == task and (r["use_cctv"] or not cctv_only)]
    for name in [*options().policy, *registry.plugin_names()]:
        d = policy(name)
        if d.task in (task, None) and (d.policy.spec.reads_cctv or not cctv_only) and name not in names:
            names.append(name)
    return names


def vocabulary(name: str) -> list[str]:
    """The instructions checkpoint ``name`` was trained on and grounds typed ones to (empty: none)."""
    return next((r["instruction_vocabulary"] for r in shipped_policies() if r["name"] == name), [])


@st.cache_data(show_spinner=False)
def heard_as(name: str, text: str, target: str) -> tuple[str, bool] | None:
    """``describe_instruction`` for checkpoint ``name``, or None when it takes instructions as they are."""
    from infravla.eval.outcome import describe_instruction

    voc = vocabulary(name)
    return describe_instruction(text, voc, target) if voc else None


def show_heard_as(where, name: str, text: str, target: str) -> None:
    """Under an instruction: what ``name`` makes of it, as a warning when that is another object."""
    heard = heard_as(name, text, target)
    if heard is not None:
        line, other = heard
        if other:
            where.warning(f"`{name}`: {line}, not the {geo.OBJECT_NAMES.get(target, target)}: it will head elsewhere")
        else:
            where.caption(f"`{name}`: {line}")


def default_checkpoint(task: str, names: list[str], facility: str = "paper") -> int:
    """The index in ``names`` of the policy a selector starts on: in a hall of its own, a checkpoint
    trained there (``large-semantic-stage2`` in ``large``), else the task's shipped stage 2."""
    hall = hall_name(facility)
    trained_there = [f"{hall}-{task}-stage2", f"{hall}-{task}-stage1"] if hall != "paper" else []
    for d in (*trained_there, *DEFAULTS[task]):
        if d in names:
            return names.index(d)
    return 0


def hall_name(facility: str) -> str:
    """A scenario's facility as the hall it was made from: a bundled hall's name, or a facility file's
    stem without the suffix a camera moved in the workbench adds (the policies are the hall's)."""
    return fp.base_name(Path(facility).stem)


def checkpoint_key(task: str, facility: str) -> str:
    """The Rollout page's checkpoint box, one per task and hall, so that choosing another hall starts
    on the policy trained for it (the paper's hall keeps the key it always had)."""
    hall = hall_name(facility)
    return f"ckpt_{task}" if hall == "paper" else f"ckpt_{task}_{hall}"


@st.cache_resource(show_spinner="loading the policy ...")
def policy(name: str):
    """The policy ``name`` (a ``Described`` one), loaded once: the pages that only predict share it."""
    from infravla.policy import language

    language.embed("move toward the box")  # load the sentence encoder now, not inside the first step
    return registry.load(name)


def fresh_policy(name: str):
    """A policy of its own for one rollout (rollouts run side by side in threads, and a policy keeps state
    between steps): the cached checkpoint's weights behind a new agent, or the factory called again."""
    from infravla.policy.agent import InfraVLAAgent
    from infravla.policy.protocol import Described

    d = policy(name)
    if isinstance(d.policy, InfraVLAAgent):
        return Described(InfraVLAAgent(d.policy.model), d.name, d.meta)
    return registry.load(name)


def model_of(d):
    """The InfraVLA model behind a loaded policy (token attribution reads its tokens), or None."""
    return getattr(d.policy, "model", None)


def page_host() -> str | None:
    """The host name this tab opened the app at (``127.0.0.1`` as the README starts it), or None: the
    embedded viewers are served on the other loopback name (``url_for``), a process of their own."""
    from urllib.parse import urlsplit

    try:
        return urlsplit(st.context.url).hostname
    except Exception:  # no browser context (a script run by the tests' AppTest)
        return None


def poll_while_streaming(fragment, streaming: bool) -> None:
    """Draw ``fragment`` (a page's view of the tab's rollout job), rerun once a second while the rollout
    streams into a viewer, with the page's own animations off meanwhile (progress bars, the running
    indicator, stale elements fading). Where the browser draws with the CPU, every animated frame of the
    page is composited with the viewers' on the same cores: with animations on and progress polled twice a
    second, the viewer ended 6-7.7 s behind a finished run; like this, 0.8-3.0 s warm and 2.8-4.3 s cold
    (``infravla bench workbench-browser``, docs/notebook/2026-12-21-viewer-own-process.md)."""
    if streaming:
        st.html("<style>*, *::before, *::after { transition: none !important; animation: none !important; }</style>")
    st.fragment(fragment, run_every=1.0 if streaming else None)()


@st.cache_resource(show_spinner="starting the Rerun viewer ...", validate=lambda v: v.alive())
def viewer(slot: int):
    from infravla.viz.viewer import LiveViewer

    return LiveViewer(host=options().host, public_host=options().public_host)


def preview(slot: int, name: str, sc: Scenario, attribution_every: int = 0) -> None:
    """Show ``sc`` in viewer ``slot`` before Run (``recording.preview_scenario``), in the layout a rollout
    of ``name`` with that attribution setting will have: once per scenario, checkpoint and layout for this
    tab, so a rollout this page ran stays on show until one of them changes (``mark_shown``). Never while
    a rollout of any tab streams into that viewer (the viewers are shared). A preview that fails leaves a
    line on the page, not an error: it is a convenience."""
    v = viewer(slot)
    kind = attribution_kind(name, attribution_every)
    key = shown_key(sc, name, attribution=kind)
    if getattr(v, "shown", {}).get(session_id()) == key or viewer_busy(v.uri):
        return
    from infravla.viz.recording import preview_scenario

    try:
        spec = policy(name).policy.spec
        pool = env_pool()
        k, env = pool.acquire(sc.task, spec.cctv_size, spec.onboard_size)
        try:
            preview_scenario(
                sc, v.uri, env, title=f"{name} on {display_name(sc)}, before Run", tag=name, attribution=kind
            )
        except BaseException:
            env.close()  # not back into the pool: a reset that failed may have left it half-built
            raise
        pool.release(k, env)
    except Exception as e:
        st.caption(f"The viewer shows no preview of the scenario ({type(e).__name__}: {e}); Run still works.")
    mark_shown(slot, key)  # also after a failure: not retried at every rerun


def mark_shown(slot: int, key: tuple) -> None:
    """Note what this tab last put into viewer ``slot`` (``shown_key``)."""
    v = viewer(slot)
    v.shown = {**getattr(v, "shown", {}), session_id(): key}


def shown_key(sc: Scenario, name: str, swap_with: Scenario | None = None, attribution: str | None = None) -> tuple:
    """What a viewer shows: a scenario, a checkpoint, the scenario whose cameras it saw (a swap) and the
    kind of attribution panels. A swap rollout's key differs from the Rollout page's, so that page
    previews its own scenario over a swap."""
    return (sc.to_json(), name, swap_with.to_json() if swap_with is not None else None, attribution)


def attribution_kind(name: str, every: int) -> str | None:
    """The attribution panels a rollout of ``name`` with "attribution every N steps" = ``every`` logs:
    ``"tokens"`` (an InfraVLA model with CCTV), ``"pixels"`` (another policy that reads the ceiling
    views) or None (``recording.attribution_panels``, the recorder's own choice)."""
    from infravla.viz.recording import attribution_panels

    return attribution_panels(policy(name), every)


def viewer_busy(uri: str) -> bool:
    """Whether a running rollout of any tab streams into the viewer at ``uri``."""
    return any(not j.done and any(r.live_uri == uri for r in j.runs) for j in list(_jobs().values()))


@st.cache_resource
def env_pool():
    from infravla.viz.jobs import EnvPool

    return EnvPool()


@st.cache_resource
def warm_up() -> threading.Thread:
    """Once per app: load the sentence encoder and build one simulator per task in the background while
    the user looks at the first page, so the first Run does not wait for them (``EnvPool.warm``)."""
    pool = env_pool()

    def work():
        import rerun  # noqa: F401  a few seconds on first import, else paid inside the first rollout
        import torch

        torch.set_num_threads(options().torch_threads)

        from infravla.policy import language
        from infravla.policy.configuration_infravla import InfraVLAConfig

        language.embed("move toward the box")
        cfg = InfraVLAConfig()
        for task in ("semantic", "spatial"):
            pool.warm(task, cfg.cctv_size, cfg.onboard_size)

    t = threading.Thread(target=work, name="infravla-warm-up", daemon=True)
    t.start()
    return t


@st.cache_resource(show_spinner="starting the 3D scene ...")
def scene_editor():
    from infravla.viz.scene3d import SceneEditor

    # a camera dragged in the 3D scene makes a facility file of its own, kept beside the recordings
    return SceneEditor(
        default_scenario("semantic"),
        host=options().host,
        facility_dir=str(recordings() / "facilities"),
        public_host=options().public_host,
    )


@st.cache_data
def testset_names(task: str, split: str, facility: str = "paper") -> list[str]:
    return [s.name for s in gen.testset(task, split, fp.load_facility(facility))]


def testset_scenario(task: str, split: str, name: str, facility: str = "paper") -> Scenario:
    return next(s for s in gen.testset(task, split, fp.load_facility(facility)) if s.name == name)


def default_scenario(task: str, facility: str = "paper") -> Scenario:
    """The first test scenario of ``task`` in ``facility`` (a bundled name or a facility file)."""
    return gen.testset(task, "test", fp.load_facility(facility))[0]


def facility_choices(current: str) -> list[str]:
    """The facilities the Scenario page offers: the bundled ones, and the current scenario's own file
    (one whose cameras were moved in the 3D scene, or one loaded with a scenario)."""
    names = list(fp.bundled_facilities())
    return names + ([current] if current not in names else [])


# --- what a browser tab keeps across page switches and reloads (infravla.viz.session) -----------------
def session_id() -> str:
    """This tab's id, kept in the URL (``?session=...``) so that a reload finds its saved state."""
    if "session_id" not in st.session_state:
        sid = st.query_params.get("session", "")
        if not SESSION_ID.fullmatch(sid):
            sid = new_session_id()
        st.query_params["session"] = sid
        st.session_state["session_id"] = sid
    return st.session_state["session_id"]


@st.cache_resource
def _jobs() -> dict:
    """Session id -> the rollout job it started last, so a reloaded tab re-attaches to a running one."""
    return {}


def current_job():
    """The tab's rollout job (running or finished), re-attached after a reload; None before the first."""
    job = st.session_state.get("job")
    if job is None:
        job = _jobs().get(session_id())
        if job is not None:
            st.session_state["job"] = job
            st.session_state["job_reported"] = False
    return job


def register_job(job) -> None:
    st.session_state["job"] = job
    _jobs()[session_id()] = job


def stop_job() -> None:
    """A button's ``on_click``: runs before the script, so the rollout thread sees it at its next step."""
    job = current_job()
    if job is not None:
        job.stop.set()


def report_finished(job) -> bool:
    """The first time a page sees the tab's job finished: it becomes the last rollout (the attribution
    and swap pages read it). True if it just did."""
    if job is None or not job.done or st.session_state.get("job_reported"):
        return False
    st.session_state["job_reported"] = True
    st.session_state["last_rollout"] = {"runs": job.runs, "states": job.states}
    return True


def running_status() -> None:
    """The sidebar's line about the tab's rollout: what runs, how far, and a Stop button, on every page."""
    job = current_job()
    if report_finished(job):
        # a second trigger beside the Rollout page's progress fragment: the whole page redraws the
        # finished run (its outcome, the history), even if that fragment's own rerun request was lost
        st.rerun(scope="app")
    if job is None or job.done:
        return
    labels = ", ".join(f"{spec.label} (step {state.step})" for spec, state in zip(job.runs, job.states))
    st.info(f"Running: {labels}")
    st.button("Stop the rollout", key="stop_sidebar", on_click=stop_job)


def running() -> bool:
    job = current_job()
    return job is not None and not job.done


def _persist() -> None:
    state = {
        "scenario": st.session_state["scenario"].to_dict(),
        "base": st.session_state.get("base", st.session_state["scenario"]).to_dict(),
        "choices": st.session_state.get("choices", {}),
    }
    try:
        save_session(recordings(), session_id(), state)
    except OSError as e:  # an unwritable recordings folder: the tab still works, it only forgets on reload
        st.session_state["persist_error"] = str(e)


def _restore() -> tuple[Scenario, Scenario] | None:
    """The tab's saved scenario and form original, or None (nothing saved, or not a valid scenario)."""
    state = load_session(recordings(), session_id())
    if not state:
        return None
    try:
        sc = Scenario.from_dict(state["scenario"])
        original = Scenario.from_dict(state.get("base", state["scenario"]))
    except (KeyError, TypeError, ValueError, ScenarioError):
        return None
    choices = state.get("choices")
    if isinstance(choices, dict):
        st.session_state["choices"] = {str(k): v for k, v in choices.items() if isinstance(v, str)}
    return sc, original


def remembered(key: str, options: list[str], default: int) -> int:
    """The index of the option this tab chose last for ``key`` (it outlives the widget), else ``default``."""
    v = st.session_state.get("choices", {}).get(key)
    return options.index(v) if v in options else default


def remember(key: str) -> None:
    """``on_change`` of a remembered selectbox: keep its value beyond the widget's life, on disk too."""
    st.session_state.setdefault("choices", {})[key] = st.session_state[key]
    _persist()


def scenario() -> Scenario:
    if "scenario" not in st.session_state:
        restored = _restore()
        if restored is not None:
            set_scenario(restored[0])
            st.session_state["base"] = restored[1]
        else:
            set_scenario(default_scenario("semantic"))
    return st.session_state["scenario"]


def set_scenario(sc: Scenario, external: bool = True) -> None:
    """Make ``sc`` the current scenario. ``external`` (loaded, sampled, dragged in 3D) rebuilds the form's
    widgets from it; an edit made in the form itself keeps them."""
    st.session_state["scenario"] = sc
    if external:
        st.session_state["rev"] = st.session_state.get("rev", 0) + 1
        st.session_state["base"] = sc
    _persist()
    try:
        scene_editor().set_scenario(sc)
    except Exception as e:  # the 3D view is a convenience; the form works without it
        st.session_state["editor_error"] = str(e)


EDITED = "edited from "


def as_edit(sc: Scenario, original: Scenario) -> Scenario:
    """``sc`` named as what it is: ``original``'s name when nothing but the name differs, else "edited from
    <original's name>" (an edit of an edit keeps the first original's name)."""
    strip = lambda s: {k: v for k, v in s.to_dict().items() if k != "name"}  # noqa: E731
    if strip(sc) == strip(original):
        return dataclasses.replace(sc, name=original.name)
    if original.name and original.name.startswith(EDITED):
        return dataclasses.replace(sc, name=original.name)
    return dataclasses.replace(
        sc, name=f"{EDITED}{original.name}" if original.name else f"edited {original.task} scenario"
    )


def display_name(sc: Scenario) -> str:
    return sc.name or f"unnamed {sc.task} scenario"


def file_stem(sc: Scenario) -> str:
    """A file-name-safe form of the scenario's name: "edited from semantic-test-000-barrel" ->
    "semantic-test-000-barrel-edited"."""
    name = sc.name or sc.task
    if name.startswith(EDITED):
        name = f"{name[len(EDITED) :]}-edited"
    return re.sub(r"[^A-Za-z0-9._-]+", "-", name).strip("-") or sc.task


def rev() -> int:
    return st.session_state.get("rev", 0)


def base() -> Scenario:
    return st.session_state.get("base", scenario())
