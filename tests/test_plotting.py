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
    assert P.plot_learning_curve(_curve(), path) == path  # what finetune.plot_curve(curve, path) takes
    assert cv2.imread(str(path)).shape == (450, 800, 3)
    assert _colours(path) > 20
    assert not [p for p in tmp_path.iterdir() if p.name != "curve.png"]  # no temporary file left
    fig = P.learning_curve_figure(_curve())
    ax = fig.axes[0]
    assert ax.get_yscale() == "log" and ax.get_xlabel() == "training step" and "loss" in ax.get_ylabel()
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert len(labels) == 4 and any("EMA" in t for t in labels)
    smooth = [ln for ln in ax.get_lines() if "EMA" in ln.get_label()][0]
    loss = [c["loss"] for c in _curve()]
    assert np.allclose(smooth.get_ydata(), P.ema(loss, P.default_span(len(loss))))


def test_learning_curve_without_validation_or_records(tmp_path):
    P.plot_learning_curve([{"step": 1, "loss": 0.0}, {"step": 2, "loss": 0.5}], tmp_path / "a.png")  # a zero loss on a log axis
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
    fig = P.heatmap_figure(values, ["+3 m", "-3 m"], ["none", "WN", "WN+ES"], annotations=notes, percent=True,
                           cbar_label="success rate")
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
    fig = P.attribution_figure(images, maps, ["NW", "NE", "SW", "SE"], robot=[(10, 20), None, None, None], ncols=2,
                               cbar_label="share of |attribution| per token")
    assert len(fig.axes) == 5 and fig.axes[-1].get_ylabel() == "share of |attribution| per token"
    rgb = P.figure_rgb(fig)
    assert rgb.ndim == 3 and rgb.shape[2] == 3 and rgb.dtype == np.uint8
    # a zero map leaves the image as it is (no tint); the peak is coloured
    layer = P.overlay_rgba(maps[2], P.Normalize(0, 1))
    assert layer[0, 0, 3] == 0 and layer[1, 1, 3] > 0.5
    path = P.plot_attribution([rng.integers(0, 255, (32, 32, 3), dtype=np.uint8)], [rng.random((2, 2))], ["SW"],
                              tmp_path / "attr.png")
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

    tree = ast.parse(open(P.__file__).read())
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert not [m for m in names if m.startswith("infravla")]
