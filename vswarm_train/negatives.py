"""Frames with no drone (``vswarm eval --negatives DIR``): what a detector takes for a drone
where there is none, counted as false positives per frame.

The flight stack tracks every detection it gets (reference §8), so a bird taken for a drone is
a neighbour to flock with: the rate that matters is the one at the confidence flown with.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .data import read_gray, to_input
from .errors import VswarmError
from .formats import IMAGE_SUFFIXES, FormatError
from .label.sources import VideoSource, natural_key
from .nms import COCO_MAX_DETS, postprocess
from .sizes import flight_input
from .thresholds import DEPLOY_IOU

# What a folder of negatives is read from; any other file in it (a README, a CSV) is skipped.
VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov", ".webm", ".m4v")


class NegativesError(VswarmError, ValueError):
    """A negatives folder that holds no frame to score."""


def negative_media(folder: Path) -> list[Path]:
    """The images and videos under ``folder`` (recursively, in natural order); raises
    NegativesError where it is not a folder or holds neither."""
    folder = Path(folder)
    if not folder.is_dir():
        raise NegativesError(f"{folder}: not a folder (of frames or videos with no drone)")
    files = sorted((p for p in folder.rglob("*") if p.is_file()), key=natural_key)
    media = [p for p in files if p.suffix.lower() in IMAGE_SUFFIXES + VIDEO_SUFFIXES]
    if not media:
        raise NegativesError(
            f"{folder}: holds no image ({', '.join(IMAGE_SUFFIXES)}) and no video "
            f"({', '.join(VIDEO_SUFFIXES)})"
        )
    return media


def expected_frames(media: Sequence[Path], every: int) -> int:
    """Frames ``negative_frames`` should yield (from the videos' frame counts), for progress."""
    return sum(
        1 if p.suffix.lower() in IMAGE_SUFFIXES else -(-len(VideoSource(p)) // every) for p in media
    )


def negative_frames(
    media: Sequence[Path], every: int, warn: Callable[[str], None]
) -> Iterator[np.ndarray]:
    """Each image of ``media`` and every ``every``-th frame of each video, gray. A corrupt
    image or frame is skipped with a ``warn`` line naming it."""
    for path in media:
        if path.suffix.lower() in IMAGE_SUFFIXES:
            try:
                yield read_gray(path)
            except FormatError as e:
                warn(f"{e}: skipped")
            continue
        video = VideoSource(path)
        video.on_warning = warn
        for frame in video.frames():
            if frame.index % every == 0:
                yield frame.image


@dataclass
class NegativeScores:
    """What ``false_positives_per_frame`` found."""

    frames: int  # scored
    rates: list[float]  # detections per frame above each confidence asked
    # the frames of the most confident false positives, most confident first: (score, the
    # frame as the network saw it (H, W) uint8, its (k, 5) boxes [x1, y1, x2, y2 in input px,
    # score] above the lowest confidence asked)
    worst: list[tuple[float, np.ndarray, np.ndarray]] = field(default_factory=list)


@torch.no_grad()
def false_positives_per_frame(
    predict,
    frames: Iterator[np.ndarray],
    size: tuple[int, int],
    batch: int,
    confidences: Sequence[float],
    on_batch: Callable[[int], None] | None = None,
    keep: int = 0,
) -> NegativeScores:
    """Detections per frame above each of ``confidences`` of ``predict`` on ``frames``
    stretched to ``size`` (width, height) as the flight stack feeds them, after NMS at the
    deployment IoU, and the ``keep`` frames of the most confident ones. Every detection on a
    frame with no drone is a false positive.

    NMS before the confidence cut counts the same boxes as after it: a box is suppressed only
    by a higher-scoring one, which passes any cut the suppressed one passes."""
    width, height = size
    counts = np.zeros(len(confidences))
    n = 0
    worst: list[tuple[float, int, np.ndarray, np.ndarray]] = []  # a heap, least confident on top

    def run(chunk: list[np.ndarray]) -> None:
        inputs = np.stack([flight_input(g, width, height) for g in chunk])
        rows = predict(to_input(torch.from_numpy(inputs)[:, None], "cpu")).float().cpu()
        for k, d in enumerate(postprocess(rows, min(confidences), DEPLOY_IOU, COCO_MAX_DETS)):
            scores = d[:, 4].numpy()
            counts[:] += [(scores > c).sum() for c in confidences]
            if keep and len(scores):
                entry = (float(scores.max()), n + k, inputs[k], d[:, :5].numpy())
                (heapq.heappush if len(worst) < keep else heapq.heappushpop)(worst, entry)

    chunk: list[np.ndarray] = []
    for gray in frames:
        chunk.append(gray)
        if len(chunk) == batch:
            run(chunk)
            n += len(chunk)
            chunk = []
            if on_batch:
                on_batch(n)
    if chunk:
        run(chunk)
        n += len(chunk)
    if n == 0:
        raise NegativesError("no frame of the negatives could be read")
    ranked = sorted(worst, key=lambda e: (-e[0], e[1]))
    return NegativeScores(n, (counts / n).tolist(), [(e[0], e[2], e[3]) for e in ranked])
