"""The pybullet warehouse: builds a scenario's bodies and renders the ceiling and on-board views.

pybullet runs in DIRECT mode with the CPU ``ER_TINY_RENDERER``. Collisions are not pybullet's
business here: the robot is kinematic and its collisions are checked exactly against the same 2D
footprints the bodies are built inside (``infravla.geometry``).

Ceiling views are rendered every step, robot included, but only the robot moves. So each
scenario's static scene is rendered once per camera (colour, depth and segmentation), a second
client holding only the robot is rendered per step, and the two are merged by a depth test: the same
z-buffer the renderer runs, done in two passes, pixel-identical to a full render (a test checks it)
and about ten times cheaper.
"""

from __future__ import annotations

import ctypes
import math
import os
import sys
from dataclasses import dataclass

import numpy as np

from infravla import floorplan as fp
from infravla import geometry as geo
from infravla.sim.config import SimConfig
from infravla.tasks.scenario import Scenario


def _import_pybullet():
    """pybullet prints its build time to stderr when imported, before any message of ours: keep it out, so
    that a command's error stays one line."""
    sys.stderr.flush()
    saved, null = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 2)
        import pybullet

        ctypes.CDLL(None).fflush(None)  # C stdio's buffer, while it still goes to /dev/null
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)
    return pybullet


p = _import_pybullet()

FLOOR_RGBA = (0.78, 0.78, 0.76, 1.0)
SHELF_RGBA = (0.30, 0.42, 0.55, 1.0)
SHELF_BEAM_RGBA = (0.95, 0.55, 0.10, 1.0)
WALL_RGBA = (0.60, 0.60, 0.62, 1.0)
ROBOT_RGBA = (0.10, 0.55, 0.25, 1.0)
ROBOT_NOSE_RGBA = (0.95, 0.95, 0.95, 1.0)
ROBOT_BEACON_RGBA = (0.55, 1.0, 0.15, 1.0)
LINE_RGBA = (0.95, 0.95, 0.95, 1.0)


@dataclass
class _Part:
    shape: int  # p.GEOM_BOX / p.GEOM_CYLINDER
    size: tuple  # half extents (box) or (radius, length) (cylinder)
    pos: tuple  # in the body's frame
    rgba: tuple


class Warehouse:
    """One pybullet client holding the hall, a scenario's objects and blockers, and the robot."""

    def __init__(self, config: SimConfig | None = None, facility: fp.Facility | None = None):
        self.config = config or SimConfig()
        self.client = p.connect(p.DIRECT)
        self.robot_client = p.connect(p.DIRECT)  # holds only the robot, for the per-step ceiling pass
        self._static: list[int] = []
        self._hall: list[int] = []
        self._scenario_bodies: list[int] = []
        self.body_labels: dict[int, str] = {}  # body uid -> "object:barrel", "blocker:EN", "robot", ...
        self._onboard_proj = p.computeProjectionMatrixFOV(
            self.config.onboard_fov_deg, 1.0, 0.05, self.config.onboard_far_m, physicsClientId=self.client
        )
        self._build_hall(facility or fp.PAPER)
        robot_parts = [
            _Part(p.GEOM_CYLINDER, (fp.ROBOT_RADIUS, fp.ROBOT_HEIGHT), (0, 0, fp.ROBOT_HEIGHT / 2), ROBOT_RGBA),
            _Part(p.GEOM_BOX, (0.12, 0.12, 0.03), (0.2, 0, fp.ROBOT_HEIGHT + 0.03), ROBOT_NOSE_RGBA),
            # A sensor mast with a bright beacon, behind the forward camera: the ceiling cameras
            # see the robot from afar (the CCTV encoder must find "the robot itself").
            _Part(p.GEOM_CYLINDER, (0.14, 0.5), (-0.1, 0, fp.ROBOT_HEIGHT + 0.25), ROBOT_BEACON_RGBA),
        ]
        self.robot = self._body(robot_parts, (0, 0, 0), "robot")
        self._static.append(self.robot)
        cid, self.client = self.client, self.robot_client  # build the robot's twin in the robot-only client
        self._robot_twin = self._body(robot_parts, (0, 0, 0), "robot")
        self.client = cid
        self._static_cctv = None  # (rgb, depth, seg) of the scene without the robot, per camera
        self.scenario: Scenario | None = None

    @property
    def camera_poses(self) -> list[fp.CameraPose]:
        return list(self.facility.cameras)

    def close(self) -> None:
        for cid in (self.client, self.robot_client):
            if cid is not None and p.isConnected(cid):
                p.disconnect(cid)
        self.client = self.robot_client = None

    def __del__(self):  # a leaked client would keep its renderer's memory
        try:
            self.close()
        except Exception:
            pass

    # --- building -----------------------------------------------------------------------
    def _body(self, parts: list[_Part], pos, label: str, yaw: float = 0.0) -> int:
        cid = self.client
        # The base part sits at the body's origin: give an offset first part a tiny invisible base.
        if parts[0].pos != (0, 0, 0):
            parts = [_Part(p.GEOM_BOX, (1e-3, 1e-3, 1e-3), (0, 0, 0), (0, 0, 0, 0))] + parts
        vis = []
        for part in parts:
            if part.shape == p.GEOM_BOX:
                vis.append(
                    p.createVisualShape(p.GEOM_BOX, halfExtents=part.size, rgbaColor=part.rgba, physicsClientId=cid)
                )
            else:
                vis.append(
                    p.createVisualShape(
                        p.GEOM_CYLINDER,
                        radius=part.size[0],
                        length=part.size[1],
                        rgbaColor=part.rgba,
                        physicsClientId=cid,
                    )
                )
        n = len(parts) - 1
        uid = p.createMultiBody(
            baseMass=0,
            baseCollisionShapeIndex=-1,
            baseVisualShapeIndex=vis[0],
            basePosition=[pos[0], pos[1], pos[2]],
            baseOrientation=p.getQuaternionFromEuler((0, 0, yaw)),
            baseInertialFramePosition=[0, 0, 0],
            linkMasses=[0] * n,
            linkCollisionShapeIndices=[-1] * n,
            linkVisualShapeIndices=vis[1:],
            linkPositions=[list(pt.pos) for pt in parts[1:]],
            linkOrientations=[[0, 0, 0, 1]] * n,
            linkInertialFramePositions=[[0, 0, 0]] * n,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
            linkParentIndices=[0] * n,
            linkJointTypes=[p.JOINT_FIXED] * n,
            linkJointAxis=[[0, 0, 1]] * n,
            physicsClientId=cid,
        )
        self.body_labels[uid] = label
        return uid

    def _build_hall(self, facility: fp.Facility) -> None:
        """The floor, shelves and walls of ``facility`` (replacing another's) and its ceiling cameras."""
        for uid in self._hall:
            p.removeBody(uid, physicsClientId=self.client)
            self.body_labels.pop(uid, None)
        self._hall = []
        self.facility = facility
        floor = facility.floor
        (cx, cy), (w, h) = floor.center, floor.size
        parts = [_Part(p.GEOM_BOX, (w / 2, h / 2, 0.01), (0, 0, 0), FLOOR_RGBA)]
        # Painted lines along each aisle's centre: a cue a real warehouse has, cheap to render.
        for name, r in facility.aisles.items():
            (ax, ay), (aw, _) = r.center, r.size
            parts.append(_Part(p.GEOM_BOX, (aw / 2, 0.05, 0.002), (ax - cx, ay - cy, 0.011), LINE_RGBA))
        self._hall.append(self._body(parts, (cx, cy, -0.01), "floor"))
        sh_h = facility.shelf_height
        for name, r in facility.shelves.items():
            (sx, sy), (sw, sh) = r.center, r.size
            parts = [_Part(p.GEOM_BOX, (sw / 2, sh / 2, sh_h / 2), (0, 0, 0), SHELF_RGBA)]
            # Orange beams on the long faces at two levels: racking as it looks from the ceiling.
            for z in (0.8, 1.6):
                if z < sh_h:
                    parts.append(
                        _Part(p.GEOM_BOX, (sw / 2, sh / 2 + 0.01, 0.05), (0, 0, z - sh_h / 2), SHELF_BEAM_RGBA)
                    )
            self._hall.append(self._body(parts, (sx, sy, sh_h / 2), f"shelf:{name}"))
        t, wall_h = facility.wall_thickness, facility.wall_height
        for wx, wy, hx, hy in (
            (cx, floor.y1 + t / 2, w / 2 + t, t / 2),
            (cx, floor.y0 - t / 2, w / 2 + t, t / 2),
            (floor.x1 + t / 2, cy, t / 2, h / 2),
            (floor.x0 - t / 2, cy, t / 2, h / 2),
        ):
            self._hall.append(
                self._body(
                    [_Part(p.GEOM_BOX, (hx, hy, wall_h / 2), (0, 0, 0), WALL_RGBA)],
                    (wx, wy, wall_h / 2),
                    "wall",
                )
            )
        self._cctv_views = [
            p.computeViewMatrix(c.eye, c.target, (0, 0, 1), physicsClientId=self.client) for c in facility.cameras
        ]
        # Far plane: 60 m in the paper's hall; a larger hall's far corner stays in range.
        self.cctv_far = max(60.0, math.hypot(w, h, max(c.eye[2] for c in facility.cameras)) + 1.0)
        self._cctv_projs = [
            p.computeProjectionMatrixFOV(c.fov_deg, 1.0, 0.5, self.cctv_far, physicsClientId=self.client)
            for c in facility.cameras
        ]
        self._static_cctv = None

    def _object_parts(self, kind: str) -> list[_Part]:
        spec = geo.OBJECT_SPECS[kind]
        rgba, hgt = spec.rgba, spec.height
        dark = (0.15, 0.15, 0.15, 1.0)
        if kind == "barrel":
            r = spec.half_extents[0]
            return [
                _Part(p.GEOM_CYLINDER, (r, hgt), (0, 0, hgt / 2), rgba),
                _Part(p.GEOM_CYLINDER, (r * 0.7, 0.02), (0, 0, hgt + 0.01), (0.05, 0.15, 0.45, 1.0)),
            ]
        if kind == "traffic_cone":
            r = spec.half_extents[0]
            parts = [_Part(p.GEOM_CYLINDER, (r, 0.06), (0, 0, 0.03), dark)]
            n = 5
            for i in range(n):  # a cone as stacked, tapering discs; the second from the top is white
                rr = r * (1 - (i + 0.5) / (n + 0.5)) * 0.9
                seg = (hgt - 0.06) / n
                col = (1, 1, 1, 1) if i == n - 2 else rgba
                parts.append(_Part(p.GEOM_CYLINDER, (rr, seg), (0, 0, 0.06 + seg * (i + 0.5)), col))
            return parts
        if kind == "box":
            hx, hy = spec.half_extents
            return [
                _Part(p.GEOM_BOX, (hx, hy, hgt / 2), (0, 0, hgt / 2), rgba),
                _Part(p.GEOM_BOX, (hx + 0.005, 0.06, 0.005), (0, 0, hgt), (0.85, 0.75, 0.55, 1.0)),  # tape
            ]
        if kind == "forklift":
            hx, hy = spec.half_extents  # 2.4 m x 1.2 m: body at the rear, mast, forks at the front
            return [
                _Part(p.GEOM_BOX, (0.8, hy, 0.55), (-hx + 0.8, 0, 0.55), rgba),  # body
                _Part(p.GEOM_BOX, (0.5, hy * 0.9, 0.03), (-hx + 0.9, 0, hgt - 0.03), dark),  # roof guard
                _Part(p.GEOM_BOX, (0.04, 0.04, hgt / 2), (-hx + 0.45, hy * 0.85, hgt / 2), dark),
                _Part(p.GEOM_BOX, (0.04, 0.04, hgt / 2), (-hx + 0.45, -hy * 0.85, hgt / 2), dark),
                _Part(p.GEOM_BOX, (0.07, hy * 0.8, hgt / 2), (-hx + 1.68, 0, hgt / 2), dark),  # mast
                _Part(p.GEOM_BOX, (0.42, 0.08, 0.03), (hx - 0.42, 0.35, 0.08), dark),  # forks
                _Part(p.GEOM_BOX, (0.42, 0.08, 0.03), (hx - 0.42, -0.35, 0.08), dark),
            ]
        raise KeyError(kind)

    def use_facility(self, facility: fp.Facility) -> None:
        """Build ``facility``'s hall and cameras, unless they are the ones built."""
        if facility is not self.facility:
            self._build_hall(facility)

    def load(self, scenario: Scenario) -> None:
        """Replace the previous scenario's objects and blockers with this one's (and the hall, when the
        scenario is set in another facility)."""
        self.use_facility(scenario.floorplan)
        for uid in self._scenario_bodies:
            p.removeBody(uid, physicsClientId=self.client)
            self.body_labels.pop(uid, None)
        self._scenario_bodies = []
        for o in scenario.objects:
            self._scenario_bodies.append(
                self._body(self._object_parts(o.kind), (o.x, o.y, 0), f"object:{o.kind}", o.yaw)
            )
        for b in scenario.blockers:
            barrier, forklift = b.shapes(self.facility)
            hb = geo.BLOCKER_BARRIER_HEIGHT
            stripes = [
                _Part(p.GEOM_BOX, (barrier.hx, barrier.hy, hb / 2), (0, 0, hb / 2), geo.BLOCKER_BARRIER_RGBA),
                _Part(p.GEOM_BOX, (barrier.hx + 0.01, barrier.hy, 0.08), (0, 0, hb * 0.55), (1, 1, 1, 1)),
                _Part(p.GEOM_BOX, (barrier.hx + 0.01, barrier.hy, 0.08), (0, 0, hb * 0.9), (1, 1, 1, 1)),
            ]
            label = f"blocker:{b.aisle}"
            self._scenario_bodies.append(self._body(stripes, (barrier.cx, barrier.cy, 0), label))
            self._scenario_bodies.append(
                self._body(self._object_parts("forklift"), (forklift.cx, forklift.cy, 0), label)
            )
        self.scenario = scenario
        # The static pass: the scene without the robot, once per camera.
        p.resetBasePositionAndOrientation(self.robot, (0, 0, -100.0), (0, 0, 0, 1), physicsClientId=self.client)
        s = self.config.cctv_size
        self._static_cctv = [
            self._render(s, v, proj, True, self.client, depth=True)
            for v, proj in zip(self._cctv_views, self._cctv_projs)
        ]
        self.set_robot_pose(*scenario.start.as_array())

    def set_robot_pose(self, x: float, y: float, yaw: float) -> None:
        q = p.getQuaternionFromEuler((0, 0, yaw))
        p.resetBasePositionAndOrientation(self.robot, (x, y, 0.0), q, physicsClientId=self.client)
        p.resetBasePositionAndOrientation(self._robot_twin, (x, y, 0.0), q, physicsClientId=self.robot_client)
        self._robot_pose = (float(x), float(y), float(yaw))

    @property
    def robot_pose(self) -> tuple[float, float, float]:
        return self._robot_pose

    # --- rendering ------------------------------------------------------------------------
    def _render(self, size: int, view, proj, segmentation: bool, client: int | None = None, depth: bool = False):
        flags = 0 if segmentation else p.ER_NO_SEGMENTATION_MASK
        _, _, rgba, dep, seg = p.getCameraImage(
            size,
            size,
            view,
            proj,
            shadow=0,
            lightDirection=(0.3, 0.2, 1.0),
            renderer=p.ER_TINY_RENDERER,
            flags=flags,
            physicsClientId=self.client if client is None else client,
        )
        out = [np.asarray(rgba, dtype=np.uint8).reshape(size, size, 4)[..., :3]]
        if depth:
            out.append(np.asarray(dep, dtype=np.float32).reshape(size, size))
        if segmentation:
            out.append(np.asarray(seg, dtype=np.int32).reshape(size, size))
        return out[0] if len(out) == 1 else tuple(out)

    def render_cctv(self, segmentation: bool = False):
        """The N ceiling views as one (N, H, W, 3) uint8 array (and (N, H, W) body-uid masks).

        The static scene comes from the cache made by ``load``; the robot is drawn over it where it
        is nearer to the camera.
        """
        if self._static_cctv is None:
            raise RuntimeError("load a scenario before rendering")
        s = self.config.cctv_size
        rgbs, segs = [], []
        for (srgb, sdep, sseg), view, proj in zip(self._static_cctv, self._cctv_views, self._cctv_projs):
            rrgb, rdep, rseg = self._render(s, view, proj, True, self.robot_client, depth=True)
            near = (rseg >= 0) & (rdep < sdep)
            rgbs.append(np.where(near[..., None], rrgb, srgb))
            if segmentation:
                segs.append(np.where(near, self.robot, sseg))
        if segmentation:
            return np.stack(rgbs), np.stack(segs)
        return np.stack(rgbs)

    def render_cctv_full(self, segmentation: bool = False):
        """The ceiling views rendered in one pass of the whole scene (the reference for the fast path)."""
        s = self.config.cctv_size
        outs = [self._render(s, v, proj, segmentation) for v, proj in zip(self._cctv_views, self._cctv_projs)]
        if segmentation:
            return np.stack([o[0] for o in outs]), np.stack([o[1] for o in outs])
        return np.stack(outs)

    def onboard_view_matrix(self, x: float, y: float, yaw: float):
        eye = (x + 0.3 * math.cos(yaw), y + 0.3 * math.sin(yaw), fp.ONBOARD_CAMERA_HEIGHT)
        target = (eye[0] + math.cos(yaw), eye[1] + math.sin(yaw), fp.ONBOARD_CAMERA_HEIGHT)
        return p.computeViewMatrix(eye, target, (0, 0, 1), physicsClientId=self.client)

    def render_onboard(self, segmentation: bool = False):
        """The robot's forward view (H, W, 3) uint8 from its current pose."""
        view = self.onboard_view_matrix(*self._robot_pose)
        return self._render(self.config.onboard_size, view, self._onboard_proj, segmentation)

    def render_camera(self, eye, target, size: int, fov_deg: float, far: float = 60.0, segmentation: bool = False):
        """A view from an arbitrary camera (one full pass), e.g. for pretraining the vision encoder."""
        view = p.computeViewMatrix(eye, target, (0, 0, 1), physicsClientId=self.client)
        proj = p.computeProjectionMatrixFOV(fov_deg, 1.0, 0.05, far, physicsClientId=self.client)
        return self._render(size, view, proj, segmentation)

    def bodies_labelled(self, prefix: str) -> list[int]:
        return [uid for uid, lab in self.body_labels.items() if lab.startswith(prefix)]
