"""The scenario as an editable 3D scene in viser: drag objects, blockers, the start, the goal and the
ceiling cameras; click the floor to set the goal (spatial) or an object to make it the target (semantic).
The hall drawn is the scenario's facility.

Every edit is validated by ``Scenario.from_dict``, the same check as the CLI and the JSON editor: a valid
edit becomes the editor's scenario (and bumps ``version``, which the workbench polls); an invalid one is
reported in ``error`` and the scene snaps back to the last valid scenario, so nothing is lost. A camera
moved by hand makes a facility of its own (``floorplan.with_camera_moved``), written to ``facility_dir``
and named by the scenario, so a rollout, a recording and a saved scenario all say which cameras it had.
"""

from __future__ import annotations

import math
import threading

import numpy as np

from infravla import floorplan as fp
from infravla import geometry as geo
from infravla.tasks.scenario import Scenario, ScenarioError, default_instruction
from infravla.viz.processes import embed_host, free_port, reachable_host

DEFAULT_HOST = "127.0.0.1"  # exposing the editor is a deliberate choice of the caller


def _rgb(rgba) -> tuple[int, int, int]:
    return tuple(int(255 * c) for c in rgba[:3])


def _yaw_wxyz(yaw: float) -> tuple[float, float, float, float]:
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def edited(scenario: Scenario, item: str, x: float, y: float) -> Scenario:
    """``scenario`` with ``item`` moved to (x, y): ``object:<kind>``, ``blocker:<aisle>`` (x only),
    ``start`` or ``goal``. Raises ``ScenarioError`` when the result is invalid."""
    doc = scenario.to_dict()
    x, y = round(float(x), 3), round(float(y), 3)
    if item.startswith("object:"):
        kind = item.split(":", 1)[1]
        for o in doc["objects"]:
            if o["kind"] == kind:
                o["x"], o["y"] = x, y
    elif item.startswith("blocker:"):
        aisle = item.split(":", 1)[1]
        for b in doc["blockers"]:
            if b["aisle"] == aisle:
                b["x"] = x
    elif item in ("start", "goal"):
        if doc.get(item) is None:
            raise ScenarioError(item, f"a {scenario.task} scenario has no {item} to move")
        doc[item] = {**doc[item], "x": x, "y": y}
    else:
        raise ValueError(f"unknown scene item {item!r}")
    return Scenario.from_dict(doc)


def retargeted(scenario: Scenario, kind: str) -> Scenario:
    """A semantic scenario whose target is ``kind``; a default instruction follows the new target, a
    custom one (a synonym being tried) is kept."""
    doc = scenario.to_dict()
    if scenario.instruction == default_instruction(scenario.target):
        doc["instruction"] = default_instruction(kind)
    doc["target"] = kind
    return Scenario.from_dict(doc)


class SceneEditor:
    """A viser server that shows one scenario and turns drags and clicks into validated edits."""

    def __init__(
        self,
        scenario: Scenario,
        host: str = DEFAULT_HOST,
        port: int = 0,
        facility_dir: str | None = "facilities",
        public_host: str | None = None,
    ):
        import logging

        import viser  # lazy: the 3D editor's library is only loaded when the workbench opens one

        logging.getLogger("websockets").setLevel(logging.WARNING)  # its per-connection INFO lines are noise here

        self.host, self.port = host, port or free_port(host)
        self.public_host = reachable_host(host, public_host)  # the name browsers use, as the viewer's
        self.server = viser.ViserServer(host=self.host, port=self.port, verbose=False)
        self.server.scene.set_up_direction("+z")
        self._lock = threading.RLock()
        self.scenario = scenario
        self.version = 0
        self.error: str | None = None
        self._handles: list = []
        self._static: list = []
        self._hall = None  # the facility drawn
        self.facility_dir = facility_dir  # where hand-moved cameras' facilities are written (None: fixed)
        self._status = self.server.gui.add_markdown("")
        self._draw()

        @self.server.scene.on_click()
        def _(event) -> None:  # a click on the floor: intersect the ray with z = 0
            o, d = np.asarray(event.ray_origin), np.asarray(event.ray_direction)
            if self.scenario.task != "spatial" or abs(d[2]) < 1e-6 or o[2] * d[2] > 0:
                return
            t = -o[2] / d[2]
            self.apply("goal", float(o[0] + t * d[0]), float(o[1] + t * d[1]))

        @self.server.on_client_connect
        def _(client) -> None:  # look down the hall from the south-west, high enough to see all aisles
            client.camera.position = (-8.0, -26.0, 22.0)
            client.camera.look_at = (0.0, 0.0, 0.0)

    @property
    def url(self) -> str:
        return self.url_for(None)

    def url_for(self, page_host: str | None) -> str:
        """``url`` for embedding in a page opened at ``page_host``: on the other loopback name where that is
        this machine's, so the browser draws the 3D scene in a process of its own (``processes.embed_host``)."""
        return f"http://{embed_host(self.public_host, page_host)}:{self.port}/"

    # --- edits ------------------------------------------------------------------------------
    def apply(self, item: str, x: float, y: float) -> bool:
        """Move ``item`` (``camera:<name>`` too, see the module docstring); True when the edit was valid
        and taken."""
        with self._lock:
            try:
                if item.startswith("camera:"):
                    sc = self._camera_moved(item.split(":", 1)[1], x, y)
                else:
                    sc = edited(self.scenario, item, x, y)
            except (ScenarioError, fp.FacilityError) as e:
                self.error = str(e)
                self._draw()  # snap back
                return False
            self._take(sc)
            return True

    def set_target(self, kind: str) -> bool:
        with self._lock:
            try:
                sc = retargeted(self.scenario, kind)
            except ScenarioError as e:
                self.error = str(e)
                return False
            self._take(sc)
            return True

    def set_scenario(self, scenario: Scenario) -> None:
        """Show ``scenario`` (an edit made elsewhere, e.g. in the workbench's form); no-op if unchanged."""
        with self._lock:
            if scenario.to_dict() == self.scenario.to_dict():
                return
            self.scenario, self.error = scenario, None
            self._draw()

    def _camera_moved(self, camera: str, x: float, y: float) -> Scenario:
        if self.facility_dir is None:
            raise fp.FacilityError(f"camera {camera}: this editor does not move cameras")
        f = fp.with_camera_moved(self.scenario.floorplan, camera, x, y)
        try:
            path = fp.save_facility(f, self.facility_dir)
        except OSError as e:
            raise fp.FacilityError(f"camera {camera}: cannot write {self.facility_dir}: {e.strerror}") from None
        return Scenario.from_dict({**self.scenario.to_dict(), "facility": str(path)})

    def _take(self, sc: Scenario) -> None:
        self.scenario, self.error = sc, None
        self.version += 1
        self._draw()

    # --- drawing -----------------------------------------------------------------------------
    def _draw_static(self, f: fp.Facility) -> None:
        """The hall of facility ``f``: floor, shelves and aisle names (redrawn when the facility changes)."""
        for h in self._static:
            h.remove()
        scene = self.server.scene
        self._static = [
            scene.add_box(
                "/hall/floor",
                color=(225, 225, 225),
                dimensions=(f.hall_length, f.hall_width, 0.02),
                position=(0.0, 0.0, -0.011),
            )
        ]
        for name, r in f.shelves.items():
            cx, cy = r.center
            self._static.append(
                scene.add_box(
                    f"/hall/shelves/{name}",
                    color=(110, 110, 110),
                    dimensions=(r.x1 - r.x0, r.y1 - r.y0, f.shelf_height),
                    position=(cx, cy, f.shelf_height / 2),
                )
            )
        for name, r in f.aisles.items():
            cx, cy = r.center
            self._static.append(
                scene.add_label(f"/hall/aisles/{name}", name, position=(cx, cy, 0.05), anchor="center-center")
            )
        self._hall = f

    def _draw_cameras(self, f: fp.Facility) -> None:
        """Each ceiling camera at its mount point with a line to where it looks; draggable (in x, y) when
        the editor may write facilities."""
        scene = self.server.scene
        for cam in f.cameras:
            if self.facility_dir is not None:
                ctl = scene.add_transform_controls(
                    f"/edit/camera_{cam.name}",
                    scale=1.2,
                    disable_rotations=True,
                    active_axes=(True, True, False),
                    position=tuple(cam.eye),
                )

                @ctl.on_update
                def _(event, ctl=ctl, name=cam.name) -> None:
                    if getattr(event, "phase", "end") != "end":
                        return
                    px, py, _ = ctl.position
                    self.apply(f"camera:{name}", float(px), float(py))

                self._handles.append(ctl)
                root = ctl.name
            else:
                root = f"/cameras/{cam.name}"
                self._handles.append(scene.add_frame(root, show_axes=False, position=tuple(cam.eye)))
            # children of the camera's node: removed with it
            scene.add_icosphere(f"{root}/body", radius=0.3, color=(160, 60, 160))
            scene.add_label(f"{root}/label", f"camera {cam.name}", position=(0.0, 0.0, 0.5))
            aim = np.subtract(cam.target, cam.eye)
            scene.add_spline_catmull_rom(
                f"{root}/aim", np.array([[0.0, 0.0, 0.0], aim * 0.35]), color=(160, 60, 160), thickness=0.06
            )

    def _control(self, name: str, item: str, x: float, y: float, axes=(True, True, False)):
        ctl = self.server.scene.add_transform_controls(
            f"/edit/{name}", scale=1.5, disable_rotations=True, active_axes=axes, position=(x, y, 0.05)
        )

        @ctl.on_update
        def _(event) -> None:
            if getattr(event, "phase", "end") != "end":  # validate on release, not on every pixel of a drag
                return
            px, py, _ = ctl.position
            self.apply(item, float(px), float(py))

        self._handles.append(ctl)
        return ctl

    def _draw(self) -> None:
        for h in self._handles:
            h.remove()
        self._handles = []
        sc, scene = self.scenario, self.server.scene
        f = sc.floorplan
        if f is not self._hall:
            self._draw_static(f)
        self._draw_cameras(f)
        for o in sc.objects:
            spec = geo.OBJECT_SPECS[o.kind]
            ctl = self._control(f"object_{o.kind}", f"object:{o.kind}", o.x, o.y)
            hx, hy = spec.half_extents
            color = _rgb(spec.rgba)
            if spec.shape == "disc":
                body = scene.add_cylinder(
                    f"{ctl.name}/body", radius=hx, height=spec.height, color=color, position=(0.0, 0.0, spec.height / 2)
                )
            else:
                body = scene.add_box(
                    f"{ctl.name}/body",
                    color=color,
                    dimensions=(2 * hx, 2 * hy, spec.height),
                    wxyz=_yaw_wxyz(o.yaw),
                    position=(0.0, 0.0, spec.height / 2),
                )
            tag = geo.OBJECT_NAMES[o.kind] + ("  (target)" if o.kind == sc.target else "")
            scene.add_label(f"{ctl.name}/label", tag, position=(0.0, 0.0, spec.height + 0.4))
            if sc.task == "semantic":
                body.on_click(lambda _e, k=o.kind: self.set_target(k))
        for b in sc.blockers:
            r = f.aisles[b.aisle]
            ctl = self._control(f"blocker_{b.aisle}", f"blocker:{b.aisle}", b.x, r.center[1], axes=(True, False, False))
            for i, sh in enumerate(b.shapes(f)):
                h = geo.BLOCKER_BARRIER_HEIGHT if i == 0 else geo.OBJECT_SPECS["forklift"].height
                color = _rgb(geo.BLOCKER_BARRIER_RGBA) if i == 0 else _rgb(geo.OBJECT_SPECS["forklift"].rgba)
                scene.add_box(
                    f"{ctl.name}/part{i}",
                    color=color,
                    dimensions=(2 * sh.hx, 2 * sh.hy, h),
                    position=(sh.cx - b.x, 0.0, h / 2),
                )
            scene.add_label(f"{ctl.name}/label", f"blocked {b.aisle}", position=(0.0, 0.0, 2.8))
        s = sc.start
        ctl = self._control("start", "start", s.x, s.y)
        scene.add_cylinder(
            f"{ctl.name}/robot",
            radius=fp.ROBOT_RADIUS,
            height=fp.ROBOT_HEIGHT,
            color=(30, 30, 30),
            position=(0.0, 0.0, fp.ROBOT_HEIGHT / 2),
        )
        scene.add_box(
            f"{ctl.name}/heading",
            color=(240, 240, 240),
            dimensions=(0.5, 0.08, 0.05),
            wxyz=_yaw_wxyz(s.yaw),
            position=(0.25 * math.cos(s.yaw), 0.25 * math.sin(s.yaw), fp.ROBOT_HEIGHT + 0.03),
        )
        scene.add_label(f"{ctl.name}/label", "start", position=(0.0, 0.0, 1.0))
        if sc.goal is not None:
            ctl = self._control("goal", "goal", sc.goal.x, sc.goal.y)
            scene.add_cylinder(
                f"{ctl.name}/disc", radius=1.0, height=0.02, color=(60, 170, 60), opacity=0.6, position=(0.0, 0.0, 0.01)
            )
            scene.add_label(f"{ctl.name}/label", "goal (or click the floor)", position=(0.0, 0.0, 0.6))
        hint = (
            "drag an object or the start; **click an object** to make it the target"
            if sc.task == "semantic"
            else "drag the start, the goal or a blocker (along its aisle); **click the floor** to set the goal"
        ) + ("; drag a ceiling camera to hang it elsewhere" if self.facility_dir is not None else "")
        self._status.content = f"**{sc.name or sc.task}** · {hint}" + (
            f"\n\n:warning: {self.error}" if self.error else ""
        )

    def close(self) -> None:
        self.server.stop()
