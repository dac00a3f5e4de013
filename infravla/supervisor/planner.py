"""The A* supervisor's planning half (paper §IV-A).

A* on a 0.1 m grid; cells whose centre lies within the robot radius (+5 cm) of an obstacle are
blocked ("obstacles inflated by the robot radius"); each edge costs its length times a factor that
grows as the Euclidean distance field falls below 1.5 m, which keeps the path in the middle of the
aisles; the cell path is smoothed with a natural cubic spline, accepted only if the spline keeps the
same inflated clearance (else denser knots are tried, down to the cell path itself).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from infravla import floorplan as fp
from infravla import geometry as geo
from infravla.tasks.goals import goal_distance, supervisor_tolerance
from infravla.tasks.scenario import Scenario, ScenarioError

RESOLUTION = 0.1  # m (paper)
INFLATION = fp.ROBOT_RADIUS + 0.05  # planning never enters cells nearer than this to an obstacle
PREFERRED_CLEARANCE = 1.5  # m: the EDF cost is flat beyond this distance
EDF_WEIGHT = 4.0
SPLINE_KNOT_SPACINGS = (6, 4, 3, 2, 1)  # cells between spline knots, coarse to fine
PATH_SAMPLE = 0.05  # m between points of the smoothed path


class Unreachable(ScenarioError):
    pass


@dataclass
class Grid:
    """The planning grid of one scenario: exact distance field, blocked cells, cost factors."""

    xs: np.ndarray  # (nx,) cell centres
    ys: np.ndarray  # (ny,)
    dist: np.ndarray  # (ny, nx) distance to the nearest obstacle or wall, m
    blocked: np.ndarray  # (ny, nx) bool
    cost: np.ndarray  # (ny, nx) >= 1
    x0: float = fp.X_MIN  # the hall's south-west corner, where cell (0, 0) begins
    y0: float = fp.Y_MIN

    @classmethod
    def build(cls, obstacles: geo.Obstacles) -> Grid:
        """The grid over the obstacles' hall (``obstacles.floor``: the scenario's facility)."""
        f = obstacles.floor
        nx = int(round((f.x1 - f.x0) / RESOLUTION))
        ny = int(round((f.y1 - f.y0) / RESOLUTION))
        xs = f.x0 + (np.arange(nx) + 0.5) * RESOLUTION
        ys = f.y0 + (np.arange(ny) + 0.5) * RESOLUTION
        X, Y = np.meshgrid(xs, ys)
        dist = obstacles.distance(X, Y)
        blocked = dist < INFLATION
        excess = np.clip((PREFERRED_CLEARANCE - dist) / (PREFERRED_CLEARANCE - fp.ROBOT_RADIUS), 0.0, None)
        cost = 1.0 + EDF_WEIGHT * excess**2
        return cls(xs, ys, dist, blocked, cost, f.x0, f.y0)

    def cell(self, x: float, y: float) -> tuple[int, int]:
        i = int(np.clip(np.floor((y - self.y0) / RESOLUTION), 0, len(self.ys) - 1))
        j = int(np.clip(np.floor((x - self.x0) / RESOLUTION), 0, len(self.xs) - 1))
        return i, j


@dataclass
class Plan:
    cells: np.ndarray  # (K, 2) the A* cell path as world points
    path: np.ndarray  # (M, 2) the smoothed path, sampled every PATH_SAMPLE m
    cost: float
    expanded: int

    @property
    def length(self) -> float:
        return float(np.linalg.norm(np.diff(self.path, axis=0), axis=1).sum())


def astar(grid: Grid, start: tuple[float, float], goal_mask: np.ndarray, heuristic: np.ndarray):
    """A* over the 8-connected grid from ``start`` to any cell of ``goal_mask``.

    ``heuristic`` must not overestimate the remaining cost (the Euclidean distance to the goal
    region does: every cost factor is >= 1). Returns (cell path as (i, j) list, cost, expanded).
    """
    ny, nx = grid.blocked.shape
    si, sj = grid.cell(*start)
    # The start's own neighbourhood may lie inside the safety margin (never inside the robot radius):
    # let the robot leave it.
    free = ~grid.blocked
    ii, jj = np.ogrid[:ny, :nx]
    near_start = ((ii - si) ** 2 + (jj - sj) ** 2) <= 25
    free = (free | (near_start & (grid.dist >= fp.ROBOT_RADIUS))).ravel().tolist()
    cost = grid.cost.ravel().tolist()
    goal = goal_mask.ravel().tolist()
    h = heuristic.ravel().tolist()
    r = RESOLUTION
    d2 = r * math.sqrt(2) / 2
    steps = [
        (-1, 0, r / 2),
        (1, 0, r / 2),
        (0, -1, r / 2),
        (0, 1, r / 2),
        (-1, -1, d2),
        (-1, 1, d2),
        (1, -1, d2),
        (1, 1, d2),
    ]
    moves = [(di * nx + dj, di, dj, w) for di, dj, w in steps]
    s = si * nx + sj
    g = {s: 0.0}
    parent = {s: -1}
    closed = set()
    heap = [(h[s], 0.0, s)]
    expanded = 0
    push, pop = heapq.heappush, heapq.heappop
    while heap:
        f, gs, u = pop(heap)
        if u in closed:
            continue
        closed.add(u)
        expanded += 1
        if goal[u]:
            path = []
            while u != -1:
                path.append(divmod(u, nx))
                u = parent[u]
            return path[::-1], gs, expanded
        ui, uj = divmod(u, nx)
        cu = cost[u]
        for off, di, dj, w in moves:
            vi, vj = ui + di, uj + dj
            if vi < 0 or vi >= ny or vj < 0 or vj >= nx:
                continue
            v = u + off
            if not free[v] or v in closed:
                continue
            if di and dj and not (free[u + di * nx] and free[u + dj]):
                continue  # no corner cutting between two blocked cells
            ng = gs + w * (cu + cost[v])
            if ng < g.get(v, math.inf):
                g[v] = ng
                parent[v] = u
                push(heap, (ng + h[v], ng, v))
    return None, math.inf, expanded


def _resample(points: np.ndarray, step: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] < 1e-9:
        return points[:1].copy()
    n = max(2, int(math.ceil(s[-1] / step)) + 1)
    t = np.linspace(0, s[-1], n)
    return np.stack([np.interp(t, s, points[:, 0]), np.interp(t, s, points[:, 1])], 1)


def smooth(points: np.ndarray, spacing: int) -> np.ndarray:
    """A natural cubic spline through every ``spacing``-th point (and both ends), chord-parametrised."""
    if len(points) < 3:
        return _resample(points, PATH_SAMPLE)
    idx = list(range(0, len(points) - 1, spacing)) + [len(points) - 1]
    knots = points[idx]
    seg = np.linalg.norm(np.diff(knots, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-6])
    knots = knots[keep]
    if len(knots) < 3:
        return _resample(knots, PATH_SAMPLE)
    t = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(knots, axis=0), axis=1))])
    spline = CubicSpline(t, knots, bc_type="natural")
    dense = spline(np.linspace(0, t[-1], max(3, int(t[-1] / (PATH_SAMPLE / 4)))))
    return _resample(dense, PATH_SAMPLE)


def plan(scenario: Scenario, grid: Grid | None = None, obstacles: geo.Obstacles | None = None) -> Plan:
    """Plan the supervisor's path for a scenario; raises ``Unreachable`` when no path exists."""
    obstacles = obstacles or scenario.obstacles()
    grid = grid or Grid.build(obstacles)
    X, Y = np.meshgrid(grid.xs, grid.ys)
    gd = goal_distance(scenario, X, Y)
    tol = supervisor_tolerance(scenario)
    if tol > 0:
        goal_mask = (gd <= tol) & ~grid.blocked
        heuristic = np.maximum(gd - tol, 0.0)
    else:
        goal_mask = np.zeros_like(grid.blocked)
        goal_mask[grid.cell(scenario.goal.x, scenario.goal.y)] = True
        heuristic = gd
    if not goal_mask.any():
        raise Unreachable(
            "target" if scenario.task == "semantic" else "goal", "no free cell near it: it is walled in by obstacles"
        )
    start = (scenario.start.x, scenario.start.y)
    cells, cost, expanded = astar(grid, start, goal_mask, heuristic)
    if cells is None:
        what = f"the {scenario.target}" if scenario.task == "semantic" else "the goal"
        raise Unreachable(
            "target" if scenario.task == "semantic" else "goal",
            f"unreachable: no collision-free path from the start to {what} "
            f"(blocked aisles: {', '.join(scenario.blocked_aisles) or 'none'})",
        )
    pts = np.array([[grid.xs[j], grid.ys[i]] for i, j in cells])
    pts[0] = start
    if scenario.task == "spatial":
        pts = np.concatenate([pts, [[scenario.goal.x, scenario.goal.y]]])
    limit = INFLATION - 0.025  # a spline point may sit at most 2.5 cm inside the margin
    for spacing in SPLINE_KNOT_SPACINGS:
        path = smooth(pts, spacing)
        clear = obstacles.distance(path[:, 0], path[:, 1])
        # The first metre may start inside the margin (a start close to a shelf is valid).
        ok = clear >= limit
        ok[: int(1.0 / PATH_SAMPLE)] |= clear[: int(1.0 / PATH_SAMPLE)] >= fp.ROBOT_RADIUS
        if ok.all():
            break
    else:
        path = _resample(pts, PATH_SAMPLE)
    return Plan(pts, path, cost, expanded)


def route_aisles(path: np.ndarray, facility: fp.Facility = fp.PAPER) -> list[str]:
    """The aisles of ``facility`` a path passes through, in order (the route metric compares these)."""
    out: list[str] = []
    for x, y in path:
        a = facility.aisle_at(float(x), float(y))
        if a is not None and (not out or out[-1] != a):
            out.append(a)
    return out


def check_reachable(scenario: Scenario) -> Plan:
    """Validate what the schema cannot: that the supervisor can reach the goal. Returns the plan."""
    return plan(scenario)
