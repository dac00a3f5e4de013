"""Figures for people: learning curves, the failures grid and attribution heat maps, drawn with matplotlib.

A leaf utility like :mod:`infravla.errors`: it imports nothing else from infravla, so the training,
evaluation and probe layers can all use it. It never touches pyplot (no global backend, no figure
registry, no display): each figure is a :class:`matplotlib.figure.Figure` on its own Agg canvas.

Every ``*_figure`` function returns the figure (the tests count its axes: a heat map has a colour bar);
every ``plot_*`` function draws it and saves it as a PNG with :func:`save_figure`, atomically (a temporary
file in the same folder, then ``os.replace``), and returns the path. A figure is ``width x height``
inches at ``DPI`` dots per inch, so its PNG is exactly ``(width * DPI) x (height * DPI)`` pixels.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from infravla.files import atomic_path

DPI = 100
CURVE_SIZE = (8.0, 4.5)  # inches: 800 x 450 px
LOSS_FLOOR = 1e-6  # log-scale axes: a loss of 0 is drawn at this value
# what finetune's curve records hold (besides "step") and how they are drawn
LEARNING_SERIES = (
    ("val_loss", "validation loss", "tab:red", "o"),
    ("val_snippet_loss", "validation loss, recovery snippets", "tab:green", "s"),
)


# --- smoothing -----------------------------------------------------------------------------------


def default_span(n: int) -> int:
    """The EMA span used for a series of ``n`` points: about 2 % of it, at least 5 points."""
    return max(5, round(n / 50))


def ema(values: Sequence[float], span: int) -> np.ndarray:
    """Exponential moving average with ``alpha = 2 / (span + 1)``, started at the first value:
    ``s[0] = x[0]``, ``s[t] = alpha * x[t] + (1 - alpha) * s[t - 1]`` (span 1 returns the series)."""
    if span < 1:
        raise ValueError(f"span must be at least 1, not {span}")
    x = np.asarray(values, dtype=float)
    out = np.empty_like(x)
    a = 2.0 / (span + 1.0)
    s = x[0] if len(x) else 0.0
    for i, v in enumerate(x):
        s = a * v + (1.0 - a) * s
        out[i] = s
    return out


# --- saving --------------------------------------------------------------------------------------


def save_figure(fig: Figure, path: str | Path, dpi: int = DPI) -> Path:
    """Save ``fig`` as a PNG at ``path`` atomically: a reader sees the old file or the new one, never
    half of one, and a failed save leaves no temporary file behind (the error is raised)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        FigureCanvasAgg(fig)  # the figure's own Agg canvas (figures made here already have one)
        fig.savefig(tmp, format="png", dpi=dpi)
    return path


def figure_rgb(fig: Figure) -> np.ndarray:
    """The figure rendered to an (H, W, 3) uint8 RGB array (for a viewer that takes images, not files)."""
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def _figure(size: tuple[float, float]) -> Figure:
    fig = Figure(figsize=size, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


# --- learning curves -----------------------------------------------------------------------------


def _positive(v) -> float:
    return max(float(v), LOSS_FLOOR)


def learning_curve_figure(
    curve: Sequence[Mapping], title: str = "fine-tuning learning curve", span: int | None = None
) -> Figure:
    """Fine-tuning's curve (``infravla.train.finetune``: one record per step with ``step`` and ``loss``,
    the validation records adding ``val_loss`` and ``val_snippet_loss``): the raw train loss faint, its
    EMA over it, the validation losses with markers, on a log scale."""
    fig = _figure(CURVE_SIZE)
    ax = fig.add_subplot()
    train = [(c["step"], _positive(c["loss"])) for c in curve if "step" in c and "loss" in c]
    drawn = False
    if train:
        steps, loss = np.array(train).T
        span = span or default_span(len(loss))
        ax.plot(steps, loss, color="tab:blue", alpha=0.25, lw=0.8, label="train loss (per step)")
        ax.plot(steps, ema(loss, span), color="tab:blue", lw=2.0, label=f"train loss, EMA (span {span} steps)")
        drawn = True
    for key, label, colour, marker in LEARNING_SERIES:
        pts = [(c["step"], _positive(c[key])) for c in curve if "step" in c and key in c]
        if pts:
            s, v = np.array(pts).T
            ax.plot(s, v, color=colour, marker=marker, ms=5, lw=1.5, label=label)
            drawn = True
    _finish_curve(ax, drawn, title, "training step", "waypoint loss (squared error, m²)")
    if train:
        ax.set_title(
            f"{title}: train loss {train[0][1]:.4g} → {ema(loss, span)[-1]:.4g} (EMA) "
            f"over steps {int(train[0][0])}–{int(train[-1][0])}",
            fontsize=11,
        )
    return fig


def plot_learning_curve(curve: Sequence[Mapping], path: str | Path, title: str = "fine-tuning learning curve") -> Path:
    """:func:`learning_curve_figure` saved as a PNG (800 x 450 px) at ``path``; ``curve`` is the list of
    records ``infravla train`` keeps (step, loss, val_loss, val_snippet_loss). Returns the path."""
    return save_figure(learning_curve_figure(curve, title), path)


def loss_curve_figure(
    losses: Sequence[float],
    title: str = "stage 0: vision-language alignment",
    ylabel: str = "alignment loss (SigLIP, summed over view sets)",
    span: int | None = None,
) -> Figure:
    """A loss per step (step 1, 2, ...): raw faint, its EMA over it, on a log scale."""
    fig = _figure(CURVE_SIZE)
    ax = fig.add_subplot()
    loss = np.array([_positive(v) for v in losses])
    if len(loss):
        steps = np.arange(1, len(loss) + 1)
        span = span or default_span(len(loss))
        smooth = ema(loss, span)
        ax.plot(steps, loss, color="tab:purple", alpha=0.25, lw=0.8, label="loss (per step)")
        ax.plot(steps, smooth, color="tab:purple", lw=2.0, label=f"loss, EMA (span {span} steps)")
        title = f"{title}: {loss[0]:.4g} → {smooth[-1]:.4g} (EMA) over {len(loss)} steps"
    _finish_curve(ax, len(loss) > 0, title, "training step", ylabel)
    return fig


def plot_loss_curve(
    losses: Sequence[float],
    path: str | Path,
    title: str = "stage 0: vision-language alignment",
    ylabel: str = "alignment loss (SigLIP, summed over view sets)",
) -> Path:
    """:func:`loss_curve_figure` saved as a PNG (800 x 450 px) at ``path``. Returns the path."""
    return save_figure(loss_curve_figure(losses, title, ylabel), path)


def _finish_curve(ax, drawn: bool, title: str, xlabel: str, ylabel: str) -> None:
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=11)
    if drawn:
        ax.set_yscale("log")
        ax.grid(True, which="major", alpha=0.5)
        ax.grid(True, which="minor", alpha=0.15)
        ax.legend(loc="upper right", fontsize=9, framealpha=0.9)
    else:
        ax.text(0.5, 0.5, "no loss records yet", ha="center", va="center", transform=ax.transAxes, color="0.4")


# --- heat maps -----------------------------------------------------------------------------------


def heatmap_figure(
    values,
    row_labels: Sequence[str],
    col_labels: Sequence[str],
    annotations: Sequence[Sequence[str]] | None = None,
    title: str = "",
    xlabel: str = "",
    ylabel: str = "",
    cbar_label: str = "",
    vmin: float = 0.0,
    vmax: float = 1.0,
    cmap: str = "RdYlGn",
    percent: bool = False,
) -> Figure:
    """A grid of values (rows x columns; NaN: an empty cell, drawn grey) with a colour bar and each cell
    annotated (``annotations[i][j]``, under the value). ``percent`` shows the values and the colour bar
    as percentages (the values stay fractions)."""
    v = np.ma.masked_invalid(np.asarray(values, dtype=float))
    if v.ndim != 2 or v.shape != (len(row_labels), len(col_labels)):
        raise ValueError(f"values of shape {v.shape} for {len(row_labels)} rows and {len(col_labels)} columns")
    rows, cols = v.shape
    fig = _figure((max(4.5, 1.6 * cols + 2.8), max(3.0, 0.95 * rows + 1.6)))
    ax = fig.add_subplot()
    cm = _cmap(cmap).with_extremes(bad="0.88")
    im = ax.imshow(v, cmap=cm, vmin=vmin, vmax=vmax, aspect="auto")
    ax.set_xticks(range(cols), labels=list(col_labels))
    ax.set_yticks(range(rows), labels=list(row_labels))
    ax.set_xticks(np.arange(cols + 1) - 0.5, minor=True)
    ax.set_yticks(np.arange(rows + 1) - 0.5, minor=True)
    ax.grid(which="minor", color="white", lw=2)
    ax.tick_params(which="minor", length=0)
    for s in ax.spines.values():
        s.set_visible(False)
    norm = Normalize(vmin, vmax)
    for i in range(rows):
        for j in range(cols):
            note = annotations[i][j] if annotations is not None else ""
            if v.mask is not np.ma.nomask and v.mask[i, j]:
                ax.text(j, i, note or "no rollouts", ha="center", va="center", fontsize=8, color="0.35")
                continue
            val = float(v[i, j])
            text = f"{100 * val:.0f} %" if percent else f"{val:.3g}"
            r, g, b, _ = cm(norm(val))
            ink = "black" if 0.299 * r + 0.587 * g + 0.114 * b > 0.5 else "white"
            ax.text(j, i, text + (f"\n{note}" if note else ""), ha="center", va="center", fontsize=9, color=ink)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=11)
    cb = fig.colorbar(im, ax=ax, shrink=0.9)
    if percent:
        cb.ax.yaxis.set_major_formatter(lambda x, _: f"{100 * x:.0f} %")
    cb.set_label(cbar_label)
    return fig


def plot_heatmap(values, row_labels: Sequence[str], col_labels: Sequence[str], path: str | Path, **kwargs) -> Path:
    """:func:`heatmap_figure` (same keyword arguments) saved as a PNG at ``path``. Returns the path."""
    return save_figure(heatmap_figure(values, row_labels, col_labels, **kwargs), path)


def _cmap(name: str):
    from matplotlib import colormaps

    return colormaps[name].copy()


def overlay_rgba(token_map: np.ndarray, norm: Normalize, cmap: str = "inferno", alpha: float = 0.6) -> np.ndarray:
    """An (h, w, 4) RGBA layer for a token map: the colour map's colour, opacity rising with the value up
    to ``alpha``, so the image stays readable where the map is low (not a tint over all of it)."""
    m = np.clip(norm(np.asarray(token_map, dtype=float)), 0.0, 1.0)
    rgba = _cmap(cmap)(m)
    rgba[..., 3] = alpha * np.sqrt(m)  # low values fade out; the mid range still shows
    return rgba


def attribution_figure(
    images: Sequence[np.ndarray],
    maps: Sequence[np.ndarray | None],
    names: Sequence[str],
    robot: Sequence[tuple[float, float] | None] | None = None,
    vmax: float | None = None,
    ncols: int | None = None,
    title: str = "",
    cbar_label: str = "attribution",
    notes: Sequence[str] | None = None,
    cmap: str = "inferno",
    alpha: float = 0.6,
    tile_inches: float = 2.6,
) -> Figure:
    """Camera images (H, W, 3 uint8 RGB) with their token maps (up-sampled nearest, one colour scale for
    all, alpha-blended over the image), one tile per camera, and one colour bar. ``robot[i]`` marks the
    robot's pixel (u, v) in image i where it is known (None: not known or not in view); ``notes[i]`` is
    added to tile i's title."""
    n = len(images)
    if not (len(maps) == len(names) == n):
        raise ValueError(f"{n} images, {len(maps)} maps and {len(names)} names")
    if n == 0:
        raise ValueError("no images to draw")
    ncols = ncols or min(n, 4)
    nrows = math.ceil(n / ncols)
    top = vmax if vmax else max((float(np.max(m)) for m in maps if m is not None), default=1.0)
    norm = Normalize(0.0, top if top > 0 else 1.0)
    fig = _figure((tile_inches * ncols + 1.3, tile_inches * nrows + (0.5 if title else 0.2)))
    axes = fig.subplots(nrows, ncols, squeeze=False)
    for k, ax in enumerate(axes.flat):
        if k >= n:
            ax.set_axis_off()
            continue
        img = images[k]
        h, w = img.shape[:2]
        ax.imshow(img, extent=(0, w, h, 0), interpolation="nearest")
        if maps[k] is not None:
            ax.imshow(overlay_rgba(maps[k], norm, cmap, alpha), extent=(0, w, h, 0), interpolation="nearest")
        if robot is not None and robot[k] is not None:
            u, v = robot[k]
            ax.plot([u], [v], marker="o", ms=9, mfc="none", mec="cyan", mew=2)
            ax.plot([u], [v], marker="+", ms=9, color="cyan", mew=1.5)
        ax.set_xlim(0, w)
        ax.set_ylim(h, 0)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(names[k] + (f" ({notes[k]})" if notes is not None and notes[k] else ""), fontsize=9)
    from matplotlib.cm import ScalarMappable

    cb = fig.colorbar(ScalarMappable(norm=norm, cmap=_cmap(cmap)), ax=axes.ravel().tolist(), shrink=0.9)
    cb.set_label(cbar_label)
    if robot is not None and any(r is not None for r in robot):
        title = f"{title} (cyan ⊕: the robot)" if title else "cyan ⊕: the robot"
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def plot_attribution(
    images: Sequence[np.ndarray], maps: Sequence[np.ndarray | None], names: Sequence[str], path: str | Path, **kwargs
) -> Path:
    """:func:`attribution_figure` (same keyword arguments) saved as a PNG at ``path``. Returns the path."""
    return save_figure(attribution_figure(images, maps, names, **kwargs), path)
