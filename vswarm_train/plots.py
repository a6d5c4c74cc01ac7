"""Charts and image sheets: line panels, histograms, an x-y chart (PR curve, speed/accuracy) and
image sheets with boxes drawn with OpenCV; box plots by distance drawn with matplotlib."""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from .formats import atomic_write_bytes, encode_image

PANEL = (320, 200)  # width, height in px
MARGIN = 30


def _panel(title: str) -> np.ndarray:
    img = np.full((PANEL[1], PANEL[0], 3), 255, np.uint8)
    cv2.putText(img, title, (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (40, 40, 40), 1, cv2.LINE_AA)
    cv2.rectangle(img, (MARGIN, MARGIN), (PANEL[0] - 10, PANEL[1] - MARGIN), (200, 200, 200), 1)
    return img


def _label(img: np.ndarray, text: str, x: int, y: int) -> None:
    cv2.putText(img, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (90, 90, 90), 1, cv2.LINE_AA)


def _grid(panels: Sequence[np.ndarray], columns: int = 4) -> np.ndarray:
    rows = math.ceil(len(panels) / columns)
    sheet = np.full((rows * PANEL[1], min(columns, len(panels)) * PANEL[0], 3), 255, np.uint8)
    for k, p in enumerate(panels):
        r, c = divmod(k, columns)
        sheet[r * PANEL[1] : (r + 1) * PANEL[1], c * PANEL[0] : (c + 1) * PANEL[0]] = p
    return sheet


def _save(path: Path, image: np.ndarray) -> None:
    atomic_write_bytes(path, encode_image(image, ".png"))


def line_panels(path: Path, x: Sequence[float], series: dict[str, Sequence[float | None]]) -> None:
    """One panel per series against ``x`` (None values are gaps), e.g. results.csv columns."""
    panels = []
    x0, x1 = (min(x), max(x)) if x else (0, 1)
    for title, ys in series.items():
        img = _panel(title)
        points = [(a, b) for a, b in zip(x, ys, strict=True) if b is not None and math.isfinite(b)]
        if points:
            lo = min(b for _, b in points)
            hi = max(b for _, b in points)
            hi = hi if hi > lo else lo + 1e-9

            def to_px(a: float, b: float, lo=lo, hi=hi) -> tuple[int, int]:
                u = MARGIN + (a - x0) / max(x1 - x0, 1e-9) * (PANEL[0] - 10 - MARGIN)
                v = PANEL[1] - MARGIN - (b - lo) / (hi - lo) * (PANEL[1] - 2 * MARGIN)
                return round(u), round(v)

            pts = np.array([to_px(a, b) for a, b in points], np.int32)
            cv2.polylines(img, [pts], False, (200, 80, 20), 2, cv2.LINE_AA)
            for p in pts:
                cv2.circle(img, tuple(int(v) for v in p), 2, (200, 80, 20), -1)
            _label(img, f"{hi:.4g}", 2, MARGIN + 4)
            _label(img, f"{lo:.4g}", 2, PANEL[1] - MARGIN)
        _label(img, f"{x0:g}", MARGIN, PANEL[1] - 10)
        _label(img, f"{x1:g}", PANEL[0] - 40, PANEL[1] - 10)
        panels.append(img)
    _save(path, _grid(panels))


def histogram_panels(path: Path, values: dict[str, np.ndarray], bins: int = 30) -> None:
    """One histogram per named array of values in [0, 1] (box positions and sizes)."""
    panels = []
    for title, v in values.items():
        img = _panel(f"{title} (n={len(v)})")
        counts, _ = np.histogram(np.clip(v, 0, 1), bins=bins, range=(0, 1))
        top = max(int(counts.max()), 1) if len(counts) else 1
        width = (PANEL[0] - 10 - MARGIN) / bins
        for k, c in enumerate(counts):
            h = c / top * (PANEL[1] - 2 * MARGIN)
            x = MARGIN + k * width
            cv2.rectangle(
                img,
                (round(x), round(PANEL[1] - MARGIN - h)),
                (round(x + width) - 1, PANEL[1] - MARGIN),
                (60, 140, 60),
                -1,
            )
        _label(img, "0", MARGIN, PANEL[1] - 10)
        _label(img, "1", PANEL[0] - 20, PANEL[1] - 10)
        panels.append(img)
    _save(path, _grid(panels))


def xy_chart(
    path: Path,
    title: str,
    axes: tuple[str, str],
    points: Sequence[tuple[float, float]],
    labels: Sequence[str] = (),
    limits: tuple[float, float, float, float] | None = None,
    marker: tuple[float, float] | None = None,
    size: tuple[int, int] = (480, 360),
) -> None:
    """One polyline through ``points`` (x, y), each optionally labelled, on axes named
    ``axes`` = (x, y) over ``limits`` = (x0, x1, y0, y1) (default: the points' range), with an
    optional highlighted ``marker`` point (e.g. the deployment threshold on a PR curve)."""
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    left, right, top, bottom = 50, 20, 30, 40
    if limits is None:
        xs = [p[0] for p in points] or [0.0, 1.0]
        ys = [p[1] for p in points] or [0.0, 1.0]
        pad_x = (max(xs) - min(xs)) * 0.1 or 1.0
        pad_y = (max(ys) - min(ys)) * 0.1 or 0.1
        limits = (min(xs) - pad_x, max(xs) + pad_x, min(ys) - pad_y, max(ys) + pad_y)
    x0, x1, y0, y1 = limits

    def to_px(x: float, y: float) -> tuple[int, int]:
        u = left + (x - x0) / max(x1 - x0, 1e-12) * (w - left - right)
        v = h - bottom - (y - y0) / max(y1 - y0, 1e-12) * (h - top - bottom)
        return round(u), round(v)

    cv2.rectangle(img, (left, top), (w - right, h - bottom), (200, 200, 200), 1)
    cv2.putText(img, title, (left, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (40, 40, 40), 1, cv2.LINE_AA)
    _label(img, axes[0], w // 2 - 30, h - 8)
    _label(img, axes[1], 4, top - 6)
    _label(img, f"{x0:.3g}", left - 10, h - bottom + 14)
    _label(img, f"{x1:.3g}", w - right - 30, h - bottom + 14)
    _label(img, f"{y0:.3g}", 4, h - bottom)
    _label(img, f"{y1:.3g}", 4, top + 8)
    if points:
        pts = np.array([to_px(x, y) for x, y in points], np.int32)
        cv2.polylines(img, [pts], False, (200, 80, 20), 2, cv2.LINE_AA)
        for k, p in enumerate(pts):
            cv2.circle(img, (int(p[0]), int(p[1])), 3, (200, 80, 20), -1)
            if k < len(labels):
                _label(img, labels[k], int(p[0]) + 5, int(p[1]) - 5)
    if marker is not None:
        cv2.circle(img, to_px(*marker), 6, (30, 30, 220), 2, cv2.LINE_AA)
    _save(path, img)


TRUE_COLOUR = (0, 220, 0)  # BGR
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
    """A grid of up to 16 images of a batch with their boxes, as a JPEG.

    ``images``: (N, 1, H, W) uint8; ``targets``: (M, 6) [image index, class, cx, cy, w, h]
    normalised to H, W (drawn green); ``predictions``: per image (k, 5) [x1, y1, x2, y2 in
    input px, score] (drawn with the score: red at or above ``strong``, orange below).
    """
    n = min(len(images), 16)
    h, w = images.shape[-2:]
    rows = math.ceil(n / columns)
    sheet = np.full((rows * h, min(n, columns) * w, 3), 40, np.uint8)
    for k in range(n):
        tile = cv2.cvtColor(np.ascontiguousarray(images[k, 0]), cv2.COLOR_GRAY2BGR)
        for _, _, cx, cy, bw, bh in targets[targets[:, 0] == k].tolist():
            top_left = (int((cx - bw / 2) * w), int((cy - bh / 2) * h))
            cv2.rectangle(
                tile, top_left, (int((cx + bw / 2) * w), int((cy + bh / 2) * h)), TRUE_COLOUR, 1
            )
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
) -> None:
    """Box plots of each group's values at its x position (median, quartiles, whiskers at
    1.5 IQR), with labelled reference ``lines`` (label, xs, ys), as a PNG.

    Drawn with matplotlib's object API on its Agg canvas: no display and no pyplot state, so
    it is safe in worker processes and tests.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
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
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    atomic_write_bytes(path, buf.getvalue())
