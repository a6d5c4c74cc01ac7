"""Labelling speed: end-to-end `label_flight` frames/s on a 720x540 video against OpenCV KNN
`apply` alone on the same decoded frames, in the same run.

    .venv/bin/python bench/label_speed.py [--frames 900] [--repeats 3] [--threads N] [--jobs N]

Target (issue 2, restated in issue 28): end to end >= 0.8 of the pipeline's bound. Decoding,
KNN, the mask work and PNG writing run in their own threads; each is timed alone on the same
frames, and on C cores the pipeline can go no faster than its slowest stage nor than the
stages' CPU time over C. KNN alone is no bound once the other stages need more than the spare
cores (issue 2's ">= 0.8 of KNN alone" held only then). The shares of the CPU time are
recorded. Both are measured with OpenCV on one thread and with OpenCV's own thread count (one
per core), where KNN competes with the other stages for the cores. `--threads N` measures one
setting.

Flights per minute (`vswarm label --jobs`): 4 flights labelled by one job and by N processes
(default: the cores). One job already keeps more than one core busy (its threads), so N jobs
can speed it up by at most ``min(N, flights, cores / cores one job keeps busy)``: the speed-up
is judged against that bound (target >= 0.8). The exit status is 1 where the first thread
setting or the jobs miss their target.

The flight is 30 s (900 frames) by default: a frame's decision waits for the clutter window to
fill on its far side (half of `clutter_seconds`, 5 s), so the frames of the last 5 s of every
flight are decided after the subtractor is done, one after the other, with its core idle. That
is a fixed cost per flight: a sixth of the frames of a 30 s flight, half of a 10 s one
(`--frames 300`).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
from results import record

from vswarm_train.files import write_file
from vswarm_train.label.autolabel import label_dataset, label_flight
from vswarm_train.label.config import LabelConfig
from vswarm_train.label.labeller import FrameLabeller
from vswarm_train.label.parallel import default_jobs
from vswarm_train.label.sources import open_source
from vswarm_train.media import encode_image
from vswarm_train.synth import FlightConfig, write_flight

STAGES = ("decode", "knn", "mask", "png")  # the pipeline's threads, each timed alone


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
    parser.add_argument("--jobs", type=int, default=default_jobs(), help="processes (the cores)")
    args = parser.parse_args()
    settings = [args.threads] if args.threads is not None else [1, cv2.getNumThreads()]
    default_threads = cv2.getNumThreads()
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
        cv2.setNumThreads(default_threads)
        jobs_ratio = measure_jobs(Path(tmp) / "jobs", args.frames, args.jobs, cfg)
    return 0 if ratios[0] >= 0.8 and jobs_ratio >= 0.8 else 1


def measure_jobs(tmp: Path, frames: int, jobs: int, cfg: LabelConfig, flights: int = 4) -> float:
    """Flights per minute at 1 job and at ``jobs`` (``label_dataset``); print them and return
    the speed-up's share of its bound (see the module's docstring)."""
    videos = []
    for k in range(flights):
        write_flight(tmp / f"f{k}", FlightConfig(frames=frames, distractors=True), seed=20 + k)
        videos.append(next((tmp / f"f{k}").glob("flight.*")))
    names = [f"f{k}" for k in range(flights)]
    measured: dict[int, list[tuple[float, float]]] = {1: [], jobs: []}
    for j in measured:
        with timed(measured[j]):
            label_dataset(videos, tmp / f"ds{j}", cfg, names=names, jobs=j)
    (wall1, cpu1), (wall_n, _) = measured[1][0], measured[jobs][0]
    cores = default_jobs()
    busy = cpu1 / wall1  # cores one job keeps busy
    bound = min(jobs, flights, cores / busy)
    per_min = {1: flights * 60 / wall1, jobs: flights * 60 / wall_n}
    speedup = per_min[jobs] / per_min[1]
    what = f"{flights} flights of {frames} frames"
    record("label_speed", f"{what}, {jobs} jobs", per_min[jobs], "flights/min", "1 job", per_min[1])
    record(
        "label_speed",
        f"{what}: speed-up of {jobs} jobs",
        speedup,
        "x",
        f"its bound min(jobs, flights, {cores} cores / {busy:.2f} one job keeps busy)",
        bound,
        ">= 0.8",
    )
    print(f"{what}: 1 job {per_min[1]:.1f} flights/min (busy {busy:.2f} cores), {jobs} jobs")
    print(f"  {per_min[jobs]:.1f} flights/min: speed-up {speedup:.2f} of a bound {bound:.2f}")
    return speedup / bound


def measure(video: Path, frames: list, cfg: LabelConfig, repeats: int, out: Path) -> float:
    """Print the frames/s of each side at the current OpenCV thread count; return the ratio.

    Beside the end-to-end rate, each stage of the pipeline is timed alone on the same frames:
    decoding, KNN, the mask work (every labeller stage after KNN: the decisions), and PNG
    writing of the labelled frames. The stages run in their own threads, so on C cores the
    pipeline can go no faster than the slowest stage (wall time) nor than the stages' CPU time
    over C: ``bound = n / max(slowest stage, CPU time / C)``. End to end is judged against it.
    """
    times: dict[str, list[tuple[float, float]]] = {k: [] for k in (*STAGES, "e2e")}
    masks: list = []
    for r in range(repeats):
        with timed(times["decode"]):
            for _ in open_source(video).frames():
                pass
        knn = new_knn(cfg)
        with timed(times["knn"]):
            masks = [knn.apply(f) for f in frames]
        with timed(times["mask"]):
            labelled = decide_on_masks(frames, masks, cfg, open_source(video).fps)
        (out / f"png{r}").mkdir(parents=True)
        with timed(times["png"]):
            for i in labelled:
                write_file(out / f"png{r}" / f"{i:06d}.png", encode_image(frames[i], ".png"))
        with timed(times["e2e"]):
            result = label_flight(open_source(video), out / f"ds{r}", cfg)
    n, cores = len(frames), os.cpu_count() or 1
    wall = {k: min(w for w, _ in v) for k, v in times.items()}
    cpu = {k: min(c for _, c in v) for k, v in times.items()}  # core-seconds, all threads
    work = sum(cpu[k] for k in STAGES)
    bound_fps = n / max(max(wall[k] for k in STAGES), work / cores)
    knn_fps, e2e_fps = n / wall["knn"], n / wall["e2e"]
    threads = cv2.getNumThreads()
    record(
        "label_speed",
        f"vswarm label end to end, OpenCV threads {threads}",
        e2e_fps,
        "frames/s",
        "KNN apply alone",
        knn_fps,
        "-",
    )
    record(
        "label_speed",
        f"vswarm label end to end, OpenCV threads {threads}",
        e2e_fps,
        "frames/s",
        f"pipeline bound on {cores} cores",
        bound_fps,
        ">= 0.8",
    )
    for k, what in (("knn", "KNN"), ("mask", "mask work"), ("png", "PNG writing")):
        record(
            "label_speed",
            f"share of the work in {what}, OpenCV threads {threads}",
            cpu[k] / work,
            "share",
        )
    print(f"OpenCV threads {threads} ({result.labelled} frames labelled, PNG written)")
    for k in STAGES:
        share = 100 * cpu[k] / work
        print(f"  {k:7s} alone {n / wall[k]:7.1f} frames/s  {share:5.1f} % of the CPU time")
    print(f"  bound on {cores} cores: {bound_fps:.1f} frames/s (slowest stage, or work / cores)")
    print(f"  vswarm label end to end: {e2e_fps:.1f} frames/s")
    ratio = e2e_fps / bound_fps
    print(f"  ratio to the bound {ratio:.2f} (target >= 0.8); to KNN alone {e2e_fps / knn_fps:.2f}")
    return ratio


@contextlib.contextmanager
def timed(into: list[tuple[float, float]]) -> Iterator[None]:
    """Append (wall seconds, CPU seconds of the process, all threads) of the block to ``into``."""
    wall, cpu = time.perf_counter(), time.process_time()
    yield
    into.append((time.perf_counter() - wall, time.process_time() - cpu))


def decide_on_masks(frames: list, masks: list, cfg: LabelConfig, fps: float | None) -> list[int]:
    """The labeller's stages after KNN over precomputed masks; the indices it labels."""
    labeller = FrameLabeller(cfg, fps)
    labeller.prime(frames[: labeller.prime_frames])
    ready = []
    for i, (gray, mask) in enumerate(zip(frames, masks, strict=True)):
        ready += labeller.push_mask(i, gray, mask, i)
    ready += labeller.flush()
    return [i for i, decision in ready if decision.labelled]


def new_knn(cfg: LabelConfig):
    knn = cv2.createBackgroundSubtractorKNN(
        history=cfg.history, dist2Threshold=cfg.dist2_threshold, detectShadows=True
    )
    knn.setShadowThreshold(cfg.shadow_threshold)  # as the labeller's
    return knn


if __name__ == "__main__":
    sys.exit(main())
