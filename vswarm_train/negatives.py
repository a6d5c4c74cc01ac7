"""Frames with no drone (``vswarm eval --negatives DIR``): what a detector takes for a drone
where there is none, counted as false positives per frame.

The flight stack tracks every detection it gets (reference §8), so a bird taken for a drone is
a neighbour to flock with: the rate that matters is the one at the confidence flown with. Of
those, the still ones (a street lamp's head, a camera on a pole: at one place in at least
``STILL_SHARE`` of its video's frames) are what the tracker confirms, frame after frame, where
one that comes and goes it mostly lets die: `vswarm simulate` takes both rates
(``false_positives``, ``still_false_positives`` in sensor.yaml). Since a higher confidence
trades drones found for fewer false positives, eval also draws that trade-off (recall on its
split against false positives per frame here, over the confidences) and names the lowest
confidence that keeps them within ``max_false_positives`` a frame.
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
from .metrics import F1_GRID
from .nms import COCO_MAX_DETS, postprocess
from .plots import SHEET_TILES, batch_sheet, xy_chart
from .sizes import flight_input
from .thresholds import DEPLOY_CONF, DEPLOY_IOU

# What a folder of negatives is read from; any other file in it (a README, a CSV) is skipped.
VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov", ".webm", ".m4v")
STILL_SHARE = 0.5  # a false positive at one place (IoU >= STILL_IOU) in this share of frames
STILL_IOU = 0.5
STILL_MIN_FRAMES = 4  # a source with fewer scored frames cannot show what stays
NEGATIVES_SHEET = "negatives.jpg"  # --negatives: the frames of the most confident false positives
NEGATIVES_CURVE = "negatives_curve.png"  # --negatives: recall against false positives per frame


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
    curve_rates: list[float] = field(default_factory=list)  # per frame above each ``curve`` cut


@torch.no_grad()
def false_positives_per_frame(
    predict,
    frames: Iterator[tuple[str, np.ndarray]],
    size: tuple[int, int],
    batch: int,
    confidences: Sequence[float],
    on_batch: Callable[[int], None] | None = None,
    keep: int = 0,
    curve: Sequence[float] = (),
) -> NegativeScores:
    """Detections per frame above each of ``confidences`` of ``predict`` on ``frames``
    stretched to ``size`` (width, height) as the flight stack feeds them, after NMS at the
    deployment IoU, how many of them are still (``still_count`` over the frames of each
    source: ``frames`` yields (source, gray)), and the ``keep`` frames of the most confident
    ones (their boxes above the lowest of ``confidences``). Every detection on a frame with
    no drone is a false positive. ``curve``: more confidences to count at, without the still
    count (its pairwise IoU at a low confidence would cost far more than the count).

    NMS before the confidence cut counts the same boxes as after it: a box is suppressed only
    by a higher-scoring one, which passes any cut the suppressed one passes."""
    width, height = size
    cuts = np.array([*confidences, *curve])
    floor = min(confidences)  # what the still count and the worst frames keep
    counts = np.zeros(len(cuts))
    n = 0
    worst: list[tuple[float, int, np.ndarray, np.ndarray]] = []  # a heap, least confident on top
    by_source: dict[str, list[np.ndarray]] = {}  # each frame's (k, 5) detections, per source

    def run(chunk: list[tuple[str, np.ndarray]]) -> None:
        inputs = np.stack([flight_input(g, width, height) for _, g in chunk])
        rows = predict(to_input(torch.from_numpy(inputs)[:, None], "cpu")).float().cpu()
        for k, d in enumerate(postprocess(rows, cuts.min(), DEPLOY_IOU, COCO_MAX_DETS)):
            all_boxes = d[:, :5].numpy()
            counts[:] += (all_boxes[:, 4:5] > cuts).sum(0)
            boxes = all_boxes[all_boxes[:, 4] > floor]
            scores = boxes[:, 4]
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
    rates = (counts / n).tolist()
    worst_frames = [(e[0], e[2], e[3]) for e in ranked]
    return NegativeScores(
        n, rates[: len(confidences)], still, worst_frames, rates[len(confidences) :]
    )


def still_count(frames: Sequence[np.ndarray], confidence: float) -> int:
    """Of one source's frames (each its (k, 5) detections [x1, y1, x2, y2, score]), the
    detections above ``confidence`` that are still (``still_flags``)."""
    return int(sum(f.sum() for f in still_flags(frames, confidence)))


def still_flags(frames: Sequence[np.ndarray], confidence: float) -> list[np.ndarray]:
    """Per frame of one source (each its (k, 5) detections [x1, y1, x2, y2, score]), which of
    its detections above ``confidence`` are still: a detection above it at the same place
    (IoU >= STILL_IOU) in at least STILL_SHARE of the frames, its own included. No
    detection is still where the source has fewer than STILL_MIN_FRAMES frames."""
    kept = [f[f[:, 4] > confidence, :4] for f in frames]
    sizes = [len(b) for b in kept]
    if len(frames) < STILL_MIN_FRAMES or not sum(sizes):
        return [np.zeros(n, bool) for n in sizes]
    boxes = np.concatenate(kept)
    frame_of = np.repeat(np.arange(len(kept)), sizes)
    overlaps = pairwise_iou(boxes, boxes) >= STILL_IOU  # (B, B)
    seen_in = np.zeros((len(boxes), len(kept)), bool)  # frames with a box at each one's place
    rows, cols = np.nonzero(overlaps)
    seen_in[rows, frame_of[cols]] = True
    return np.split(seen_in.mean(1) >= STILL_SHARE, np.cumsum(sizes)[:-1])


def score_negatives(predict, ecfg, report: dict, points, on_batch=None):
    """`vswarm eval`'s part (``ecfg`` its EvalConfig, ``report`` its metrics so far): false
    positives per frame on ``ecfg.negatives`` (frames with no drone) at the recommended
    confidence, the paper's and this split's best F1; the recommended one also goes into
    ``report["recommended"]``. Frames skipped as corrupt are named in "warnings".
    Also the trade-off at the confidences of ``points``, the split's operating points over
    ``F1_GRID`` ("curve": their P and R, and false positives per frame there) and "within":
    the lowest confidence whose rate is at most ``ecfg.max_false_positives``, the one of those
    with the most recall (both fall as the confidence rises), or None where none on the grid
    is.
    Returns (metrics.json's "negatives", the frames of the most confident false positives)."""
    media = negative_media(ecfg.negatives)
    every = ecfg.negatives_every
    batches = -(-expected_frames(media, every) // ecfg.batch)
    progress = None
    if on_batch:
        progress = lambda n: on_batch("negatives", -(-n // ecfg.batch), batches)  # noqa: E731
    at = {
        "recommended": report["recommended"]["confidence"],
        "deploy": DEPLOY_CONF,
        "best_f1": report["best_f1"]["confidence"],
    }
    warnings: list[str] = []
    found = false_positives_per_frame(
        predict,
        negative_frames(media, every, warnings.append),
        (ecfg.width, ecfg.height),
        ecfg.batch,
        list(at.values()),
        progress,
        keep=SHEET_TILES,
        curve=[q.confidence for q in points],
    )
    report["recommended"]["false_positives_per_frame"] = found.rates[0]
    report["recommended"]["still_false_positives_per_frame"] = found.still_rates[0]
    rates = zip(at.items(), found.rates, found.still_rates, strict=True)
    curve = []
    for q, rate in zip(points, found.curve_rates, strict=True):
        curve.append(
            {"confidence": q.confidence, "P": q.precision, "R": q.recall, "F1": q.f1, "rate": rate}
        )
    budget = {"max_false_positives": ecfg.max_false_positives}
    lowest = next((p for p in curve if p["rate"] <= ecfg.max_false_positives), None)
    within = budget | (lowest if lowest else {"confidence": None})
    return {
        "folder": str(ecfg.negatives),
        "frames": found.frames,
        "videos_every": every,
        "false_positives_per_frame": {
            k: {"confidence": c, "rate": r, "still": still} for (k, c), r, still in rates
        },
        "curve": curve,
        "within": within,
        "warnings": warnings,
    }, found.worst


def negatives_sheet(path: Path, worst, confidence: float) -> None:
    """The frames with no drone that hold the most confident false positives, as the network
    saw them, each box with its score: red at or above ``confidence`` (flown with: each one a
    neighbour the tracker follows), orange below."""
    images = np.stack([image for _, image, _ in worst])[:, None]  # one input size for all
    batch_sheet(path, images, np.zeros((0, 6)), [d for _, _, d in worst], strong=confidence)


def negatives_curve(path: Path, report: dict) -> None:
    """Recall on the split against false positives per frame with no drone, a point every
    0.05 of confidence, labelled at 0.1, 0.3 ... 0.9, the recommended confidence circled."""
    neg, rec = report["negatives"], report["recommended"]
    points = [p for p in neg["curve"] if round(100 * p["confidence"]) % 5 == 0]
    labels = [
        f"{p['confidence']:.1f}" if round(100 * p["confidence"]) % 20 == 10 else "" for p in points
    ]
    within = neg["within"]
    if within["confidence"] is None:
        what = (
            f"none of {F1_GRID[0]}-{F1_GRID[-1]} keeps false positives <= "
            f"{within['max_false_positives']:g}"
        )
    else:
        what = (
            f"<= {within['max_false_positives']:g} from {within['confidence']:.2f} (R "
            f"{within['R']:.2f})"
        )
    xy_chart(
        path,
        f"recall against false positives per frame with no drone; {what}",
        ("false positives per frame with no drone", "recall"),
        [(p["rate"], p["R"]) for p in points],
        labels=labels,
        marker=(rec["false_positives_per_frame"], rec["R"]),
        marker_label=f"recommended {rec['confidence']:.2f}",
    )


def within_line(within: dict) -> str:
    """The lowest confidence whose false positives per frame stay within the budget."""
    most = f"{within['max_false_positives']:g} false positives per frame with no drone"
    if within["confidence"] is None:
        return f"no confidence up to {F1_GRID[-1]} keeps to at most {most}"
    return (
        f"at most {most} from confidence {within['confidence']:.2f}: P {within['P']:.3f}  R "
        f"{within['R']:.3f} ({within['rate']:.4f}; `vswarm export --conf "
        f"{within['confidence']:.2f}` flies with it)"
    )
