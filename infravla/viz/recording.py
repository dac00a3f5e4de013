"""Rollouts as Rerun recordings: one recording per rollout, written to a ``.rrd`` file and, optionally,
streamed live to a viewer at the same time.

Entity paths mirror the scene::

    cctv/NW, cctv/NE, cctv/SW, cctv/SE   the ceiling views (JPEG)
    robot/onboard                        the on-board view (JPEG)
    plan/shelves, plan/objects, plan/blockers, plan/cameras, plan/goal, plan/astar   (static)
    plan/robot, plan/heading, plan/executed, plan/waypoints   (per step)
    metrics/speed_mps, metrics/turn_rate_radps, metrics/goal_distance_m, metrics/clearance_m
    attribution/shares/<modality>, attribution/heatmaps   (on the steps where attribution was computed)
    outcome                              (a text document when the rollout ends)

Timelines: ``step`` (decision index; the images of step t and the waypoints predicted from them share
t) and ``sim_time``. The plan view is drawn in a 2D view whose y axis points down, so world (x, y) is
logged as (x, -y): north stays up.
"""

from __future__ import annotations

import copy
import math
import re
import shutil
import subprocess
import uuid
import warnings
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from infravla import floorplan as fp
from infravla import geometry as geo
from infravla.errors import UserError
from infravla.eval.outcome import describe_instruction, describe_outcome
from infravla.eval.rollout import EXECUTED_WAYPOINT, Step, rollout
from infravla.files import AtomicFile, atomic_path
from infravla.plotting import figure_rgb
from infravla.policy.inputs import policy_inputs
from infravla.policy.registry import as_policy
from infravla.probes.attribution import attribute, attribution_figure
from infravla.probes.counterfactual import SwappedViews
from infravla.sim.config import SimConfig
from infravla.sim.env import WarehouseEnv, to_observation
from infravla.supervisor.planner import plan as make_plan
from infravla.tasks.goals import SUCCESS_RADIUS, goal_point
from infravla.tasks.scenario import Scenario
from infravla.viz.processes import rerun_cli

APP_ID = "infravla"
JPEG_QUALITY = 85
CAMERAS = tuple(fp.CAMERA_NAMES)


def _plan(points) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return np.stack([p[:, 0], -p[:, 1]], 1)


def _outline(sh: geo.Shape) -> np.ndarray:
    if sh.kind == "disc":
        a = np.linspace(0, 2 * np.pi, 25)
        pts = np.stack([sh.cx + sh.hx * np.cos(a), sh.cy + sh.hx * np.sin(a)], 1)
    else:
        c = sh.corners()
        pts = np.concatenate([c, c[:1]])
    return _plan(pts)


def _rgb(rgba) -> list[int]:
    return [int(255 * c) for c in rgba[:3]]


def _jpeg(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(img[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


def waypoints_world(pose, wp: np.ndarray) -> np.ndarray:
    """(H, 2) world positions of waypoints given in the robot frame of ``pose``."""
    x, y, yaw = (float(v) for v in pose)
    c, s = math.cos(yaw), math.sin(yaw)
    return np.stack([x + c * wp[:, 0] - s * wp[:, 1], y + s * wp[:, 0] + c * wp[:, 1]], 1)


def _attribution_over(model, policy) -> str | None:
    """What attribution covers for a rollout of an InfraVLA ``model`` (its tokens, when it reads CCTV) or of
    another ``policy`` (a loaded one: its ceiling pixels, when it reads them); None: nothing."""
    if model is not None:
        return "tokens" if model.cfg.use_cctv else None
    return "pixels" if policy is not None and policy.policy.spec.reads_cctv else None


def attribution_panels(policy, attribution_every: int) -> str | None:
    """The attribution panels (``blueprint``'s ``attribution``) of a rollout of ``policy`` (as
    ``record_rollout`` takes it) that logs attribution every ``attribution_every`` steps: None when it
    logs none."""
    if not attribution_every:
        return None
    policy = as_policy(policy)
    model = getattr(policy.policy, "model", None)
    return _attribution_over(model, None if model is not None else policy)


def blueprint(
    title: str = "rollout", tag: str | None = None, cameras: tuple[str, ...] = CAMERAS, attribution: str | None = None
):
    """The ceiling views (the facility's ``cameras``, the paper's four by default) and the on-board view on
    the left; plan view and time series on the right.

    ``tag`` (the checkpoint's name) leads every panel's name, so each of two viewers side by side says
    whose rollout it shows even where a panel is narrow; without one, ``title`` names the plan view.
    ``attribution`` adds its heat map and shares: ``"tokens"`` (over an InfraVLA model's tokens) or
    ``"pixels"`` (over any policy's ceiling pixels); without it there is no panel that would stay empty."""
    import rerun.blueprint as rrb

    if attribution not in (None, "tokens", "pixels"):
        raise ValueError(f"attribution: None, 'tokens' or 'pixels', got {attribution!r}")
    lead = f"{tag} · " if tag else ""
    cams = [rrb.Spatial2DView(origin=f"cctv/{n}", name=f"{lead}ceiling {n}") for n in cameras]
    onboard = rrb.Spatial2DView(origin="robot/onboard", name=f"{lead}on-board")
    plan = rrb.Spatial2DView(origin="plan", name=f"{tag} · plan view" if tag else f"plan view: {title}")
    metrics = rrb.TimeSeriesView(origin="metrics", name=f"{lead}speed, distance to goal, clearance")
    if attribution is None:
        left = rrb.Vertical(rrb.Grid(*cams, onboard))
        right = rrb.Vertical(plan, metrics, row_shares=[2, 1])
    else:
        over, where = ("pixels", "pixel_") if attribution == "pixels" else ("tokens", "")
        heat = rrb.Spatial2DView(origin=f"attribution/{where}heatmaps", name=f"{lead}attribution over CCTV {over}")
        shares = rrb.TimeSeriesView(origin=f"attribution/{where}shares", name=f"{lead}attribution shares")
        left = rrb.Vertical(rrb.Grid(*cams), rrb.Horizontal(onboard, heat), row_shares=[2, 1])
        right = rrb.Vertical(plan, metrics, shares, row_shares=[2, 1, 1])
    return rrb.Blueprint(rrb.Horizontal(left, right, column_shares=[1, 1]), collapse_panels=True)


@dataclass
class Saved:
    path: Path | None  # the finished .rrd, or None when nothing was saved
    latest: Path | None  # the copy at recordings/run.rrd (or wherever asked)


LIVE_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")


def check_live_uri(uri, option: str = "live viewer address") -> None:
    """Raise RecordingError unless ``uri`` looks like a Rerun gRPC address (rerun+http://HOST:PORT/proxy)."""
    if not isinstance(uri, str) or not any(uri.startswith(s) and len(uri) > len(s) for s in LIVE_SCHEMES):
        raise RecordingError(
            f"{option} {uri!r} is not a Rerun viewer address: expected "
            f"rerun+http://HOST:PORT/proxy (schemes: {', '.join(LIVE_SCHEMES)})"
        )


class RolloutRecorder:
    """Log one rollout into its own Rerun recording: ``on_step`` plugs into ``eval.rollout.rollout``.

    The file is written under a temporary name and renamed when ``close`` is called, so an interrupted
    rollout never leaves a half-written ``.rrd`` behind under the real name.
    """

    def __init__(
        self,
        scenario: Scenario,
        save: str | Path | None = None,
        live_uri: str | None = None,
        title: str | None = None,
        model=None,
        attribution_every: int = 0,
        latest: str | Path | None = None,
        tag: str | None = None,
        policy=None,
        sim: SimConfig | None = None,
        panels: str | None = "logged",
    ):
        """``panels``: the attribution panels of the viewer layout (``blueprint``'s ``attribution``);
        ``"logged"``: those of the attribution this recorder logs, if any."""
        import rerun as rr

        self.rr = rr
        self.scenario = scenario
        self.title = title or scenario.name or scenario.task
        self.tag = tag
        self.model = model  # an InfraVLA model: attribution over its tokens
        self.policy = policy  # any other policy that reads the ceiling views: attribution over their pixels
        self.sim = sim or SimConfig()  # the views' cameras, for the policy's observations
        self._twin = None
        self.attribution_every = int(attribution_every)
        self.attributions: dict[int, object] = {}
        self.save = Path(save) if save else None
        self.latest = Path(latest) if latest else None
        self.recording_id = str(uuid.uuid4())
        self.rec = rr.RecordingStream(APP_ID, recording_id=self.recording_id)
        sinks = []
        self._file = None  # the .rrd being written (files.AtomicFile), when saving
        if not (self.save is not None or live_uri):
            raise ValueError("a recorder needs a file to save to or a live viewer to stream to")
        # check what the user gave before any file is made: a bad address or a folder as the target
        # must not leave a temporary file behind
        if live_uri:
            check_live_uri(live_uri)
        for p in (self.save, self.latest):
            if p is not None and p.is_dir():
                raise RecordingError(f"{p}: is a folder; give the .rrd file to write")
        try:
            if live_uri:
                sinks.append(rr.GrpcSink(live_uri))
            if self.save is not None:
                self.save.parent.mkdir(parents=True, exist_ok=True)
                self._file = AtomicFile(self.save)
                sinks.insert(0, rr.FileSink(str(self._file.tmp)))
            self.rec.set_sinks(*sinks)
            # active, not only the default: the viewer keeps one layout per application, and this recording's
            # (its checkpoint in every title, attribution panels or none) must replace the last one's
            if panels == "logged":
                panels = _attribution_over(self.model, self.policy) if self.attribution_every else None
            self.rec.send_blueprint(self.layout(panels), make_active=True, make_default=True)
        except (RuntimeError, OSError) as e:
            self.rec = None
            if self._file is not None:
                self._file.discard()
            raise RecordingError(f"cannot record to {self.save or live_uri}: {e}") from None
        self._executed: list[tuple[float, float]] = []
        self.first_frame_logged = False
        self._log_static()

    def layout(self, attribution: str | None = None):
        """This rollout's viewer layout (``blueprint``), with the attribution panels of that kind."""
        return blueprint(self.title, self.tag, self.scenario.floorplan.camera_names, attribution)

    # --- static geometry, logged once ---------------------------------------------------------
    def _log_static(self) -> None:
        rr, rec, sc = self.rr, self.rec, self.scenario
        f = sc.floorplan

        hall = _plan(
            [[f.x_min, f.y_min], [f.x_max, f.y_min], [f.x_max, f.y_max], [f.x_min, f.y_max], [f.x_min, f.y_min]]
        )
        rec.log("plan/hall", rr.LineStrips2D([hall], colors=[[120, 120, 120]], draw_order=0.0), static=True)
        shelves = [_outline(geo.rect_shape(r, n)) for n, r in f.shelves.items()]
        rec.log("plan/shelves", rr.LineStrips2D(shelves, colors=[[90, 90, 90]], radii=0.08), static=True)
        if sc.objects:
            rec.log(
                "plan/objects",
                rr.LineStrips2D(
                    [_outline(o.shape()) for o in sc.objects],
                    radii=0.1,
                    colors=[_rgb(geo.OBJECT_SPECS[o.kind].rgba) for o in sc.objects],
                    labels=[
                        geo.OBJECT_NAMES[o.kind] + (" (target)" if o.kind == sc.target else "") for o in sc.objects
                    ],
                ),
                static=True,
            )
        if sc.blockers:
            strips, colors, labels = [], [], []
            for b in sc.blockers:
                barrier, forklift = b.shapes(f)
                strips += [_outline(barrier), _outline(forklift)]
                colors += [_rgb(geo.BLOCKER_BARRIER_RGBA), _rgb(geo.OBJECT_SPECS["forklift"].rgba)]
                labels += [f"blocked {b.aisle}", ""]
            rec.log("plan/blockers", rr.LineStrips2D(strips, colors=colors, labels=labels, radii=0.1), static=True)
        cams = f.cameras
        rec.log(
            "plan/cameras",
            rr.Points2D(
                _plan([c.eye[:2] for c in cams]), labels=[c.name for c in cams], colors=[[160, 60, 160]], radii=0.3
            ),
            static=True,
        )
        gx, gy = goal_point(sc)
        rec.log(
            "plan/goal",
            rr.Points2D(
                _plan([[gx, gy]]),
                radii=SUCCESS_RADIUS if sc.task == "spatial" else 0.3,
                colors=[[40, 160, 40, 90]],
                labels=["goal"] if sc.task == "spatial" else None,
            ),
            static=True,
        )
        rec.log(
            "plan/astar",
            rr.LineStrips2D([_plan(make_plan(sc).path[:, :2])], colors=[[255, 140, 0]], radii=0.06),
            static=True,
        )
        desc = f"**{self.title}**: {sc.task} task; " + (
            f"instruction *{sc.instruction}*"
            if sc.task == "semantic"
            else f"goal ({sc.goal.x:.1f}, {sc.goal.y:.1f}), blocked: {', '.join(sc.blocked_aisles) or 'none'}"
        )
        voc = getattr(getattr(self.model, "cfg", None), "instruction_vocabulary", ())
        if sc.task == "semantic" and voc:  # what the policy makes of a typed instruction
            desc += "; " + describe_instruction(sc.instruction or "", voc, sc.target)[0]
        rec.log(
            "scenario",
            rr.TextDocument(desc + "\n\n```json\n" + sc.to_json() + "\n```", media_type="text/markdown"),
            static=True,
        )

    # --- per step -------------------------------------------------------------------------
    def _time(self, t: int) -> None:
        self.rec.set_time("step", sequence=t)
        self.rec.set_time("sim_time", duration=t / fp.DECISION_HZ)

    def _log_frame(self, t: int, obs: dict, pose, info: dict) -> None:
        rr, rec = self.rr, self.rec
        self._time(t)
        # Raw pixels, not JPEG: the web viewer decodes an encoded image asynchronously and fades the panel
        # (loading dots) until it has, so at 3+ frames a second on two cores the camera panels stayed faded
        # for the whole rollout. The file's own compression keeps it small (about 30 KB a step at 128 px).
        for name, img in zip(self.scenario.floorplan.camera_names, obs["cctv"]):
            rec.log(f"cctv/{name}", rr.Image(img))
        rec.log("robot/onboard", rr.Image(obs["onboard"]))
        x, y, yaw = pose
        self._executed.append((x, y))
        rec.log("plan/robot", rr.Points2D(_plan([[x, y]]), radii=fp.ROBOT_RADIUS, colors=[[20, 20, 20]]))
        rec.log(
            "plan/heading",
            rr.Arrows2D(
                origins=_plan([[x, y]]), vectors=[[0.9 * math.cos(yaw), -0.9 * math.sin(yaw)]], colors=[[20, 20, 20]]
            ),
        )
        rec.log("plan/executed", rr.LineStrips2D([_plan(self._executed)], colors=[[200, 0, 0]], radii=0.05))
        rec.log("metrics/goal_distance_m", rr.Scalars(info["goal_distance_m"]))
        rec.log("metrics/clearance_m", rr.Scalars(info["clearance_m"]))

    def _log_prediction(self, t: int, seen: dict, wp: np.ndarray, command) -> None:
        rr, rec = self.rr, self.rec

        self._time(t)
        pts = _plan(waypoints_world(seen["pose"], wp))
        colors = [[0, 120, 255]] * len(pts)
        colors[EXECUTED_WAYPOINT - 1] = [255, 0, 200]  # the executed (5th) waypoint
        rec.log("plan/waypoints", rr.Points2D(pts, radii=0.12, colors=colors))
        rec.log("metrics/speed_mps", rr.Scalars(command[0]))
        rec.log("metrics/turn_rate_radps", rr.Scalars(command[1]))
        if self.attribution_every > 0 and t % self.attribution_every == 0 and self._attributable():
            self.log_attribution(t, seen)

    def _attributable(self) -> bool:
        return _attribution_over(self.model, self.policy) is not None

    def _attribution_twin(self):
        """A policy of its own for attribution: occlusion calls ``act`` many times on one frame, which must
        not move the state of the policy that drives the rollout."""
        if self._twin is None:
            from infravla.policy.registry import load

            try:
                self._twin = load(self.policy.name)
            except UserError:  # an object handed over directly, not loadable by name
                self._twin = copy.deepcopy(self.policy)
        return self._twin

    def log_attribution(self, t: int, seen: dict, output: str = "lateral5"):
        """Attribute step ``t``'s prediction and log the shares and heat maps at ``t``: over the tokens of an
        InfraVLA model, else over the ceiling pixels (``infravla.probes.pixels``; ``output`` is then the
        executed waypoint's lateral offset)."""
        if self.model is None:
            from infravla.probes.pixels import pixel_attribution  # (lazy: captum loads only where used)

            twin = self._attribution_twin()
            obs = to_observation(seen, t, self.scenario, self.sim, True)
            att = pixel_attribution(twin, obs)
        else:
            att = attribute(
                self.model,
                *policy_inputs(seen, self.model.cfg.use_cctv),
                output=output,
                camera_names=self.scenario.floorplan.camera_names,
            )
        self.attributions[t] = att
        self._time(t)
        write_attribution(self.rec, att, seen, self.scenario.floorplan)
        return att

    def on_step(self, step) -> None:
        if step.waypoints is not None:
            self._log_prediction(step.t - 1, step.seen, step.waypoints, step.command)
        self._log_frame(step.t, step.obs, step.pose, step.info)
        if not self.first_frame_logged:
            self._flush(5.0)  # the first frame reaches the viewer at once, not after the batcher's delay
            self.first_frame_logged = True

    def _flush(self, timeout_s: float) -> None:
        try:
            self.rec.flush(timeout_sec=timeout_s)
        except Exception as e:  # a slow or vanished live viewer must not end the rollout or lose the file
            warnings.warn(f"rerun flush did not finish in {timeout_s:.0f} s: {e}", RuntimeWarning, stacklevel=2)

    def log_outcome(self, record) -> None:
        """The outcome in the same words as the workbench (``eval.outcome.describe_outcome``), and the shelf
        clearance the words leave out."""
        text = describe_outcome(record) + f"\n\nClosest distance to a shelf: {record.shelf_clearance_m:.2f} m."
        self.rec.log("outcome", self.rr.TextDocument(text, media_type="text/markdown"))

    def close(self, flush_s: float = 60.0) -> Saved:
        """Flush (waiting at most ``flush_s``), finish the file under its real name and copy it to ``latest``."""
        self._flush(flush_s)
        self._release()
        if self._file is None:
            return Saved(None, None)
        self._file.commit()
        latest = None
        if self.latest is not None and self.latest.resolve() != self.save.resolve():
            with atomic_path(self.latest) as tmp:
                shutil.copyfile(self.save, tmp)
            latest = self.latest
        return Saved(self.save, latest or (self.save if self.latest else None))

    def abort(self) -> None:
        """Drop the half-written file (an error ended the rollout)."""
        try:
            self._release()
        finally:
            if self._file is not None:
                self._file.discard()

    def _release(self) -> None:
        """Disconnect and drop the stream: Rerun frees a recording's buffers only once no Python object
        refers to it (the workbench keeps recorders around for their attributions; 20 rollouts in a row
        otherwise grow the app by about 10 MB each)."""
        if self.rec is not None:
            self.rec.disconnect()
            self.rec = None
            try:  # the sweep rr.init does; a dropped stream alone is not always swept
                import rerun_bindings

                rerun_bindings.flush_and_cleanup_orphaned_recordings()
            except (ImportError, AttributeError):
                pass


def heatmap_grid(cctv: np.ndarray, att, pose=None, facility: fp.Facility = fp.PAPER, camera_names=None) -> np.ndarray:
    """The ceiling views of ``facility`` with their attribution heat maps in a grid (the paper's four 2x2,
    NW NE / SW SE as on the floor plan; more in rows of four), one colour scale for all with its colour
    bar (each token's share of |attribution|), each view's share in its title and the robot marked where
    ``pose`` is given: an RGB array for the viewer and the workbench
    (:func:`infravla.probes.attribution.attribution_figure`). ``camera_names``: the cameras of ``cctv``
    when they are some of the facility's."""

    return figure_rgb(attribution_figure(cctv, att, pose, camera_names=camera_names, facility=facility))


def pixel_heatmap_grid(
    cctv: np.ndarray, pa, pose=None, facility: fp.Facility = fp.PAPER, camera_names=None
) -> np.ndarray:
    """:func:`heatmap_grid` for a pixel attribution (``infravla.probes.pixels``): each patch's share."""
    from infravla.probes.pixels import pixel_figure  # (lazy: captum loads only where pixels are attributed)

    names = camera_names or facility.camera_names
    return figure_rgb(pixel_figure(cctv, pa, pose, camera_names=names, facility=facility))


def write_attribution(rec, att, seen: dict, facility: fp.Facility = fp.PAPER) -> None:
    """One step's attribution into recording ``rec`` at its current time: the shares and the heat maps,
    over the tokens (``attribution/shares``, ``attribution/heatmaps``) or, for a ``PixelAttribution``,
    over the ceiling pixels (``attribution/pixel_shares``, ``attribution/pixel_heatmaps``)."""
    import rerun as rr

    pose = seen.get("pose")
    if hasattr(att, "patch_maps"):  # pixel attribution (any policy): its own entities beside the tokens'
        for k, v in att.view_shares.items():
            rec.log(f"attribution/pixel_shares/{k}", rr.Scalars(v))
        image = pixel_heatmap_grid(seen["cctv"], att, pose, facility)
        rec.log("attribution/pixel_heatmaps", rr.EncodedImage(contents=_jpeg(image), media_type="image/jpeg"))
        return
    for k, v in att.shares.items():
        rec.log(f"attribution/shares/{k.replace('/', '_')}", rr.Scalars(v))
    if att.token_maps:
        image = heatmap_grid(seen["cctv"], att, pose, facility)
        rec.log("attribution/heatmaps", rr.EncodedImage(contents=_jpeg(image), media_type="image/jpeg"))


def append_attribution(
    recording_id: str,
    t: int,
    seen: dict,
    att,
    save: str | Path | None = None,
    live_uri: str | None = None,
    facility: fp.Facility = fp.PAPER,
    layout=None,
) -> Path | None:
    """Log one step's attribution (over the tokens, or a ``PixelAttribution`` over the ceiling pixels) into
    an existing recording (same recording id: the viewer merges it, and ``rerun run.rrd
    run.attribution.rrd`` shows both); saved atomically to ``save``. ``layout``: a blueprint made active in
    the live viewer (the recorder's ``layout`` with attribution panels, when the rollout had none)."""
    import rerun as rr

    rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
    sinks, out = [], None
    if save is not None:
        Path(save).parent.mkdir(parents=True, exist_ok=True)
        out = AtomicFile(save)
        sinks.append(rr.FileSink(str(out.tmp)))
    if live_uri:
        sinks.append(rr.GrpcSink(live_uri))
    if not sinks:
        return None
    rec.set_sinks(*sinks)
    if layout is not None and live_uri:
        rec.send_blueprint(layout, make_active=True, make_default=True)
    rec.set_time("step", sequence=t)
    rec.set_time("sim_time", duration=t / fp.DECISION_HZ)
    write_attribution(rec, att, seen, facility)
    try:
        rec.flush(timeout_sec=30.0)
        rec.disconnect()
        return out.commit() if out is not None else None
    finally:
        if out is not None:
            out.discard()


def outcome(record) -> dict:
    return {
        "success": record.success,
        "collision": record.collision,
        "stopped": bool(record.extra.get("stopped")),
        "steps": record.steps,
        "shelf_clearance_m": round(record.shelf_clearance_m, 3),
        "aisles": record.aisles,
        "astar_aisles": record.astar_aisles,
        "same_route": record.same_route,
    }


def record_rollout(
    policy,
    scenario: Scenario,
    save: str | Path | None = None,
    live_uri: str | None = None,
    latest: str | Path | None = None,
    max_steps: int | None = None,
    attribution_every: int = 0,
    stop=None,
    on_step=None,
    env=None,
    title: str | None = None,
    swap_with: Scenario | None = None,
    tag: str | None = None,
):
    """Roll ``policy`` (an ``infravla.Policy``, a loaded one, or an InfraVLA model) out on ``scenario``
    closed loop, logging every step into a new recording.

    Returns ``(RolloutRecord, Saved, recorder)``. ``on_step`` is called after the recorder with each
    ``Step`` (progress bars, the workbench's live state); ``env`` reuses a WarehouseEnv. With
    ``swap_with`` the policy drives ``scenario`` while seeing that scenario's ceiling views (the
    counterfactual swap, closed loop); the recording shows the views the policy saw. ``tag`` (the
    checkpoint's name) leads every panel's name in the viewer.
    """

    policy = as_policy(policy)
    model = getattr(policy.policy, "model", None)  # token attribution reads the InfraVLA model's tokens
    own_env = env is None
    if own_env:
        env = WarehouseEnv(scenario.task, SimConfig.for_policy(policy.policy.spec))
    try:
        recorder = RolloutRecorder(
            scenario,
            save=save,
            live_uri=live_uri,
            title=title,
            model=model,
            attribution_every=attribution_every,
            latest=latest,
            tag=tag,
            policy=policy if model is None else None,
            sim=env.config,
        )
    except BaseException:
        if own_env:
            env.close()
        raise
    run_env = env
    if swap_with is not None:
        run_env = SwappedViews(env, swap_with)

    def step(s):
        recorder.on_step(s)
        if on_step is not None:
            on_step(s)

    try:
        rec = rollout(run_env, scenario, policy, max_steps=max_steps, on_step=step, stop=stop)
        recorder.log_outcome(rec)
    except BaseException:
        recorder.abort()
        raise
    finally:
        if run_env is not env:
            run_env.close()
        if own_env:
            env.close()
    return rec, recorder.close(), recorder


def preview_scenario(
    scenario: Scenario,
    live_uri: str,
    env,
    title: str | None = None,
    tag: str | None = None,
    attribution: str | None = None,
) -> None:
    """``scenario`` as it stands before a rollout, streamed to a live viewer as a recording of its own: the
    plan view and every view from the start pose (step 0), laid out as a rollout will be (``attribution``:
    the kind of its attribution panels, see ``blueprint``). The workbench shows it before Run: what the
    user is about to run, and the viewer has drawn that layout once (in software WebGL, its first
    recording costs seconds)."""
    obs, info = env.reset(options={"scenario": scenario})
    recorder = RolloutRecorder(scenario, live_uri=live_uri, title=title, tag=tag, sim=env.config, panels=attribution)
    try:
        recorder.on_step(Step(0, obs, None, None, tuple(env.pose), info))
    except BaseException:
        recorder.abort()
        raise
    recorder.close(flush_s=5.0)


class RecordingError(UserError, RuntimeError):
    """A recording that cannot be written or read back (a UserError; still a RuntimeError for old callers)."""


def _rerun(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run(rerun_cli() + list(args), capture_output=True, text=True, timeout=timeout)


def verify_recording(path: str | Path) -> None:
    """``rerun rrd verify``: raise ``RecordingError`` with Rerun's message unless the file loads cleanly."""
    r = _rerun("rrd", "verify", str(path))
    if r.returncode != 0:
        raise RecordingError(f"{path} does not verify: {(r.stderr or r.stdout).strip()[-500:]}")


def _rrd_print(path: str | Path) -> str:
    """``rerun rrd print`` of a ``.rrd``, as a user would read it back."""
    r = _rerun("rrd", "print", str(path))
    if r.returncode != 0:
        raise RecordingError(f"cannot read {path}: {r.stderr.strip()[-500:]}")
    return r.stdout


def recording_entities(path: str | Path) -> set[str]:
    """The entity paths a ``.rrd`` holds."""
    return set(
        re.findall(r"(?<![\w/])(/(?:cctv|robot|plan|metrics|attribution|outcome|scenario)[\w/]*)", _rrd_print(path))
    )


def recording_columns(path: str | Path) -> dict[str, set[str]]:
    """Per entity path of a ``.rrd``, the component columns its chunks hold (``Image:buffer``, ...)."""
    out: dict[str, set[str]] = {}
    for entity, cols in re.findall(r" - (/\S*) - data columns: \[([^\]]*)\]", _rrd_print(path)):
        out.setdefault(entity, set()).update(cols.split())
    return out
