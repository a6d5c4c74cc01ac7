"""From a foreground mask to one precise drone box, or a recorded reason to skip the frame.

The method of reference §1 (paper §II-A-1): keep the mask's 255 pixels (127 is shadow), dilate
them so that arms and rotors join into one blob, keep the largest external blob, reject it unless
its area lies in the limits. The box is the extent of the *undilated* foreground inside that blob
(the dilation only groups fragments), widened over faint pixels connected to it, optionally
passed through a linear size map. Foreground where the frame matches a slow background (the
ghost KNN leaves where a drone hovered) is dropped first.

Precision first: blobs scattered into specks or upright like a walker are not drones and drop
out before the largest is taken; a frame is skipped, with its reason, when the blob touches the
border or cleared clutter, a second blob is comparable (in dilated area and in pixels) and track
continuity cannot settle it, the box jumps or changes size from the previous frame's blob, the
blob is not continued by the frames before and after it, or foreground floods the frame. Motion
that persists in place (trees in the wind, compression shimmer) is found in a *clutter map* over
a window centred on each frame and removed before blobs are formed, so swaying foliage cannot win
"largest blob" while a drone, which moves on, passes through.

One deviation from the reference's subtractor: its shadow ratio (``shadow_threshold``). On gray
frames KNN calls any pixel darker than the background by at most 1 / tau a shadow, and with
OpenCV's tau = 0.5 a small dark drone against a bright sky is all shadow: on the Halmstad clips
three of twelve got no label at all. tau = 0.9 keeps only a dimming of up to 10 % as shadow.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from ..formats import BoxXYXY, FormatError, read_yaml, write_yaml
from ..settings import check_settings

# Reasons a frame is skipped.
WARMUP = "warmup"
FLOOD = "foreground_flood"
NO_BLOB = "no_blob"
TOO_SMALL = "too_small"
TOO_LARGE = "too_large"
AMBIGUOUS = "ambiguous"
SCATTERED = "scattered"
UPRIGHT = "upright"
UNCONFIRMED = "unconfirmed"
BORDER = "border"
CLUTTER = "touches_clutter"
JUMP = "jump"
SIZE_CHANGE = "size_change"
CLUTTER_CELL = 16  # px, side of a clutter-map cell
BACKGROUND_RATE = 0.05  # running-average rate of the background used for the box's extent
# ... where a pixel differs from it by extent_threshold or more: learnt slowly, so a drone that
# KNN has absorbed (hovering, slow) does not enter it and leave a trail of faint pixels behind.
BACKGROUND_FAR_RATE = 0.015
# A drone wholly inside clutter cells is looked for this share of its last box's diagonal (+2 px)
# around that box, and must keep the size it had in the open within this ratio (+ size slack).
FOLLOW_REACH = 0.25
FOLLOW_SIZE_RATIO = 1.5
# A walker's box moves at most this share of its diagonal (+2 px) from one frame to the next.
WALKER_REACH = 0.25
PRIME_SAMPLES = 9  # most first frames, evenly spaced, the slow background starts as the median of
CLUTTER_BIN_SECONDS = 0.1  # time bins in which a cell's turning busy (onset) is counted
KNN_RNG_SEED = 0  # OpenCV RNG seed at the start of each flight (reproducible labels)
REASONS = (
    WARMUP, FLOOD, NO_BLOB, TOO_SMALL, TOO_LARGE, AMBIGUOUS, SCATTERED, UPRIGHT, BORDER, CLUTTER,
    JUMP, SIZE_CHANGE, UNCONFIRMED,
)  # fmt: skip


@dataclass
class LabelConfig:
    """Every parameter of the labeller; defaults follow the paper where it gives one."""

    history: int = 10  # frames in the KNN background model (paper: 10)
    history_seconds: float | None = None  # alternative to `history`, converted with the fps
    dist2_threshold: float = 500.0  # KNN squared-distance threshold (paper: 500)
    # KNN's shadow test on gray frames: darker than the background by at most 1 / tau is shadow.
    # OpenCV's 0.5 makes a small dark drone against the sky "shadow"; 0.9 keeps a 10 % dimming.
    shadow_threshold: float = 0.9
    dilate_iterations: int = 20  # 3x3 ellipse dilations joining arms and rotors (paper: 20)
    min_area: float = 0.001  # smallest dilated blob, fraction of the frame (paper: 0.1 %)
    max_area: float = 0.9  # largest dilated blob, fraction of the frame (paper: 90 %)
    min_foreground_px: int = 3  # fewer undilated foreground pixels is noise, not a drone
    extent_threshold: float = 12.0  # gray levels off the background that widen a box; 0: off
    min_box_px: float = 3.0  # px, a drone's undilated box's longer side at least (2 lets noise in)
    max_height_ratio: float = 2.0  # a level quadcopter is wider than tall; a walker is ~3x
    min_fill: float = 0.02  # foreground px per box px; specks joined by dilation are not a drone
    warmup_frames: int | None = None  # frames skipped while the model fills; None: = history
    every: int = 1  # label every n-th frame (the subtractor still sees every frame)
    max_frames: int | None = None  # stop after this many source frames
    # s of first frames whose per-pixel median starts the slow background (a frame holds the
    # drone where it starts); they wait in memory until then; 0: off, each pixel starts where
    # KNN first sees background
    prime_seconds: float = 5.0
    border_margin: int = 2  # px; a box this close to the image edge may be cut off
    ambiguity_ratio: float = 0.5  # a rival this share of the largest (area and pixels): skip
    max_jump: float = 1.5  # centre move from the previous frame's blob, in its diagonals (+10 px)
    max_size_change: float = 1.8  # width or height ratio to the previous frame's blob
    size_slack_px: float = 4.0  # px added to both sides of that ratio: small masks flicker
    confirm_track: bool = True  # label only blobs on a track of three frames (see _finalise)
    track_gap_frames: int = 3  # frames after which the previous blob is too old to compare with
    max_foreground: float = 0.05  # foreground fraction of the frame above which it is a flood
    clutter_seconds: float = 10.0  # clutter window centred on each frame (decisions lag half)
    clutter_onsets: float = 7.0  # a cell turning busy this often per window is clutter (flicker)
    clutter_share: float = 0.5  # so is a cell busy for more than this share of the window (>1: off)
    clutter_spill: float = 0.5  # a clutter cell's neighbour at this share of the onsets is too
    # A box cut by cleared clutter grows back over the cleared pixels busy for at most this share
    # of the window (a drone passes a pixel briefly, foliage keeps flickering); 0: never.
    clutter_pixel_share: float = 0.1
    # ... and stays cut (the frame is skipped) where it still borders a cleared pixel busier
    # than this; between the two, a slow drone's own pixels, it is neither grown nor stopped.
    clutter_pixel_block: float = 0.2

    def __post_init__(self) -> None:
        check_settings(
            "labeller settings",
            self,
            at_least_one=("history", "every", "min_foreground_px", "track_gap_frames",
                          "max_size_change", "max_frames"),
            positive=("dist2_threshold", "max_height_ratio", "max_jump", "clutter_onsets",
                      "clutter_share", "history_seconds"),
            non_negative=("dilate_iterations", "min_area", "extent_threshold", "min_box_px",
                          "min_fill", "border_margin", "size_slack_px", "clutter_seconds",
                          "warmup_frames", "prime_seconds"),
            probability=("clutter_pixel_share", "clutter_pixel_block"),
            unit=("shadow_threshold", "max_area", "ambiguity_ratio", "max_foreground",
                  "clutter_spill"),
            problems=[
                *(["min_area must be below max_area"] if self.min_area >= self.max_area else ()),
                *(["clutter_pixel_block must be at least clutter_pixel_share"]
                  if self.clutter_pixel_block < self.clutter_pixel_share else ()),
            ],
        )  # fmt: skip

    def save(self, path, size_map: SizeMap | None = None, fps: float | None = None) -> None:
        """Write every setting (and the size map, if one was applied) as YAML, with ``fps``, the
        source's frame rate where it has one (``labelled_fps`` reads it back)."""
        doc: dict[str, Any] = {"label_settings": dataclasses.asdict(self)}
        if size_map is not None:  # as `SizeMap.save` writes it: --size-map reads this file too
            doc["size_map"] = size_map.as_yaml()
        if fps is not None:  # the windows in seconds were converted to frames with it
            doc["fps"] = float(fps)
        write_yaml(path, doc)

    @classmethod
    def load(cls, path) -> LabelConfig:
        """The settings of a ``save``d file, e.g. ``DATASET/report/<flight>.yaml``."""
        doc = read_yaml(path)
        settings = doc.get("label_settings") if isinstance(doc, dict) else None
        if not isinstance(settings, dict):
            raise FormatError(f"{path}: no label_settings mapping")
        unknown = set(settings) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise FormatError(f"{path}: unknown label settings {sorted(unknown)}")
        try:
            return cls(**settings)
        except (TypeError, ValueError) as e:
            raise FormatError(f"{path}: {e}") from None

    def resolved_history(self, fps: float | None) -> int:
        if self.history_seconds is not None:
            return max(1, round(self.history_seconds * (fps or 30.0)))
        return self.history

    def resolved_warmup(self, fps: float | None) -> int:
        return self.resolved_history(fps) if self.warmup_frames is None else self.warmup_frames


def labelled_fps(path) -> float | None:
    """The frame rate a ``LabelConfig.save``d file records (an image folder labelled with
    ``--fps``, a video at its own), or None where the source had none."""
    doc = read_yaml(path)
    fps = doc.get("fps") if isinstance(doc, dict) else None
    if fps is None:
        return None
    if isinstance(fps, bool) or not isinstance(fps, int | float) or not fps > 0:
        raise FormatError(f"{path}: fps must be a positive number, got {fps!r}")
    return float(fps)


@dataclass(frozen=True)
class Blob:
    """One dilated foreground blob: its dilated area (px) and the undilated pixels' extent."""

    dilated_area: float
    foreground_px: int
    box: BoxXYXY  # pixel xyxy of the undilated foreground inside the blob
    dilated_box: BoxXYXY  # pixel xyxy of the dilated blob


@dataclass(frozen=True)
class Decision:
    """What the labeller did with one frame."""

    status: str  # "labelled" or "skipped"
    reason: str  # "" when labelled, else one of REASONS
    box: BoxXYXY | None  # the label (after the size map), pixel xyxy
    raw_box: BoxXYXY | None = None  # the undilated extent before the size map

    @property
    def labelled(self) -> bool:
        return self.status == "labelled"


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
                box=BoxXYXY(float(x_min[k] + x0), float(y_min[k] + y0),
                            float(x_max[k] + 1 + x0), float(y_max[k] + 1 + y0)),
                dilated_box=BoxXYXY(float(bx + x0), float(by + y0),
                                    float(bx + bw + x0), float(by + bh + y0)),
            )
        )  # fmt: skip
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
    """ "" if ``box`` can follow ``previous`` one frame later, else JUMP or SIZE_CHANGE."""
    (cx, cy), (px, py) = box.center, previous.center
    diagonal = math.hypot(previous.width, previous.height)
    if math.hypot(cx - px, cy - py) > cfg.max_jump * diagonal + 10:
        return JUMP
    if not similar_size(box, previous, cfg.max_size_change, cfg.size_slack_px):
        return SIZE_CHANGE
    return ""


def similar_size(box: BoxXYXY, other: BoxXYXY, ratio: float, slack: float) -> bool:
    """Whether width and height each, ``slack`` px added to both sides, are within ``ratio``
    of ``other``'s (either way)."""
    for now, before in ((box.width, other.width), (box.height, other.height)):
        if not 1 / ratio <= (now + slack) / (before + slack) <= ratio:
            return False
    return True


def shape_reason(blob: Blob, cfg: LabelConfig) -> str:
    """ "" if ``blob`` is shaped like a drone, else SCATTERED (specks joined by the dilation) or
    UPRIGHT (taller than wide, like a walker)."""
    b = blob.box
    if blob.foreground_px < cfg.min_fill * max(1.0, b.area):
        return SCATTERED
    if is_upright(b, cfg):
        return UPRIGHT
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
        return [], NO_BLOB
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
        return None, TOO_SMALL
    if best.dilated_area > cfg.max_area * frame_area:
        return None, TOO_LARGE
    if len(blobs) > 1:
        # Comparable in dilated area *and* in foreground pixels: dilation inflates a speck of
        # noise to a blob of 2 * iterations^2 px, so dilated areas alone call specks rivals.
        second, r = blobs[1], cfg.ambiguity_ratio
        if (second.dilated_area >= r * best.dilated_area
                and second.foreground_px >= r * best.foreground_px):  # fmt: skip
            followers = [] if previous is None else [
                blob for blob in (best, second) if not continuity(blob.box, previous, cfg)
            ]  # fmt: skip
            if len(followers) != 1:
                return None, AMBIGUOUS
            best = followers[0]
    b = best.box
    m = cfg.border_margin
    if b.x1 < m or b.y1 < m or b.x2 > image_w - m or b.y2 > image_h - m:
        return None, BORDER
    return best, ""


def _cell_grid(h: int, w: int) -> tuple[int, int]:
    """(rows, columns) of the clutter grid; the last row/column takes the remainder."""
    return max(1, h // CLUTTER_CELL), max(1, w // CLUTTER_CELL)


def _cells(pixels: np.ndarray, n: int) -> np.ndarray:
    """Clutter-grid index of pixel coordinates along one axis."""
    return np.minimum(pixels // CLUTTER_CELL, n - 1)


def clutter_cells(onsets: np.ndarray, share: np.ndarray, cfg: LabelConfig) -> np.ndarray:
    """Clutter-grid cells (uint8 0/1) that hold motion persisting in place.

    ``onsets``: per cell, how often it turned busy in the window (flicker); ``share``: the share
    of the window it was busy. A cell is clutter at ``clutter_onsets`` onsets or above
    ``clutter_share``; a neighbour of a clutter cell that flickers at ``clutter_spill`` of the
    onset limit is too (hysteresis: foliage spills into the cells around it at a lower rate,
    while a drone passing by turns a cell busy once or twice). Spilling goes by flicker alone:
    a drone hovering beside foliage keeps its cells busy for a quarter of the window or more
    without flickering, and was cleared with it.
    """
    clutter = (onsets >= cfg.clutter_onsets) | (share > cfg.clutter_share)
    f = cfg.clutter_spill
    spill = onsets >= f * cfg.clutter_onsets
    near = cv2.dilate(clutter.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    return (clutter | (near & spill)).astype(np.uint8)


def in_cells(shape: tuple[int, int], origin: tuple[int, int], cells: np.ndarray) -> np.ndarray:
    """Bool crop of ``shape`` (top-left pixel at ``origin`` in the frame): True inside the
    clutter-grid ``cells`` that are non-zero."""
    (x, y), (ny, nx), (ch, cw) = origin, cells.shape, shape
    return cells[np.ix_(_cells(np.arange(ch) + y, ny), _cells(np.arange(cw) + x, nx))] > 0


def clear_cells(crop: np.ndarray, origin: tuple[int, int], cells: np.ndarray) -> np.ndarray:
    """A copy of ``crop`` (top-left pixel at ``origin`` in the frame) zeroed in the clutter-grid
    ``cells`` that are non-zero."""
    out = crop.copy()
    out[in_cells(crop.shape, origin, cells)] = 0
    return out


def drop_ghosts(
    crop: np.ndarray,
    origin: tuple[int, int],
    contrast_origin: tuple[int, int],
    contrast: np.ndarray,
) -> np.ndarray:
    """``crop`` (a mask crop, top-left at ``origin``) zeroed where the frame does not differ
    from the slow background (``contrast``, a bool crop at ``contrast_origin`` that covers it).

    KNN calls a pixel foreground where the frame differs from its samples: right after a
    hovering drone flies on, its samples there are still the drone (a ghost), while the slow
    background, which does not learn what KNN absorbs quickly, is still the sky.
    """
    (x, y), (cx, cy), (ch, cw) = origin, contrast_origin, crop.shape
    moved = contrast[y - cy : y - cy + ch, x - cx : x - cx + cw]
    return np.where(moved, crop, np.uint8(0))


def walker_parts(
    crop: np.ndarray, origin: tuple[int, int], walkers: Sequence[BoxXYXY], cfg: LabelConfig
) -> tuple[np.ndarray, list[BoxXYXY]]:
    """The pixels of mask ``crop`` (top-left at ``origin``) that continue a walker of the
    previous frame (a bool crop), and each such part's box (pixel xyxy).

    A part is the crop's non-zero pixels joined across gaps of a pixel or two. It continues a
    walker when it is upright (``is_upright``) and overlaps one of ``walkers`` (last
    frame's upright blobs and parts) padded by WALKER_REACH of its diagonal. The dilation that
    joins a drone's arms and rotors also joins a walker passing within its reach to the drone:
    the box then took in both, and the merged blob, wider than a walker, was no longer upright.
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
        box = BoxXYXY(float(x_min[k] + ox), float(y_min[k] + oy),
                      float(x_max[k] + 1 + ox), float(y_max[k] + 1 + oy))  # fmt: skip
        if not is_upright(box, cfg):
            continue
        for walker in walkers:
            pad = WALKER_REACH * math.hypot(walker.width, walker.height) + 2
            if (box.x1 < walker.x2 + pad and walker.x1 - pad < box.x2
                    and box.y1 < walker.y2 + pad and walker.y1 - pad < box.y2):  # fmt: skip
                drop[k] = True
                boxes.append(box)
                break
    return drop[labels] & (crop > 0), boxes


def touches(box: BoxXYXY, origin: tuple[int, int], pixels: np.ndarray, margin: int = 3) -> bool:
    """Whether any of the bool crop ``pixels`` (top-left at ``origin``) lies within ``margin``
    px of ``box`` (pixel xyxy)."""
    ox, oy = origin
    ch, cw = pixels.shape
    x0, y0 = max(0, math.floor(box.x1) - margin - ox), max(0, math.floor(box.y1) - margin - oy)
    x1, y1 = min(cw, math.ceil(box.x2) + margin - ox), min(ch, math.ceil(box.y2) + margin - oy)
    return x0 < x1 and y0 < y1 and bool(pixels[y0:y1, x0:x1].any())


def reclaim(
    box: BoxXYXY,
    origin: tuple[int, int],
    cleared: np.ndarray,
    pixel_share: np.ndarray,
    keep_below: float,
    block_above: float,
    reach: int,
) -> BoxXYXY | None:
    """``box`` grown over the cleared clutter pixels it was cut at, or None if it stays cut.

    A box touching cleared clutter may have lost part of the drone to it. Of the ``cleared``
    pixels (bool crop, top-left at ``origin``), those busy for at most ``keep_below`` of the
    window (``pixel_share``, per pixel) are the drone passing through, not foliage flickering
    in place: the box grows over those connected to it, at most ``reach`` px out. If it then
    still touches a pixel busier than ``block_above``, the cut may hide more drone: None.
    Pixels in between (a slow drone's own, busy longer than a passing one's) neither grow the
    box nor stop it: growing over them let boxes reach into the edge of foliage.
    """
    rare = cleared & (pixel_share <= keep_below)
    grown = widen_to_contrast(box, origin, rare, reach)
    return None if touches(grown, origin, cleared & (pixel_share > block_above)) else grown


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
    return BoxXYXY(float(xs.min() + x0 + ox), float(ys.min() + y0 + oy),
                   float(xs.max() + 1 + x0 + ox), float(ys.max() + 1 + y0 + oy))  # fmt: skip


@dataclass
class _Staged:
    """A frame whose blob is judged, waiting for the next frame's blob to confirm its track."""

    pending: _Pending
    blob: Blob | None
    reason: str
    had_previous: bool  # the previous frame had a blob this one follows
    track_length: int = 0  # frames of the track ending here, this one included


@dataclass
class _Pending:
    """A frame waiting for the clutter window to fill on its far side."""

    frame: Any  # the caller's frame object, handed back with the decision
    index: int
    decide: bool
    flood: bool
    seen: int  # 1-based count of frames the subtractor has seen, this one included
    origin: tuple[int, int]  # top-left (x, y) of the mask crop in the frame
    mask: np.ndarray  # KNN mask (255 foreground, 127 shadow) cropped to its non-zero extent
    shape: tuple[int, int]  # frame (height, width)
    contrast: tuple | None  # ((x, y), bool crop): pixels off the slow background


class FrameLabeller:
    """Feeds frames to OpenCV's KNN subtractor and decides per frame.

    One instance per flight: the background model, the clutter window and the previous blob
    belong to it. Decisions come out ``lookahead`` frames after their frame went in: the clutter
    map of a frame is the share of frames in a window *centred* on it in which each
    ``CLUTTER_CELL`` cell held foreground, so clutter is known from the first frame on, and a
    drone flying through a cell keeps it busy for only a small part of the window.

    ``push(index, gray, frame)`` returns the (frame, decision) pairs that became ready;
    ``flush()`` the rest at the end of the source. ``frame`` is any object; it is handed back
    unchanged. ``push`` is ``subtract`` then ``push_mask``, which a run calls on two threads;
    a run calls ``prime`` with the first ``prime_frames`` frames before the first ``push_mask``.
    """

    def __init__(self, cfg: LabelConfig, fps: float | None, size_map: SizeMap | None = None):
        self.cfg = cfg
        self.fps = fps or 30.0
        self.warmup = cfg.resolved_warmup(fps)
        self.history = cfg.resolved_history(fps)  # frames
        self.subtractor = cv2.createBackgroundSubtractorKNN(
            history=self.history, dist2Threshold=cfg.dist2_threshold,
            detectShadows=True,
        )  # fmt: skip
        self.subtractor.setShadowThreshold(cfg.shadow_threshold)
        self.rng_seeded = False
        self.size_map = size_map
        self.lookahead = max(0, round(cfg.clutter_seconds * self.fps / 2))
        self.pending: deque[_Pending] = deque()
        # per frame: (index, cell counts, flat indices of its non-zero mask pixels)
        self.window: deque[tuple[int, np.ndarray, np.ndarray]] = deque()
        self.window_sum: np.ndarray | None = None
        self.pixel_busy: np.ndarray | None = None  # per pixel, frames of the window it was busy
        self.previous_active: np.ndarray | None = None  # busy cells of the last complete bin
        self.bin_active: np.ndarray | None = None  # busy cells of the bin being filled
        self.frames_per_bin = max(1, round(CLUTTER_BIN_SECONDS * self.fps))
        self.background: np.ndarray | None = None  # slow running average, float32
        self.background_since: np.ndarray | None = None  # per pixel, frames since foreground
        self.background_known: np.ndarray | None = None  # uint8, 255 where KNN saw background
        self.frames_seen = 0
        self.previous_box: BoxXYXY | None = None
        self.open_box: BoxXYXY | None = None  # the last best blob's box clear of clutter
        self.previous_index = -(10**9)
        self.staged: _Staged | None = None
        self.walkers: list[BoxXYXY] = []  # the previous frame's upright blobs and parts
        self.track_length = 0  # frames of the track up to the last frame decided

    def push(self, index: int, gray: np.ndarray, frame: Any = None, decide: bool = True):
        """Add frame ``index``; returns the [(frame, Decision)] that are now ready."""
        return self.push_mask(index, gray, self.subtract(gray), frame, decide)

    @property
    def prime_frames(self) -> int:
        """How many of the flight's first frames ``prime`` wants (``prime_seconds``)."""
        return round(self.cfg.prime_seconds * self.fps)

    def prime(self, grays: Sequence[np.ndarray]) -> None:
        """Start the slow background as the per-pixel median of ``grays``, the flight's first
        frames (up to PRIME_SAMPLES of them, evenly spaced, are used), before the first frame.

        KNN starts from the first frame, drone included: after the drone leaves, KNN calls the
        sky where it started foreground (a ghost). Started from a frame too, the slow background
        held the drone there as well, so ``drop_ghosts`` kept the ghost: boxes took it in, or,
        standing still, it followed the track and was labelled itself.
        Wherever the drone moves on within these frames, their median is the background; where
        it hovers throughout, the slow background starts holding it, as it did from one frame.
        """
        if self.frames_seen:
            raise RuntimeError("prime() must come before the first frame")
        if not grays or self.cfg.extent_threshold <= 0:
            return
        step = max(1, math.ceil(len(grays) / PRIME_SAMPLES))
        median = np.median(np.stack(grays[::step]), axis=0)
        self.background = median.astype(np.float32)
        self.background_since = np.zeros(median.shape, np.uint8)
        self.background_known = np.full(median.shape, 255, np.uint8)

    def subtract(self, gray: np.ndarray) -> np.ndarray:
        """The KNN mask of the next frame: 255 foreground, 127 shadow, 0 background.

        Every frame of the flight goes through here in order, from one thread: a run may call it
        on a thread of its own (overlapping the decisions) and hand the mask to ``push_mask``.
        """
        if not self.rng_seeded:
            # KNN draws from the calling thread's global OpenCV RNG: start it afresh per flight,
            # so a flight's labels depend on its frames and settings, not on what ran before.
            cv2.setRNGSeed(KNN_RNG_SEED)
            self.rng_seeded = True
        return self.subtractor.apply(gray)

    def push_mask(
        self, index: int, gray: np.ndarray, mask: np.ndarray, frame: Any = None, decide: bool = True
    ):
        """Add frame ``index`` with its ``subtract`` mask; returns the ready (frame, Decision)s."""
        self.frames_seen += 1
        h, w = gray.shape
        # Everything below works on the crop around the non-zero mask: it is small on all but
        # flooded frames, and the subtractor already takes both cores of a small machine.
        points = cv2.findNonZero(mask)
        x, y, cw, ch = cv2.boundingRect(points) if points is not None else (0, 0, 0, 0)
        crop = mask[y : y + ch, x : x + cw]
        ys, xs = np.nonzero(crop)  # foreground and shadow
        is_fg = crop[ys, xs] == 255
        fg_ys, fg_xs = ys[is_fg], xs[is_fg]
        flood = len(fg_xs) > self.cfg.max_foreground * w * h
        active = np.zeros(_cell_grid(h, w), bool)
        if self.cfg.extent_threshold > 0:
            self._learn_background(gray, mask)
        contrast = None
        busy_px = np.zeros(0, np.int32)
        if self.pixel_busy is None:
            self.pixel_busy = np.zeros(h * w, np.uint32)
        if flood:  # a lighting change or camera bump teaches the clutter map nothing
            origin, crop = (0, 0), np.zeros((0, 0), np.uint8)
        else:
            origin, crop = (x, y), crop.copy()
            active[_cells(fg_ys + y, active.shape[0]), _cells(fg_xs + x, active.shape[1])] = True
            busy_px = ((ys + y) * w + (xs + x)).astype(np.int32)  # unique: += counts each once
            self.pixel_busy[busy_px] += 1
            if self.cfg.extent_threshold > 0 and cw:
                contrast = self._contrast(gray, (x, y, cw, ch))
                crop = drop_ghosts(crop, origin, *contrast)
        # Onsets are counted between bins of CLUTTER_BIN_SECONDS, whatever the frame rate, so
        # a drone's mask flickering from frame to frame at 30 fps does not count as foliage.
        self.bin_active = active if self.bin_active is None else self.bin_active | active
        onsets = np.zeros_like(active)
        if self.frames_seen % self.frames_per_bin == 0:
            if self.previous_active is not None:
                onsets = self.bin_active & ~self.previous_active
            self.previous_active, self.bin_active = self.bin_active, None
        counts = np.stack([onsets, active]).astype(np.float32)  # per cell: turned busy, is busy
        self.window.append((index, counts, busy_px))
        self.window_sum = counts.copy() if self.window_sum is None else self.window_sum + counts
        self.pending.append(_Pending(frame, index, decide, flood, self.frames_seen, origin, crop,
                                     (h, w), contrast))  # fmt: skip
        ready = []
        while self.pending and self.pending[0].index + self.lookahead <= index:
            ready.append(self._decide(self.pending.popleft()))
        return [r for r in ready if r is not None]

    def _learn_background(self, gray: np.ndarray, mask: np.ndarray) -> None:
        """Update the slow background that ``_contrast`` compares frames with.

        A running average, updated only where KNN saw background, and slowly where the frame
        differs from it (BACKGROUND_FAR_RATE), so the drone does not blend into it even where
        KNN has learnt it. Such a pixel is learnt only once KNN has called it background for
        more than its history: until then KNN may just have absorbed a hovering drone, and a
        drone learnt there left a faint trail behind it when it flew on.

        Unless ``prime`` started it, a pixel's background is unknown until KNN first calls it
        background, and then set to that frame's: the first frame holds the drone, and learnt
        from it slowly, the drone's starting place stayed in the background for over a hundred
        frames.
        """
        if self.background is None:
            self.background = np.zeros(gray.shape, np.float32)
            self.background_since = np.zeros(gray.shape, np.uint8)
            self.background_known = np.zeros(gray.shape, np.uint8)
        # frames since each pixel was last foreground or shadow (saturating at 255)
        self.background_since = cv2.add(self.background_since, 1)
        self.background_since[mask > 0] = 0
        still = cv2.compare(self.background_since, 0, cv2.CMP_GT)
        settled = cv2.compare(self.background_since, min(254, self.history), cv2.CMP_GT)
        diff = cv2.absdiff(gray.astype(np.float32), self.background)
        near = cv2.compare(diff, self.cfg.extent_threshold, cv2.CMP_LT)
        known = self.background_known
        for rate, where in (
            (BACKGROUND_RATE, still & near),
            (BACKGROUND_FAR_RATE, settled & ~near),
        ):
            cv2.accumulateWeighted(gray, self.background, rate, mask=where & known)
        first = still & ~known
        self.background[first > 0] = gray[first > 0]
        self.background_known = known | still

    def _contrast(self, gray: np.ndarray, rect) -> tuple:
        """Pixels near the foreground that differ from the slow background by extent_threshold.

        Returns ((x, y), bool crop) around ``rect`` padded by the dilation reach.
        """
        h, w = gray.shape
        x, y, cw, ch = rect
        r = self.cfg.dilate_iterations
        x0, y0, x1, y1 = max(0, x - r), max(0, y - r), min(w, x + cw + r), min(h, y + ch + r)
        bg = self.background[y0:y1, x0:x1]
        diff = np.abs(gray[y0:y1, x0:x1].astype(np.float32) - bg) >= self.cfg.extent_threshold
        diff |= self.background_known[y0:y1, x0:x1] == 0  # unknown: KNN's word stands
        return (x0, y0), diff

    def flush(self):
        """Decide the frames still waiting at the end of the source."""
        ready = [self._decide(self.pending.popleft()) for _ in range(len(self.pending))]
        if self.staged is not None:
            ready.append(self._finalise(self.staged, None))
            self.staged = None
        return [r for r in ready if r is not None]

    def _busy_cells(self, index: int) -> np.ndarray:
        """Clutter cells (``clutter_cells``) of the window around ``index``.

        Near the end of a flight the window keeps its full length and ends at the last frame
        (a window cut short there made a big, slow drone clutter: its cells were busy for most
        of the few frames left). Near the start it is cut short; counts are scaled to a full
        window, so clutter is caught there too.
        """
        full = 2 * self.lookahead + 1
        while (self.window and self.window[0][0] < index - self.lookahead
               and len(self.window) > full):  # fmt: skip
            _, counts, busy_px = self.window.popleft()
            self.window_sum -= counts
            self.pixel_busy[busy_px] -= 1
        n = len(self.window)
        onsets = self.window_sum[0] * (full / n)
        return clutter_cells(onsets, self.window_sum[1] / n, self.cfg)

    def _pixel_share(self, origin: tuple[int, int], shape: tuple[int, int], width: int):
        """Per pixel of the crop at ``origin``, the share of the current window it was busy."""
        (x, y), (ch, cw) = origin, shape
        rows = self.pixel_busy.reshape(-1, width)[y : y + ch, x : x + cw]
        return rows / len(self.window)

    def _decide(self, p: _Pending):
        """Form and judge the frame's blobs; its decision waits for the next frame's blob.

        Returns the now final decision of the frame before, if any.
        """
        busy = self._busy_cells(p.index)
        h, w = p.shape
        blob, reason, had_previous = None, FLOOD, False
        if not p.flood:
            cleared = uncleared = None  # the cleared pixels, and the mask crop before clearing
            if busy.any():
                # Clutter leaves the frame before blobs are formed, from the foreground, the
                # shadow pixels that widen a box and the faint pixels it grows over alike.
                kept = clear_cells(p.mask, p.origin, busy)
                uncleared = p.mask
                cleared, p.mask = (p.mask > 0) & (kept == 0), kept
                if p.contrast is not None:
                    origin, faint = p.contrast
                    p.contrast = (origin, clear_cells(faint, origin, busy))
            # A walker seen apart from the drone leaves the mask before the dilation can join
            # the two; it is followed from frame to frame for as long as it stays upright.
            walking, walkers = walker_parts(p.mask, p.origin, self.walkers, self.cfg)
            if walkers:
                p.mask = np.where(walking, np.uint8(0), p.mask)
            fg = np.where(p.mask == 255, np.uint8(255), np.uint8(0))
            blobs = find_blobs(fg, self.cfg.dilate_iterations, p.mask, p.origin) if fg.size else []
            self.walkers = walkers + [
                b.box for b in blobs
                if b.foreground_px >= self.cfg.min_foreground_px
                and shape_reason(b, self.cfg) == UPRIGHT
            ]  # fmt: skip
            # Jump and size checks compare with the previous frame's best blob, accepted or
            # not: a wrong first label then cannot lock the track onto clutter.
            recent = p.index - self.previous_index <= self.cfg.track_gap_frames
            previous = self.previous_box if recent else None
            had_previous = previous is not None
            blob, reason = choose_blob(blobs, w, h, self.cfg, previous)
            if blob is not None and cleared is not None and touches(blob.box, p.origin, cleared):
                blob, reason = self._reclaim(p, blob, cleared)
            if blob is not None and previous is not None:
                reason = continuity(blob.box, previous, self.cfg)
                blob = None if reason else blob
            plausible, _ = candidates(blobs, self.cfg)
            # The best blob, labelled or not, is what the next frame must follow and what
            # confirms the frame before. A blob too small to be a drone is neither: a speck in
            # a tree line, 5 x 2 px in one frame and smaller in the two around it, was labelled.
            best = blob or (plausible[0] if plausible and reason != TOO_SMALL else None)
            if best is not None and (cleared is None or not touches(best.box, p.origin, cleared)):
                self.open_box = best.box
            if blob is None and cleared is not None and previous is not None:
                found = self._follow_into_clutter(p, uncleared, cleared, previous)
                blob, best, reason = (found, found, "") if found else (blob, best, reason)
            self.previous_box, self.previous_index = (best.box if best else None), p.index
        else:
            self.previous_box, self.walkers = None, []
        # frames of the track ending here, each one's blob following the one before
        followed = blob is not None and had_previous
        self.track_length = self.track_length + 1 if followed else int(blob is not None)
        staged, self.staged = self.staged, _Staged(p, blob, reason, had_previous, self.track_length)
        return self._finalise(staged, self.previous_box) if staged else None

    def _follow_into_clutter(
        self, p: _Pending, uncleared: np.ndarray, cleared: np.ndarray, previous: BoxXYXY
    ) -> Blob | None:
        """The drone's blob from cleared pixels next to the previous frame's box, or None.

        A drone wholly inside clutter cells loses every pixel to clearing (no box is left to
        reclaim), one mostly inside them so many that its box fails the checks. Within
        ``FOLLOW_REACH`` of the previous box, the cleared pixels busy for at most
        ``clutter_pixel_share`` of the window (``uncleared``: the mask crop before clearing) are
        put back and the blobs formed again. Only that window: further out, the rarely busy
        pixels at a tree's edge joined the drone's blob. The best blob is the drone's only if it
        follows the track, keeps the size of the last box found clear of clutter (``open_box``,
        within FOLLOW_SIZE_RATIO: else each frame could grow the box a little further into
        foliage) and borders no busier cleared pixel.
        """
        cfg = self.cfg
        if cfg.clutter_pixel_share == 0 or self.open_box is None:
            return None
        h, w = p.shape
        share = self._pixel_share(p.origin, cleared.shape, w)
        pad = FOLLOW_REACH * math.hypot(previous.width, previous.height) + 2
        (ox, oy), (ch, cw) = p.origin, cleared.shape
        x0 = max(0, math.floor(previous.x1 - pad) - ox)  # the window in crop pixels
        y0 = max(0, math.floor(previous.y1 - pad) - oy)
        x1 = min(cw, math.ceil(previous.x2 + pad) - ox)
        y1 = min(ch, math.ceil(previous.y2 + pad) - oy)
        if x0 >= x1 or y0 >= y1:
            return None
        rare = np.zeros_like(cleared)
        window = np.s_[y0:y1, x0:x1]
        rare[window] = cleared[window] & (share[window] <= cfg.clutter_pixel_share)
        restored = np.where(rare, uncleared, p.mask)
        fg = np.where(restored == 255, np.uint8(255), np.uint8(0))
        blobs = find_blobs(fg, cfg.dilate_iterations, restored, p.origin)
        blob, _ = choose_blob(blobs, w, h, cfg, previous)
        if blob is None or continuity(blob.box, previous, cfg):
            return None
        if not similar_size(blob.box, self.open_box, FOLLOW_SIZE_RATIO, cfg.size_slack_px):
            return None
        if touches(blob.box, p.origin, cleared & (share > cfg.clutter_pixel_block)):
            return None
        return blob

    def _reclaim(self, p: _Pending, blob: Blob, cleared: np.ndarray):
        """(blob, "") with the box ``reclaim``ed from the clutter it touches, or (None, CLUTTER).

        Like the image border, cleared clutter may hide part of the drone, unless the pixels
        it was cut at are ones foliage does not keep busy. The faint pixels in cleared cells,
        which widen a box in the open, stay cleared: foliage at the edge of a tree differs from
        the slow background as much as a drone does, and restoring them grew boxes into it. The
        jump and size checks come after: a drone's box half cut by clutter fails them, grown
        back it may not.
        """
        cfg = self.cfg
        if cfg.clutter_pixel_share == 0:
            return None, CLUTTER
        share = self._pixel_share(p.origin, cleared.shape, p.shape[1])
        reach = max(2, cfg.dilate_iterations // 2)
        box = reclaim(blob.box, p.origin, cleared, share, cfg.clutter_pixel_share,
                      cfg.clutter_pixel_block, reach)  # fmt: skip
        if box is None:
            return None, CLUTTER
        return dataclasses.replace(blob, box=box), ""

    def _finalise(self, s: _Staged, next_box: BoxXYXY | None):
        """The decision of staged frame ``s``, now that the next frame's best box is known."""
        p = s.pending
        if not p.decide:
            return None
        if p.flood:
            return p.frame, Decision("skipped", FLOOD, None)
        if p.seen <= self.warmup:
            return p.frame, Decision("skipped", WARMUP, None)
        if s.blob is None:
            return p.frame, Decision("skipped", s.reason, None)
        # A label needs a track of three frames, this one in the middle or at the end of it:
        # one glitch, or two, is not a drone. (Needing a next frame, the end of every track was
        # skipped: a drone leaving view or going into clutter lost its last frame.)
        if (
            self.cfg.confirm_track
            and s.track_length < 3  # not the last frame of a track of three or more
            and not (
                s.had_previous
                and next_box is not None
                and not continuity(next_box, s.blob.box, self.cfg)
            )
        ):
            return p.frame, Decision("skipped", UNCONFIRMED, None)
        raw = s.blob.box
        if p.contrast is not None:
            raw = widen_to_contrast(raw, *p.contrast, reach=max(2, self.cfg.dilate_iterations // 2))
        h, w = p.shape
        box = self.size_map.apply(raw) if self.size_map else raw
        return p.frame, Decision("labelled", "", box.clip(w, h), raw)


# ---------------------------------------------------------------------------------------------
# Linear size map: width and height each a * raw + b, centre kept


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

    Per axis, the slope is fitted only where it earns its place: where the line predicts each
    pair left out better than the offset alone (a = 1) does. A few hand-corrected frames of a
    distant drone have raw sizes within a pixel or two, and a line through them is set by the
    noise of the hand boxes: its slope came out at -5.9 on one clip's first 10 frames.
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
