"""The scenario: the unit the CLI, the workbench, datasets and tests exchange.

A scenario is a small JSON document (schema ``infravla.scenario/1``)::

    {
      "schema": "infravla.scenario/1",
      "task": "semantic" | "spatial",
      "name": "semantic-test-000-box",          # optional, free text
      "seed": 123,                               # optional, where the generator drew it from
      "start": {"x": 0.0, "y": 0.0, "yaw": 0.0}, # metres / radians, world frame
      "objects": [{"kind": "box", "x": 14.2, "y": 3.1, "yaw": 0.3}, ...],
      "blockers": [{"aisle": "EN", "x": 17.5}, ...],
      "target": "box",                           # semantic: which object to reach
      "instruction": "move toward the box",      # semantic: the language goal
      "goal": {"x": 22.0, "y": -3.0, "yaw": 0.0}, # spatial: the 2D goal pose
      "facility": "paper"                        # optional: a bundled facility or a facility file
    }

World frame: origin at the hall's centre, x east, y north, yaw counter-clockwise from +x.
``objects`` kinds: those the facility may hold (the paper's: barrel, forklift, box, traffic_cone; each
at most once). A blocker seals the aisle it names (the paper's: WN, WS, EN, ES) at ``x``, the centre of
its barrier; its forklift stands west of it. ``facility`` names the warehouse (``infravla.floorplan``):
``paper`` when absent, and then not written, so the paper's scenario files keep their bytes.

``Scenario.from_dict`` rejects an invalid document with a ``ScenarioError`` that names the field
and the reason. Whether the goal can be reached is the supervisor's question
(``infravla.supervisor.check_reachable``), since it needs the planner's grid.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from infravla import floorplan as fp
from infravla import geometry as geo
from infravla.errors import UserError, is_finite, parse_json, show

SCHEMA = "infravla.scenario/1"
TASKS = ("semantic", "spatial")
_TOP_FIELDS = {
    "schema", "task", "name", "seed", "start", "objects", "blockers", "target", "instruction", "goal", "facility",
}  # fmt: skip


class ScenarioError(UserError):
    """An invalid scenario; ``field`` is a path such as ``objects[2].x``; ``source`` the file, if any."""

    def __init__(self, field: str, reason: str, source: str | None = None):
        self.field = field
        self.reason = reason
        self.source = source
        whole = field in ("<document>", "<file>")  # the file as a whole: no field to name
        if source:
            super().__init__(f"{source}: {reason}" if whole else f"{source}: {field}: {reason}")
        else:
            super().__init__(f"invalid scenario: {field}: {reason}")

    def in_file(self, source) -> ScenarioError:
        """The same error, naming the file it came from."""
        return ScenarioError(self.field, self.reason, str(source))


@dataclass(frozen=True)
class Pose2D:
    x: float
    y: float
    yaw: float = 0.0

    def to_dict(self) -> dict:
        return {"x": self.x, "y": self.y, "yaw": self.yaw}

    def as_array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.yaw], dtype=np.float64)


@dataclass(frozen=True)
class PlacedObject:
    kind: str
    x: float
    y: float
    yaw: float = 0.0

    def to_dict(self) -> dict:
        return {"kind": self.kind, "x": self.x, "y": self.y, "yaw": self.yaw}

    def shape(self) -> geo.Shape:
        return geo.object_shape(self.kind, self.x, self.y, self.yaw)


@dataclass(frozen=True)
class Blocker:
    aisle: str
    x: float

    def to_dict(self) -> dict:
        return {"aisle": self.aisle, "x": self.x}

    def shapes(self, facility: fp.Facility = fp.PAPER) -> list[geo.Shape]:
        return geo.blocker_shapes(self.aisle, self.x, facility)


def default_instruction(kind: str) -> str:
    return f"move toward the {geo.OBJECT_NAMES[kind]}"


@dataclass(frozen=True)
class Scenario:
    task: str
    start: Pose2D
    objects: tuple[PlacedObject, ...] = ()
    blockers: tuple[Blocker, ...] = ()
    target: str | None = None
    instruction: str | None = None
    goal: Pose2D | None = None
    name: str | None = None
    seed: int | None = None
    facility: str = fp.DEFAULT_FACILITY

    # --- derived geometry -----------------------------------------------------------------
    @property
    def floorplan(self) -> fp.Facility:
        """The facility this scenario is set in (loaded once, cached)."""
        return fp.load_facility(self.facility)

    def obstacles(self) -> geo.Obstacles:
        f = self.floorplan
        shapes = list(geo.shelf_shapes(f))
        shapes += [o.shape() for o in self.objects]
        for b in self.blockers:
            shapes += b.shapes(f)
        return geo.Obstacles(shapes, f.floor)

    def target_object(self) -> PlacedObject:
        if self.task != "semantic" or self.target is None:
            raise ValueError("only a semantic scenario has a target object")
        return next(o for o in self.objects if o.kind == self.target)

    @property
    def blocked_aisles(self) -> tuple[str, ...]:
        return tuple(sorted(b.aisle for b in self.blockers))

    # --- (de)serialisation --------------------------------------------------------------
    def to_dict(self) -> dict:
        d = {
            "schema": SCHEMA,
            "task": self.task,
            "name": self.name,
            "seed": self.seed,
            "start": self.start.to_dict(),
            "objects": [o.to_dict() for o in self.objects],
            "blockers": [b.to_dict() for b in self.blockers],
        }
        if self.task == "semantic":
            d["target"] = self.target
            d["instruction"] = self.instruction
        else:
            d["goal"] = self.goal.to_dict() if self.goal else None
        if self.facility != fp.DEFAULT_FACILITY:  # the paper's scenarios keep their bytes (and hashes)
            d["facility"] = self.facility
        return d

    def to_json(self, indent: int | None = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent)

    @classmethod
    def from_dict(cls, doc) -> Scenario:
        return _parse(doc)

    def with_start(self, start: Pose2D) -> Scenario:
        """The same scenario from another start, validated as a new document (ScenarioError if that
        start is not free space)."""
        return self if start == self.start else _parse({**self.to_dict(), "start": start.to_dict()})

    @classmethod
    def from_json(cls, text: str | bytes) -> Scenario:
        try:
            doc = parse_json(text)
        except UserError as e:
            raise ScenarioError("<document>", str(e)) from None
        return _parse(doc)

    @classmethod
    def load(cls, path: str | Path) -> Scenario:
        """Read a scenario file; a ScenarioError names the file, the field and the reason."""
        p = Path(path)
        try:
            data = p.read_bytes()
        except FileNotFoundError:
            raise ScenarioError("<file>", "cannot read it: no such file", str(p)) from None
        except IsADirectoryError:
            raise ScenarioError("<file>", "cannot read it: a folder, not a scenario file", str(p)) from None
        except OSError as e:
            raise ScenarioError("<file>", f"cannot read it ({e.strerror or e})", str(p)) from None
        try:
            return cls.from_json(data)
        except ScenarioError as e:
            raise e.in_file(p) from None


# --- validation -----------------------------------------------------------------------------
def _number(doc: dict, key: str, where: str, default=None) -> float:
    if key not in doc:
        if default is not None:
            return default
        raise ScenarioError(f"{where}.{key}" if where else key, "is required")
    v = doc[key]
    path = f"{where}.{key}" if where else key
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ScenarioError(path, f"must be a number, got {type(v).__name__} {show(v)}")
    if not is_finite(v):
        raise ScenarioError(path, f"{show(v)} is not a finite number")
    return float(v)


def _check_keys(doc: dict, allowed: set[str], where: str) -> None:
    extra = sorted(set(doc) - allowed)
    if extra:
        raise ScenarioError(
            f"{where}.{extra[0]}" if where else extra[0], f"unknown field (allowed: {', '.join(sorted(allowed))})"
        )


def _pose(doc, where: str) -> Pose2D:
    if not isinstance(doc, dict):
        raise ScenarioError(where, f"must be an object with x, y, yaw, got {type(doc).__name__}")
    _check_keys(doc, {"x", "y", "yaw"}, where)
    return Pose2D(_number(doc, "x", where), _number(doc, "y", where), _number(doc, "yaw", where, default=0.0))


def _check_robot_pose(p: Pose2D, obstacles: geo.Obstacles, where: str) -> None:
    f = obstacles.floor
    if not f.contains(p.x, p.y, margin=fp.ROBOT_RADIUS):
        raise ScenarioError(
            where,
            f"({p.x:.2f}, {p.y:.2f}) is off the floor: the robot (radius {fp.ROBOT_RADIUS} m) must fit inside "
            f"x in [{f.x0:g}, {f.x1:g}], y in [{f.y0:g}, {f.y1:g}]",
        )
    d = float(obstacles.distance(p.x, p.y))
    if d < fp.ROBOT_RADIUS:
        near = min(obstacles.shapes, key=lambda s: float(s.distance(p.x, p.y)))
        raise ScenarioError(
            where,
            f"({p.x:.2f}, {p.y:.2f}) is inside an obstacle: {d:.2f} m from {geo.shape_words(near.label)}, "
            f"less than the robot radius {fp.ROBOT_RADIUS} m",
        )


def _boundary_points(sh: geo.Shape, n: int = 24) -> np.ndarray:
    if sh.kind == "disc":
        a = np.linspace(0, 2 * np.pi, n, endpoint=False)
        return np.stack([sh.cx + sh.hx * np.cos(a), sh.cy + sh.hx * np.sin(a)], 1)
    cs = sh.corners()
    t = np.linspace(0, 1, n // 4, endpoint=False)[:, None]
    return np.concatenate([cs[i] + t * (cs[(i + 1) % 4] - cs[i]) for i in range(4)] + [[[sh.cx, sh.cy]]])


def _overlaps(a: geo.Shape, b: geo.Shape) -> bool:
    pa, pb = _boundary_points(a), _boundary_points(b)
    return bool((b.distance(pa[:, 0], pa[:, 1]) <= 0).any() or (a.distance(pb[:, 0], pb[:, 1]) <= 0).any())


def _inside_floor(sh: geo.Shape, floor: fp.Rect) -> bool:
    x0, y0, x1, y1 = sh.bounds()
    return x0 >= floor.x0 and x1 <= floor.x1 and y0 >= floor.y0 and y1 <= floor.y1


def _entries(doc: dict, key: str, allowed: set[str]):
    """Yield (path, entry) for a list-of-objects field, checking the list, each entry and its keys."""
    raw = doc.get(key, [])
    if not isinstance(raw, list):
        raise ScenarioError(key, f"must be a list, got {type(raw).__name__}")
    for i, entry in enumerate(raw):
        where = f"{key}[{i}]"
        if not isinstance(entry, dict):
            raise ScenarioError(where, f"must be an object, got {type(entry).__name__}")
        _check_keys(entry, allowed, where)
        yield where, entry


def _header(doc: dict) -> tuple[str, str | None, int | None]:
    """The schema (checked), the task, the name and the seed."""
    schema = doc.get("schema", SCHEMA)
    if schema != SCHEMA:
        raise ScenarioError("schema", f"unsupported schema {show(schema)} (this version reads {SCHEMA!r})")
    task = doc.get("task")
    if task not in TASKS:
        raise ScenarioError("task", f"must be one of {', '.join(TASKS)}, got {show(task)}")
    name = doc.get("name")
    if name is not None and not isinstance(name, str):
        raise ScenarioError("name", f"must be a string, got {type(name).__name__}")
    seed = doc.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
        raise ScenarioError("seed", f"must be an integer, got {show(seed)}")
    if seed is not None and not -(2**63) <= seed < 2**64:
        raise ScenarioError("seed", f"{show(seed)} is out of range (a 64-bit integer)")
    return task, name, seed


def _facility(doc: dict) -> fp.Facility:
    """The facility the scenario names (``paper`` when it names none)."""
    name = doc.get("facility", fp.DEFAULT_FACILITY)
    if not isinstance(name, str) or not name:
        raise ScenarioError("facility", f"must be a facility's name or the path of its file, got {show(name)}")
    try:
        return fp.load_facility(name)
    except fp.FacilityError as e:
        raise ScenarioError("facility", str(e)) from None


def _objects(doc: dict, facility: fp.Facility) -> list[PlacedObject]:
    """The placed objects: kinds the facility holds, each once, on the floor and clear of the shelves."""
    objects: list[PlacedObject] = []
    shelves = geo.shelf_shapes(facility)
    for where, o in _entries(doc, "objects", {"kind", "x", "y", "yaw"}):
        kind = o.get("kind")
        if kind not in facility.object_kinds:
            known = ", ".join(facility.object_kinds)
            extra = f" (facility {facility.name} holds: {known})" if kind in geo.OBJECT_KINDS else f" (known: {known})"
            raise ScenarioError(f"{where}.kind", f"unknown object {show(kind)}{extra}")
        if any(p.kind == kind for p in objects):
            raise ScenarioError(f"{where}.kind", f"{kind!r} appears twice; each object kind may appear once")
        obj = PlacedObject(kind, _number(o, "x", where), _number(o, "y", where), _number(o, "yaw", where, default=0.0))
        sh = obj.shape()
        if not _inside_floor(sh, facility.floor):
            raise ScenarioError(where, f"the {geo.OBJECT_NAMES[kind]} at ({obj.x:.2f}, {obj.y:.2f}) is off the floor")
        for shelf in shelves:
            if _overlaps(sh, shelf):
                raise ScenarioError(
                    where,
                    f"the {geo.OBJECT_NAMES[kind]} at ({obj.x:.2f}, {obj.y:.2f}) is inside shelf {shelf.label.split(':')[1]}",
                )
        objects.append(obj)
    return objects


def _blockers(doc: dict, facility: fp.Facility) -> list[Blocker]:
    """The blockers: the facility's aisles, each once, each fitting inside its aisle."""
    blockers: list[Blocker] = []
    for where, b in _entries(doc, "blockers", {"aisle", "x"}):
        aisle = b.get("aisle")
        if not isinstance(aisle, str) or aisle not in facility.aisles:
            raise ScenarioError(
                f"{where}.aisle", f"unknown aisle {show(aisle)} (known: {', '.join(facility.aisle_names)})"
            )
        if any(p.aisle == aisle for p in blockers):
            raise ScenarioError(f"{where}.aisle", f"aisle {aisle} is blocked twice")
        x = _number(b, "x", where)
        x0, x1 = geo.blocker_extent(x)
        r = facility.aisles[aisle]
        if x0 < r.x0 or x1 > r.x1:
            lo = r.x0 + (x - x0)
            hi = r.x1 - (x1 - x)
            raise ScenarioError(
                f"{where}.x", f"blocker at x={x:.2f} does not fit in aisle {aisle}: x must lie in [{lo:.2f}, {hi:.2f}]"
            )
        blockers.append(Blocker(aisle, x))
    return blockers


def _check_overlaps(objects: list[PlacedObject], blockers: list[Blocker], facility: fp.Facility) -> None:
    """No two objects or blockers overlap."""
    # the field path for the CLI, the thing by name for people: "the box overlaps the barrel (objects[0])"
    shapes = [(f"objects[{i}]", f"the {geo.OBJECT_NAMES[o.kind]}", o.shape()) for i, o in enumerate(objects)]
    shapes += [
        (f"blockers[{i}]", f"the blocker in aisle {b.aisle}", s)
        for i, b in enumerate(blockers)
        for s in b.shapes(facility)
    ]
    for i in range(len(shapes)):
        for j in range(i + 1, len(shapes)):
            (wa, na, a), (wb, nb, b) = shapes[i], shapes[j]
            if wa != wb and _overlaps(a, b):
                raise ScenarioError(wb, f"{nb} overlaps {na} ({wa})")


def _semantic_target(doc: dict, objects: list[PlacedObject], facility: fp.Facility) -> tuple[str, str]:
    """The target object and the instruction (the template's when none is given); one object per aisle."""
    if doc.get("goal") is not None:
        raise ScenarioError("goal", "a semantic scenario names a target object, not a goal pose")
    by_aisle: dict[str, str] = {}
    for i, o in enumerate(objects):
        a = facility.aisle_at(o.x, o.y)
        if a is not None:
            if a in by_aisle:
                raise ScenarioError(
                    f"objects[{i}]",
                    f"the {geo.OBJECT_NAMES[o.kind]} and the {geo.OBJECT_NAMES[by_aisle[a]]} are both in aisle {a}; the semantic task has one object per aisle",
                )
            by_aisle[a] = o.kind
    target = doc.get("target")
    if target is None:
        raise ScenarioError("target", "is required for the semantic task")
    if target not in facility.object_kinds:
        raise ScenarioError("target", f"unknown object {show(target)} (known: {', '.join(facility.object_kinds)})")
    if not any(o.kind == target for o in objects):
        raise ScenarioError("target", f"{show(target)} is not among the scenario's objects")
    instruction = doc.get("instruction")
    if instruction is None:
        instruction = default_instruction(target)
    if not isinstance(instruction, str) or not instruction.strip():
        raise ScenarioError("instruction", "must be a non-empty string")
    return target, instruction


def _spatial_goal(doc: dict) -> Pose2D:
    """The goal pose; a spatial scenario names no target object or instruction."""
    for key in ("target", "instruction"):
        if doc.get(key) is not None:
            raise ScenarioError(key, "a spatial scenario has a goal pose, not a target object or instruction")
    if doc.get("goal") is None:
        raise ScenarioError("goal", "is required for the spatial task")
    return _pose(doc["goal"], "goal")


def _parse(doc) -> Scenario:
    """A validated Scenario from a decoded JSON document; the first problem found is a ScenarioError
    naming its field."""
    if not isinstance(doc, dict):
        raise ScenarioError("<document>", f"must be a JSON object (a scenario), got {type(doc).__name__}")
    _check_keys(doc, _TOP_FIELDS, "")
    task, name, seed = _header(doc)
    if "start" not in doc:
        raise ScenarioError("start", "is required")
    start = _pose(doc["start"], "start")
    facility = _facility(doc)
    objects = _objects(doc, facility)
    blockers = _blockers(doc, facility)
    _check_overlaps(objects, blockers, facility)
    target = instruction = goal = None
    if task == "semantic":
        target, instruction = _semantic_target(doc, objects, facility)
    else:
        goal = _spatial_goal(doc)
    sc = Scenario(task, start, tuple(objects), tuple(blockers), target, instruction, goal, name, seed, facility.source)
    obstacles = sc.obstacles()
    _check_robot_pose(start, obstacles, "start")
    if goal is not None:
        _check_robot_pose(goal, obstacles, "goal")
    return sc
