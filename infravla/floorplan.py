"""The warehouse floor plan as pure geometry (no pybullet, no torch).

Every number here comes from the paper (§IV-A): a 50.8 m x 14.1 m hall, an open area at each end
and one in the middle, two rows of three shelves, each row forming two aisles 16.2 m long and
3.9 m wide, and four ceiling cameras in the corners at 7.89 m. The world frame has its origin at the
centre of the hall, x pointing east and y pointing north; yaw is measured from +x, counter-clockwise.

Everything above this module (the pybullet world, the planner's grid, the scenario validator, the
plan-view renderer) draws its geometry from here, so the scene a camera renders, the obstacles the
planner avoids and the checks a scenario must pass can never disagree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# --- the hall -------------------------------------------------------------------------------
HALL_LENGTH = 50.8  # m, along x
HALL_WIDTH = 14.1  # m, along y
AISLE_LENGTH = 16.2
AISLE_WIDTH = 3.9
N_AISLES_PER_ROW = 2
N_SHELVES_PER_ROW = 3
# Three shelves and two aisles fill the hall's width: 3 d + 2 * 3.9 = 14.1  ->  d = 2.1 m.
SHELF_DEPTH = (HALL_WIDTH - N_AISLES_PER_ROW * AISLE_WIDTH) / N_SHELVES_PER_ROW
# Two rows of aisles and three open areas fill the length: 3 o + 2 * 16.2 = 50.8 -> o = 6.133 m.
OPEN_AREA_LENGTH = (HALL_LENGTH - 2 * AISLE_LENGTH) / 3
SHELF_HEIGHT = 2.4  # not given by the paper; tall enough to hide the aisles from the robot
WALL_HEIGHT = 1.0
WALL_THICKNESS = 0.2

X_MIN, X_MAX = -HALL_LENGTH / 2, HALL_LENGTH / 2
Y_MIN, Y_MAX = -HALL_WIDTH / 2, HALL_WIDTH / 2

# --- ceiling cameras ------------------------------------------------------------------------
CAMERA_HEIGHT = 7.89  # m (paper)
CAMERA_CORNER_INSET = 0.3  # m from each wall: mounted in the corner, not inside it
CAMERA_NAMES = ("NW", "NE", "SW", "SE")  # the paper's 2x2 figure order: top-left, top-right, ...

# --- robot ------------------------------------------------------------------------------
ROBOT_RADIUS = 0.35  # m, Nova Carter footprint as a disc
ROBOT_HEIGHT = 0.5
ROBOT_MAX_SPEED = 1.0  # m/s (paper)
ROBOT_MAX_TURN_RATE = 1.2  # rad/s
ONBOARD_CAMERA_HEIGHT = 0.6  # m, forward-looking

CONTROL_HZ = 30  # pure pursuit and kinematics (paper)
DECISION_HZ = 3  # recording and policy steps (paper)
SUBSTEPS = CONTROL_HZ // DECISION_HZ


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


def _row_x(row: str) -> tuple[float, float]:
    x0 = X_MIN + OPEN_AREA_LENGTH if row == "W" else X_MIN + 2 * OPEN_AREA_LENGTH + AISLE_LENGTH
    return x0, x0 + AISLE_LENGTH


# The shelves' y bands, north to south: against the north wall, in the middle, against the south wall.
_SHELF_Y = (
    (Y_MAX - SHELF_DEPTH, Y_MAX),
    (-SHELF_DEPTH / 2, SHELF_DEPTH / 2),
    (Y_MIN, Y_MIN + SHELF_DEPTH),
)

SHELVES: dict[str, Rect] = {
    f"{row}-{band}": Rect(_row_x(row)[0], y0, _row_x(row)[1], y1)
    for row in ("W", "E")
    for band, (y0, y1) in zip(("north", "centre", "south"), _SHELF_Y)
}

AISLE_NAMES = ("WN", "WS", "EN", "ES")
AISLES: dict[str, Rect] = {
    "WN": Rect(_row_x("W")[0], SHELF_DEPTH / 2, _row_x("W")[1], Y_MAX - SHELF_DEPTH),
    "WS": Rect(_row_x("W")[0], Y_MIN + SHELF_DEPTH, _row_x("W")[1], -SHELF_DEPTH / 2),
    "EN": Rect(_row_x("E")[0], SHELF_DEPTH / 2, _row_x("E")[1], Y_MAX - SHELF_DEPTH),
    "ES": Rect(_row_x("E")[0], Y_MIN + SHELF_DEPTH, _row_x("E")[1], -SHELF_DEPTH / 2),
}
ROWS = {"W": ("WN", "WS"), "E": ("EN", "ES")}

OPEN_AREAS: dict[str, Rect] = {
    "west": Rect(X_MIN, Y_MIN, X_MIN + OPEN_AREA_LENGTH, Y_MAX),
    "middle": Rect(_row_x("W")[1], Y_MIN, _row_x("E")[0], Y_MAX),
    "east": Rect(_row_x("E")[1], Y_MIN, X_MAX, Y_MAX),
}

FLOOR = Rect(X_MIN, Y_MIN, X_MAX, Y_MAX)

# The semantic start: middle area, facing east (paper §IV-B).
SEMANTIC_START = (0.0, 0.0, 0.0)


def aisle_at(x: float, y: float) -> str | None:
    """The aisle containing (x, y), or None."""
    for name, rect in AISLES.items():
        if rect.contains(x, y):
            return name
    return None


def aisle_outer_half(aisle: str) -> tuple[float, float]:
    """The x interval of the aisle's half nearer the hall's end wall (semantic placements)."""
    r = AISLES[aisle]
    mid = (r.x0 + r.x1) / 2
    return (r.x0, mid) if aisle[0] == "W" else (mid, r.x1)


def aisle_far_third(aisle: str) -> tuple[float, float]:
    """The x interval of the aisle's third farthest from the west end, where spatial starts lie."""
    r = AISLES[aisle]
    return (r.x1 - AISLE_LENGTH / 3, r.x1)


@dataclass(frozen=True)
class CameraPose:
    name: str
    eye: tuple[float, float, float]
    target: tuple[float, float, float]

    @property
    def pitch_deg(self) -> float:
        """Downward tilt of the optical axis below the horizontal."""
        d = np.subtract(self.target, self.eye)
        return float(math.degrees(math.atan2(-d[2], math.hypot(d[0], d[1]))))


def ceiling_cameras(aim_fraction: float = 0.5) -> list[CameraPose]:
    """The four corner cameras, each looking along the aisle beside its corner.

    ``aim_fraction`` places the aim point on that aisle's centre line: 0 is the aisle's end nearer
    the camera, 1 the far end. The default, the aisle's middle, keeps both the semantic placements
    (outer half) and the spatial blockers (far third of the west aisles, near the middle area) in view.
    """
    cams = []
    for name in CAMERA_NAMES:
        ns, ew = name[0], name[1]
        x = X_MIN + CAMERA_CORNER_INSET if ew == "W" else X_MAX - CAMERA_CORNER_INSET
        y = Y_MAX - CAMERA_CORNER_INSET if ns == "N" else Y_MIN + CAMERA_CORNER_INSET
        aisle = AISLES[ew + ns]
        near, far = (aisle.x0, aisle.x1) if ew == "W" else (aisle.x1, aisle.x0)
        tx = near + aim_fraction * (far - near)
        cams.append(CameraPose(name, (x, y, CAMERA_HEIGHT), (tx, aisle.center[1], 0.0)))
    return cams


def wrap_angle(a):
    """Wrap angles to (-pi, pi]."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def hall_quarter(x: float, y: float, margin: float = 0.0) -> str | None:
    """'EN', 'WS', ...: the quarter of the hall a point lies in, named like the aisles there (None within
    ``margin`` of the centre lines x = 0, y = 0)."""
    if abs(x) <= margin or abs(y) <= margin:
        return None
    return ("E" if x > 0 else "W") + ("N" if y > 0 else "S")
