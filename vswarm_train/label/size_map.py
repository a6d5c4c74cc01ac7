"""A linear size map from the labeller's raw boxes to the boxes a user draws, and its fit.

Background subtraction finds a drone's moving pixels, which a hand box, drawn around the whole
airframe, exceeds by a few pixels; ``vswarm label calibrate`` fits the map on a few hand-drawn
frames and ``vswarm label run --size-map`` applies it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..boxes import BoxXYXY
from ..formats import FormatError, read_yaml, write_yaml


@dataclass(frozen=True)
class SizeMap:
    """``w = w_scale * raw_w + w_offset`` (px), likewise for height; the centre is kept."""

    w_scale: float = 1.0
    w_offset: float = 0.0
    h_scale: float = 1.0
    h_offset: float = 0.0

    def apply(self, box: BoxXYXY) -> BoxXYXY:
        cx, cy = box.center
        w = max(1.0, self.w_scale * box.width + self.w_offset)
        h = max(1.0, self.h_scale * box.height + self.h_offset)
        return BoxXYXY.from_center_size(cx, cy, w, h)

    def as_yaml(self) -> dict[str, float]:
        """The ``size_map`` mapping of the files ``load`` reads."""
        return {
            "w_scale": self.w_scale,
            "w_offset_px": self.w_offset,
            "h_scale": self.h_scale,
            "h_offset_px": self.h_offset,
        }

    def save(self, path, pairs: int | None = None, iou_before=None, iou_after=None) -> None:
        doc = {
            "size_map": self.as_yaml(),
            "formula": "width = w_scale * raw_width + w_offset_px (same for height); centre kept",
        }
        if pairs is not None:
            doc["fit"] = {
                "pairs": pairs,
                "mean_iou_before": iou_before,
                "mean_iou_after": iou_after,
            }
        write_yaml(path, doc)

    @classmethod
    def load(cls, path) -> SizeMap:
        doc = read_yaml(path)
        try:
            m = doc["size_map"]
            return cls(
                float(m["w_scale"]),
                float(m["w_offset_px"]),
                float(m["h_scale"]),
                float(m["h_offset_px"]),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise FormatError(f"{path}: not a size map ({e!r})") from e


def fit_size_map(raw: Sequence[BoxXYXY], reference: Sequence[BoxXYXY]) -> SizeMap:
    """Least-squares fit of reference width/height as a * raw + b, over paired boxes.

    Per axis, the slope is fitted only where the line predicts each pair left out better than
    the offset alone (a = 1) does: over raw sizes within a pixel or two of each other, a line is
    set by the noise of the hand boxes (``docs/labeller.md``).
    """
    if len(raw) != len(reference) or len(raw) < 2:
        raise ValueError(f"need at least 2 paired boxes to fit a size map, got {len(raw)}")
    rw = np.array([b.width for b in raw])
    rh = np.array([b.height for b in raw])
    fw = np.array([b.width for b in reference])
    fh = np.array([b.height for b in reference])

    def line(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
        n, offset = len(x), y - x
        offset_only = 1.0, float(offset.mean())
        if n < 3 or np.ptp(x) < 1e-9:  # no slope can be fitted, or checked on a pair left out
            return offset_only
        a, b = np.polyfit(x, y, 1)
        # Leave-one-out residuals in closed form: a line's residual over (1 - leverage), the
        # offset's deviation from the mean times n / (n - 1). A pair of leverage 1 sets the
        # slope alone: left out, no slope is left, so the line cannot be checked.
        leverage = 1 / n + (x - x.mean()) ** 2 / np.sum((x - x.mean()) ** 2)
        if np.any(leverage > 1 - 1e-9):
            return offset_only
        line_error = np.mean(((y - (a * x + b)) / (1 - leverage)) ** 2)
        offset_error = np.mean(((offset - offset.mean()) * n / (n - 1)) ** 2)
        return (float(a), float(b)) if line_error < offset_error else offset_only

    return SizeMap(*line(rw, fw), *line(rh, fh))
