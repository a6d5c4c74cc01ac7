"""From tripod frames to one precise drone box per frame, or the recorded reason to skip it.

Each frame goes through these stages in order (``docs/labeller.md`` gives the rules in prose,
with the measurements behind them). A frame is decided in three steps: on arrival, half a
clutter window later (``lookahead`` frames, when the window centred on it is full), and one
frame after that, when the next frame's best blob is known.

==================== ================================ ============================ ============
stage                function                         skips a frame as             when
==================== ================================ ============================ ============
prime                ``SlowBackground.prime``         -                            before frame 1
subtract             ``KnnSubtractor.apply``          -                            on arrival
flood test           ``FrameLabeller._arrive``        foreground_flood             on arrival
slow background      ``SlowBackground.learn``         -                            on arrival
busy counts          ``ClutterWindow.add``            -                            on arrival
ghosts               ``drop_ghosts``                  -                            on arrival
clutter clearing     ``ClutterWindow.cells``,         -                            half a window
                     ``clear_clutter``
walkers              ``walker_parts``                 -                            half a window
blobs                ``find_blobs``                   -                            half a window
choice               ``choose_blob``                  no_blob, scattered, upright, half a window
                                                      too_small, too_large,
                                                      ambiguous, border
reclaim              ``reclaim``                      touches_clutter              half a window
continuity           ``continuity``                   jump, size_change            half a window
follow into clutter  ``follow_into_clutter``          - (finds a blob clearing lost) half a window
warm-up              ``finalise``                     warmup                       one frame later
track                ``confirmed``                    unconfirmed                  one frame later
widening             ``widen_to_contrast``            -                            one frame later
size map             ``SizeMap.apply``                -                            one frame later
==================== ================================ ============================ ============

``judge`` (half a window later) and ``finalise`` (one frame later) are functions of values: the
frame's ``Arrival``, the ``Track`` so far, the clutter cells; they return a ``Judgement`` and the
new ``Track``, or the ``Decision``. Only the backgrounds and the clutter window keep state.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from .background import KnnSubtractor, SlowBackground, drop_ghosts
from .blobs import (
    Blob,
    candidates,
    choose_blob,
    continuity,
    find_blobs,
    shape_reason,
    touches,
    widen_to_contrast,
)
from .clutter import ClutterWindow, cell_grid, cell_index, clear_clutter, reclaim
from .config import Decision, LabelConfig, Skip
from .size_map import SizeMap
from .track import Track, confirmed, follow_into_clutter, walker_parts

# The stage that emits each skip reason (the report's ``stage`` column), as in the table above.
STAGE_OF_SKIP = {
    Skip.FLOOD: "flood_test",
    **dict.fromkeys(
        (
            Skip.NO_BLOB,
            Skip.SCATTERED,
            Skip.UPRIGHT,
            Skip.TOO_SMALL,
            Skip.TOO_LARGE,
            Skip.AMBIGUOUS,
            Skip.BORDER,
        ),
        "choice",
    ),
    Skip.CLUTTER: "reclaim",
    Skip.JUMP: "continuity",
    Skip.SIZE_CHANGE: "continuity",
    Skip.WARMUP: "warmup",
    Skip.UNCONFIRMED: "track",
}


@dataclass(frozen=True)
class Arrival:
    """A frame as it arrived, waiting for the clutter window to fill on its far side."""

    frame: Any  # the caller's frame object, handed back with the decision
    index: int
    decide: bool  # False: seen by the models but not labelled (``every``)
    flood: bool
    seen: int  # 1-based count of frames the subtractor has seen, this one included
    origin: tuple[int, int]  # top-left (x, y) of the mask crop in the frame
    mask: np.ndarray  # KNN mask (255 foreground, 127 shadow) cropped to its non-zero extent
    shape: tuple[int, int]  # frame (height, width)
    contrast: tuple | None  # ((x, y), bool crop): pixels off the slow background


@dataclass(frozen=True)
class Judgement:
    """A frame's blob as judged, waiting for the next frame's to confirm its track."""

    arrival: Arrival
    blob: Blob | None
    reason: str  # "" or the Skip that ``blob is None`` stands for
    had_previous: bool  # the frame before had a blob this one could follow
    track_length: int  # frames of the track ending here, this one included
    contrast: tuple | None  # the arrival's contrast, clutter cleared


def judge(
    a: Arrival, busy: np.ndarray, share: np.ndarray | None, track: Track, cfg: LabelConfig
) -> tuple[Judgement, Track]:
    """Clutter clearing to following into clutter (the table's middle rows) for arrival ``a``:
    ``busy`` are its clutter cells, ``share`` the share of the window each pixel of its mask
    crop was busy (needed where a cell is busy)."""
    if a.flood:
        after = dataclasses.replace(track, previous_box=None, walkers=(), length=0)
        return Judgement(a, None, Skip.FLOOD, False, 0, a.contrast), after
    h, w = a.shape
    mask, cleared, contrast, uncleared = a.mask, None, a.contrast, a.mask
    if busy.any():
        mask, cleared, contrast = clear_clutter(a.mask, a.origin, a.contrast, busy)
    walking, walkers = walker_parts(mask, a.origin, track.walkers, cfg)
    if walkers:
        mask = np.where(walking, np.uint8(0), mask)
    fg = np.where(mask == 255, np.uint8(255), np.uint8(0))
    blobs = find_blobs(fg, cfg.dilate_iterations, mask, a.origin) if fg.size else []
    walkers += [
        b.box
        for b in blobs
        if b.foreground_px >= cfg.min_foreground_px and shape_reason(b, cfg) == Skip.UPRIGHT
    ]
    recent = a.index - track.previous_index <= cfg.track_gap_frames
    previous = track.previous_box if recent else None
    blob, reason = choose_blob(blobs, w, h, cfg, previous)
    if blob is not None and cleared is not None and touches(blob.box, a.origin, cleared):
        blob, reason = reclaimed(blob, a.origin, cleared, share, cfg)
    if blob is not None and previous is not None:
        reason = continuity(blob.box, previous, cfg)
        blob = None if reason else blob
    # The best blob, labelled or not, is what the next frame must follow and what confirms this
    # one; a blob too small to be a drone is neither.
    plausible, _ = candidates(blobs, cfg)
    best = blob or (plausible[0] if plausible and reason != Skip.TOO_SMALL else None)
    open_box = track.open_box
    if best is not None and (cleared is None or not touches(best.box, a.origin, cleared)):
        open_box = best.box
    if blob is None and cleared is not None and previous is not None:
        found = follow_into_clutter(
            mask, uncleared, cleared, a.origin, a.shape, share, previous, open_box, cfg
        )
        blob, best, reason = (found, found, "") if found else (blob, best, reason)
    followed = blob is not None and previous is not None
    length = track.length + 1 if followed else int(blob is not None)
    judged = Judgement(a, blob, reason, previous is not None, length, contrast)
    return judged, Track(best.box if best else None, a.index, open_box, tuple(walkers), length)


def grow_reach(cfg: LabelConfig) -> int:
    """px a box may grow over faint or reclaimed pixels: half the dilation's reach, at least 2."""
    return max(2, cfg.dilate_iterations // 2)


def reclaimed(
    blob: Blob, origin: tuple[int, int], cleared: np.ndarray, share: np.ndarray, cfg: LabelConfig
) -> tuple[Blob | None, str]:
    """(blob, "") with its box ``reclaim``ed from the cleared clutter it touches, or (None,
    touches_clutter): like the image border, clutter may hide part of the drone. The faint
    pixels in cleared cells stay cleared, so a box does not grow into the edge of foliage."""
    if cfg.clutter_pixel_share == 0:
        return None, Skip.CLUTTER
    box = reclaim(
        blob.box,
        origin,
        cleared,
        share,
        cfg.clutter_pixel_share,
        cfg.clutter_pixel_block,
        grow_reach(cfg),
    )
    return (None, Skip.CLUTTER) if box is None else (dataclasses.replace(blob, box=box), "")


def finalise(
    j: Judgement, next_box, warmup: int, cfg: LabelConfig, size_map: SizeMap | None
) -> Decision | None:
    """The decision of judged frame ``j`` (None if it is not to be decided), now that the next
    frame's best box (``next_box``) is known: warm-up, the track, widening, the size map."""
    a = j.arrival
    if not a.decide:
        return None
    if a.flood:
        return Decision("skipped", Skip.FLOOD, None)
    if a.seen <= warmup:
        return Decision("skipped", Skip.WARMUP, None)
    if j.blob is None:
        return Decision("skipped", j.reason, None)
    if cfg.confirm_track and not confirmed(
        j.track_length, j.had_previous, j.blob.box, next_box, cfg
    ):
        return Decision("skipped", Skip.UNCONFIRMED, None)
    raw = j.blob.box
    if j.contrast is not None:
        raw = widen_to_contrast(raw, *j.contrast, reach=grow_reach(cfg))
    h, w = a.shape
    box = size_map.apply(raw) if size_map else raw
    return Decision("labelled", "", box.clip(w, h), raw)


class FrameLabeller:
    """One flight's labeller: the stages above, with the state they keep.

    ``push(index, gray, frame)`` returns the (frame, Decision) pairs that became ready;
    ``flush()`` the rest at the end of the source. ``frame`` is any object, handed back
    unchanged. ``push`` is ``subtract`` then ``push_mask``, which a run calls on two threads;
    a run calls ``prime`` with the first ``prime_frames`` frames before the first ``push_mask``.
    """

    def __init__(self, cfg: LabelConfig, fps: float | None, size_map: SizeMap | None = None):
        self.cfg, self.size_map = cfg, size_map
        self.fps = fps or 30.0
        self.warmup = cfg.resolved_warmup(fps)
        history = cfg.resolved_history(fps)  # frames
        self.knn = KnnSubtractor(cfg, history)
        self.background = SlowBackground(cfg.extent_threshold, history)
        self.lookahead = max(0, round(cfg.clutter_seconds * self.fps / 2))
        self.clutter = ClutterWindow(cfg, self.fps, self.lookahead)
        self.arrivals: deque[Arrival] = deque()
        self.track = Track()
        self.judged: Judgement | None = None
        self.frames_seen = 0

    @property
    def prime_frames(self) -> int:
        """How many of the flight's first frames ``prime`` wants (``prime_seconds``)."""
        return round(self.cfg.prime_seconds * self.fps)

    def prime(self, grays: Sequence[np.ndarray]) -> None:
        """Start the slow background from ``grays``, the flight's first frames."""
        if self.frames_seen:
            raise RuntimeError("prime() must come before the first frame")
        if grays and self.cfg.extent_threshold > 0:
            self.background.prime(grays)

    def subtract(self, gray: np.ndarray) -> np.ndarray:
        """The KNN mask of the next frame (every frame, in order, from one thread)."""
        return self.knn.apply(gray)

    def push(self, index: int, gray: np.ndarray, frame: Any = None, decide: bool = True):
        """Add frame ``index``; returns the [(frame, Decision)] that are now ready."""
        return self.push_mask(index, gray, self.subtract(gray), frame, decide)

    def push_mask(
        self, index: int, gray: np.ndarray, mask: np.ndarray, frame: Any = None, decide: bool = True
    ):
        """Add frame ``index`` with its ``subtract`` mask; returns the ready (frame, Decision)s."""
        self.arrivals.append(self._arrive(index, gray, mask, frame, decide))
        ready = []
        while self.arrivals and self.arrivals[0].index + self.lookahead <= index:
            ready.append(self._judge(self.arrivals.popleft()))
        return [r for r in ready if r is not None]

    def flush(self):
        """Decide the frames still waiting at the end of the source."""
        ready = [self._judge(self.arrivals.popleft()) for _ in range(len(self.arrivals))]
        if self.judged is not None:
            ready.append(self._finalise(self.judged, None))
            self.judged = None
        return [r for r in ready if r is not None]

    def _arrive(self, index, gray, mask, frame, decide) -> Arrival:
        """The on-arrival stages: flood test, slow background, busy counts, ghosts. They work on
        the crop around the non-zero mask, small on all but flooded frames."""
        self.frames_seen += 1
        h, w = gray.shape
        points = cv2.findNonZero(mask)
        x, y, cw, ch = cv2.boundingRect(points) if points is not None else (0, 0, 0, 0)
        crop = mask[y : y + ch, x : x + cw]
        ys, xs = np.nonzero(crop)  # foreground and shadow
        is_fg = crop[ys, xs] == 255
        fg_ys, fg_xs = ys[is_fg], xs[is_fg]
        flood = len(fg_xs) > self.cfg.max_foreground * w * h
        if self.cfg.extent_threshold > 0:
            self.background.learn(gray, mask)
        active = np.zeros(cell_grid(h, w), bool)
        contrast, busy_px = None, np.zeros(0, np.int32)
        if flood:  # a lighting change or camera bump teaches the clutter map nothing
            origin, crop = (0, 0), np.zeros((0, 0), np.uint8)
        else:
            origin, crop = (x, y), crop.copy()
            active[
                cell_index(fg_ys + y, active.shape[0]), cell_index(fg_xs + x, active.shape[1])
            ] = True
            busy_px = ((ys + y) * w + (xs + x)).astype(np.int32)  # unique: += counts each once
            if self.cfg.extent_threshold > 0 and cw:
                contrast = self.background.contrast(
                    gray, (x, y, cw, ch), self.cfg.dilate_iterations
                )
                crop = drop_ghosts(crop, origin, *contrast)
        self.clutter.add(index, h * w, active, busy_px)
        return Arrival(
            frame, index, decide, flood, self.frames_seen, origin, crop, (h, w), contrast
        )

    def _judge(self, a: Arrival):
        """Judge ``a``; returns the now final (frame, Decision) of the frame before, if any."""
        busy = self.clutter.cells(a.index)
        share = None
        if not a.flood and busy.any():
            share = self.clutter.pixel_share(a.origin, a.mask.shape, a.shape[1])
        judged, self.track = judge(a, busy, share, self.track, self.cfg)
        before, self.judged = self.judged, judged
        return self._finalise(before, self.track.previous_box) if before else None

    def _finalise(self, j: Judgement, next_box):
        decision = finalise(j, next_box, self.warmup, self.cfg, self.size_map)
        return None if decision is None else (j.arrival.frame, decision)
