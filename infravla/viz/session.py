"""What the workbench keeps on disk: each browser tab's state, so a reload finds it again, and the run
history of every rollout it started.

A tab is known by a random id in its URL (``?session=...``); its state (the current scenario, the form's
original, the chosen checkpoints) lives in ``<recordings>/.sessions/<id>.json``. The history is one JSON
line per finished rollout in ``<recordings>/history.jsonl``, newest last, written by the rollout job
itself so every page (and ``bench workbench``) adds to it. Unreadable files are skipped, never fatal:
the workbench then starts from its defaults.
"""

from __future__ import annotations

import json
import re
import time
import uuid
from pathlib import Path

from infravla.files import atomic_write_json

SESSION_ID = re.compile(r"[0-9a-f]{16}")
HISTORY = "history.jsonl"
MAX_STATE_BYTES = 1 << 20  # a scenario is a few KB; anything far larger is not ours


def new_session_id() -> str:
    return uuid.uuid4().hex[:16]


def _state_path(root: Path, sid: str) -> Path:
    if not SESSION_ID.fullmatch(sid):  # the id comes from a URL: never let it name another path
        raise ValueError(f"not a session id: {sid!r}")
    return Path(root) / ".sessions" / f"{sid}.json"


def save_session(root: str | Path, sid: str, state: dict) -> Path:
    p = _state_path(Path(root), sid)
    p.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write_json(p, state)


def load_session(root: str | Path, sid: str) -> dict | None:
    """The saved state of tab ``sid``, or None (none saved, not an id, or not a readable JSON object)."""
    try:
        p = _state_path(Path(root), sid)
        if p.stat().st_size > MAX_STATE_BYTES:
            return None
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return None
    return doc if isinstance(doc, dict) else None


def history_entry(spec, state, max_steps: int) -> dict:
    """One finished rollout (a ``jobs.RunSpec`` and its ``RunState``) as a history line."""
    from infravla.eval.outcome import describe_outcome

    entry = {
        "time": time.strftime("%Y-%m-%d %H:%M:%S"),
        "checkpoint": spec.checkpoint or spec.label,
        "scenario": spec.scenario.name or spec.scenario.task,
        "task": spec.scenario.task,
        "swap_with": spec.swap_with.name if spec.swap_with is not None else None,
        "max_steps": max_steps,
        "recording": str(state.saved.path) if state.saved is not None and state.saved.path else None,
    }
    rec = state.record
    if state.error or rec is None:
        return {**entry, "success": False, "steps": state.step, "outcome": f"the rollout failed: {state.error}"}
    if spec.swap_with is not None:
        from infravla.probes.counterfactual import swap_follows

        swap = (spec.scenario, spec.swap_with)
        text = describe_outcome(rec, swap=swap, follows=swap_follows(*swap, rec))
    else:
        text = describe_outcome(rec)
    return {**entry, "success": bool(rec.success), "steps": int(rec.steps), "outcome": text}


def append_history(root: str | Path, entry: dict) -> None:
    """Add one line; a single short write in append mode, so concurrent rollouts never interleave lines."""
    p = Path(root) / HISTORY
    p.parent.mkdir(parents=True, exist_ok=True)
    with open(p, "a", encoding="utf-8") as f:
        f.write(json.dumps(entry, sort_keys=True) + "\n")


def read_history(root: str | Path, limit: int = 50) -> list[dict]:
    """The last ``limit`` rollouts, newest first; lines that are not JSON objects are skipped."""
    p = Path(root) / HISTORY
    try:
        lines = p.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return []
    out = []
    for line in reversed(lines):
        try:
            doc = json.loads(line)
        except ValueError:
            continue
        if isinstance(doc, dict):
            out.append(doc)
            if len(out) >= limit:
                break
    return out


def rollout_export(spec, state, max_steps: int) -> dict:
    """A finished rollout to take away as JSON: its history line, the scenario that ran, and the record
    (poses, predictions, aisles, as ``infravla eval --json`` writes them)."""
    doc = history_entry(spec, state, max_steps)
    doc["scenario_json"] = spec.scenario.to_dict()
    if spec.swap_with is not None:
        doc["swap_with_json"] = spec.swap_with.to_dict()
    if state.record is not None:
        doc["record"] = state.record.to_dict()
    return doc
