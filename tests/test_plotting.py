"""infravla.plotting: the matplotlib figures (learning curves, the failures grid, attribution heat maps)."""

import os

import cv2
import numpy as np
import pytest

from infravla import plotting as P


def _colours(path) -> int:
    img = cv2.imread(str(path))
    assert img is not None, path
    return len(np.unique(img.reshape(-1, 3), axis=0))


def _curve(n=120, val_every=20):
    rng = np.random.default_rng(0)
    out = []
    for s in range(1, n + 1):
        rec = {"step": s, "loss": round(float(0.4 * np.exp(-s / 40) + 0.02 + rng.random() * 0.02), 5)}
        if s % val_every == 0:
            rec.update(val_loss=0.4 * np.exp(-s / 40) + 0.03, val_snippet_loss=0.4 * np.exp(-s / 40) + 0.05)
        out.append(rec)
    return out


def test_ema_on_a_known_series():
    # span 3: alpha = 0.5
    assert np.allclose(P.ema([0.0, 4.0, 4.0, 0.0], 3), [0.0, 2.0, 3.0, 1.5])
    assert np.allclose(P.ema([1.0, 2.0, 3.0], 1), [1.0, 2.0, 3.0])  # span 1: the series itself
    assert np.allclose(P.ema([5.0] * 10, 7), 5.0)  # a constant stays constant (started at the first value)
    assert len(P.ema([], 5)) == 0
    with pytest.raises(ValueError):
        P.ema([1.0], 0)
    assert P.default_span(10) == 5 and P.default_span(1000) == 20


def test_learning_curve_png(tmp_path):
    path = tmp_path / "curve.png"
    assert P.plot_learning_curve(_curve(), path) == path  # what infravla train draws its curve with
    assert cv2.imread(str(path)).shape == (450, 800, 3)
    assert _colours(path) > 20
    assert not [p for p in tmp_path.iterdir() if p.name != "curve.png"]  # no temporary file left
    fig = P.learning_curve_figure(_curve())
    ax = fig.axes[0]
    assert ax.get_yscale() == "log" and ax.get_xlabel() == "training step" and "loss" in ax.get_ylabel()
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert len(labels) == 4 and any("EMA" in t for t in labels)
    smooth = next(ln for ln in ax.get_lines() if "EMA" in ln.get_label())
    loss = [c["loss"] for c in _curve()]
    assert np.allclose(smooth.get_ydata(), P.ema(loss, P.default_span(len(loss))))


def test_learning_curve_without_validation_or_records(tmp_path):
    P.plot_learning_curve(
        [{"step": 1, "loss": 0.0}, {"step": 2, "loss": 0.5}], tmp_path / "a.png"
    )  # a zero loss on a log axis
    assert cv2.imread(str(tmp_path / "a.png")).shape == (450, 800, 3)
    P.plot_learning_curve([], tmp_path / "empty.png")
    assert cv2.imread(str(tmp_path / "empty.png")).shape == (450, 800, 3)


def test_loss_curve_png(tmp_path):
    losses = list(2 * np.exp(-np.arange(300) / 80) + np.random.default_rng(1).random(300) * 0.1)
    path = P.plot_loss_curve(losses, tmp_path / "align_curve.png")
    assert cv2.imread(str(path)).shape == (450, 800, 3) and _colours(path) > 20
    ax = P.loss_curve_figure(losses).axes[0]
    assert ax.get_yscale() == "log" and "300 steps" in ax.get_title()


def test_heatmap_has_a_colour_bar_and_annotations(tmp_path):
    values = [[1.0, 0.5, np.nan], [0.0, 0.25, 0.75]]
    notes = [["2/2", "1/2", ""], ["0/4", "1/4", "3/4"]]
    fig = P.heatmap_figure(
        values, ["+3 m", "-3 m"], ["none", "WN", "WN+ES"], annotations=notes, percent=True, cbar_label="success rate"
    )
    assert len(fig.axes) == 2 and fig.axes[1].get_ylabel() == "success rate"  # the grid and its colour bar
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert "50 %\n1/2" in texts and "no rollouts" in texts
    path = P.plot_heatmap(values, ["+3 m", "-3 m"], ["none", "WN", "WN+ES"], tmp_path / "grid.png", annotations=notes)
    w, h = fig.get_size_inches() * P.DPI
    assert cv2.imread(str(path)).shape == (round(h), round(w), 3) and _colours(path) > 20
    with pytest.raises(ValueError, match="shape"):
        P.heatmap_figure([[1.0]], ["a", "b"], ["c"])


def test_attribution_png_blends_over_the_image(tmp_path):
    rng = np.random.default_rng(2)
    images = [np.full((64, 64, 3), 128, np.uint8) for _ in range(4)]
    maps = [np.zeros((4, 4)) for _ in range(4)]
    maps[2][1, 1] = 1.0
    fig = P.attribution_figure(
        images,
        maps,
        ["NW", "NE", "SW", "SE"],
        robot=[(10, 20), None, None, None],
        ncols=2,
        cbar_label="share of |attribution| per token",
    )
    assert len(fig.axes) == 5 and fig.axes[-1].get_ylabel() == "share of |attribution| per token"
    rgb = P.figure_rgb(fig)
    assert rgb.ndim == 3 and rgb.shape[2] == 3 and rgb.dtype == np.uint8
    # a zero map leaves the image as it is (no tint); the peak is coloured
    layer = P.overlay_rgba(maps[2], P.Normalize(0, 1))
    assert layer[0, 0, 3] == 0 and layer[1, 1, 3] > 0.5
    path = P.plot_attribution(
        [rng.integers(0, 255, (32, 32, 3), dtype=np.uint8)], [rng.random((2, 2))], ["SW"], tmp_path / "attr.png"
    )
    assert cv2.imread(str(path)).shape[:2] == (round(2.8 * P.DPI), round(3.9 * P.DPI)) and _colours(path) > 20
    with pytest.raises(ValueError):
        P.attribution_figure(images, maps[:2], ["NW", "NE"])


def test_failed_save_leaves_no_temporary_file(tmp_path, monkeypatch):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    with pytest.raises(OSError):
        P.plot_learning_curve(_curve(), blocker / "curve.png")  # the folder is a file: nothing can be written
    with pytest.raises(OSError):
        P.plot_learning_curve(_curve(), tmp_path / "missing" / "curve.png")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]

    def fail(src, dst):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(os, "replace", fail)  # the temporary PNG was written, the rename fails
    with pytest.raises(PermissionError):
        P.plot_loss_curve([1.0, 0.5], tmp_path / "align_curve.png")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


def test_an_existing_png_is_replaced_whole(tmp_path):
    path = tmp_path / "curve.png"
    path.write_bytes(b"old")
    P.plot_learning_curve(_curve(), path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plotting_imports_nothing_else_from_infravla():
    import ast

    with open(P.__file__) as f:
        tree = ast.parse(f.read())
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert not [m for m in names if m.startswith("infravla") and m != "infravla.files"]  # the atomic write, a leaf


def _attribution():
    from infravla.probes.attribution import Attribution

    maps = {f"cctv/{n}": np.zeros((4, 4)) for n in ("NW", "NE", "SW", "SE")}
    maps["cctv/SW"][1, 2], maps["cctv/SW"][0, 0] = 3.0, 1.0
    shares = {"onboard": 0.5, "cctv/NW": 0.0, "cctv/NE": 0.0, "cctv/SW": 0.5, "cctv/SE": 0.0}
    return Attribution(shares, shares, 0.0, 1.0, maps, "lateral5")


def test_attribution_figure_of_a_probe(tmp_path):
    from infravla.probes.attribution import (
        attribution_figure,
        heatmap_overlay,
        plot_attribution,
        token_share_maps,
    )

    att = _attribution()
    shares = token_share_maps(att)
    assert shares["cctv/SW"][1, 2] == pytest.approx(0.375) and shares["cctv/SW"].sum() == pytest.approx(0.5)
    cctv = np.full((4, 32, 32, 3), 100, np.uint8)
    fig = attribution_figure(cctv, att, pose=(0.0, -4.0, 0.0))
    assert len(fig.axes) == 5 and "share of |attribution|" in fig.axes[-1].get_ylabel()  # 4 views + colour bar
    assert [ax.get_title() for ax in fig.axes[:4]] == ["NW (0.0 %)", "NE (0.0 %)", "SW (50.0 %)", "SE (0.0 %)"]
    assert "robot" in fig._suptitle.get_text()
    path = plot_attribution(cctv, att, tmp_path / "attr.png")
    assert cv2.imread(str(path)).shape == (round(5.7 * P.DPI), round(6.5 * P.DPI), 3) and _colours(path) > 20
    # the array overlay: an all-zero map leaves the view as it is, the peak is coloured
    img = heatmap_overlay(cctv[2], att.token_maps["cctv/SW"])
    assert (img[:8, 8:16] == 100).all() and not (img[8:16, 16:24] == 100).all()
    assert (heatmap_overlay(cctv[0], att.token_maps["cctv/NW"]) == 100).all()


def test_cctv_pixels_match_the_rendered_robot():
    """The projection that marks the robot agrees with the simulator's segmentation mask."""
    from infravla.probes.attribution import cctv_pixels
    from infravla.sim.world import Warehouse
    from infravla.tasks import generators as gen

    w = Warehouse()
    w.load(gen.spatial_testset()[0])
    w.set_robot_pose(0.0, -4.0, 0.3)
    _, seg = w.render_cctv(segmentation=True)
    px = cctv_pixels(0.0, -4.0, sim=w.config)
    for i in range(4):
        mask = seg[i] == w.robot
        assert mask.any() and px[i] is not None
        v, u = np.argwhere(mask).mean(0)
        assert abs(u - px[i][0]) < 3 and abs(v - px[i][1]) < 3, (i, (u, v), px[i])
    assert cctv_pixels(0.0, 0.0, z=20.0) == [None] * 4  # above the cameras: in none of the views


# --- infravla.train.scalars: the same curves, live, in a Rerun recording -------------------------


def _rerun(*args):
    import shutil
    import subprocess

    exe = shutil.which("rerun")
    if exe is None:
        pytest.skip("the rerun command is not on the path")
    return subprocess.run([exe, *args], capture_output=True, text=True, timeout=120, check=False)


def test_scalar_log_writes_a_recording_rerun_reads(tmp_path):
    import re

    from infravla.train.scalars import ScalarLog, entity_path

    assert [entity_path(k) for k in ("loss", "lr", "val_loss", "val_snippet_loss", "x/y")] == [
        "train/loss",
        "train/lr",
        "val/loss",
        "val/snippet_loss",
        "x/y",
    ]
    path = tmp_path / "runs" / "x" / "train.rrd"
    log = ScalarLog(path, flush_every=5)
    for rec in _curve(30, val_every=10):
        log.log(**rec, lr=1e-3)
    with pytest.raises(TypeError):
        log.log(31, loss="high")
    log.flush()
    assert path.stat().st_size > 0  # followable while the run goes on
    log.close()
    log.close()  # twice is fine
    with pytest.raises(RuntimeError, match="closed"):
        log.log(32, loss=0.1)
    r = _rerun("rrd", "verify", str(path))
    assert r.returncode == 0, r.stderr + r.stdout
    r = _rerun("rrd", "print", str(path))
    assert r.returncode == 0, r.stderr
    found = set(re.findall(r"/(?:train|val)/[a-z_]+", r.stdout))
    assert found == {"/train/loss", "/train/lr", "/val/loss", "/val/snippet_loss"}, r.stdout[-2000:]


def test_heatmap_grid_for_the_viewer_is_a_figure_with_a_colour_bar():
    from infravla.viz.recording import heatmap_grid

    cctv = np.full((4, 32, 32, 3), 100, np.uint8)
    img = heatmap_grid(cctv, _attribution(), pose=(0.0, -4.0, 0.0))
    assert img.shape == (round(5.7 * P.DPI), round(6.5 * P.DPI), 3) and img.dtype == np.uint8
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 20


def test_heatmap_grid_of_a_larger_facility_names_its_eight_cameras_in_rows_of_four():
    from infravla.floorplan import load_facility
    from infravla.probes.attribution import Attribution, attribution_figure, robot_marks
    from infravla.viz.recording import heatmap_grid

    large = load_facility("large")
    names = large.camera_names
    maps = {f"cctv/{n}": np.zeros((4, 4)) for n in names}
    maps[f"cctv/{names[5]}"][1, 2] = 3.0
    shares = {"onboard": 0.5, **{f"cctv/{n}": 0.0 for n in names}, f"cctv/{names[5]}": 0.5}
    att = Attribution(shares, shares, 0.0, 1.0, maps, "lateral5")
    cctv = np.full((len(names), 32, 32, 3), 100, np.uint8)
    fig = attribution_figure(cctv, att, facility=large)
    titles = [ax.get_title() for ax in fig.axes if ax.get_title()]
    assert [t.split()[0] for t in titles[: len(names)]] == list(names), titles
    img = heatmap_grid(cctv, att, pose=(0.0, 0.0, 0.0), facility=large)
    assert img.shape[1] > img.shape[0]  # two rows of four: wider than tall (the paper's 2 x 2 is not)
    # the robot is marked by the larger hall's cameras, not the paper's four
    marks = robot_marks((0.0, 0.0), cctv, list(range(len(names))), facility=large)
    assert len(marks) == len(names) and any(m is not None for m in marks)
    assert marks[:4] != robot_marks((0.0, 0.0), cctv, [0, 1, 2, 3])
