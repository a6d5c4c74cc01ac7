"""Small PNG charts drawn with OpenCV (no plotting dependency): line panels and histograms."""

from __future__ import annotations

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
