"""The warehouse floor plan as pure geometry (no pybullet, no torch), read from a facility file.

A facility is data: ``infravla/facilities/NAME.json`` (schema ``infravla.facility/1``, documented in
docs/facility.md) names the hall, its shelves, its aisles (grouped in rows), its end and middle areas,
its ceiling cameras (pose, field of view, resolution) and the object kinds it may hold. ``paper`` is the
paper's warehouse (§IV-A): a 50.8 m x 14.1 m hall, an open area at each end and one in the middle, two
rows of three shelves, each row forming two aisles 16.2 m long and 3.9 m wide, and four ceiling cameras
in the corners at 7.89 m. The world frame has its origin at the centre of the hall, x pointing east and
y pointing north; yaw is measured from +x, counter-clockwise.

The module's constants (``AISLES``, ``SHELVES``, ``X_MIN``, ...) are the ``paper`` facility's, for the
code written against the paper's one hall; code that serves any facility takes a :class:`Facility`
(``load_facility(name_or_path)``). Everything above this module (the pybullet world, the planner's grid,
the scenario validator, the plan-view renderer) draws its geometry from here, so the scene a camera
renders, the obstacles the planner avoids and the checks a scenario must pass can never disagree.
"""

from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from infravla.errors import UserError, is_finite, read_json, show

SCHEMA = "infravla.facility/1"
FACILITY_DIR = Path(__file__).parent / "facilities"
DEFAULT_FACILITY = "paper"

# The object kinds the simulator can build (their footprints and looks live in infravla.geometry); a
# facility lists which of them it may hold.
OBJECT_KINDS = ("barrel", "forklift", "box", "traffic_cone")

# --- robot ------------------------------------------------------------------------------
ROBOT_RADIUS = 0.35  # m, Nova Carter footprint as a disc
ROBOT_HEIGHT = 0.5
ROBOT_MAX_SPEED = 1.0  # m/s (paper)
ROBOT_MAX_TURN_RATE = 1.2  # rad/s
ONBOARD_CAMERA_HEIGHT = 0.6  # m, forward-looking

CONTROL_HZ = 30  # pure pursuit and kinematics (paper)
DECISION_HZ = 3  # recording and policy steps (paper)
SUBSTEPS = CONTROL_HZ // DECISION_HZ

MAX_CAMERA_RESOLUTION = 4096  # px; a camera's native image side


@dataclass(frozen=True)
class Rect:
    """An axis-aligned rectangle [x0, x1] x [y0, y1]."""

    x0: float
    y0: float
    x1: float
    y1: float

    @property
    def center(self) -> tuple[float, float]:
        return ((self.x0 + self.x1) / 2, (self.y0 + self.y1) / 2)

    @property
    def size(self) -> tuple[float, float]:
        return (self.x1 - self.x0, self.y1 - self.y0)

    def contains(self, x: float, y: float, margin: float = 0.0) -> bool:
        """True when (x, y) lies inside the rectangle shrunk by ``margin`` on every side."""
        return (self.x0 + margin <= x <= self.x1 - margin) and (self.y0 + margin <= y <= self.y1 - margin)

    def overlaps(self, other: Rect, eps: float = 1e-9) -> bool:
        """True when the two interiors share area (touching edges do not count)."""
        return (
            self.x0 < other.x1 - eps
            and other.x0 < self.x1 - eps
            and self.y0 < other.y1 - eps
            and other.y0 < self.y1 - eps
        )

    def as_list(self) -> list[float]:
        return [self.x0, self.y0, self.x1, self.y1]


@dataclass(frozen=True)
class CameraPose:
    """A ceiling camera: where it hangs, where it looks, its field of view and native image side (px)."""

    name: str
    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    fov_deg: float = 50.0
    resolution: int = 128

    @property
    def pitch_deg(self) -> float:
        """Downward tilt of the optical axis below the horizontal."""
        d = np.subtract(self.target, self.eye)
        return float(math.degrees(math.atan2(-d[2], math.hypot(d[0], d[1]))))

    def pixel(self, x: float, y: float, z: float, size: int) -> tuple[float, float] | None:
        """Where the world point (x, y, z) falls in this camera's square ``size`` px image (u, v; None
        behind the camera or outside the image), by the pinhole model the simulator renders with
        (pybullet's look-at view with z up). Occlusion is not checked."""
        t = math.tan(math.radians(self.fov_deg) / 2)
        eye = np.asarray(self.eye, float)
        fwd = np.subtract(self.target, eye)
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, (0.0, 0.0, 1.0))
        right /= np.linalg.norm(right)
        up = np.cross(right, fwd)
        d = np.array([x, y, z], float) - eye
        depth = float(d @ fwd)
        if depth <= 1e-6:
            return None
        u = (float(d @ right) / depth / t + 1) / 2 * size
        v = (1 - float(d @ up) / depth / t) / 2 * size
        return (u, v) if 0 <= u < size and 0 <= v < size else None

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "eye": list(self.eye),
            "target": list(self.target),
            "fov_deg": self.fov_deg,
            "resolution": self.resolution,
        }


class FacilityError(UserError):
    """An invalid facility file: ``SOURCE: FIELD: reason``."""


@dataclass(frozen=True)
class Facility:
    """One warehouse: hall, shelves, aisles, open areas and ceiling cameras, validated on load."""

    name: str
    hall_length: float
    hall_width: float
    shelves: dict[str, Rect]
    aisles: dict[str, Rect]
    aisle_rows: dict[str, str]  # aisle -> row name
    areas: dict[str, Rect]
    area_kinds: dict[str, str]  # area -> "end" | "middle"
    cameras: tuple[CameraPose, ...]
    object_kinds: tuple[str, ...]
    semantic_start: tuple[float, float, float]
    wall_height: float = 1.0
    wall_thickness: float = 0.2
    shelf_height: float = 2.4  # not given by the paper; tall enough to hide the aisles from the robot
    about: str = ""
    source: str = field(default="", compare=False)  # the name or path it was loaded from

    def __hash__(self) -> int:  # its dicts are not hashable; equal facilities share a name
        return hash(self.name)

    # --- derived geometry ---------------------------------------------------------------------
    @property
    def x_min(self) -> float:
        return -self.hall_length / 2

    @property
    def x_max(self) -> float:
        return self.hall_length / 2

    @property
    def y_min(self) -> float:
        return -self.hall_width / 2

    @property
    def y_max(self) -> float:
        return self.hall_width / 2

    @property
    def floor(self) -> Rect:
        return Rect(self.x_min, self.y_min, self.x_max, self.y_max)

    @property
    def aisle_names(self) -> tuple[str, ...]:
        return tuple(self.aisles)

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    @property
    def rows(self) -> dict[str, tuple[str, ...]]:
        """Row name -> its aisles, in file order."""
        out: dict[str, list[str]] = {}
        for a, r in self.aisle_rows.items():
            out.setdefault(r, []).append(a)
        return {r: tuple(a) for r, a in out.items()}

    def aisle_at(self, x: float, y: float) -> str | None:
        """The aisle containing (x, y), or None."""
        for name, rect in self.aisles.items():
            if rect.contains(x, y):
                return name
        return None

    def aisle_outer_half(self, aisle: str) -> tuple[float, float]:
        """The x interval of the aisle's half nearer the hall's end wall (semantic placements)."""
        r = self.aisles[aisle]
        mid = (r.x0 + r.x1) / 2
        return (r.x0, mid) if mid < 0 else (mid, r.x1)

    def aisle_far_third(self, aisle: str) -> tuple[float, float]:
        """The x interval of the aisle's third farthest from the west end, where spatial starts lie."""
        r = self.aisles[aisle]
        return (r.x1 - (r.x1 - r.x0) / 3, r.x1)

    def sees(self, cam: CameraPose, x: float, y: float, z: float) -> bool:
        """Whether ``cam`` sees the point: inside its image and no shelf in the line of sight."""
        if cam.pixel(x, y, z, 100) is None:
            return False
        e = np.asarray(cam.eye, float)
        d = np.array([x, y, z], float) - e
        for r in self.shelves.values():  # segment against the shelf's box (slab method)
            lo, hi = np.array([r.x0, r.y0, 0.0]), np.array([r.x1, r.y1, self.shelf_height])
            with np.errstate(divide="ignore", invalid="ignore"):
                t0, t1 = (lo - e) / d, (hi - e) / d
            near = np.nanmax(np.where(np.isnan(t0), -np.inf, np.minimum(t0, t1)))
            far = np.nanmin(np.where(np.isnan(t1), np.inf, np.maximum(t0, t1)))
            if near < far and far > 0 and near < 1 - 1e-9:
                return False
        return True

    def aisles_in_view(self, samples: int = 9, z: float = 1.0) -> dict[str, list[str]]:
        """Camera name -> the aisles it sees: those with at least a third of ``samples`` points along
        their centre line, at the height of a blocker's barrier (1 m), in its image and not hidden
        behind a shelf."""
        out = {}
        for cam in self.cameras:
            seen = []
            for name, r in self.aisles.items():
                xs = np.linspace(r.x0, r.x1, samples)
                if sum(self.sees(cam, float(x), r.center[1], z) for x in xs) * 3 >= samples:
                    seen.append(name)
            out[cam.name] = seen
        return out

    def to_dict(self) -> dict:
        return {
            "schema": SCHEMA,
            "name": self.name,
            "about": self.about,
            "hall": {
                "length": self.hall_length,
                "width": self.hall_width,
                "wall_height": self.wall_height,
                "wall_thickness": self.wall_thickness,
                "shelf_height": self.shelf_height,
            },
            "shelves": {n: r.as_list() for n, r in self.shelves.items()},
            "aisles": {n: {"row": self.aisle_rows[n], "rect": r.as_list()} for n, r in self.aisles.items()},
            "areas": {n: {"kind": self.area_kinds[n], "rect": r.as_list()} for n, r in self.areas.items()},
            "cameras": [c.to_dict() for c in self.cameras],
            "object_kinds": list(self.object_kinds),
            "semantic_start": dict(zip(("x", "y", "yaw"), self.semantic_start)),
        }

    @classmethod
    def from_dict(cls, doc, source: str = "<facility>") -> Facility:
        return _parse_facility(doc, source)


# --- reading and checking a facility file ----------------------------------------------------
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")
_TOP = {"schema", "name", "about", "hall", "shelves", "aisles", "areas", "cameras", "object_kinds", "semantic_start"}


class _Check:
    """Raises a FacilityError naming the source and the field."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, where: str, reason: str):
        raise FacilityError(f"{self.source}: {where}: {reason}" if where else f"{self.source}: {reason}")

    def obj(self, v, where: str, allowed: set[str] | None = None, required: set[str] = frozenset()) -> dict:
        if not isinstance(v, dict):
            self.fail(where, f"must be an object, got {type(v).__name__}")
        if allowed is not None:
            unknown = sorted(set(map(str, v)) - allowed)
            if unknown:
                self.fail(where, f"unknown field {unknown[0]!r} (known: {', '.join(sorted(allowed))})")
        for k in sorted(required):
            if k not in v:
                self.fail(f"{where}.{k}" if where else k, "is required")
        return v

    def number(self, v, where: str, lo: float | None = None, hi: float | None = None, positive: bool = False) -> float:
        if not is_finite(v):
            self.fail(where, f"must be a finite number, got {show(v)}")
        v = float(v)
        if positive and v <= 0:
            self.fail(where, f"must be above 0, got {show(v)}")
        if lo is not None and v < lo - 1e-9 or hi is not None and v > hi + 1e-9:
            self.fail(where, f"must lie in [{lo:g}, {hi:g}], got {show(v)}")
        return v

    def name(self, v, where: str) -> str:
        if not isinstance(v, str) or not _NAME.match(v):
            self.fail(where, f"must be a name of letters, digits, '_', '-', '.' or '+', got {show(v)}")
        return v

    def point(self, v, where: str, n: int) -> tuple[float, ...]:
        if not isinstance(v, list) or len(v) != n:
            self.fail(where, f"must be a list of {n} numbers, got {show(v)}")
        return tuple(self.number(x, f"{where}[{i}]") for i, x in enumerate(v))

    def rect(self, v, where: str, floor: Rect) -> Rect:
        x0, y0, x1, y1 = self.point(v, where, 4)
        if not (x0 < x1 and y0 < y1):
            self.fail(where, f"must be [x0, y0, x1, y1] with x0 < x1 and y0 < y1, got {show(v)}")
        r = Rect(x0, y0, x1, y1)
        eps = 1e-9
        if x0 < floor.x0 - eps or x1 > floor.x1 + eps or y0 < floor.y0 - eps or y1 > floor.y1 + eps:
            self.fail(
                where,
                f"{show(v)} reaches outside the hall (x in [{floor.x0:g}, {floor.x1:g}], y in [{floor.y0:g}, {floor.y1:g}])",
            )
        return r


def _parse_facility(doc, source: str) -> Facility:
    c = _Check(source)
    c.obj(doc, "", _TOP, {"schema", "name", "hall", "aisles", "cameras"})
    if doc["schema"] != SCHEMA:
        c.fail("schema", f"unsupported schema {show(doc['schema'])} (this version reads {SCHEMA!r})")
    name = c.name(doc["name"], "name")
    about = doc.get("about", "")
    if not isinstance(about, str):
        c.fail("about", f"must be a string, got {type(about).__name__}")
    hall = c.obj(
        doc["hall"], "hall", {"length", "width", "wall_height", "wall_thickness", "shelf_height"}, {"length", "width"}
    )
    length = c.number(hall["length"], "hall.length", 1.0, 10000.0)
    width = c.number(hall["width"], "hall.width", 1.0, 10000.0)
    wall_h = c.number(hall.get("wall_height", 1.0), "hall.wall_height", positive=True)
    wall_t = c.number(hall.get("wall_thickness", 0.2), "hall.wall_thickness", positive=True)
    shelf_h = c.number(hall.get("shelf_height", 2.4), "hall.shelf_height", positive=True)
    floor = Rect(-length / 2, -width / 2, length / 2, width / 2)

    shelves = {}
    for n, v in c.obj(doc.get("shelves", {}), "shelves").items():
        shelves[c.name(n, f"shelves.{n}")] = c.rect(v, f"shelves.{n}", floor)
    _no_overlaps(c, "shelves", shelves, "shelf")

    aisles, rows = {}, {}
    raw_aisles = c.obj(doc["aisles"], "aisles")
    if not raw_aisles:
        c.fail("aisles", "must name at least one aisle")
    for n, v in raw_aisles.items():
        where = f"aisles.{n}"
        c.name(n, where)
        v = c.obj(v, where, {"row", "rect"}, {"row", "rect"})
        rows[n] = c.name(v["row"], f"{where}.row")
        aisles[n] = c.rect(v["rect"], f"{where}.rect", floor)
        _clear_of_shelves(c, f"{where}.rect", aisles[n], shelves)
    _no_overlaps(c, "aisles", aisles, "aisle")

    areas, kinds = {}, {}
    for n, v in c.obj(doc.get("areas", {}), "areas").items():
        where = f"areas.{n}"
        c.name(n, where)
        v = c.obj(v, where, {"kind", "rect"}, {"kind", "rect"})
        if v["kind"] not in ("end", "middle"):
            c.fail(f"{where}.kind", f"must be 'end' or 'middle', got {show(v['kind'])}")
        kinds[n] = v["kind"]
        areas[n] = c.rect(v["rect"], f"{where}.rect", floor)
        _clear_of_shelves(c, f"{where}.rect", areas[n], shelves)

    raw_cams = doc["cameras"]
    if not isinstance(raw_cams, list) or not raw_cams:
        c.fail("cameras", "must be a non-empty list of ceiling cameras")
    cams: list[CameraPose] = []
    for i, v in enumerate(raw_cams):
        where = f"cameras[{i}]"
        v = c.obj(v, where, {"name", "eye", "target", "fov_deg", "resolution"}, {"name", "eye", "target"})
        cname = c.name(v["name"], f"{where}.name")
        if any(k.name == cname for k in cams):
            c.fail(f"{where}.name", f"camera {cname!r} appears twice")
        eye = c.point(v["eye"], f"{where}.eye", 3)
        target = c.point(v["target"], f"{where}.target", 3)
        if not floor.contains(eye[0], eye[1]):
            c.fail(
                f"{where}.eye", f"({eye[0]:g}, {eye[1]:g}) is outside the hall: a ceiling camera hangs above its floor"
            )
        if eye[2] <= shelf_h:
            c.fail(f"{where}.eye", f"height {eye[2]:g} m is not above the shelves ({shelf_h:g} m)")
        if target[2] >= eye[2]:
            c.fail(f"{where}.target", "must lie below the camera: a ceiling camera looks down")
        if math.hypot(target[0] - eye[0], target[1] - eye[1]) < 1e-3 * (eye[2] - target[2]):
            c.fail(
                f"{where}.target",
                "must not lie straight below the camera: tilt it (the image's up is north of the view)",
            )
        fov = c.number(v.get("fov_deg", 50.0), f"{where}.fov_deg")
        if not 0 < fov < 180:
            c.fail(f"{where}.fov_deg", f"must be a field of view in (0, 180) degrees, got {show(v.get('fov_deg'))}")
        res = v.get("resolution", 128)
        if isinstance(res, bool) or not isinstance(res, int) or not 8 <= res <= MAX_CAMERA_RESOLUTION:
            c.fail(f"{where}.resolution", f"must be an image side in [8, {MAX_CAMERA_RESOLUTION}] px, got {show(res)}")
        cams.append(CameraPose(cname, eye, target, fov, res))

    raw_kinds = doc.get("object_kinds", list(OBJECT_KINDS))
    if not isinstance(raw_kinds, list) or not raw_kinds:
        c.fail("object_kinds", f"must be a non-empty list of object kinds ({', '.join(OBJECT_KINDS)})")
    for i, k in enumerate(raw_kinds):
        if k not in OBJECT_KINDS:
            c.fail(f"object_kinds[{i}]", f"unknown object {show(k)} (the simulator builds: {', '.join(OBJECT_KINDS)})")
        if raw_kinds.index(k) != i:
            c.fail(f"object_kinds[{i}]", f"{k!r} appears twice")

    st = c.obj(
        doc.get("semantic_start", {"x": 0.0, "y": 0.0, "yaw": 0.0}), "semantic_start", {"x", "y", "yaw"}, {"x", "y"}
    )
    start = (
        c.number(st["x"], "semantic_start.x"),
        c.number(st["y"], "semantic_start.y"),
        c.number(st.get("yaw", 0.0), "semantic_start.yaw"),
    )
    if not floor.contains(start[0], start[1], margin=ROBOT_RADIUS):
        c.fail(
            "semantic_start",
            f"({start[0]:g}, {start[1]:g}) leaves no room for the robot (radius {ROBOT_RADIUS} m) on the floor",
        )
    for n, r in shelves.items():
        if Rect(r.x0 - ROBOT_RADIUS, r.y0 - ROBOT_RADIUS, r.x1 + ROBOT_RADIUS, r.y1 + ROBOT_RADIUS).contains(
            *start[:2]
        ):
            c.fail("semantic_start", f"({start[0]:g}, {start[1]:g}) is within the robot's radius of shelf {n}")
    return Facility(
        name=name,
        hall_length=length,
        hall_width=width,
        shelves=shelves,
        aisles=aisles,
        aisle_rows=rows,
        areas=areas,
        area_kinds=kinds,
        cameras=tuple(cams),
        object_kinds=tuple(raw_kinds),
        semantic_start=start,
        wall_height=wall_h,
        wall_thickness=wall_t,
        shelf_height=shelf_h,
        about=about,
        source=source,
    )


def _no_overlaps(c: _Check, key: str, rects: dict[str, Rect], what: str) -> None:
    names = list(rects)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            if rects[a].overlaps(rects[b]):
                c.fail(f"{key}.{b}", f"overlaps {what} {a}")


def _clear_of_shelves(c: _Check, where: str, r: Rect, shelves: dict[str, Rect]) -> None:
    for n, s in shelves.items():
        if r.overlaps(s):
            c.fail(where, f"overlaps shelf {n}")


@functools.lru_cache(maxsize=1)
def bundled_facilities() -> tuple[str, ...]:
    """The facilities shipped with the package, by name."""
    return tuple(sorted(p.stem for p in FACILITY_DIR.glob("*.json")))


def load_facility(name_or_path: str | Path = DEFAULT_FACILITY) -> Facility:
    """A bundled facility by name (``paper``) or a facility file by path; FacilityError if it is invalid."""
    s = str(name_or_path)
    if s in bundled_facilities():
        return _load_cached(str(FACILITY_DIR / f"{s}.json"), s)
    p = Path(s)
    if p.suffix != ".json" and not p.exists():
        raise FacilityError(
            f"{s}: no such facility (bundled: {', '.join(bundled_facilities())}; or the path of a facility .json file)"
        )
    try:
        mtime = p.stat().st_mtime_ns
    except OSError:
        mtime = None
    return _load_file(s, mtime)


@functools.cache  # one object per bundled facility: PAPER stays the paper's
def _load_cached(path: str, name: str) -> Facility:
    f = _parse_facility(read_json(path, FacilityError), name)
    if f.name != name:
        raise FacilityError(f"{path}: name: {f.name!r} differs from the file's name {name!r}")
    return f


@functools.lru_cache(maxsize=32)
def _load_file(path: str, mtime: int | None) -> Facility:  # mtime: a changed file is read again
    return _parse_facility(read_json(path, FacilityError), path)


# --- a facility edited by hand (the workbench's 3D editor) ---------------------------------------
_EDITED = re.compile(r"-cams-[0-9a-f]{8}$")


def base_name(name: str) -> str:
    """The hall a facility's name was made from: ``large`` for ``large-cams-1a2b3c4d`` (a camera moved in
    the workbench, ``with_camera_moved``), the name itself otherwise."""
    return _EDITED.sub("", name)


def with_camera_moved(facility: Facility, camera: str, x: float, y: float) -> Facility:
    """``facility`` with ceiling camera ``camera`` hung at (x, y) (its height kept) and looking the same
    way (its target moved with it), checked like a file (FacilityError, naming the field, if it is no
    longer a valid facility, e.g. off the hall). Named ``<base>-cams-<hash of the file's content>``, so
    every arrangement of cameras is a facility of its own (a scenario records which it ran in)."""
    import hashlib
    import json

    doc = facility.to_dict()
    for c in doc["cameras"]:
        if c["name"] == camera:
            dx, dy = x - c["eye"][0], y - c["eye"][1]
            c["eye"] = [round(x, 3), round(y, 3), c["eye"][2]]
            c["target"] = [round(c["target"][0] + dx, 3), round(c["target"][1] + dy, 3), c["target"][2]]
            break
    else:
        raise FacilityError(f"facility {facility.name}: no camera {camera!r} ({', '.join(facility.camera_names)})")
    base = base_name(facility.name)
    geometry = {k: v for k, v in doc.items() if k not in ("name", "about")}
    digest = hashlib.sha256(json.dumps(geometry, sort_keys=True).encode()).hexdigest()[:8]
    doc["name"] = f"{base}-cams-{digest}"
    if base == facility.name:
        doc["about"] = f"{base} with its ceiling cameras moved by hand (workbench). {facility.about}".strip()
    return Facility.from_dict(doc, f"camera {camera}")


def save_facility(facility: Facility, directory: str | Path) -> Path:
    """Write ``facility`` as ``<directory>/<its name>.json`` (atomically; kept if it exists: the name
    says the content) and return the path, which a scenario's ``facility`` field can name."""
    from infravla.files import atomic_write_json

    path = Path(directory) / f"{facility.name}.json"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(path, facility.to_dict())
    return path


# --- the paper's facility, as module constants -------------------------------------------------
PAPER = load_facility(DEFAULT_FACILITY)

HALL_LENGTH = PAPER.hall_length  # m, along x
HALL_WIDTH = PAPER.hall_width  # m, along y
SHELF_HEIGHT = PAPER.shelf_height
WALL_HEIGHT = PAPER.wall_height
WALL_THICKNESS = PAPER.wall_thickness
X_MIN, X_MAX = PAPER.x_min, PAPER.x_max
Y_MIN, Y_MAX = PAPER.y_min, PAPER.y_max
FLOOR = PAPER.floor

SHELVES: dict[str, Rect] = PAPER.shelves
AISLES: dict[str, Rect] = PAPER.aisles
AISLE_NAMES = PAPER.aisle_names
ROWS = PAPER.rows
OPEN_AREAS: dict[str, Rect] = PAPER.areas
AISLE_LENGTH = AISLES["WN"].size[0]
AISLE_WIDTH = AISLES["WN"].size[1]
CAMERA_NAMES = PAPER.camera_names  # the paper's 2x2 figure order: top-left, top-right, ...
CAMERA_HEIGHT = PAPER.cameras[0].eye[2]

# The semantic start: middle area, facing east (paper §IV-B).
SEMANTIC_START = PAPER.semantic_start


def aisle_at(x: float, y: float) -> str | None:
    """The paper facility's aisle containing (x, y), or None."""
    return PAPER.aisle_at(x, y)


def aisle_outer_half(aisle: str) -> tuple[float, float]:
    """The x interval of the aisle's half nearer the hall's end wall (semantic placements)."""
    return PAPER.aisle_outer_half(aisle)


def aisle_far_third(aisle: str) -> tuple[float, float]:
    """The x interval of the aisle's third farthest from the west end, where spatial starts lie."""
    return PAPER.aisle_far_third(aisle)


def ceiling_cameras(facility: Facility | None = None) -> list[CameraPose]:
    """The ceiling cameras of a facility (the paper's four corner cameras by default)."""
    return list((facility or PAPER).cameras)


def wrap_angle(a):
    """Wrap angles to (-pi, pi]."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def hall_quarter(x: float, y: float, margin: float = 0.0) -> str | None:
    """'EN', 'WS', ...: the quarter of the hall a point lies in, named like the aisles there (None within
    ``margin`` of the centre lines x = 0, y = 0)."""
    if abs(x) <= margin or abs(y) <= margin:
        return None
    return ("E" if x > 0 else "W") + ("N" if y > 0 else "S")
