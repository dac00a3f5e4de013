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
        raise ReportError(f"record {rec['scenario']!r} has no {key!r} field and is not a test-set scenario: "
                         "re-run infravla eval --json to write it")
    from infravla.eval.rollout import scenario_fields

    return {**rec, **scenario_fields(sc)}


def _test_scenarios(task: str) -> dict:
    splits = ("test", "ood", "anystart") if task == "spatial" else ("test", "ood", "anystart", "synonyms", "synonyms-blind", "phrasing", "phrasing-blind")
    return {sc.name: sc for split in splits for sc in gen.testset(task, split)}


def _pattern_order(pattern: str) -> tuple:
    """Blocking patterns in the test sets' order: none, the single aisles, then the pairs."""
    if pattern == "none":
        return (0, [])
    return (1 + pattern.count("+"), [fp.AISLE_NAMES.index(a) for a in pattern.split("+")])


def failure_report(records: list[dict]) -> dict:
    """Counts per group and failure kind over ``records`` (dicts as ``infravla eval --json`` writes them)."""
    if not records:
        raise ReportError("no rollout records to report on (infravla eval --json writes one per rollout)")
    for i, r in enumerate(records):
        missing = sorted(TASK_REQUIRED.get(r.get("task"), REQUIRED) - set(r)) if isinstance(r, dict) else ["(not an object)"]
        if missing:
            raise ReportError(f"record {i}: missing {', '.join(missing)} (not a record infravla eval --json wrote)")
        if r["task"] not in TASK_REQUIRED:
            raise ReportError(f"record {i}: task {r['task']!r} is not one infravla eval writes ({', '.join(TASK_REQUIRED)})")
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
    return {"task": task, "rollouts": total["rollouts"], "success": total["success"],
            "failures": {k: total[k] for k in kinds}, "groups": rows}


def load_records(path: str | Path) -> list[dict]:
    doc = read_json(path, ReportError)
    if not isinstance(doc, dict) or not isinstance(doc.get("records"), list):
        raise ReportError(f"{path}: no per-rollout records (write them with infravla eval --json FILE)")
    return doc["records"]


def format_report(rep: dict) -> str:
    """The report as an aligned text table, one row per group."""
    kinds = list(rep["failures"])
    keys = ["start_y", "blocked"] if rep["task"] == "spatial" else ["instruction"]
    head = ["start y", "blocked"] if rep["task"] == "spatial" else ["instruction"]
    cols = head + ["rollouts", "success"] + kinds
    rows = [[str(g[k]) for k in keys + ["rollouts", "success"] + kinds] for g in rep["groups"]]
    rows.append(["all"] + [""] * (len(head) - 1) + [str(rep["rollouts"]), str(rep["success"])]
                + [str(rep["failures"][k]) for k in kinds])
    widths = [max(len(c), *(len(r[i]) for r in rows)) for i, c in enumerate(cols)]
    fmt = lambda r: "  ".join(v.rjust(w) if i >= len(head) else v.ljust(w) for i, (v, w) in enumerate(zip(r, widths)))
    return "\n".join([fmt(cols), fmt(["-" * w for w in widths])] + [fmt(r) for r in rows])


def plot_report(rep: dict, path: str | Path) -> None:
    """Spatial: a heat map of the success rate, one row per start and one column per blocking pattern,
    each cell with its successes of its rollouts."""
    import cv2

    if rep["task"] != "spatial":
        raise ReportError("the heat map is drawn for spatial reports (start x blocking pattern)")
    starts = sorted({g["start_y"] for g in rep["groups"]}, reverse=True)  # north at the top, as in the plan view
    patterns = sorted({g["blocked"] for g in rep["groups"]}, key=_pattern_order)
    cell, left, top = 78, 90, 60
    img = np.full((top + cell * len(starts) + 20, left + cell * len(patterns) + 20, 3), 255, np.uint8)
    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.putText(img, f"success per start and blocking pattern ({rep['success']} of {rep['rollouts']})", (10, 22),
                font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    for j, p in enumerate(patterns):
        cv2.putText(img, p, (left + j * cell + 6, top - 10), font, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    by = {(g["start_y"], g["blocked"]): g for g in rep["groups"]}
    for i, y in enumerate(starts):
        cv2.putText(img, f"start y {y:+d}", (6, top + i * cell + cell // 2 + 5), font, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
        for j, p in enumerate(patterns):
            g = by.get((y, p))
            x0, y0 = left + j * cell, top + i * cell
            if g is None:
                cv2.rectangle(img, (x0, y0), (x0 + cell, y0 + cell), (200, 200, 200), 1)
                continue
            sr = g["success"] / g["rollouts"]
            colour = (int(60 + 120 * sr), int(60 + 170 * sr), int(230 - 170 * sr))  # BGR: red (0) to green (1)
            cv2.rectangle(img, (x0, y0), (x0 + cell, y0 + cell), colour, -1)
            cv2.rectangle(img, (x0, y0), (x0 + cell, y0 + cell), (255, 255, 255), 1)
            cv2.putText(img, f"{g['success']}/{g['rollouts']}", (x0 + 12, y0 + cell // 2 + 5), font, 0.5,
                        (0, 0, 0), 1, cv2.LINE_AA)
    if not cv2.imwrite(str(path), img):
        raise ReportError(f"{path}: could not write the image (a .png path in an existing folder?)")
