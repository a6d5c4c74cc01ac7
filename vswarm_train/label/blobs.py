"""Blobs of a foreground mask and the choice of the drone's among them.

The method of reference §1 (paper §II-A-1): dilate the foreground so that arms and rotors join
into one blob, keep the largest, reject it unless its area lies in the limits. The box is the
extent of the *undilated* foreground inside the blob (the dilation only groups fragments).
Precision first: blobs scattered into specks or standing upright like a walker drop out before
the largest is taken; a frame is skipped when a second blob is comparable and the track cannot
settle which is the drone, or when the box touches the image border.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from ..boxes import BoxXYXY
from .config import LabelConfig, Skip


@dataclass(frozen=True)
class Blob:
    """One dilated foreground blob: its dilated area (px) and the undilated pixels' extent."""

    dilated_area: float
    foreground_px: int
    box: BoxXYXY  # pixel xyxy of the undilated foreground inside the blob
    dilated_box: BoxXYXY  # pixel xyxy of the dilated blob


def find_blobs(
    foreground: np.ndarray,
    dilate_iterations: int,
    extent: np.ndarray | None = None,
    offset: tuple[int, int] = (0, 0),
) -> list[Blob]:
    """Blobs of a binary foreground mask (uint8 0/255), largest dilated area first.

    Blobs are formed from ``foreground`` alone; each blob's box is the extent of the ``extent``
    pixels inside it (default: ``foreground``). Passing foreground-or-shadow as ``extent`` keeps
    a dark drone's translucent rotor discs, which KNN calls shadow, in the box without letting
    shadows form blobs of their own. ``offset`` is the (x, y) of the masks' top-left pixel in the
    frame, for masks cropped from it; boxes come back in frame pixels.
    """
    points = cv2.findNonZero(foreground)
    if points is None:
        return []
    # Work inside the bounding rectangle of the foreground, padded by the dilation: the same
    # result as on the whole frame, at a fraction of the cost when the foreground is sparse.
    x, y, w, h = cv2.boundingRect(points)
    pad = dilate_iterations + 1
    fh, fw = foreground.shape
    x0, y0 = max(0, x - pad), max(0, y - pad)
    x1, y1 = min(fw, x + w + pad), min(fh, y + h + pad)
    fg = foreground[y0:y1, x0:x1]
    ext = fg if extent is None else extent[y0:y1, x0:x1]
    # Pad with zeros so that dilation near the crop's edge matches the full frame.
    fg = cv2.copyMakeBorder(fg, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
    ext = cv2.copyMakeBorder(ext, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
    x0, y0 = x0 - pad + offset[0], y0 - pad + offset[1]
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    dilated = cv2.dilate(fg, kernel, iterations=dilate_iterations)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(dilated, connectivity=8)
    x_min, y_min, x_max, y_max = label_extents(labels, ext > 0, n)
    count = np.bincount(labels[fg > 0], minlength=n)
    blobs = []
    for k in range(1, n):
        if count[k] == 0:
            continue
        bx, by, bw, bh, area = stats[k]
        blobs.append(
            Blob(
                dilated_area=float(area),
                foreground_px=int(count[k]),
                box=BoxXYXY(
                    float(x_min[k] + x0),
                    float(y_min[k] + y0),
                    float(x_max[k] + 1 + x0),
                    float(y_max[k] + 1 + y0),
                ),
                dilated_box=BoxXYXY(
                    float(bx + x0), float(by + y0), float(bx + bw + x0), float(by + bh + y0)
                ),
            )
        )
    blobs.sort(key=lambda b: b.dilated_area, reverse=True)
    return blobs


def label_extents(labels: np.ndarray, pixels: np.ndarray, n: int) -> tuple[np.ndarray, ...]:
    """Per label 0..n-1 of ``labels``, (x_min, y_min, x_max, y_max) of its ``pixels`` (a bool
    mask of the same shape; inclusive, in the array's pixels); +-inf for a label with none."""
    ys, xs = np.nonzero(pixels)
    owner = labels[ys, xs]
    x_min, y_min = np.full(n, np.inf), np.full(n, np.inf)
    x_max, y_max = np.full(n, -np.inf), np.full(n, -np.inf)
    np.minimum.at(x_min, owner, xs)
    np.minimum.at(y_min, owner, ys)
    np.maximum.at(x_max, owner, xs)
    np.maximum.at(y_max, owner, ys)
    return x_min, y_min, x_max, y_max


def continuity(box: BoxXYXY, previous: BoxXYXY, cfg: LabelConfig) -> str:
    """ "" if ``box`` can follow ``previous`` one frame later, else jump or size_change."""
    (cx, cy), (px, py) = box.center, previous.center
    diagonal = math.hypot(previous.width, previous.height)
    if math.hypot(cx - px, cy - py) > cfg.max_jump * diagonal + 10:
        return Skip.JUMP
    if not similar_size(box, previous, cfg.max_size_change, cfg.size_slack_px):
        return Skip.SIZE_CHANGE
    return ""


def similar_size(box: BoxXYXY, other: BoxXYXY, ratio: float, slack: float) -> bool:
    """Whether width and height each, ``slack`` px added to both sides, are within ``ratio``
    of ``other``'s (either way)."""
    for now, before in ((box.width, other.width), (box.height, other.height)):
        if not 1 / ratio <= (now + slack) / (before + slack) <= ratio:
            return False
    return True


def shape_reason(blob: Blob, cfg: LabelConfig) -> str:
    """ "" if ``blob`` is shaped like a drone, else scattered (specks joined by the dilation) or
    upright (taller than wide, like a walker)."""
    b = blob.box
    if blob.foreground_px < cfg.min_fill * max(1.0, b.area):
        return Skip.SCATTERED
    if is_upright(b, cfg):
        return Skip.UPRIGHT
    return ""


def is_upright(box: BoxXYXY, cfg: LabelConfig) -> bool:
    """Whether ``box`` is over ``max_height_ratio`` times as tall as wide, like a walker."""
    return box.height > cfg.max_height_ratio * max(1.0, box.width)


def candidates(blobs: Sequence[Blob], cfg: LabelConfig) -> tuple[list[Blob], str]:
    """The blobs that could be a drone, largest first, and why the largest blob is not one.

    Noise (fewer than ``min_foreground_px`` pixels) and blobs not shaped like a drone drop out
    before the largest is taken, so a walker beside the drone neither wins nor makes the frame
    ambiguous. The reason is "" when the largest blob is a candidate.
    """
    blobs = [b for b in blobs if b.foreground_px >= cfg.min_foreground_px]
    if not blobs:
        return [], Skip.NO_BLOB
    kept = [b for b in blobs if not shape_reason(b, cfg)]
    return kept, shape_reason(blobs[0], cfg)


def choose_blob(
    blobs: Sequence[Blob],
    image_w: int,
    image_h: int,
    cfg: LabelConfig,
    previous: BoxXYXY | None,
) -> tuple[Blob | None, str]:
    """The largest plausible blob, or None and the reason the frame is skipped.

    ``previous`` is the previous frame's best raw box if it is recent: it settles a tie between
    two comparable blobs when exactly one of them could follow it (a drone and a walker in the
    distance, say). The jump and size checks against it (``continuity``) come after, once a box
    cut by clutter has been grown back.
    """
    blobs, shape = candidates(blobs, cfg)
    if not blobs:
        return None, shape
    frame_area = image_w * image_h
    best = blobs[0]
    if (
        best.dilated_area < cfg.min_area * frame_area
        or max(best.box.width, best.box.height) < cfg.min_box_px
    ):
        return None, Skip.TOO_SMALL
    if best.dilated_area > cfg.max_area * frame_area:
        return None, Skip.TOO_LARGE
    if len(blobs) > 1:
        # Comparable in dilated area *and* in foreground pixels: dilation inflates a speck of
        # noise to a blob of 2 * iterations^2 px, so dilated areas alone call specks rivals.
        second, r = blobs[1], cfg.ambiguity_ratio
        if (
            second.dilated_area >= r * best.dilated_area
            and second.foreground_px >= r * best.foreground_px
        ):
            followers = (
                []
                if previous is None
                else [blob for blob in (best, second) if not continuity(blob.box, previous, cfg)]
            )
            if len(followers) != 1:
                return None, Skip.AMBIGUOUS
            best = followers[0]
    b = best.box
    m = cfg.border_margin
    if b.x1 < m or b.y1 < m or b.x2 > image_w - m or b.y2 > image_h - m:
        return None, Skip.BORDER
    return best, ""


def touches(box: BoxXYXY, origin: tuple[int, int], pixels: np.ndarray, margin: int = 3) -> bool:
    """Whether any of the bool crop ``pixels`` (top-left at ``origin``) lies within ``margin``
    px of ``box`` (pixel xyxy)."""
    ox, oy = origin
    ch, cw = pixels.shape
    x0, y0 = max(0, math.floor(box.x1) - margin - ox), max(0, math.floor(box.y1) - margin - oy)
    x1, y1 = min(cw, math.ceil(box.x2) + margin - ox), min(ch, math.ceil(box.y2) + margin - oy)
    return x0 < x1 and y0 < y1 and bool(pixels[y0:y1, x0:x1].any())


def widen_to_contrast(
    box: BoxXYXY, origin: tuple[int, int], contrast: np.ndarray, reach: int
) -> BoxXYXY:
    """Grow ``box`` over the ``contrast`` pixels connected to it, at most ``reach`` px out.

    Hysteresis: KNN's strict foreground finds the drone, a lower threshold its faint rotors and
    blurred edges. ``contrast`` is a bool crop whose top-left pixel is ``origin``; pixel xyxy.
    """
    ox, oy = origin
    ch, cw = contrast.shape
    bx0, by0 = math.floor(box.x1) - ox, math.floor(box.y1) - oy  # the box in crop pixels
    bx1, by1 = math.ceil(box.x2) - ox, math.ceil(box.y2) - oy
    x0, y0 = max(0, bx0 - reach), max(0, by0 - reach)
    x1, y1 = min(cw, bx1 + reach), min(ch, by1 + reach)
    if x0 >= x1 or y0 >= y1:
        return box
    region = contrast[y0:y1, x0:x1].astype(np.uint8)
    sx0, sy0, sx1, sy1 = bx0 - x0, by0 - y0, bx1 - x0, by1 - y0
    region[max(0, sy0) : sy1, max(0, sx0) : sx1] = 1
    _, labels = cv2.connectedComponents(region, connectivity=8)
    keep = np.unique(labels[max(0, sy0) : sy1, max(0, sx0) : sx1])
    ys, xs = np.nonzero(np.isin(labels, keep[keep > 0]))
    return BoxXYXY(
        float(xs.min() + x0 + ox),
        float(ys.min() + y0 + oy),
        float(xs.max() + 1 + x0 + ox),
        float(ys.max() + 1 + y0 + oy),
    )
