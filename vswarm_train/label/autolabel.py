"""The labelling run: each source through the labeller, one flight of a YOLO dataset out
(``dataset`` for the layout), and the size-map calibration against hand boxes.

A flight is written to a hidden temporary folder and moved into place only when complete, so an
interrupted run leaves no half flight; an existing flight is replaced only with ``overwrite``.
"""

from __future__ import annotations

import itertools
import json
import queue
import threading
from collections.abc import Callable, Generator, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import numpy as np

from ..boxes import BoxXYXY
from ..errors import SettingsError, VswarmError
from ..faults import kill_point
from ..files import atomic_write_text, write_file
from ..formats import coco_document, format_yolo_line, labelme_document, write_json
from ..media import encode_image
from ..runs import staged_folder
from .compare import load_labels
from .config import Decision, LabelConfig
from .dataset import (
    LAYOUT_FOLDERS,
    DatasetError,
    dataset_lock,
    flight_exists,
    move_flight_into_place,
    recover_dataset,
    update_data_yaml,
)
from .labeller import FrameLabeller
from .parallel import WorkerDied, run_in_order
from .report import ContactSheet, FlightResult, report_csv
from .select import selected_frames
from .size_map import SizeMap, fit_size_map
from .sources import Frame, FrameSource, SourceError, open_source

T = TypeVar("T")


class CalibrationError(VswarmError, ValueError):
    """Too few labelled frames on the reference boxes to fit a size map."""


def _prefetch(items: Iterator[T], depth: int = 8) -> Iterator[T]:
    """Run ``items`` (decoding, the subtractor) in a background thread, ``depth`` items ahead."""
    q: queue.Queue = queue.Queue(maxsize=depth)
    done = object()
    stop = threading.Event()

    def work() -> None:
        try:
            for item in items:
                if stop.is_set():
                    return
                q.put(item)
            q.put(done)
        except BaseException as e:  # handed to the consumer, which re-raises it
            q.put(e)
        finally:
            if isinstance(items, Generator):
                items.close()  # here, in the thread that ran it: its own clean-up runs now

    t = threading.Thread(target=work, daemon=True)
    t.start()
    try:
        while True:
            item = q.get()
            if item is done:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        while t.is_alive():  # unblock a producer waiting on a full queue
            try:
                q.get_nowait()
            except queue.Empty:
                t.join(0.05)


def _write_png(path: Path, image: np.ndarray) -> None:
    # Plain write: the flight's temporary folder, moved into place whole, is the atomic unit.
    write_file(path, encode_image(image, ".png"))


def _write_frame(tmp: Path, flight: str, stem: str, image: np.ndarray, box: BoxXYXY) -> None:
    """PNG, YOLO txt and LabelMe JSON of one accepted frame (run in the writer pool)."""
    h, w = image.shape
    _write_png(tmp / "images" / f"{stem}.png", image)
    write_file(tmp / "labels" / f"{stem}.txt", (format_yolo_line(0, box, w, h) + "\n").encode())
    doc = labelme_document(f"../../images/{flight}/{stem}.png", w, h, [box])
    write_file(tmp / "labelme" / f"{stem}.json", (json.dumps(doc, indent=2) + "\n").encode())


def _write_background(tmp: Path, flight: str, stem: str, image: np.ndarray) -> None:
    """PNG, empty YOLO txt and LabelMe JSON without shapes of one frame with no drone."""
    h, w = image.shape
    _write_png(tmp / "images" / f"{stem}.png", image)
    write_file(tmp / "labels" / f"{stem}.txt", b"")
    doc = labelme_document(f"../../images/{flight}/{stem}.png", w, h, [])
    write_file(tmp / "labelme" / f"{stem}.json", (json.dumps(doc, indent=2) + "\n").encode())


def label_flight(
    source: FrameSource,
    root: Path,
    cfg: LabelConfig,
    *,
    size_map: SizeMap | None = None,
    overwrite: bool = False,
    progress: Callable[[int], None] | None = None,
    writer_threads: int = 1,
    background: bool = False,
) -> FlightResult:
    """Label one source into flight ``source.name`` of the dataset at ``root``; with
    ``background`` the source films no drone, and every ``cfg.every``-th frame is written as
    a background image (``background_frames``).

    ``progress`` is called with the number of source frames handled so far.
    """
    root = Path(root)
    name = source.name
    if flight_exists(root, name) and not overwrite:
        raise DatasetError(
            f"{root}: flight {name!r} exists already (pass `overwrite=True` to replace it)"
        )
    result = FlightResult(name)
    coco_images: list[tuple[str, int, int, Sequence[BoxXYXY]]] = []
    sheet = ContactSheet()
    pending: list[Future] = []
    # A flight's files go to five folders of the dataset: staged together, then moved.
    with staged_folder(
        root / name, place=lambda tmp: move_flight_into_place(tmp, root, name)
    ) as tmp:
        for folder in LAYOUT_FOLDERS:
            (tmp / folder).mkdir(parents=True)
        decided = (
            background_frames(source, cfg, result, progress)
            if background
            else decide_frames(source, cfg, size_map, result, progress)
        )
        if cfg.select and not background:
            decided = selected_frames(source, decided, cfg, result)
        with ThreadPoolExecutor(max_workers=writer_threads) as pool:
            for frame, decision in decided:
                sheet.offer(frame, decision)
                stem = f"frame_{frame.index:06d}"
                h, w = frame.image.shape
                if decision.status == "background":
                    pending.append(pool.submit(_write_background, tmp, name, stem, frame.image))
                    coco_images.append((f"images/{name}/{stem}.png", w, h, []))
                elif decision.labelled:
                    box = decision.box
                    pending.append(pool.submit(_write_frame, tmp, name, stem, frame.image, box))
                    coco_images.append((f"images/{name}/{stem}.png", w, h, [box]))
                if len(pending) > 64:
                    done = {f for f in pending if f.done()}
                    for f in done:
                        f.result()  # re-raise a failed write now, not at the end
                    pending = [f for f in pending if f not in done]
            for f in pending:
                f.result()
        if result.frames_read == 0:
            raise SourceError(
                f"{source.path}: no frame could be decoded ({source.corrupt_frames} corrupt)"
            )
        write_json(tmp / "annotations.json", coco_document(coco_images))
        atomic_write_text(tmp / "report.csv", report_csv(result))
        _write_png(tmp / "sheet.png", sheet.render())
        cfg.save(tmp / "settings.yaml", size_map, fps=source.fps)
    return result


# ---------------------------------------------------------------------------------------------
# The labeller over one source


def decide_frames(
    source: FrameSource,
    cfg: LabelConfig,
    size_map: SizeMap | None,
    result: FlightResult,
    progress: Callable[[int], None] | None = None,
) -> Iterator[tuple[Frame, Decision]]:
    """Run the labeller over ``source``; yield each decided frame, recording it in ``result``."""
    labeller = FrameLabeller(cfg, source.fps, size_map)

    def record(ready: list[tuple[Frame, Decision]]) -> Iterator[tuple[Frame, Decision]]:
        for frame, decision in ready:
            result.decisions.append((frame.index, frame.time, decision))
            yield frame, decision

    # Three threads: decoding, the subtractor, and (here) the decisions, so the subtractor,
    # which must see the frames one after the other, never waits for the other two. The first
    # frames wait here, subtracted meanwhile, until the slow background is started from them.
    subtracted = _prefetch(_subtracted(source.frames(), labeller, cfg.max_frames))
    first = list(itertools.islice(subtracted, labeller.prime_frames))
    labeller.prime([frame.image for frame, _ in first])
    for frame, mask in itertools.chain(first, subtracted):
        result.frames_read += 1
        if result.image_size is None:
            result.image_size = (frame.image.shape[1], frame.image.shape[0])
        decide = frame.index % cfg.every == 0
        yield from record(labeller.push_mask(frame.index, frame.image, mask, frame, decide))
        if progress:
            progress(result.frames_read)
    yield from record(labeller.flush())
    result.corrupt_frames = source.corrupt_frames


def background_frames(
    source: FrameSource,
    cfg: LabelConfig,
    result: FlightResult,
    progress: Callable[[int], None] | None = None,
) -> Iterator[tuple[Frame, Decision]]:
    """Every ``cfg.every``-th frame of a source with no drone in it (birds, aircraft, empty
    sky), decided "background" with no subtraction: training sees it with no box, as
    Ultralytics' background images (an empty label file)."""
    frames = itertools.islice(source.frames(), cfg.max_frames)
    for frame in frames:
        result.frames_read += 1
        if result.image_size is None:
            result.image_size = (frame.image.shape[1], frame.image.shape[0])
        if frame.index % cfg.every == 0:
            decision = Decision("background", "", None)
            result.decisions.append((frame.index, frame.time, decision))
            yield frame, decision
        if progress:
            progress(result.frames_read)
    result.corrupt_frames = source.corrupt_frames


def _subtracted(
    frames: Iterator[Frame], labeller: FrameLabeller, max_frames: int | None
) -> Iterator[tuple[Frame, np.ndarray]]:
    """(frame, KNN mask) of each frame below ``max_frames``, decoded a thread ahead."""
    decoded = _prefetch(frames)
    try:
        for frame in decoded:
            if max_frames is not None and frame.index >= max_frames:
                return
            kill_point("label.read")
            yield frame, labeller.subtract(frame.image)
    finally:
        decoded.close()


def run_labeller(
    source: FrameSource,
    cfg: LabelConfig,
    size_map: SizeMap | None = None,
    progress: Callable[[int], None] | None = None,
) -> FlightResult:
    """Decide every frame of ``source`` without writing anything (calibration, benchmarks)."""
    result = FlightResult(source.name)
    for _ in decide_frames(source, cfg, size_map, result, progress):
        pass
    return result


@dataclass
class Calibration:
    """A fitted size map with the pairs it was fitted on and the mean IoU before and after."""

    size_map: SizeMap
    pairs: int
    iou_before: float
    iou_after: float


# ---------------------------------------------------------------------------------------------
# Calibration: a size map from hand-corrected frames


def calibrate(
    results: Sequence[FlightResult], references: Sequence[dict[str, list[BoxXYXY]]]
) -> Calibration:
    """Fit a size map pairing each flight's raw boxes with its reference boxes (same frame).

    ``references`` are normalised xyxy per frame stem (``compare.load_labels``), one per result.
    A pair is used only when the raw box's centre lies inside the reference box, so a frame
    where the labeller boxed something else does not bend the fit.
    """
    raw, ref = [], []
    for result, labels in zip(results, references, strict=True):
        if result.image_size is None:
            continue  # no frame was read
        w, h = result.image_size
        for index, _, decision in result.decisions:
            boxes = labels.get(f"frame_{index:06d}")
            if not decision.labelled or not boxes or decision.raw_box is None:
                continue
            cx, cy = decision.raw_box.center
            for b in boxes:
                pixel = BoxXYXY(b.x1 * w, b.y1 * h, b.x2 * w, b.y2 * h)
                if pixel.x1 <= cx <= pixel.x2 and pixel.y1 <= cy <= pixel.y2:
                    raw.append(decision.raw_box)
                    ref.append(pixel)
                    break
    if len(raw) < 2:
        raise CalibrationError(
            f"only {len(raw)} labelled frames overlap the reference boxes: nothing to fit"
        )
    size_map = fit_size_map(raw, ref)
    before = float(np.mean([r.iou(f) for r, f in zip(raw, ref, strict=True)]))
    after = float(np.mean([size_map.apply(r).iou(f) for r, f in zip(raw, ref, strict=True)]))
    return Calibration(size_map, len(raw), before, after)


ProgressFn = Callable[[str, int, int], None]  # (flight, frames done, frames expected or 0)


def calibrate_sources(
    sources: Sequence[Path],
    references: Sequence[Path],
    cfg: LabelConfig,
    *,
    topic: str | None = None,
    fps: float | None = None,
    on_progress: ProgressFn | None = None,
) -> Calibration:
    """Label each source with ``cfg`` (writing nothing) and ``calibrate`` a size map on its
    reference boxes: a YOLO or LabelMe folder per source, or one folder for all of them. Fit with
    the settings the flights are labelled with: the raw boxes depend on them."""
    if len(references) not in (1, len(sources)):
        raise SettingsError(
            f"{len(references)} `reference` for {len(sources)} sources: give 1 or one each"
        )
    opened = [open_source(Path(p), topic=topic, fps=fps) for p in sources]
    refs = [load_labels(references[k if len(references) > 1 else 0]) for k in range(len(opened))]
    results = []
    for s in opened:
        report = (lambda d, s=s: on_progress(s.name, d, len(s))) if on_progress else None
        results.append(run_labeller(s, cfg, progress=report))
    return calibrate(results, refs)


# ---------------------------------------------------------------------------------------------
# The dataset, split by flight


def label_dataset(
    sources: Sequence[Path],
    out: Path,
    cfg: LabelConfig,
    *,
    size_map: SizeMap | None = None,
    names: Sequence[str] = (),
    topic: str | None = None,
    fps: float | None = None,
    val_flights: Sequence[str] = (),
    val_fraction: float = 0.0,
    overwrite: bool = False,
    on_progress: ProgressFn | None = None,
    on_warning: Callable[[str], None] | None = None,
    background: bool = False,
    jobs: int = 1,
) -> list[FlightResult]:
    """Label each source as one flight of the dataset at ``out`` and merge ``data.yaml``; with
    ``background`` the sources film no drone: their frames become background images of the
    train split (``background_frames``). ``jobs`` processes label flights side by side, each
    flight's files as one process writes them (``parallel``).

    Every source is opened, and every flight name checked, before anything is written, so a bad
    input fails the run without touching the dataset.
    """
    if names and len(names) != len(sources):
        raise SettingsError(f"{len(names)} `names` for {len(sources)} sources: give one per source")
    for message in recover_dataset(out) if out.is_dir() else ():
        if on_warning:
            on_warning(message)
    opened = [
        open_source(p, topic=topic, name=names[i] if names else None, fps=fps)
        for i, p in enumerate(sources)
    ]
    seen: dict[str, Path] = {}
    for s in opened:
        if s.name in seen:
            raise DatasetError(f"{s.path}: flight name {s.name!r} also used by {seen[s.name]}")
        seen[s.name] = s.path
        if flight_exists(out, s.name) and not overwrite:
            raise DatasetError(
                f"{out}: flight {s.name!r} exists already (pass `overwrite=True` to replace it)"
            )
    unknown = set(val_flights) - set(seen)
    if unknown and not (out / "data.yaml").exists():
        raise SettingsError(f"`val_flights` names no source: {', '.join(sorted(unknown))}")
    tasks = [
        FlightTask(s.path, s.name, topic, fps, out, cfg, size_map, overwrite, background)
        for s in opened
    ]
    results: list[FlightResult] = []

    def on_message(kind: str, *args) -> None:
        if kind == "progress" and on_progress:
            on_progress(*args)
        elif kind == "warning" and on_warning:
            on_warning(*args)

    def merge(_: int, result: FlightResult) -> None:
        # Merged flight by flight, in the order given: a run killed later keeps the flights it
        # finished listed. Background flights train only: the val split scores drones found.
        results.append(result)
        with dataset_lock(out):
            flights = [result.name] if result.labelled or result.background else []
            if background:
                update_data_yaml(out, flights)
            else:
                update_data_yaml(out, flights, val_flights, val_fraction)

    try:
        run_in_order(label_task, tasks, jobs, on_message, merge)
    except WorkerDied as e:
        task = tasks[e.task]
        raise DatasetError(
            f"{task.path}: the process labelling flight {task.name!r} died (killed, or out of "
            f"memory); the flights finished are in {out}: run the same command again (fewer "
            "--jobs where memory is short)"
        ) from e
    return results


@dataclass(frozen=True)
class FlightTask:
    """One flight of ``label_dataset``, as a worker process receives it (``label_task``)."""

    path: Path
    name: str
    topic: str | None
    fps: float | None
    out: Path
    cfg: LabelConfig
    size_map: SizeMap | None
    overwrite: bool
    background: bool


def label_task(task: FlightTask, post: Callable[..., None]) -> FlightResult:
    """Label ``task``'s source (opened anew: a worker process gets paths, not open files);
    its progress and warnings go to ``post`` ("progress", flight, done, total) / ("warning",
    message)."""
    source = open_source(task.path, topic=task.topic, name=task.name, fps=task.fps)
    source.on_warning = lambda message: post("warning", message)
    total = len(source)
    return label_flight(
        source,
        task.out,
        task.cfg,
        size_map=task.size_map,
        overwrite=task.overwrite,
        progress=lambda done: post("progress", task.name, done, total),
        background=task.background,
    )
