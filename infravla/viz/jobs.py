"""Rollouts in the background, for the workbench and its benchmark: progress, a stop button, first-frame time.

The worker threads never touch the UI; the UI polls ``RolloutJob`` (the pattern Streamlit needs, since a
blocking loop in the script is aborted by any widget interaction). Environments are pooled, because
building the pybullet hall costs more than the first frame is allowed to take.
"""

from __future__ import annotations

import concurrent.futures
import queue
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from infravla.tasks.scenario import Scenario
from infravla.viz.session import append_history, history_entry

_EXECUTOR: concurrent.futures.ThreadPoolExecutor | None = None
_EXECUTOR_LOCK = threading.Lock()
MAX_PARALLEL_ROLLOUTS = 2  # two checkpoints side by side


def _executor() -> concurrent.futures.ThreadPoolExecutor:
    """Rollout threads are reused: every new thread that runs torch and pybullet gets its own malloc
    arena: `infravla bench workbench` grew by 86 MB over 20 rollouts in fresh threads, 24 MB with reused ones."""
    global _EXECUTOR
    with _EXECUTOR_LOCK:
        if _EXECUTOR is None:
            _EXECUTOR = concurrent.futures.ThreadPoolExecutor(MAX_PARALLEL_ROLLOUTS, thread_name_prefix="rollout")
        return _EXECUTOR


class EnvPool:
    """Reusable WarehouseEnvs keyed by (task, image sizes); one env is used by one rollout at a time."""

    def __init__(self):
        self._free: dict[tuple, queue.SimpleQueue] = {}
        self._lock = threading.Lock()

    def acquire(self, task: str, cctv_size: int, onboard_size: int):
        from infravla.sim.config import SimConfig
        from infravla.sim.env import WarehouseEnv

        key = (task, cctv_size, onboard_size)
        with self._lock:
            q = self._free.setdefault(key, queue.SimpleQueue())
        try:
            return key, q.get_nowait()
        except queue.Empty:
            return key, WarehouseEnv(task, SimConfig(cctv_size=cctv_size, onboard_size=onboard_size))

    def release(self, key, env) -> None:
        self._free[key].put(env)

    def warm(self, task: str, cctv_size: int, onboard_size: int) -> None:
        self.release(*self.acquire(task, cctv_size, onboard_size))


@dataclass
class RunSpec:
    label: str  # shown in the UI and the recording's title, e.g. the checkpoint's name
    policy: object  # an infravla.Policy (or a loaded one, or an InfraVLA model), this run's own
    scenario: Scenario
    save: Path | None = None  # the .rrd to write
    latest: Path | None = None  # also copied here (recordings/run.rrd)
    live_uri: str | None = None  # a LiveViewer to stream to
    swap_with: Scenario | None = None  # drive ``scenario`` seeing this scenario's ceiling views
    checkpoint: str | None = None  # the shipped name or folder the model came from


@dataclass
class RunState:
    step: int = 0
    done: bool = False
    first_frame_s: float | None = None  # from start() to the first frame flushed to the viewer/file
    seconds: float | None = None
    record: object = None
    saved: object = None
    recorder: object = None
    error: str | None = None


class RolloutJob:
    """One rollout per ``RunSpec``, each in its own thread (two checkpoints side by side on one scenario)."""

    def __init__(
        self,
        runs: list[RunSpec],
        max_steps: int = 150,
        attribution_every: int = 0,
        pool: EnvPool | None = None,
        history: str | Path | None = None,
    ):
        """``history``: a folder whose ``history.jsonl`` gets one line per finished run (``viz.session``)."""
        self.runs = runs
        self.history = Path(history) if history is not None else None
        self.max_steps = max_steps
        self.attribution_every = attribution_every
        self.pool = pool or EnvPool()
        self.stop = threading.Event()
        self.states = [RunState() for _ in runs]
        self._futures: list = []
        self.started: float | None = None

    def start(self) -> RolloutJob:
        self.started = time.perf_counter()
        self._futures = [_executor().submit(self._run, i) for i in range(len(self.runs))]
        return self

    @property
    def done(self) -> bool:
        return all(s.done for s in self.states)

    def wait(self, timeout: float | None = None) -> bool:
        concurrent.futures.wait(self._futures, timeout)
        return self.done

    def _run(self, i: int) -> None:
        from infravla.policy.registry import as_policy
        from infravla.viz.recording import record_rollout

        spec, st = self.runs[i], self.states[i]
        policy = as_policy(spec.policy, spec.checkpoint)
        want = policy.policy.spec
        key, env = self.pool.acquire(spec.scenario.task, want.cctv_size, want.onboard_size)
        env.max_steps = self.max_steps

        def on_step(s):
            st.step = s.t
            if st.first_frame_s is None:
                st.first_frame_s = time.perf_counter() - self.started

        try:
            st.record, st.saved, st.recorder = record_rollout(
                policy,
                spec.scenario,
                save=spec.save,
                live_uri=spec.live_uri,
                latest=spec.latest,
                max_steps=self.max_steps,
                attribution_every=self.attribution_every,
                stop=self.stop,
                on_step=on_step,
                env=env,
                title=spec.label,
                swap_with=spec.swap_with,
                tag=spec.checkpoint,
            )
        except Exception as e:  # shown in the UI; the recorder has already removed its partial file
            st.error = f"{type(e).__name__}: {e}"
            traceback.print_exc()
        finally:
            self.pool.release(key, env)
            st.seconds = time.perf_counter() - self.started
            if self.history is not None:  # before ``done``, so a page that sees it done finds the line
                try:
                    append_history(self.history, history_entry(spec, st, self.max_steps))
                except Exception:  # the history is a convenience: never lose the rollout over it
                    traceback.print_exc()
            st.done = True
