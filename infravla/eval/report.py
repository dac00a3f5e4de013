"""Where a closed-loop evaluation fails: the per-rollout records of ``infravla eval --json`` grouped by
what each scenario asks, every failure given a kind.

Spatial rollouts are grouped by start (its y, to the metre) and blocking pattern, since a policy that
reads the blockers from one end start only, or takes one aisle whatever the cameras show, fails in one
corner of that grid. Semantic rollouts are grouped by instruction (the synonym split's words).
These are the counts behind docs/results.md's failure tables (e.g. "southern start, WS blocked").
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from infravla import floorplan as fp
from infravla.errors import UserError, read_json
from infravla.tasks import generators as gen

SPATIAL_KINDS = ("wrong aisle", "collision before any aisle", "collision on the route", "timeout")
SEMANTIC_KINDS = ("wrong side", "collision", "timeout")
REQUIRED = {"scenario", "task", "success", "collision", "aisles", "astar_aisles", "poses"}
TASK_REQUIRED = {"spatial": REQUIRED, "semantic": REQUIRED | {"right_quadrant"}}  # what failure_kind reads
GROUP_FIELD = {"spatial": "blocked", "semantic": "instruction"}  # what ``scenario_fields`` adds to a record


class ReportError(UserError):
    """An evaluation report that cannot be read or drawn (a ValueError, as before)."""


def failure_kind(rec: dict) -> str | None:
    """None for a success; else what went wrong first, as the record shows it."""
    if rec["success"]:
        return None
    if rec["task"] == "semantic":
        if not rec["right_quadrant"]:
            return "wrong side"  # the camera decision: it ended on another side of the hall than the object
        return "collision" if rec["collision"] else "timeout"
    aisles, astar = rec["aisles"], rec["astar_aisles"]
    if aisles != astar[: len(aisles)]:
        return "wrong aisle"  # it left the supervisor's route, collision or not
    if rec["collision"]:
        return "collision on the route" if aisles else "collision before any aisle"
    return "timeout"


def _scenario_fields(rec: dict, lookup: dict) -> dict:
    """The record's blocking pattern or instruction, from the record (written since this module) or,
    for older reports, from the fixed test sets by scenario name."""
    key = GROUP_FIELD[rec["task"]]
    if key in rec:
        return rec
    sc = lookup.get(rec["scenario"])
    if sc is None:
        raise ReportError(
            f"record {rec['scenario']!r} has no {key!r} field and is not a test-set scenario: "
            "re-run infravla eval --out to write it"
        )
    from infravla.eval.rollout import scenario_fields

    return {**rec, **scenario_fields(sc)}


def _test_scenarios(task: str) -> dict:
    splits = (
        ("test", "ood", "anystart")
        if task == "spatial"
        else ("test", "ood", "anystart", "synonyms", "synonyms-blind", "phrasing", "phrasing-blind")
    )
    return {sc.name: sc for split in splits for sc in gen.testset(task, split)}


def _pattern_order(pattern: str) -> tuple:
    """Blocking patterns in the test sets' order: none, the single aisles, then the pairs."""
    if pattern == "none":
        return (0, [])
    return (1 + pattern.count("+"), [fp.AISLE_NAMES.index(a) for a in pattern.split("+")])


def failure_report(records: list[dict]) -> dict:
    """Counts per group and failure kind over ``records`` (dicts as ``infravla eval --json`` writes them)."""
    if not records:
        raise ReportError("no rollout records to report on (infravla eval --out writes one per rollout)")
    for i, r in enumerate(records):
        missing = (
            sorted(TASK_REQUIRED.get(r.get("task"), REQUIRED) - set(r)) if isinstance(r, dict) else ["(not an object)"]
        )
        if missing:
            raise ReportError(f"record {i}: missing {', '.join(missing)} (not a record infravla eval --out wrote)")
        if r["task"] not in TASK_REQUIRED:
            raise ReportError(
                f"record {i}: task {r['task']!r} is not one infravla eval writes ({', '.join(TASK_REQUIRED)})"
            )
    tasks = {r["task"] for r in records}
    if len(tasks) != 1:
        raise ReportError(f"the records mix tasks: {sorted(tasks)}")
    task = tasks.pop()
    lookup = {} if all(GROUP_FIELD[task] in r for r in records) else _test_scenarios(task)
    kinds = SPATIAL_KINDS if task == "spatial" else SEMANTIC_KINDS
    groups: dict[tuple, Counter] = {}
    for rec in records:
        rec = _scenario_fields(rec, lookup)
        if task == "spatial":
            pattern = gen.pattern_name(sorted(rec["blocked"], key=fp.AISLE_NAMES.index))  # as the test sets name it
            key = (int(np.round(rec["poses"][0][1])), pattern)
        else:
            key = (rec["instruction"],)
        c = groups.setdefault(key, Counter())
        c["rollouts"] += 1
        c["success"] += rec["success"]
        kind = failure_kind(rec)
        if kind:
            c[kind] += 1
    rows = []
    for key in sorted(groups, key=lambda k: (k[0], _pattern_order(k[1])) if task == "spatial" else k):
        c = groups[key]
        head = {"start_y": key[0], "blocked": key[1]} if task == "spatial" else {"instruction": key[0]}
        rows.append({**head, "rollouts": c["rollouts"], "success": c["success"], **{k: c[k] for k in kinds}})
    total = sum(groups.values(), Counter())
    return {
        "task": task,
        "rollouts": total["rollouts"],
        "success": total["success"],
        "failures": {k: total[k] for k in kinds},
        "groups": rows,
    }


def load_records(path: str | Path) -> list[dict]:
    doc = read_json(path, ReportError)
    if not isinstance(doc, dict) or not isinstance(doc.get("records"), list):
        raise ReportError(f"{path}: no per-rollout records (write them with infravla eval --out FILE)")
    return doc["records"]


def format_report(rep: dict) -> str:
    """The report as an aligned text table, one row per group."""
    kinds = list(rep["failures"])
    keys = ["start_y", "blocked"] if rep["task"] == "spatial" else ["instruction"]
    head = ["start y", "blocked"] if rep["task"] == "spatial" else ["instruction"]
    cols = head + ["rollouts", "success"] + kinds
    rows = [[str(g[k]) for k in keys + ["rollouts", "success"] + kinds] for g in rep["groups"]]
    rows.append(
        ["all"]
        + [""] * (len(head) - 1)
        + [str(rep["rollouts"]), str(rep["success"])]
        + [str(rep["failures"][k]) for k in kinds]
    )
    widths = [max(len(c), *(len(r[i]) for r in rows)) for i, c in enumerate(cols)]
    fmt = lambda r: "  ".join(v.rjust(w) if i >= len(head) else v.ljust(w) for i, (v, w) in enumerate(zip(r, widths)))
    return "\n".join([fmt(cols), fmt(["-" * w for w in widths])] + [fmt(r) for r in rows])


def report_figure(rep: dict):
    """Spatial: the success-rate heat map, one row per start (north at the top, as in the plan view) and
    one column per blocking pattern, each cell annotated with its successes of its rollouts and its most
    common failure kind, with a colour bar (a matplotlib Figure; :func:`plot_report` saves it)."""
    from infravla.plotting import heatmap_figure

    if rep["task"] != "spatial":
        raise ReportError("the heat map is drawn for spatial reports (start x blocking pattern)")
    starts = sorted({g["start_y"] for g in rep["groups"]}, reverse=True)
    patterns = sorted({g["blocked"] for g in rep["groups"]}, key=_pattern_order)
    by = {(g["start_y"], g["blocked"]): g for g in rep["groups"]}
    kinds = list(rep["failures"])
    values = np.full((len(starts), len(patterns)), np.nan)
    notes = [[""] * len(patterns) for _ in starts]
    for i, y in enumerate(starts):
        for j, p in enumerate(patterns):
            g = by.get((y, p))
            if g is None:
                continue
            values[i, j] = g["success"] / g["rollouts"]
            worst = max(kinds, key=lambda k: g.get(k, 0), default=None)
            notes[i][j] = f"{g['success']}/{g['rollouts']}" + (
                f"\n{worst}: {g[worst]}" if worst and g.get(worst) else ""
            )
    sr = rep["success"] / rep["rollouts"] if rep["rollouts"] else 0.0
    return heatmap_figure(
        values,
        [f"{y:+d} m" for y in starts],
        patterns,
        annotations=notes,
        title=f"success per start and blocking pattern: {rep['success']} of {rep['rollouts']} ({100 * sr:.0f} %)",
        xlabel="blocked aisles",
        ylabel="start y (m, north at the top)",
        cbar_label="success rate (successes / rollouts)",
        percent=True,
    )


def plot_report(rep: dict, path: str | Path) -> Path:
    """Spatial: :func:`report_figure` saved as a PNG at ``path`` (atomically). Returns the path."""
    from infravla.plotting import save_figure

    fig = report_figure(rep)
    try:
        return save_figure(fig, path)
    except OSError as e:
        raise ReportError(
            f"{path}: could not write the image ({e.strerror or e}; a .png path in an existing folder?)"
        ) from None
