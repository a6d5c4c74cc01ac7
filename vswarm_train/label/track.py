"""The drone's track from frame to frame: walkers kept apart, the drone followed into clutter,
and the three-frame rule a label must pass.

A frame's best blob, labelled or not, is what the next frame must follow (``blobs.continuity``)
and what confirms the frame before; jump and size checks compare with it, accepted or not, so a
wrong first label cannot lock the track onto clutter.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from ..boxes import BoxXYXY
from .blobs import (
    Blob,
    choose_blob,
    continuity,
    find_blobs,
    is_upright,
    label_extents,
    similar_size,
    touches,
)
from .config import LabelConfig

# A drone wholly inside clutter cells is looked for this share of its last box's diagonal (+2 px)
# around that box, and must keep the size it had in the open within this ratio (+ size slack).
FOLLOW_REACH = 0.25
FOLLOW_SIZE_RATIO = 1.5
# A walker's box moves at most this share of its diagonal (+2 px) from one frame to the next.
WALKER_REACH = 0.25


@dataclass(frozen=True)
class Track:
    """What the next frame is judged against: the track so far, as values."""

    previous_box: BoxXYXY | None = None  # the last frame's best blob's box, labelled or not
    previous_index: int = -(10**9)  # the frame it was found in
    open_box: BoxXYXY | None = None  # the last best blob's box clear of clutter
    walkers: tuple[BoxXYXY, ...] = ()  # the last frame's upright blobs and parts
    length: int = 0  # frames of the track up to the last frame, each following the one before


def walker_parts(
    crop: np.ndarray, origin: tuple[int, int], walkers: Sequence[BoxXYXY], cfg: LabelConfig
) -> tuple[np.ndarray, list[BoxXYXY]]:
    """The pixels of mask ``crop`` (top-left at ``origin``) that continue a walker of the
    previous frame (a bool crop), and each such part's box (pixel xyxy).

    A part is the crop's non-zero pixels joined across gaps of a pixel or two. It continues a
    walker when it is upright (``is_upright``) and overlaps one of ``walkers`` (last
    frame's upright blobs and parts) padded by WALKER_REACH of its diagonal. Such pixels leave
    the mask before the dilation, which would otherwise join a walker passing within its reach
    to the drone into one blob, no longer upright, whose box takes in both.
    """
    (ox, oy), none = origin, np.zeros(crop.shape, bool)
    if not walkers or not crop.size:
        return none, []
    joined = cv2.dilate((crop > 0).astype(np.uint8), np.ones((3, 3), np.uint8))
    n, labels = cv2.connectedComponents(joined, connectivity=8)
    # parts keep only their own pixels: the join fills no gap
    x_min, y_min, x_max, y_max = label_extents(labels, crop > 0, n)
    drop, boxes = np.zeros(n, bool), []
    fg_count = np.bincount(labels[crop == 255], minlength=n)
    for k in range(1, n):
        if fg_count[k] < cfg.min_foreground_px:
            continue
        box = BoxXYXY(
            float(x_min[k] + ox),
            float(y_min[k] + oy),
            float(x_max[k] + 1 + ox),
            float(y_max[k] + 1 + oy),
        )
        if not is_upright(box, cfg):
            continue
        for walker in walkers:
            pad = WALKER_REACH * math.hypot(walker.width, walker.height) + 2
            if (
                box.x1 < walker.x2 + pad
                and walker.x1 - pad < box.x2
                and box.y1 < walker.y2 + pad
                and walker.y1 - pad < box.y2
            ):
                drop[k] = True
                boxes.append(box)
                break
    return drop[labels] & (crop > 0), boxes


def follow_into_clutter(
    mask: np.ndarray,
    uncleared: np.ndarray,
    cleared: np.ndarray,
    origin: tuple[int, int],
    shape: tuple[int, int],
    share: np.ndarray,
    previous: BoxXYXY,
    open_box: BoxXYXY | None,
    cfg: LabelConfig,
) -> Blob | None:
    """The drone's blob from cleared pixels next to the previous frame's box, or None.

    A drone wholly inside clutter cells loses every pixel to clearing, one mostly inside them so
    many that its box fails the checks. Within ``FOLLOW_REACH`` of the ``previous`` box (only
    there: further out, the rarely busy pixels at a tree's edge would join the drone), the
    ``cleared`` pixels busy for at most ``clutter_pixel_share`` of the window (``share``, per
    pixel; ``uncleared``: the mask crop before clearing) are put back into ``mask`` and the
    blobs formed again. The best blob is the drone's only if it follows the track, keeps the
    size of the last box found clear of clutter (``open_box``, within FOLLOW_SIZE_RATIO, so the
    box cannot grow a little further into foliage each frame) and borders no busier cleared
    pixel. Crops are at ``origin`` in a frame of ``shape`` (height, width).
    """
    if cfg.clutter_pixel_share == 0 or open_box is None:
        return None
    h, w = shape
    pad = FOLLOW_REACH * math.hypot(previous.width, previous.height) + 2
    (ox, oy), (ch, cw) = origin, cleared.shape
    x0 = max(0, math.floor(previous.x1 - pad) - ox)  # the window in crop pixels
    y0 = max(0, math.floor(previous.y1 - pad) - oy)
    x1 = min(cw, math.ceil(previous.x2 + pad) - ox)
    y1 = min(ch, math.ceil(previous.y2 + pad) - oy)
    if x0 >= x1 or y0 >= y1:
        return None
    rare = np.zeros_like(cleared)
    window = np.s_[y0:y1, x0:x1]
    rare[window] = cleared[window] & (share[window] <= cfg.clutter_pixel_share)
    restored = np.where(rare, uncleared, mask)
    fg = np.where(restored == 255, np.uint8(255), np.uint8(0))
    blobs = find_blobs(fg, cfg.dilate_iterations, restored, origin)
    blob, _ = choose_blob(blobs, w, h, cfg, previous)
    if blob is None or continuity(blob.box, previous, cfg):
        return None
    if not similar_size(blob.box, open_box, FOLLOW_SIZE_RATIO, cfg.size_slack_px):
        return None
    if touches(blob.box, origin, cleared & (share > cfg.clutter_pixel_block)):
        return None
    return blob


def confirmed(
    track_length: int,
    had_previous: bool,
    box: BoxXYXY,
    next_box: BoxXYXY | None,
    cfg: LabelConfig,
) -> bool:
    """Whether a blob's ``box`` lies in the middle or at the end of a track of three frames:
    one glitch, or two, is not a drone. ``track_length`` counts the frames of the track ending
    at this one; ``had_previous``: the frame before had a blob this one follows; ``next_box``:
    the next frame's best box, if any. The end of a track counts, so a drone leaving view or
    going into clutter keeps its last frame."""
    if track_length >= 3:
        return True
    return had_previous and next_box is not None and not continuity(next_box, box, cfg)
