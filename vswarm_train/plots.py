"""Charts drawn with matplotlib (line panels for results.png, histograms for labels.png, an x-y
chart for the PR curve and speed/accuracy, box plots by distance), each with ticks, grid, units
and legend; image sheets with boxes (contact sheets, train_batch0.jpg, predictions) in OpenCV,
the right tool for pictures."""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from .boxes import cxcywh_to_xyxy
from .files import atomic_write_bytes
from .media import encode_image


def _figure(panels: int = 1, columns: int = 4, panel_in: tuple[float, float] = (3.6, 2.7)):
    """A matplotlib figure of ``panels`` axes in rows of ``columns`` (unused ones hidden), on
    its own Agg canvas: no display and no pyplot state, safe in workers and tests."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rows, cols = math.ceil(panels / columns), min(columns, panels)
    fig = Figure(figsize=(panel_in[0] * cols, panel_in[1] * rows), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    for ax in axes[panels:]:
        ax.set_visible(False)
    return fig, axes[:panels]


def _save_figure(path: Path, fig):
    """Write ``fig`` as a PNG (atomically) and return it, so a caller can read what it shows."""
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    atomic_write_bytes(path, buf.getvalue())
    return fig


def line_panels(
    path: Path, x: Sequence[float], series: dict[str, Sequence[float | None]], xlabel="epoch"
):
    """One panel per series against ``x`` (None and NaN values are gaps), e.g. results.csv's
    columns, with ticks and a grid, as Ultralytics' results.png."""
    fig, axes = _figure(max(len(series), 1))
    for ax, (title, ys) in zip(axes, series.items(), strict=False):
        values = [np.nan if v is None else float(v) for v in ys]
        ax.plot(x, values, marker="o", markersize=3, linewidth=1.5)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(xlabel)
        ax.grid(True, alpha=0.3)
    return _save_figure(path, fig)


def histogram_panels(path: Path, values: dict[str, np.ndarray], bins: int = 30):
    """One histogram per named array of values in [0, 1] (box positions and sizes)."""
    fig, axes = _figure(max(len(values), 1))
    for ax, (title, v) in zip(axes, values.items(), strict=False):
        ax.hist(np.clip(np.asarray(v, float), 0, 1), bins=bins, range=(0, 1), color="tab:green")
        ax.set_title(f"{title} (n={len(v)})", fontsize=10)
        ax.set_xlabel("share of the image side")
        ax.set_ylabel("boxes")
        ax.set_xlim(0, 1)
        ax.grid(True, alpha=0.3)
    return _save_figure(path, fig)


def xy_chart(
    path: Path,
    title: str,
    axes: tuple[str, str],
    points: Sequence[tuple[float, float]],
    labels: Sequence[str] = (),
    limits: tuple[float, float, float, float] | None = None,
    marker: tuple[float, float] | None = None,
    marker_label: str = "deployment threshold",
):
    """One line through ``points`` (x, y), each optionally labelled, on axes named ``axes`` =
    (x, y) over ``limits`` = (x0, x1, y0, y1) (default: the points' range), with an optional
    circled ``marker`` point (e.g. the deployment threshold on a PR curve)."""
    fig, (ax,) = _figure(1, panel_in=(6.4, 4.8))
    if points:
        xs, ys = zip(*points, strict=True)
        ax.plot(xs, ys, marker="o" if labels else None, markersize=4, linewidth=1.8)
        for (px, py), text in zip(points, labels, strict=False):
            ax.annotate(text, (px, py), textcoords="offset points", xytext=(5, 5), fontsize=9)
    if marker is not None:
        ax.plot(
            *marker,
            "o",
            markersize=11,
            markerfacecolor="none",
            markeredgecolor="tab:red",
            markeredgewidth=2,
            label=marker_label,
        )
        ax.legend(loc="lower left")
    if limits is not None:
        ax.set_xlim(limits[0], limits[1])
        ax.set_ylim(limits[2], limits[3])
    ax.set_title(title, fontsize=10)
    ax.set_xlabel(axes[0])
    ax.set_ylabel(axes[1])
    ax.grid(True, alpha=0.3)
    return _save_figure(path, fig)


TRUE_COLOUR = (0, 220, 0)  # BGR
SHEET_TILES = 16  # images on one sheet of batch_sheet
PREDICTED_COLOUR = (40, 40, 255)  # at or above the deployment threshold
WEAK_COLOUR = (0, 160, 255)  # below it


def draw_scored_boxes(
    image: np.ndarray,
    dets: np.ndarray,
    colour: tuple[int, int, int] = PREDICTED_COLOUR,
    thickness: int = 1,
    prefix: str = "",
) -> None:
    """Draw (k, 5) [x1, y1, x2, y2 in px, score] boxes on a BGR ``image``, each with
    ``prefix`` and its score above it."""
    scale = 0.35 if thickness == 1 else 0.45
    for x1, y1, x2, y2, score in np.asarray(dets, np.float64).reshape(-1, 5).tolist():
        cv2.rectangle(image, (round(x1), round(y1)), (round(x2), round(y2)), colour, thickness)
        cv2.putText(
            image,
            f"{prefix}{score:.2f}",
            (round(x1), max(round(y1) - 4, 10)),
            cv2.FONT_HERSHEY_SIMPLEX,
            scale,
            colour,
            1,
            cv2.LINE_AA,
        )


def batch_sheet(
    path: Path,
    images: np.ndarray,
    targets: np.ndarray,
    predictions: Sequence[np.ndarray] | None = None,
    strong: float = 0.5,
    columns: int = 4,
) -> None:
    """A grid of up to ``SHEET_TILES`` images of a batch with their boxes, as a JPEG.

    ``images``: (N, 1, H, W) uint8; ``targets``: (M, 6) [image index, class, cx, cy, w, h]
    normalised to H, W (drawn green); ``predictions``: per image (k, 5) [x1, y1, x2, y2 in
    input px, score] (drawn with the score: red at or above ``strong``, orange below).
    """
    n = min(len(images), SHEET_TILES)
    h, w = images.shape[-2:]
    rows = math.ceil(n / columns)
    sheet = np.full((rows * h, min(n, columns) * w, 3), 40, np.uint8)
    for k in range(n):
        tile = cv2.cvtColor(np.ascontiguousarray(images[k, 0]), cv2.COLOR_GRAY2BGR)
        mine = targets[targets[:, 0] == k, 2:6].astype(np.float64)
        corners = cxcywh_to_xyxy(mine) * (w, h, w, h)
        for x1, y1, x2, y2 in corners.astype(int).tolist():
            cv2.rectangle(tile, (x1, y1), (x2, y2), TRUE_COLOUR, 1)
        if predictions is not None:
            for row in predictions[k]:
                colour = PREDICTED_COLOUR if row[4] >= strong else WEAK_COLOUR
                draw_scored_boxes(tile, row[None], colour)
        r, c = divmod(k, columns)
        sheet[r * h : (r + 1) * h, c * w : (c + 1) * w] = tile
    atomic_write_bytes(path, encode_image(sheet, ".jpg"))


def box_plot(
    path: Path,
    groups: Sequence[tuple[float, np.ndarray]],
    *,
    title: str,
    xlabel: str,
    ylabel: str,
    width: float,
    lines: Sequence[tuple[str, np.ndarray, np.ndarray]] = (),
):
    """Box plots of each group's values at its x position (median, quartiles, whiskers at
    1.5 IQR), with labelled reference ``lines`` (label, xs, ys), as a PNG."""
    fig, (ax,) = _figure(1, panel_in=(7.0, 4.0))
    kept = [(x, v) for x, v in groups if len(v)]
    if kept:
        ax.boxplot(
            [v for _, v in kept],
            positions=[x for x, _ in kept],
            widths=0.6 * width,
            manage_ticks=False,
            flierprops={"markersize": 3, "alpha": 0.5},
            medianprops={"color": "black"},
        )
    for label, xs, ys in lines:
        ax.plot(xs, ys, label=label, linewidth=1.5)
    ax.set_title(title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    if lines:
        ax.legend(loc="upper left")
    return _save_figure(path, fig)
