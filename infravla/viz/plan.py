"""A top-down plan view drawn with OpenCV: shelves, objects, blockers, start, goal and paths.

North is up and east is right, as in the paper's figures.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import cv2
import numpy as np

from infravla import floorplan as fp
from infravla import geometry as geo
from infravla.tasks.goals import SUCCESS_RADIUS, goal_point
from infravla.tasks.scenario import Scenario

PX_PER_M = 24
MARGIN = 12
FONT = cv2.FONT_HERSHEY_SIMPLEX
# label sizes for an image that is shown scaled down to a page column (about a third of its 1243 px):
# object and aisle names, then the legend lines under the plan
LABEL_SCALE, AISLE_SCALE, LEGEND_SCALE = 0.8, 1.0, 0.75
LEGEND_LINE_PX = 30


def _bgr(rgba) -> tuple[int, int, int]:
    r, g, b = (int(255 * c) for c in rgba[:3])
    return (b, g, r)


def _to_px(points, f: fp.Facility = fp.PAPER) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    u = MARGIN + (pts[:, 0] - f.x_min) * PX_PER_M
    v = MARGIN + (f.y_max - pts[:, 1]) * PX_PER_M
    return np.stack([u, v], 1).round().astype(np.int32)


def _shape(img, sh: geo.Shape, color, f: fp.Facility = fp.PAPER) -> None:
    if sh.kind == "disc":
        c = _to_px([[sh.cx, sh.cy]], f)[0]
        cv2.circle(img, tuple(int(v) for v in c), max(2, int(sh.hx * PX_PER_M)), color, -1, cv2.LINE_AA)
    else:
        cv2.fillPoly(img, [_to_px(sh.corners(), f)], color, cv2.LINE_AA)


def _hall(f: fp.Facility, legend_lines: int) -> np.ndarray:
    """The facility drawn from above (BGR): floor, shelves, aisle and area names, cameras with the
    direction each looks in; ``legend_lines`` free lines below it."""
    w = int(f.hall_length * PX_PER_M) + 2 * MARGIN
    h = int(f.hall_width * PX_PER_M) + 2 * MARGIN + legend_lines * LEGEND_LINE_PX + 8
    img = np.full((h, w, 3), 255, np.uint8)
    cv2.rectangle(
        img, tuple(_to_px([[f.x_min, f.y_max]], f)[0]), tuple(_to_px([[f.x_max, f.y_min]], f)[0]), (235, 235, 235), -1
    )
    for name, r in f.shelves.items():
        _shape(img, geo.rect_shape(r, name), (90, 90, 90), f)
    for name, r in f.aisles.items():
        u, v = _to_px([r.center], f)[0]
        (tw, th), _ = cv2.getTextSize(name, FONT, AISLE_SCALE, 2)
        cv2.putText(img, name, (int(u) - tw // 2, int(v) + th // 2), FONT, AISLE_SCALE, (165, 165, 165), 2, cv2.LINE_AA)
    for cam in f.cameras:
        u, v = _to_px([cam.eye[:2]], f)[0]
        cv2.drawMarker(img, (int(u), int(v)), (160, 60, 160), cv2.MARKER_TRIANGLE_UP, 14, 2)
    return img


def facility_view(f: fp.Facility) -> np.ndarray:
    """A facility's plan as an RGB image: shelves, aisles and areas by name, each ceiling camera with the
    floor point it looks at (docs/facility.md; ``infravla facility render``)."""
    img = _hall(f, 2)
    for name, r in f.areas.items():  # above the area's centre, clear of a start there
        u, v = _to_px([[r.center[0], r.center[1] + 1.5]], f)[0]
        (tw, th), _ = cv2.getTextSize(name, FONT, LABEL_SCALE, 1)
        cv2.putText(img, name, (int(u) - tw // 2, int(v) + th // 2), FONT, LABEL_SCALE, (150, 150, 150), 1, cv2.LINE_AA)
    for cam in f.cameras:
        (u, v), (tu, tv) = _to_px([cam.eye[:2], cam.target[:2]], f)
        cv2.arrowedLine(img, (int(u), int(v)), (int(tu), int(tv)), (160, 60, 160), 1, cv2.LINE_AA, tipLength=0.03)
        (tw, _), _ = cv2.getTextSize(cam.name, FONT, LABEL_SCALE, 2)
        lu = int(u) + 10 if u < img.shape[1] / 2 else int(u) - tw - 10  # inside the image, east or west
        lv = int(v) + 24 if v < MARGIN + f.hall_width * PX_PER_M / 2 else int(v) - 10
        cv2.putText(img, cam.name, (lu, lv), FONT, LABEL_SCALE, (120, 40, 120), 2, cv2.LINE_AA)
    sx, sy, syaw = f.semantic_start
    u, v = _to_px([[sx, sy]], f)[0]
    cv2.circle(img, (int(u), int(v)), int(fp.ROBOT_RADIUS * PX_PER_M), (0, 0, 0), -1, cv2.LINE_AA)
    h = img.shape[0]
    lines = [
        f"facility {f.name}: {f.hall_length:g} m x {f.hall_width:g} m, {len(f.aisles)} aisles, {len(f.cameras)} ceiling cameras",
        "shelves: grey   cameras: purple, arrow to the floor point each looks at   semantic start: black",
    ]
    for i, line in enumerate(lines):
        y = h - 12 - (1 - i) * LEGEND_LINE_PX
        cv2.putText(img, line, (MARGIN, y), FONT, LEGEND_SCALE, (30, 30, 30), 2 if i == 0 else 1, cv2.LINE_AA)
    return img[..., ::-1].copy()


def plan_view(
    scenario: Scenario,
    astar_path: np.ndarray | None = None,
    executed: np.ndarray | None = None,
    extra_paths: list[tuple[np.ndarray, tuple[int, int, int]]] | None = None,
) -> np.ndarray:
    """The plan view as an RGB uint8 image."""
    f = scenario.floorplan
    img = _hall(f, 2)
    h = img.shape[0]
    _to = functools.partial(_to_px, f=f)
    for o in scenario.objects:
        _shape(img, o.shape(), _bgr(geo.OBJECT_SPECS[o.kind].rgba), f)
        u, v = _to([[o.x, o.y]])[0]
        label = geo.OBJECT_NAMES[o.kind]
        (tw, _), _ = cv2.getTextSize(label, FONT, LABEL_SCALE, 2)
        cv2.putText(img, label, (int(u) - tw // 2, int(v) - 22), FONT, LABEL_SCALE, (30, 30, 30), 2, cv2.LINE_AA)
    for b in scenario.blockers:
        barrier, forklift = b.shapes(f)
        _shape(img, barrier, _bgr(geo.BLOCKER_BARRIER_RGBA), f)
        _shape(img, forklift, _bgr(geo.OBJECT_SPECS["forklift"].rgba), f)
    gx, gy = goal_point(scenario)
    g = _to([[gx, gy]])[0]
    if scenario.task == "spatial":
        cv2.circle(img, (int(g[0]), int(g[1])), int(SUCCESS_RADIUS * PX_PER_M), (60, 160, 60), 1, cv2.LINE_AA)
        cv2.drawMarker(img, (int(g[0]), int(g[1])), (40, 140, 40), cv2.MARKER_STAR, 16, 2)
    else:
        cv2.circle(img, (int(g[0]), int(g[1])), 18, (40, 140, 40), 2, cv2.LINE_AA)
    for path, color in extra_paths or []:
        cv2.polylines(img, [_to(path[:, :2])], False, color, 2, cv2.LINE_AA)
    if astar_path is not None:
        cv2.polylines(img, [_to(astar_path[:, :2])], False, (0, 140, 255), 2, cv2.LINE_AA)
    if executed is not None:
        cv2.polylines(img, [_to(executed[:, :2])], False, (0, 0, 200), 1, cv2.LINE_AA)
    s = scenario.start
    u, v = _to([[s.x, s.y]])[0]
    cv2.circle(img, (int(u), int(v)), int(fp.ROBOT_RADIUS * PX_PER_M), (0, 0, 0), -1, cv2.LINE_AA)
    tip = _to([[s.x + 0.8 * math.cos(s.yaw), s.y + 0.8 * math.sin(s.yaw)]])[0]
    cv2.arrowedLine(img, (int(u), int(v)), (int(tip[0]), int(tip[1])), (0, 0, 0), 2, cv2.LINE_AA, tipLength=0.4)
    for i, line in enumerate(legend_lines(scenario)):
        y = h - 12 - (1 - i) * LEGEND_LINE_PX
        cv2.putText(img, line, (MARGIN, y), FONT, LEGEND_SCALE, (30, 30, 30), 2 if i == 0 else 1, cv2.LINE_AA)
    return img[..., ::-1].copy()  # BGR drawing -> RGB


def legend_lines(scenario: Scenario) -> list[str]:
    """The two lines under the plan: the scenario and its goal, then the colour key."""
    goal_txt = (
        f"target: {scenario.instruction!r}"
        if scenario.task == "semantic"
        else f"goal ({scenario.goal.x:.1f}, {scenario.goal.y:.1f}); blocked: {', '.join(scenario.blocked_aisles) or 'none'}"
    )
    return [
        f"{scenario.name or scenario.task}   {goal_txt}",
        "A* path: orange   executed: red   start: black   cameras: purple",
    ]


def save_png(path: str | Path, rgb: np.ndarray, scale: int = 1) -> None:
    try:
        Path(path).write_bytes(png_bytes(rgb, scale))
    except OSError as e:
        raise OSError(f"could not write {path}: {e.strerror or e}") from None


def render_scenario(scenario: Scenario, out_dir: str | Path, world=None) -> list[Path]:
    """Write the four ceiling views, the on-board view and the plan view (with the A* path) as PNGs."""
    from infravla.sim.world import Warehouse
    from infravla.supervisor.planner import plan

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    world = world or Warehouse()
    world.load(scenario)
    written = []
    for name, img in zip(world.facility.camera_names, world.render_cctv()):
        written.append(out / f"cctv_{name}.png")
        save_png(written[-1], img, scale=4)
    written.append(out / "onboard.png")
    save_png(written[-1], world.render_onboard(), scale=4)
    pl = plan(scenario)
    written.append(out / "plan.png")
    save_png(written[-1], plan_view(scenario, astar_path=pl.path))
    return written


def render_facility(f: fp.Facility, out_dir: str | Path, world=None) -> list[Path]:
    """Write a facility's plan (``plan.png``) and each ceiling camera's view of the empty hall at the
    camera's own resolution and field of view (``cctv_NAME.png``), the robot at the semantic start."""
    from infravla.sim.world import Warehouse

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    world = world or Warehouse(facility=f)
    world.use_facility(f)
    world.set_robot_pose(*f.semantic_start)
    written = [out / "plan.png"]
    save_png(written[0], facility_view(f))
    for cam in f.cameras:
        img = world.render_camera(cam.eye, cam.target, cam.resolution, cam.fov_deg, far=world.cctv_far)
        written.append(out / f"cctv_{cam.name}.png")
        save_png(written[-1], img)
    return written


def png_bytes(rgb: np.ndarray, scale: int = 1) -> bytes:
    """An RGB image as PNG file bytes (for downloads)."""
    img = rgb[..., ::-1]
    if scale != 1:
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise ValueError("could not encode the image as PNG")
    return buf.tobytes()


def rollout_plan(record) -> np.ndarray:
    """A rollout's plan view: the scene, A*'s path and the path the robot drove."""
    from infravla.supervisor.planner import plan as make_plan

    return plan_view(record.scenario, astar_path=make_plan(record.scenario).path, executed=record.poses)
