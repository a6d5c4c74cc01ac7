"""The two backgrounds a frame is compared with: OpenCV's KNN model and a slow running average.

KNN (reference §1: history 10, dist2 500) gives the foreground mask, 255 foreground and 127
shadow. Its shadow ratio is 0.9, not OpenCV's 0.5 (``LabelConfig.shadow_threshold``). KNN learns
within its history, so it absorbs a hovering drone and, right after the drone flies on, calls
the sky where it was foreground (a ghost). The slow background does not learn what KNN absorbs
quickly: foreground where the frame matches it is a ghost (``drop_ghosts``), and pixels off it by
``extent_threshold`` are the faint rotors and edges a box grows over (``contrast``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from .config import LabelConfig

KNN_RNG_SEED = 0  # OpenCV RNG seed at the start of each flight (reproducible labels)
BACKGROUND_RATE = 0.05  # running-average rate where a pixel is near the slow background ...
# ... and where it differs from it by extent_threshold or more: slow, so that a drone KNN has
# absorbed (hovering, slow) does not enter it and leave a trail of faint pixels behind.
BACKGROUND_FAR_RATE = 0.015
PRIME_SAMPLES = 9  # most first frames, evenly spaced, the slow background starts as the median of


class KnnSubtractor:
    """OpenCV's KNN subtractor with the labeller's settings, seeded per flight.

    Every frame of the flight goes through ``apply`` in order, from one thread (a run calls it
    on a thread of its own, overlapping the decisions).
    """

    def __init__(self, cfg: LabelConfig, history: int):
        self.knn = cv2.createBackgroundSubtractorKNN(
            history=history, dist2Threshold=cfg.dist2_threshold, detectShadows=True
        )
        self.knn.setShadowThreshold(cfg.shadow_threshold)
        self.seeded = False

    def apply(self, gray: np.ndarray) -> np.ndarray:
        """The KNN mask of the next frame: 255 foreground, 127 shadow, 0 background."""
        if not self.seeded:
            # KNN draws from the calling thread's global OpenCV RNG: started afresh per flight,
            # a flight's labels depend on its frames and settings, not on what ran before.
            cv2.setRNGSeed(KNN_RNG_SEED)
            self.seeded = True
        return self.knn.apply(gray)


class SlowBackground:
    """A running average of the frames, learnt only where KNN saw background, and slowly.

    Rules: a pixel near the average is learnt at BACKGROUND_RATE; one far from it only once KNN
    has called it background for longer than its ``history`` (until then KNN may have absorbed
    a hovering drone), and then at BACKGROUND_FAR_RATE. A pixel's background is unknown until
    ``prime`` sets it, or until KNN first calls it background, when it takes that frame's value.
    """

    def __init__(self, extent_threshold: float, history: int):
        self.extent_threshold = extent_threshold
        self.history = history
        self.mean: np.ndarray | None = None  # float32
        self.since: np.ndarray | None = None  # per pixel, frames since foreground (uint8, <= 255)
        self.known: np.ndarray | None = None  # uint8, 255 where the background is known

    def prime(self, grays: Sequence[np.ndarray]) -> None:
        """Start as the per-pixel median of ``grays``, the flight's first frames (up to
        PRIME_SAMPLES of them, evenly spaced): the background wherever the drone moved on within
        them, where KNN, which starts from the first frame, keeps a ghost of the drone."""
        step = max(1, math.ceil(len(grays) / PRIME_SAMPLES))
        median = np.median(np.stack(grays[::step]), axis=0)
        self.mean = median.astype(np.float32)
        self.since = np.zeros(median.shape, np.uint8)
        self.known = np.full(median.shape, 255, np.uint8)

    def learn(self, gray: np.ndarray, mask: np.ndarray) -> None:
        """Update with frame ``gray`` and its KNN ``mask``."""
        if self.mean is None:
            self.mean = np.zeros(gray.shape, np.float32)
            self.since = np.zeros(gray.shape, np.uint8)
            self.known = np.zeros(gray.shape, np.uint8)
        self.since = cv2.add(self.since, 1)  # saturates at 255
        self.since[mask > 0] = 0
        still = cv2.compare(self.since, 0, cv2.CMP_GT)
        settled = cv2.compare(self.since, min(254, self.history), cv2.CMP_GT)
        diff = cv2.absdiff(gray.astype(np.float32), self.mean)
        near = cv2.compare(diff, self.extent_threshold, cv2.CMP_LT)
        known = self.known
        for rate, where in (
            (BACKGROUND_RATE, still & near),
            (BACKGROUND_FAR_RATE, settled & ~near),
        ):
            cv2.accumulateWeighted(gray, self.mean, rate, mask=where & known)
        first = still & ~known
        self.mean[first > 0] = gray[first > 0]
        self.known = known | still

    def contrast(self, gray: np.ndarray, rect, reach: int) -> tuple[tuple[int, int], np.ndarray]:
        """((x, y), bool crop): the pixels of ``rect`` (x, y, w, h) padded by ``reach`` that
        differ from the slow background by ``extent_threshold``, or whose background is unknown
        (there KNN's word stands)."""
        h, w = gray.shape
        x, y, cw, ch = rect
        x0, y0 = max(0, x - reach), max(0, y - reach)
        x1, y1 = min(w, x + cw + reach), min(h, y + ch + reach)
        bg = self.mean[y0:y1, x0:x1]
        diff = np.abs(gray[y0:y1, x0:x1].astype(np.float32) - bg) >= self.extent_threshold
        diff |= self.known[y0:y1, x0:x1] == 0
        return (x0, y0), diff


def drop_ghosts(
    crop: np.ndarray,
    origin: tuple[int, int],
    contrast_origin: tuple[int, int],
    contrast: np.ndarray,
) -> np.ndarray:
    """``crop`` (a mask crop, top-left at ``origin``) zeroed where the frame does not differ
    from the slow background (``contrast``, a bool crop at ``contrast_origin`` that covers it):
    there KNN's foreground is a ghost of what it absorbed, not something moving."""
    (x, y), (cx, cy), (ch, cw) = origin, contrast_origin, crop.shape
    moved = contrast[y - cy : y - cy + ch, x - cx : x - cx + cw]
    return np.where(moved, crop, np.uint8(0))
