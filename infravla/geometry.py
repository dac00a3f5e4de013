"""2D footprints of everything that stands on the floor, and exact distances to them.

The pybullet bodies are built inside these footprints, the planner's distance field and the
collision checks are computed from them analytically, so "what the camera shows", "what the
planner avoids" and "what counts as a collision" are one geometry.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from infravla import floorplan as fp

# Object kinds of the semantic task: distinct in shape *and* colour (paper §IV-B).
# Each: footprint (box half-extents or disc radius), height, RGBA colour, display name.
OBJECT_KINDS = fp.OBJECT_KINDS  # barrel, forklift, box, traffic_cone
OBJECT_NAMES = {"barrel": "barrel", "forklift": "forklift", "box": "box", "traffic_cone": "traffic cone"}


@dataclass(frozen=True)
class ObjectSpec:
    shape: str  # "disc" or "box"
    half_extents: tuple[float, float]  # (radius, radius) for a disc
    height: float
    rgba: tuple[float, float, float, float]


OBJECT_SPECS: dict[str, ObjectSpec] = {
    "barrel": ObjectSpec("disc", (0.4, 0.4), 1.1, (0.10, 0.30, 0.85, 1.0)),  # blue drum
    "forklift": ObjectSpec("box", (1.2, 0.6), 2.2, (0.95, 0.80, 0.05, 1.0)),  # yellow, with mast
    "box": ObjectSpec("box", (0.5, 0.5), 1.0, (0.60, 0.40, 0.20, 1.0)),  # brown carton
    "traffic_cone": ObjectSpec("disc", (0.4, 0.4), 1.2, (1.00, 0.40, 0.00, 1.0)),  # orange cone
}

# A blocker seals an aisle: a barrier that spans the aisle's width, with a forklift parked in
# front of it on the side the robot comes from (paper: "forklifts block aisles completely").
BLOCKER_BARRIER_THICKNESS = 0.3
BLOCKER_BARRIER_HEIGHT = 1.3
BLOCKER_BARRIER_RGBA = (0.85, 0.10, 0.10, 1.0)
BLOCKER_FORKLIFT_GAP = 0.2  # between the barrier and the forklift's rear


@dataclass(frozen=True)
class Shape:
    """An oriented box (kind "box", half extents hx, hy) or a disc (kind "disc", radius hx)."""

    kind: str
    cx: float
    cy: float
    hx: float
    hy: float
    yaw: float = 0.0
    label: str = ""  # e.g. "shelf:WN", "object:barrel", "blocker:EN"

    def distance(self, x, y):
        """Exact Euclidean distance from points to the shape (0 inside), vectorised."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        dx, dy = x - self.cx, y - self.cy
        if self.kind == "disc":
            return np.maximum(np.hypot(dx, dy) - self.hx, 0.0)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        lx, ly = c * dx + s * dy, -s * dx + c * dy
        qx = np.maximum(np.abs(lx) - self.hx, 0.0)
        qy = np.maximum(np.abs(ly) - self.hy, 0.0)
        return np.hypot(qx, qy)

    def corners(self) -> np.ndarray:
        """(4, 2) corners of a box (or of a disc's bounding square), counter-clockwise."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        local = np.array([[-self.hx, -self.hy], [self.hx, -self.hy], [self.hx, self.hy], [-self.hx, self.hy]])
        rot = np.array([[c, -s], [s, c]])
        return local @ rot.T + [self.cx, self.cy]

    def bounds(self) -> tuple[float, float, float, float]:
        if self.kind == "disc":
            return (self.cx - self.hx, self.cy - self.hx, self.cx + self.hx, self.cy + self.hx)
        cs = self.corners()
        return (cs[:, 0].min(), cs[:, 1].min(), cs[:, 0].max(), cs[:, 1].max())


def rect_shape(r: fp.Rect, label: str) -> Shape:
    (cx, cy), (w, h) = r.center, r.size
    return Shape("box", cx, cy, w / 2, h / 2, 0.0, label)


def object_shape(kind: str, x: float, y: float, yaw: float = 0.0) -> Shape:
    spec = OBJECT_SPECS[kind]
    return Shape(spec.shape, x, y, spec.half_extents[0], spec.half_extents[1], yaw, f"object:{kind}")


def blocker_shapes(aisle: str, x: float, facility: fp.Facility = fp.PAPER) -> list[Shape]:
    """The barrier across ``aisle`` at ``x`` and the forklift parked west of it (travel is west→east)."""
    r = facility.aisles[aisle]
    barrier = Shape("box", x, r.center[1], BLOCKER_BARRIER_THICKNESS / 2, r.size[1] / 2, 0.0, f"blocker:{aisle}")
    fk = OBJECT_SPECS["forklift"]
    fx = x - BLOCKER_BARRIER_THICKNESS / 2 - BLOCKER_FORKLIFT_GAP - fk.half_extents[0]
    forklift = Shape("box", fx, r.center[1], fk.half_extents[0], fk.half_extents[1], 0.0, f"blocker:{aisle}")
    return [barrier, forklift]


def blocker_extent(x: float) -> tuple[float, float]:
    """The x interval a blocker placed at ``x`` occupies (forklift front to barrier back)."""
    fk = OBJECT_SPECS["forklift"]
    x0 = x - BLOCKER_BARRIER_THICKNESS / 2 - BLOCKER_FORKLIFT_GAP - 2 * fk.half_extents[0]
    return x0, x + BLOCKER_BARRIER_THICKNESS / 2


@functools.lru_cache(maxsize=16)
def shelf_shapes(facility: fp.Facility) -> tuple[Shape, ...]:
    """A facility's shelves as obstacle shapes (computed once per facility)."""
    return tuple(rect_shape(r, f"shelf:{n}") for n, r in facility.shelves.items())


SHELF_SHAPES: tuple[Shape, ...] = shelf_shapes(fp.PAPER)


def wall_distance(x, y, floor: fp.Rect = fp.FLOOR):
    """Distance from points inside the hall to its outer walls."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    return np.minimum.reduce([x - floor.x0, floor.x1 - x, y - floor.y0, floor.y1 - y])


@dataclass
class Obstacles:
    """Every static obstacle of one scenario (shelves, objects, blockers) plus the walls of its hall."""

    shapes: list[Shape] = field(default_factory=lambda: list(SHELF_SHAPES))
    floor: fp.Rect = fp.FLOOR

    def distance(self, x, y, labels: str | None = None):
        """Distance to the nearest obstacle; ``labels`` restricts to shapes whose label starts with it."""
        d = wall_distance(x, y, self.floor) if labels is None else np.full(np.shape(x), np.inf)
        for sh in self.shapes:
            if labels is None or sh.label.startswith(labels):
                d = np.minimum(d, sh.distance(x, y))
        return d

    def shelf_distance(self, x, y):
        return self.distance(x, y, labels="shelf:")


def to_robot_frame(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """World poses (..., 3) expressed in the frame of ``pose`` as (x, y, cos, sin): x forward, y left."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    dx, dy = points[..., 0] - pose[0], points[..., 1] - pose[1]
    dyaw = points[..., 2] - pose[2]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, np.cos(dyaw), np.sin(dyaw)], -1)


def shape_words(label: str) -> str:
    """A shape's label ("object:traffic_cone", "blocker:EN", "shelf:E-north") as words for a message:
    "the traffic cone", "the blocker in EN"; shelves keep their label, as the floor plan names them."""
    kind, _, which = label.partition(":")
    if kind == "object":
        return f"the {OBJECT_NAMES.get(which, which)}"
    if kind == "blocker":
        return f"the blocker in {which}"
    return label or "a wall"
