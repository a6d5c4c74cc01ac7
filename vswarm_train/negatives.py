"""Frames with no drone (``vswarm eval --negatives DIR``): what a detector takes for a drone
where there is none, counted as false positives per frame.

The flight stack tracks every detection it gets (reference §8), so a bird taken for a drone is
a neighbour to flock with: the rate that matters is the one at the confidence flown with. Of
those, the still ones (a street lamp's head, a camera on a pole: at one place in at least
``STILL_SHARE`` of its video's frames) are what the tracker confirms, frame after frame, where
one that comes and goes it mostly lets die: `vswarm simulate` takes both rates
(``false_positives``, ``still_false_positives`` in sensor.yaml).
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .boxes import pairwise_iou
from .data import read_gray, to_input
from .errors import VswarmError
from .formats import IMAGE_SUFFIXES, FormatError
from .label.sources import VideoSource, natural_key
from .nms import COCO_MAX_DETS, postprocess
from .sizes import flight_input
from .thresholds import DEPLOY_IOU

# What a folder of negatives is read from; any other file in it (a README, a CSV) is skipped.
VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov", ".webm", ".m4v")
STILL_SHARE = 0.5  # a false positive at one place (IoU >= STILL_IOU) in this share of frames
STILL_IOU = 0.5
STILL_MIN_FRAMES = 4  # a source with fewer scored frames cannot show what stays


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
) -> Iterator[tuple[str, np.ndarray]]:
    """Each image of ``media`` and every ``every``-th frame of each video, gray, with its
    source: the video, or the image's folder (a folder of frames is one camera's). A corrupt
    image or frame is skipped with a ``warn`` line naming it."""
    for path in media:
        if path.suffix.lower() in IMAGE_SUFFIXES:
            try:
                yield str(path.parent), read_gray(path)
            except FormatError as e:
                warn(f"{e}: skipped")
            continue
        video = VideoSource(path)
        video.on_warning = warn
        for frame in video.frames():
            if frame.index % every == 0:
                yield str(path), frame.image


@dataclass
class NegativeScores:
    """What ``false_positives_per_frame`` found."""

    frames: int  # scored
    rates: list[float]  # detections per frame above each confidence asked
    still_rates: list[float]  # of those, the still ones (``still_count``) per frame
    # the frames of the most confident false positives, most confident first: (score, the
    # frame as the network saw it (H, W) uint8, its (k, 5) boxes [x1, y1, x2, y2 in input px,
    # score] above the lowest confidence asked)
    worst: list[tuple[float, np.ndarray, np.ndarray]] = field(default_factory=list)


@torch.no_grad()
def false_positives_per_frame(
    predict,
    frames: Iterator[tuple[str, np.ndarray]],
    size: tuple[int, int],
    batch: int,
    confidences: Sequence[float],
    on_batch: Callable[[int], None] | None = None,
    keep: int = 0,
) -> NegativeScores:
    """Detections per frame above each of ``confidences`` of ``predict`` on ``frames``
    stretched to ``size`` (width, height) as the flight stack feeds them, after NMS at the
    deployment IoU, how many of them are still (``still_count`` over the frames of each
    source: ``frames`` yields (source, gray)), and the ``keep`` frames of the most confident
    ones. Every detection on a frame with no drone is a false positive.

    NMS before the confidence cut counts the same boxes as after it: a box is suppressed only
    by a higher-scoring one, which passes any cut the suppressed one passes."""
    width, height = size
    counts = np.zeros(len(confidences))
    n = 0
    worst: list[tuple[float, int, np.ndarray, np.ndarray]] = []  # a heap, least confident on top
    by_source: dict[str, list[np.ndarray]] = {}  # each frame's (k, 5) detections, per source

    def run(chunk: list[tuple[str, np.ndarray]]) -> None:
        inputs = np.stack([flight_input(g, width, height) for _, g in chunk])
        rows = predict(to_input(torch.from_numpy(inputs)[:, None], "cpu")).float().cpu()
        for k, d in enumerate(postprocess(rows, min(confidences), DEPLOY_IOU, COCO_MAX_DETS)):
            boxes = d[:, :5].numpy()
            scores = boxes[:, 4]
            counts[:] += [(scores > c).sum() for c in confidences]
            by_source.setdefault(chunk[k][0], []).append(boxes)
            if keep and len(scores):
                entry = (float(scores.max()), n + k, inputs[k], boxes)
                (heapq.heappush if len(worst) < keep else heapq.heappushpop)(worst, entry)

    chunk: list[tuple[str, np.ndarray]] = []
    for source_and_gray in frames:
        chunk.append(source_and_gray)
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
    still = [sum(still_count(f, c) for f in by_source.values()) / n for c in confidences]
    return NegativeScores(n, (counts / n).tolist(), still, [(e[0], e[2], e[3]) for e in ranked])


def still_count(frames: Sequence[np.ndarray], confidence: float) -> int:
    """Of one source's frames (each its (k, 5) detections [x1, y1, x2, y2, score]), the
    detections above ``confidence`` that are still: a detection above it at the same place
    (IoU >= STILL_IOU) in at least STILL_SHARE of the frames, its own included. None where
    the source has fewer than STILL_MIN_FRAMES frames."""
    if len(frames) < STILL_MIN_FRAMES:
        return 0
    kept = [f[f[:, 4] > confidence, :4] for f in frames]
    boxes = np.concatenate(kept)
    if not len(boxes):
        return 0
    frame_of = np.repeat(np.arange(len(kept)), [len(b) for b in kept])
    overlaps = pairwise_iou(boxes, boxes) >= STILL_IOU  # (B, B)
    seen_in = np.zeros((len(boxes), len(kept)), bool)  # frames with a box at each one's place
    rows, cols = np.nonzero(overlaps)
    seen_in[rows, frame_of[cols]] = True
    return int((seen_in.mean(1) >= STILL_SHARE).sum())
