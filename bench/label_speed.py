"""Labelling speed: end-to-end `label_flight` frames/s on a 720x540 video against OpenCV KNN
`apply` alone on the same decoded frames, in the same run.

    .venv/bin/python bench/label_speed.py [--frames 900] [--repeats 3] [--threads N]

Target (issue 2): end to end >= 0.8 of KNN alone (decoding, morphology, PNG encoding and writing
overlap the sequential subtractor). Both sides are measured twice: with OpenCV on one thread (the
subtractor sequential, as the target puts it) and with OpenCV's own thread count (one per core),
where KNN alone takes every core and the rest of the work can only share them. `--threads N`
measures one setting. The exit status is that of the first setting measured.

The flight is 30 s (900 frames) by default: a frame's decision waits for the clutter window to
fill on its far side (half of `clutter_seconds`, 5 s), so the frames of the last 5 s of every
flight are decided after the subtractor is done, one after the other, with its core idle. That
is a fixed cost per flight: a sixth of the frames of a 30 s flight, half of a 10 s one
(`--frames 300`).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
from results import record

from vswarm_train.label.autolabel import label_flight
from vswarm_train.label.config import LabelConfig
from vswarm_train.label.sources import open_source
from vswarm_train.synth import FlightConfig, write_flight


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=900)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help="cv2.setNumThreads for both sides (default: 1, then OpenCV's, one per core)",
    )
    args = parser.parse_args()
    settings = [args.threads] if args.threads is not None else [1, cv2.getNumThreads()]
    cfg = LabelConfig()
    ratios = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "flight"
        write_flight(folder, FlightConfig(frames=args.frames, distractors=True), seed=5)
        video = next(folder.glob("flight.*"))
        frames = [f.image for f in open_source(video).frames()]
        print(f"{len(frames)} frames 720x540, best of {args.repeats}")
        for threads in settings:
            cv2.setNumThreads(threads)
            ratios.append(measure(video, frames, cfg, args.repeats, Path(tmp) / f"t{threads}"))
    return 0 if ratios[0] >= 0.8 else 1


def measure(video: Path, frames: list, cfg: LabelConfig, repeats: int, out: Path) -> float:
    """Print the frames/s of each side at the current OpenCV thread count; return the ratio."""
    knn_times, decode_knn_times, e2e_times = [], [], []
    for r in range(repeats):
        knn, t0 = new_knn(cfg), time.perf_counter()
        for f in open_source(video).frames():
            knn.apply(f.image)
        decode_knn_times.append(time.perf_counter() - t0)
        knn, t0 = new_knn(cfg), time.perf_counter()
        for f in frames:
            knn.apply(f)
        knn_times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        result = label_flight(open_source(video), out / f"ds{r}", cfg)
        e2e_times.append(time.perf_counter() - t0)
    n = len(frames)
    knn_fps, decode_knn_fps, e2e_fps = (
        n / min(t) for t in (knn_times, decode_knn_times, e2e_times)
    )
    ratio = e2e_fps / knn_fps
    record(
        "label_speed",
        f"vswarm label end to end, OpenCV threads {cv2.getNumThreads()}",
        e2e_fps,
        "frames/s",
        "KNN apply alone",
        knn_fps,
        ">= 0.8",
    )
    print(f"OpenCV threads {cv2.getNumThreads()} ({result.labelled} frames labelled, PNG written)")
    print(f"  KNN apply alone (decoded frames): {knn_fps:.1f} frames/s")
    print(f"  decode + KNN apply, one after the other: {decode_knn_fps:.1f} frames/s")
    print(f"  vswarm label end to end: {e2e_fps:.1f} frames/s")
    print(
        f"  ratio to KNN alone {ratio:.2f} (target >= 0.8); to decode + KNN "
        f"{e2e_fps / decode_knn_fps:.2f}"
    )
    return ratio


def new_knn(cfg: LabelConfig):
    knn = cv2.createBackgroundSubtractorKNN(
        history=cfg.history, dist2Threshold=cfg.dist2_threshold, detectShadows=True
    )
    knn.setShadowThreshold(cfg.shadow_threshold)  # as the labeller's
    return knn


if __name__ == "__main__":
    sys.exit(main())
