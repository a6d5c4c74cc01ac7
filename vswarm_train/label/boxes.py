"""From a foreground mask to one precise drone box, or a recorded reason to skip the frame.

The method of reference §1 (paper §II-A-1): keep the mask's 255 pixels (127 is shadow), dilate
them so that arms and rotors join into one blob, keep the largest external blob, reject it unless
its area lies in the limits. The box is the extent of the *undilated* foreground inside that blob
(the dilation only groups fragments), optionally passed through a linear size map.

Precision first: a frame is skipped, with its reason, when the blob touches the border, a second
blob is comparable in size, the box jumps or changes size implausibly, or foreground floods the
frame. Motion that persists in place (trees in the wind, compression shimmer) is learnt in a
*clutter map*, an exponential average of the foreground; pixels that are foreground much of the
time are removed before blobs are formed, so swaying foliage cannot win "largest blob" while a
drone, which moves on, passes through.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from ..formats import BoxXYXY, FormatError, read_yaml, write_yaml

# Reasons a frame is skipped, in the order they are checked.
WARMUP = "warmup"
FLOOD = "foreground_flood"
NO_BLOB = "no_blob"
TOO_SMALL = "too_small"
TOO_LARGE = "too_large"
AMBIGUOUS = "ambiguous"
BORDER = "border"
JUMP = "jump"
SIZE_CHANGE = "size_change"
CLUTTER_CELL = 16  # px, side of a clutter-map cell
REASONS = (WARMUP, FLOOD, NO_BLOB, TOO_SMALL, TOO_LARGE, AMBIGUOUS, BORDER, JUMP, SIZE_CHANGE)


@dataclass
class LabelConfig:
    """Every parameter of the labeller; defaults follow the paper where it gives one."""

    history: int = 10  # frames in the KNN background model (paper: 10)
    history_seconds: float | None = None  # alternative to `history`, converted with the fps
    dist2_threshold: float = 500.0  # KNN squared-distance threshold (paper: 500)
    dilate_iterations: int = 20  # 3x3 ellipse dilations joining arms and rotors (paper: 20)
    min_area: float = 0.001  # smallest dilated blob, fraction of the frame (paper: 0.1 %)
    max_area: float = 0.9  # largest dilated blob, fraction of the frame (paper: 90 %)
    min_foreground_px: int = 6  # fewer undilated foreground pixels is noise, not a drone
    warmup_frames: int | None = None  # frames skipped while the model fills; None: = history
    every: int = 1  # label every n-th frame (the subtractor still sees every frame)
    max_frames: int | None = None  # stop after this many source frames
    border_margin: int = 2  # px; a box this close to the image edge may be cut off
    ambiguity_ratio: float = 0.5  # a second blob at least this fraction of the largest: skip
    max_jump: float = 1.5  # centre move from the previous frame's blob, in its diagonals (+10 px)
    max_size_change: float = 1.8  # width or height ratio to the previous frame's blob
    track_gap_frames: int = 3  # frames after which the previous blob is too old to compare with
    max_foreground: float = 0.05  # foreground fraction of the frame above which it is a flood
    clutter_seconds: float = 10.0  # time constant of the clutter map
    clutter_threshold: float = 0.15  # cells busy this share of the time are clutter

    def resolved_history(self, fps: float | None) -> int:
        if self.history_seconds is not None:
            return max(1, round(self.history_seconds * (fps or 30.0)))
        return self.history

    def resolved_warmup(self, fps: float | None) -> int:
        return self.resolved_history(fps) if self.warmup_frames is None else self.warmup_frames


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
    foreground: np.ndarray, dilate_iterations: int, extent: np.ndarray | None = None
) -> list[Blob]:
    """Blobs of a binary foreground mask (uint8 0/255), largest dilated area first.

    Blobs are formed from ``foreground`` alone; each blob's box is the extent of the ``extent``
    pixels inside it (default: ``foreground``). Passing foreground-or-shadow as ``extent`` keeps
    a dark drone's translucent rotor discs, which KNN calls shadow, in the box without letting
    shadows form blobs of their own.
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
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    dilated = cv2.dilate(fg, kernel, iterations=dilate_iterations)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(dilated, connectivity=8)
    ys, xs = np.nonzero(ext)
    owner = labels[ys, xs]
    x_min = np.full(n, np.inf)
    y_min = np.full(n, np.inf)
    x_max = np.full(n, -np.inf)
    y_max = np.full(n, -np.inf)
    np.minimum.at(x_min, owner, xs)
    np.minimum.at(y_min, owner, ys)
    np.maximum.at(x_max, owner, xs)
    np.maximum.at(y_max, owner, ys)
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


def choose_blob(
    blobs: Sequence[Blob],
    image_w: int,
    image_h: int,
    cfg: LabelConfig,
    last_box: BoxXYXY | None,
) -> tuple[Blob | None, str]:
    """The largest plausible blob, or None and the reason the frame is skipped.

    ``last_box`` is the last accepted raw box if it is recent, for the jump and size checks.
    """
    blobs = [b for b in blobs if b.foreground_px >= cfg.min_foreground_px]
    if not blobs:
        return None, NO_BLOB
    frame_area = image_w * image_h
    best = blobs[0]
    if best.dilated_area < cfg.min_area * frame_area:
        return None, TOO_SMALL
    if best.dilated_area > cfg.max_area * frame_area:
        return None, TOO_LARGE
    if len(blobs) > 1 and blobs[1].dilated_area >= cfg.ambiguity_ratio * best.dilated_area:
        return None, AMBIGUOUS
    b = best.box
    m = cfg.border_margin
    if b.x1 < m or b.y1 < m or b.x2 > image_w - m or b.y2 > image_h - m:
        return None, BORDER
    if last_box is not None:
        (cx, cy), (lx, ly) = b.center, last_box.center
        diagonal = math.hypot(last_box.width, last_box.height)
        if math.hypot(cx - lx, cy - ly) > cfg.max_jump * diagonal + 10:
            return None, JUMP
        ratio_w = max(b.width, 1) / max(last_box.width, 1)
        ratio_h = max(b.height, 1) / max(last_box.height, 1)
        limit = cfg.max_size_change
        if not (1 / limit <= ratio_w <= limit and 1 / limit <= ratio_h <= limit):
            return None, SIZE_CHANGE
    return best, ""


class FrameLabeller:
    """Feeds frames to OpenCV's KNN subtractor and decides per frame; keeps the tracking state.

    One instance per flight: the background model, clutter map and last accepted box belong to it.
    """

    def __init__(self, cfg: LabelConfig, fps: float | None, size_map: SizeMap | None = None):
        self.cfg = cfg
        self.fps = fps or 30.0
        history = cfg.resolved_history(fps)
        self.warmup = cfg.resolved_warmup(fps)
        self.subtractor = cv2.createBackgroundSubtractorKNN(
            history=history, dist2Threshold=cfg.dist2_threshold, detectShadows=True
        )
        self.size_map = size_map
        self.clutter: np.ndarray | None = None
        self.clutter_rate = 1.0 / max(1.0, cfg.clutter_seconds * self.fps)
        self.frames_seen = 0
        self.last_box: BoxXYXY | None = None
        self.last_index = -(10**9)

    def _outside_clutter(self, fg: np.ndarray) -> np.ndarray:
        """``fg`` with the pixels of busy clutter cells (and their neighbours) cleared."""
        if self.clutter is None:
            return fg
        busy = (self.clutter > self.cfg.clutter_threshold).astype(np.uint8)
        if not busy.any():
            return fg
        busy = cv2.dilate(busy, np.ones((3, 3), np.uint8))
        h, w = fg.shape
        candidate = fg.copy()
        candidate[cv2.resize(busy, (w, h), interpolation=cv2.INTER_NEAREST) > 0] = 0
        return candidate

    def _learn_clutter(self, fg: np.ndarray, drone: BoxXYXY | None) -> None:
        """Update the share of recent frames in which each ``CLUTTER_CELL`` cell held foreground.

        The cells under the frame's accepted blob are left out, so a drone that is being
        labelled does not teach the map, however slowly it flies; foliage keeps its cells busy
        frame after frame.
        """
        h, w = fg.shape
        cells = (max(1, w // CLUTTER_CELL), max(1, h // CLUTTER_CELL))
        active = (cv2.resize(fg, cells, interpolation=cv2.INTER_AREA) > 0).astype(np.float32)
        if self.clutter is None:
            self.clutter = np.zeros_like(active)
        keep = np.ones_like(active, dtype=bool)
        if drone is not None:
            sx, sy = cells[0] / w, cells[1] / h
            keep[int(drone.y1 * sy) : int(np.ceil(drone.y2 * sy)),
                 int(drone.x1 * sx) : int(np.ceil(drone.x2 * sx))] = False  # fmt: skip
        self.clutter[keep] += self.clutter_rate * (active[keep] - self.clutter[keep])

    def step(self, index: int, gray: np.ndarray, decide: bool = True) -> Decision | None:
        """Process one frame; returns the decision, or None when ``decide`` is False.

        Every frame updates the background model and the clutter map, decided or not.
        """
        mask = self.subtractor.apply(gray)  # 255 foreground, 127 shadow, 0 background
        fg = np.where(mask == 255, np.uint8(255), np.uint8(0))
        self.frames_seen += 1
        h, w = gray.shape
        if cv2.countNonZero(fg) > self.cfg.max_foreground * w * h:
            # A lighting change or camera bump: nothing to learn, nothing to label.
            return Decision("skipped", FLOOD, None) if decide else None
        blobs = find_blobs(self._outside_clutter(fg), self.cfg.dilate_iterations, mask)
        plausible = [b for b in blobs if b.foreground_px >= self.cfg.min_foreground_px]
        # Jump and size checks compare with the previous frame's best blob, accepted or not: a
        # wrong first label then cannot lock the track onto clutter.
        previous = self.last_box if index - self.last_index <= self.cfg.track_gap_frames else None
        self.last_box, self.last_index = (plausible[0].box, index) if plausible else (None, index)
        blob, reason = choose_blob(blobs, w, h, self.cfg, previous)
        self._learn_clutter(fg, blob.dilated_box if blob is not None else None)
        if not decide:
            return None
        if self.frames_seen <= self.warmup:
            return Decision("skipped", WARMUP, None)
        if blob is None:
            return Decision("skipped", reason, None)
        box = self.size_map.apply(blob.box) if self.size_map else blob.box
        return Decision("labelled", "", box.clip(w, h), blob.box)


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

    def save(self, path, pairs: int | None = None, iou_before=None, iou_after=None) -> None:
        doc = {
            "size_map": {
                "w_scale": self.w_scale,
                "w_offset_px": self.w_offset,
                "h_scale": self.h_scale,
                "h_offset_px": self.h_offset,
            },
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
    """Least-squares fit of reference width/height as a * raw + b, over paired boxes."""
    if len(raw) != len(reference) or len(raw) < 2:
        raise ValueError(f"need at least 2 paired boxes to fit a size map, got {len(raw)}")
    rw = np.array([b.width for b in raw])
    rh = np.array([b.height for b in raw])
    fw = np.array([b.width for b in reference])
    fh = np.array([b.height for b in reference])

    def line(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
        if np.ptp(x) < 1e-9:  # all raw sizes equal: the best map is a constant offset
            return 1.0, float(np.mean(y - x))
        a, b = np.polyfit(x, y, 1)
        return float(a), float(b)

    return SizeMap(*line(rw, fw), *line(rh, fh))
