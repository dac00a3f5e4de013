"""Editing a scenario the way people think about it: "the box in aisle EN, 5 m along, a bit north of the
centre line", "aisle WS blocked at x = -8". The workbench's form reads and writes through these, so its
widgets and the JSON document can never disagree.
"""

from __future__ import annotations

from infravla import floorplan as fp
from infravla import geometry as geo
from infravla.tasks.scenario import Scenario

ELSEWHERE = "elsewhere"  # an object outside every aisle (e.g. dragged into an open area)
MAX_OFFSET_M = fp.AISLE_WIDTH / 2  # the centre line to the shelf face (the paper's hall)


def max_offset(facility: fp.Facility = fp.PAPER) -> float:
    """How far north or south of an aisle's centre line an object may stand: to the shelf face."""
    return min(r.y1 - r.y0 for r in facility.aisles.values()) / 2


def object_slot(x: float, y: float, facility: fp.Facility = fp.PAPER) -> tuple[str, float, float]:
    """(aisle or ELSEWHERE, metres along the aisle from its west end, metres north of its centre line)."""
    a = facility.aisle_at(x, y)
    if a is None:
        return ELSEWHERE, x, y
    r = facility.aisles[a]
    return a, x - r.x0, y - r.center[1]


def slot_position(aisle: str, along: float, offset: float, facility: fp.Facility = fp.PAPER) -> tuple[float, float]:
    """World (x, y) of a place given as an aisle, a distance along it and an offset from its centre line."""
    if aisle == ELSEWHERE:
        return along, offset
    r = facility.aisles[aisle]
    return r.x0 + along, r.center[1] + offset


def aisle_length(aisle: str | None = None, facility: fp.Facility = fp.PAPER) -> float:
    """The length of ``aisle`` (the facility's first when None)."""
    r = facility.aisles[aisle or facility.aisle_names[0]]
    return r.x1 - r.x0


def blocker_limits(aisle: str, facility: fp.Facility = fp.PAPER) -> tuple[float, float]:
    """The barrier positions (x) at which the whole blocker fits inside ``aisle``."""
    r = facility.aisles[aisle]
    x0, x1 = geo.blocker_extent(0.0)
    return r.x0 - x0, r.x1 - x1


def with_objects(
    scenario_doc: dict, placements: dict[str, tuple[str, float, float, float]], facility: fp.Facility = fp.PAPER
) -> dict:
    """``scenario_doc`` with each object kind placed at (aisle, along, offset, yaw)."""
    objs = []
    for kind, (aisle, along, offset, yaw) in placements.items():
        x, y = slot_position(aisle, along, offset, facility)
        objs.append({"kind": kind, "x": round(float(x), 3), "y": round(float(y), 3), "yaw": round(float(yaw), 4)})
    return {**scenario_doc, "objects": objs}


def with_blockers(scenario_doc: dict, blocked: dict[str, float]) -> dict:
    """``scenario_doc`` with exactly the aisles in ``blocked`` sealed, each at its barrier x."""
    return {**scenario_doc, "blockers": [{"aisle": a, "x": round(float(x), 3)} for a, x in blocked.items()]}


def field_owner(field: str, doc: dict) -> str:
    """Which part of the form a ScenarioError's field belongs to: ``object:<kind>``, ``blocker:<aisle>``,
    ``start``, ``goal``, ``target``, ``instruction`` or ``document``."""
    head = field.split(".")[0]
    for key, prefix, name in (("objects", "object", "kind"), ("blockers", "blocker", "aisle")):
        if head.startswith(f"{key}["):
            try:
                return f"{prefix}:{doc[key][int(head[len(key) + 1 : -1])][name]}"
            except (KeyError, IndexError, ValueError, TypeError):
                return "document"
    return head if head in ("start", "goal", "target", "instruction") else "document"


def summary(sc: Scenario) -> str:
    """One line for captions: what the scenario asks."""
    if sc.task == "semantic":
        o = sc.target_object()
        return f'semantic: "{sc.instruction}"; the {geo.OBJECT_NAMES[o.kind]} stands in {sc.floorplan.aisle_at(o.x, o.y) or "the open floor"}'
    return (
        f"spatial: from ({sc.start.x:.1f}, {sc.start.y:.1f}) to ({sc.goal.x:.1f}, {sc.goal.y:.1f}); "
        f"blocked: {', '.join(sc.blocked_aisles) or 'none'}"
    )
