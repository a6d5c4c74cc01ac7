"""Box geometry, once for the whole package: the box type, conversions, overlaps and matching.

Formats, always named:

- xyxy: pixel corners ``(x1, y1, x2, y2)``, 0-based, x2/y2 exclusive edges (a box covering pixel
  columns 10..19 has x1 = 10, x2 = 20). ``BoxXYXY`` is one such box; arrays are (..., 4).
- cxcywh: centre and size ``(cx, cy, w, h)``, in pixels, grid cells or, normalised to the image
  (the YOLO txt convention), in [0, 1].

Array functions take numpy arrays or torch tensors alike and return the same kind. Pairwise
overlaps compare every box of one set with every box of another, (K, 4) x (M, 4) -> (K, M);
elementwise ones compare paired boxes, (P, 4) x (P, 4) -> (P,).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import torch

Array = TypeVar("Array", np.ndarray, torch.Tensor)
EPS = 1e-16  # keeps a division by an empty union or enclosure finite


@dataclass(frozen=True)
class BoxXYXY:
    """One axis-aligned box in pixel corners (x1, y1, x2, y2); see the module docstring."""

    x1: float
    y1: float
    x2: float
    y2: float

    @property
    def width(self) -> float:
        return self.x2 - self.x1

    @property
    def height(self) -> float:
        return self.y2 - self.y1

    @property
    def area(self) -> float:
        return max(0.0, self.width) * max(0.0, self.height)

    @property
    def center(self) -> tuple[float, float]:
        return (self.x1 + self.x2) / 2, (self.y1 + self.y2) / 2

    def to_yolo(self, image_w: int, image_h: int) -> tuple[float, float, float, float]:
        """Normalised (cx, cy, w, h), clipped to the image first."""
        c = self.clip(image_w, image_h)
        cx, cy = c.center
        return cx / image_w, cy / image_h, c.width / image_w, c.height / image_h

    @classmethod
    def from_yolo(cls, cx: float, cy: float, w: float, h: float, image_w: int, image_h: int):
        """From normalised (cx, cy, w, h) to pixel corners."""
        return cls(
            (cx - w / 2) * image_w,
            (cy - h / 2) * image_h,
            (cx + w / 2) * image_w,
            (cy + h / 2) * image_h,
        )

    @classmethod
    def from_center_size(cls, cx: float, cy: float, w: float, h: float) -> BoxXYXY:
        return cls(cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2)

    def to_coco(self) -> list[float]:
        """COCO pixel [x, y, w, h]."""
        return [self.x1, self.y1, self.width, self.height]

    def clip(self, image_w: int, image_h: int) -> BoxXYXY:
        return BoxXYXY(
            min(max(self.x1, 0.0), image_w),
            min(max(self.y1, 0.0), image_h),
            min(max(self.x2, 0.0), image_w),
            min(max(self.y2, 0.0), image_h),
        )

    def iou(self, other: BoxXYXY) -> float:
        """IoU with ``other`` (0 for two empty boxes)."""
        return float(pairwise_iou(np.array([self.as_list()]), np.array([other.as_list()]))[0, 0])

    def contains_center_of(self, other: BoxXYXY) -> bool:
        """Whether ``other``'s centre lies inside this box (edges included)."""
        cx, cy = other.center
        return self.x1 <= cx <= self.x2 and self.y1 <= cy <= self.y2

    def as_list(self) -> list[float]:
        return [self.x1, self.y1, self.x2, self.y2]


def as_array(boxes: Sequence[BoxXYXY]) -> np.ndarray:
    """(n, 4) float64 xyxy of ``BoxXYXY`` boxes."""
    return np.array([b.as_list() for b in boxes], np.float64).reshape(-1, 4)


def _cat(parts: list, like: Array) -> Array:
    return torch.cat(parts, -1) if isinstance(like, torch.Tensor) else np.concatenate(parts, -1)


def cxcywh_to_xyxy(boxes: Array) -> Array:
    """(..., 4) centre-size to corners."""
    centre, half = boxes[..., :2], boxes[..., 2:4] / 2
    return _cat([centre - half, centre + half], boxes)


def xyxy_to_cxcywh(boxes: Array) -> Array:
    """(..., 4) corners to centre-size."""
    lo, hi = boxes[..., :2], boxes[..., 2:4]
    return _cat([(lo + hi) / 2, hi - lo], boxes)


def _minimum(a: Array, b: Array) -> Array:
    return torch.minimum(a, b) if isinstance(a, torch.Tensor) else np.minimum(a, b)


def _maximum(a: Array, b: Array) -> Array:
    return torch.maximum(a, b) if isinstance(a, torch.Tensor) else np.maximum(a, b)


def pairwise_iou(boxes1: Array, boxes2: Array) -> Array:
    """IoU of every xyxy box of (K, 4) with every one of (M, 4) -> (K, M); 0 where both are
    empty."""
    # Coordinate by coordinate, without a (K, M, 2) array and its .prod(-1): NMS calls this
    # once per kept box, where that set-up was 1.5x the arithmetic (62 against 41 us for 1 x
    # 399 boxes; the same values, bit for bit).
    x1 = _maximum(boxes1[:, None, 0], boxes2[None, :, 0])
    y1 = _maximum(boxes1[:, None, 1], boxes2[None, :, 1])
    x2 = _minimum(boxes1[:, None, 2], boxes2[None, :, 2])
    y2 = _minimum(boxes1[:, None, 3], boxes2[None, :, 3])
    inter = (x2 - x1).clip(0) * (y2 - y1).clip(0)
    area1 = (boxes1[:, 2] - boxes1[:, 0]).clip(0) * (boxes1[:, 3] - boxes1[:, 1]).clip(0)
    area2 = (boxes2[:, 2] - boxes2[:, 0]).clip(0) * (boxes2[:, 3] - boxes2[:, 1]).clip(0)
    return inter / (area1[:, None] + area2[None, :] - inter + EPS)


def wh_iou(wh1: torch.Tensor, wh2: torch.Tensor) -> torch.Tensor:
    """IoU of sizes, as boxes aligned at a common centre: (A, 2) x (M, 2) -> (A, M) (the anchor
    match of target assignment)."""
    inter = torch.min(wh1[:, None], wh2[None]).prod(2)
    return inter / (wh1.prod(1)[:, None] + wh2.prod(1)[None] - inter)


def _overlap_and_enclosure(
    box1: torch.Tensor, box2: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """IoU, union, and the width and height of the smallest box enclosing both, of paired
    cxcywh boxes (P, 4) x (P, 4), each (P,). Areas come from w * h, as the loss sees them."""
    b1x1, b1x2 = box1[:, 0] - box1[:, 2] / 2, box1[:, 0] + box1[:, 2] / 2
    b1y1, b1y2 = box1[:, 1] - box1[:, 3] / 2, box1[:, 1] + box1[:, 3] / 2
    b2x1, b2x2 = box2[:, 0] - box2[:, 2] / 2, box2[:, 0] + box2[:, 2] / 2
    b2y1, b2y2 = box2[:, 1] - box2[:, 3] / 2, box2[:, 1] + box2[:, 3] / 2
    inter = (torch.min(b1x2, b2x2) - torch.max(b1x1, b2x1)).clamp(0) * (
        torch.min(b1y2, b2y2) - torch.max(b1y1, b2y1)
    ).clamp(0)
    union = box1[:, 2] * box1[:, 3] + box2[:, 2] * box2[:, 3] - inter + EPS
    cw = torch.max(b1x2, b2x2) - torch.min(b1x1, b2x1)
    ch = torch.max(b1y2, b2y2) - torch.min(b1y1, b2y1)
    return inter / union, union, cw, ch


def giou(box1: torch.Tensor, box2: torch.Tensor) -> torch.Tensor:
    """Generalised IoU of paired cxcywh boxes (P, 4) x (P, 4) -> (P,).

    GIoU = IoU - (C - U) / C, with C the area of the smallest box enclosing both.
    """
    iou, union, cw, ch = _overlap_and_enclosure(box1, box2)
    c_area = cw * ch + EPS
    return iou - (c_area - union) / c_area


def ciou(box1: torch.Tensor, box2: torch.Tensor) -> torch.Tensor:
    """Complete IoU (Zheng et al., AAAI 2020) of paired cxcywh boxes (P, 4) x (P, 4) -> (P,).

    CIoU = IoU - d^2 / c^2 - alpha v: d the distance between the centres, c the diagonal of the
    smallest box enclosing both, v = 4 / pi^2 (atan(w2 / h2) - atan(w1 / h1))^2 the aspect
    mismatch, alpha = v / (1 - IoU + v) held constant in the gradient (as the paper). Unlike
    GIoU, whose penalty vanishes once one box holds the other, the centre term keeps pulling
    an overlapping box's centre onto the truth's.
    """
    iou, _, cw, ch = _overlap_and_enclosure(box1, box2)
    d2 = ((box1[:, :2] - box2[:, :2]) ** 2).sum(1)
    c2 = cw**2 + ch**2 + EPS
    aspect1 = torch.atan(box1[:, 2] / (box1[:, 3] + EPS))
    aspect2 = torch.atan(box2[:, 2] / (box2[:, 3] + EPS))
    v = (4 / math.pi**2) * (aspect2 - aspect1) ** 2
    with torch.no_grad():
        alpha = v / (1 - iou + v + EPS)
    return iou - d2 / c2 - alpha * v


def centre_inside(inner: np.ndarray, outer: np.ndarray) -> np.ndarray:
    """Pairwise: whether the centre of each xyxy box of (K, 4) lies inside each of (M, 4),
    edges included -> (K, M) bool."""
    centre = (inner[:, None, :2] + inner[:, None, 2:4]) / 2
    return ((centre >= outer[None, :, :2]) & (centre <= outer[None, :, 2:4])).all(-1)


def greedy_match(ious: np.ndarray, threshold: float) -> np.ndarray:
    """One-to-one matching of rows (detections, best score first) to columns (true boxes): each
    row in turn takes the unused column of highest IoU if that reaches ``threshold``. Returns
    (K,) int64, the column each row took, -1 for none."""
    taken = np.full(ious.shape[0], -1, np.int64)
    free = np.ones(ious.shape[1], bool)
    for k in range(ious.shape[0]):
        candidates = np.where(free, ious[k], -1.0)
        j = int(np.argmax(candidates)) if len(candidates) else -1
        if j >= 0 and candidates[j] >= threshold:
            taken[k], free[j] = j, False
    return taken
